from .gaussian_render_head import GaussianRenderHead, pixel_gaussians
from .rasterizer import rasterize_gaussians

__all__ = ['GaussianRenderHead', 'pixel_gaussians', 'rasterize_gaussians']
