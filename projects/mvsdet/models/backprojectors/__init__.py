from .naive_backprojector import NaiveBackprojector
from .nerfdet_backprojector import NeRFDetBackprojector
from .pssw_backprojector import PSSWBackprojector

__all__ = ['NaiveBackprojector', 'NeRFDetBackprojector', 'PSSWBackprojector']
