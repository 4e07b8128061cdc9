"""GaussianRenderHead: pixel-aligned Gaussians at the predicted depth render held-out views; the
photometric loss regularises the depth (training only)."""
from typing import Dict, List

import torch
import torch.nn.functional as F
from mmdet3d.registry import MODELS
from mmengine.model import BaseModule
from torch import nn

from ... import geometry
from .rasterizer import rasterize_gaussians
from .spherical_harmonics import SH_C0, num_sh_coeffs, sh_to_rgb


def pixel_gaussians(depth: torch.Tensor, K: torch.Tensor, cam2world: torch.Tensor,
                    scale_px: float = 0.7) -> Dict[str, torch.Tensor]:
    """One Gaussian per pixel, centred on the back-projected depth, isotropic, ``scale_px`` pixels
    wide at its depth.

    depth (S, h, w) camera z; K (S, 3, 3) at that resolution; cam2world (S, 4, 4)
    -> means (S*h*w, 3), scales (S*h*w, 3), quats (S*h*w, 4) identity, footprint (S*h*w,) metres
    per pixel at the Gaussian's depth.
    """
    means = geometry.depth_to_points(depth, K, cam2world).reshape(-1, 3)
    f = 0.5 * (K[:, 0, 0] + K[:, 1, 1])
    footprint = (depth / f.view(-1, 1, 1)).reshape(-1)
    quats = torch.zeros(means.shape[0], 4, dtype=means.dtype, device=means.device)
    quats[:, 0] = 1
    return dict(means=means, scales=(scale_px * footprint)[:, None].expand(-1, 3),
                quats=quats, footprint=footprint)


@MODELS.register_module()
class GaussianRenderHead(BaseModule):
    """Renders each target view from the Gaussians of its ``num_sources`` nearest source views.

    Per source pixel (feature resolution): centre at the expected depth (back-projected along the
    pixel's ray), opacity = max_m B, and an MLP on feature || depth || RGB gives scale (relative to
    the pixel's footprint), rotation quaternion and spherical-harmonic colour (the DC term starts
    from the pixel's colour). Targets are composited by :func:`rasterize_gaussians` (torch or
    gsplat backend) and compared with an L2 loss; PSNR is logged.

    Args:
        in_channels: channels of the stride-4 features.
        sh_degree: spherical-harmonic degree of the colours (paper scale: 4).
        num_sources: source views per target (paper: 3).
        hidden: MLP width; backend / tile_size / max_per_tile: rasterizer settings.
    """

    def __init__(self, in_channels: int, sh_degree: int = 4, num_sources: int = 3,
                 hidden: int = 64, backend: str = 'auto', tile_size: int = 8,
                 max_per_tile: int = 4096, init_cfg=None):
        super().__init__(init_cfg)
        self.sh_degree, self.num_sources = sh_degree, num_sources
        self.backend, self.tile_size, self.max_per_tile = backend, tile_size, max_per_tile
        n_sh = num_sh_coeffs(sh_degree)
        self.mlp = nn.Sequential(nn.Conv2d(in_channels + 4, hidden, 1), nn.ReLU(inplace=True),
                                 nn.Conv2d(hidden, hidden, 1), nn.ReLU(inplace=True),
                                 nn.Conv2d(hidden, 3 + 4 + 3 * n_sh, 1))

    def init_weights(self):
        super().init_weights()
        last = self.mlp[-1]
        nn.init.normal_(last.weight, std=1e-3)  # start from isotropic, pixel-coloured Gaussians
        nn.init.zeros_(last.bias)

    def gaussians(self, feats, depth, prob, rgb, K, cam2world) -> Dict[str, torch.Tensor]:
        """Gaussians of S source views.

        feats (S, C, h, w); depth (S, h, w); prob (S, M, h, w); rgb (S, 3, h, w) in [0, 1];
        K (S, 3, 3) at (h, w); cam2world (S, 4, 4) -> dict of (G, ...) tensors, G = S*h*w.
        """
        S, _, h, w = feats.shape
        out = self.mlp(torch.cat([feats, depth[:, None], rgb], 1))  # (S, 7 + 3K, h, w)
        out = out.permute(0, 2, 3, 1).reshape(S * h * w, -1)
        g = pixel_gaussians(depth, K, cam2world)
        scales = g['footprint'][:, None] * 0.7 * torch.exp(out[:, :3].clamp(-3, 3))
        quats = out[:, 3:7] + torch.tensor([1.0, 0, 0, 0], dtype=out.dtype, device=out.device)
        sh = out[:, 7:].reshape(S * h * w, -1, 3)
        dc = (rgb.permute(0, 2, 3, 1).reshape(-1, 3) - 0.5) / SH_C0
        sh = torch.cat([sh[:, :1] + dc[:, None], sh[:, 1:]], 1)
        return dict(means=g['means'], scales=scales, quats=quats, sh=sh,
                    opacities=prob.max(1).values.reshape(-1))

    def render(self, g, cam2world, K, H, W):
        """Render Gaussians ``g`` into a view (cam2world (4, 4), K (3, 3) at H x W) -> (H, W, 3)."""
        viewmat = geometry.invert_rigid(cam2world)
        dirs = F.normalize(g['means'] - cam2world[:3, 3], dim=-1)
        colors = sh_to_rgb(g['sh'], dirs, self.sh_degree)
        img, _, _ = rasterize_gaussians(g['means'], g['quats'], g['scales'], g['opacities'],
                                        colors, viewmat, K, W, H, backend=self.backend,
                                        tile_size=self.tile_size, max_per_tile=self.max_per_tile)
        return img

    def loss(self, scenes: List[dict], batch_inputs: dict, lifting=None) -> dict:
        """scenes: per scene dict(feats (N, C, h, w), depth_out (MVSNeck output), K (N, 3, 3) at
        (h, w), rgb (N, 3, H, W) in [0, 1]); batch_inputs: ``target_imgs`` (B, T, 3, Ht, Wt) in
        [0, 1], ``target_cam2img``, ``target_cam2world``, ``cam2world``; the lifting module is
        not needed here."""
        if 'target_imgs' not in batch_inputs:
            raise KeyError('GaussianRenderHead needs target views: set num_target_views > 0 in '
                           'MultiViewSampleViews')
        sq, n, psnr = 0.0, 0, []
        for b, sc in enumerate(scenes):
            if sc['depth_out'] is None:
                raise ValueError('GaussianRenderHead needs a depth_neck (MVSNeck) output')
            P = batch_inputs['cam2world'][b]
            h, w = sc['feats'].shape[-2:]
            rgb = F.interpolate(sc['rgb'], size=(h, w), mode='area')
            tgt = batch_inputs['target_imgs'][b]
            for t in range(tgt.shape[0]):
                Pt = batch_inputs['target_cam2world'][b, t]
                Kt = batch_inputs['target_cam2img'][b, t]
                d = (P[:, :3, 3] - Pt[:3, 3]).norm(dim=-1)
                src = torch.sort(d, stable=True).indices[:self.num_sources]
                g = self.gaussians(sc['feats'][src], sc['depth_out']['depth'][src],
                                   sc['depth_out']['prob'][src], rgb[src], sc['K'][src], P[src])
                H, W = tgt.shape[-2:]
                img = self.render(g, Pt, Kt, H, W)
                err = ((img - tgt[t].permute(1, 2, 0)) ** 2)
                sq = sq + err.sum()
                n += err.numel()
                psnr.append(-10 * torch.log10(err.detach().mean().clamp(min=1e-10)))
        return dict(loss_render=sq / max(n, 1), render_psnr=torch.stack(psnr).mean())
