from .gaussian_render_head import GaussianRenderHead, edge_aware_smoothness, pixel_gaussians
from .nerf_render_head import NeRFRenderHead, composite_along_rays
from .rasterizer import rasterize_gaussians

__all__ = ['GaussianRenderHead', 'NeRFRenderHead', 'composite_along_rays',
           'edge_aware_smoothness', 'pixel_gaussians', 'rasterize_gaussians']
