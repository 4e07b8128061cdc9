from . import backbones, backprojectors, heads, losses, render  # noqa: F401
from .mvs_neck import MVSNeck
from .mvsdet import MVSDet

__all__ = ['MVSNeck', 'MVSDet']
