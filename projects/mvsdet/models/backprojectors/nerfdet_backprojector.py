import torch
import torch.nn.functional as F
from mmdet3d.registry import MODELS
from mmengine.model import BaseModule
from torch import nn

from ...geometry import nearest_pixels
from .common import weighted_pixel_sum


@MODELS.register_module()
class NeRFDetBackprojector(BaseModule):
    """NeRF-Det's lifting (written from the NeRF-Det paper): the mean and variance of the
    features a point receives from the views that see it form a geometry prior; a density MLP
    (G-MLP) maps [mean, var] to a density sigma >= 0 (per metre); the voxel feature is the mean
    scaled by the voxel's opacity 1 - exp(-sigma * voxel_extent). The same density field is
    queried at ray samples by :class:`NeRFRenderHead` during training.

    Same call as the other back-projectors (the depth proposals are ignored).

    Args:
        in_channels: feature channels C; hidden: density MLP width.
        voxel_extent: metres a voxel's opacity integrates over (mean voxel edge by default).
        view_chunk: views per accumulation step (memory knob, results do not depend on it).
    """

    def __init__(self, in_channels: int, hidden: int = 32, voxel_extent: float = 0.173,
                 view_chunk: int = 8, init_cfg=None):
        super().__init__(init_cfg)
        self.voxel_extent, self.view_chunk = voxel_extent, view_chunk
        self.density_mlp = nn.Sequential(nn.Linear(2 * in_channels, hidden), nn.ReLU(inplace=True),
                                         nn.Linear(hidden, hidden), nn.ReLU(inplace=True),
                                         nn.Linear(hidden, 1))

    def select_proposals(self, depth_out):
        return None, None

    def point_stats(self, feats: torch.Tensor, projection: torch.Tensor, pts: torch.Tensor):
        """Multi-view feature statistics of points.

        feats (N, C, h, w), projection (N, 3, 4), pts (P, 3)
        -> mean (P, C), var (P, C) over the views that see each point, count (P,).
        """
        N, C, h, w = feats.shape
        s1 = feats.new_zeros(pts.shape[0], C)
        s2 = feats.new_zeros(pts.shape[0], C)
        count = feats.new_zeros(pts.shape[0])
        for v0 in range(0, N, self.view_chunk):
            sl = slice(v0, min(N, v0 + self.view_chunk))
            pix, _, valid = nearest_pixels(pts, projection[sl], h, w)
            one = valid.to(feats.dtype)
            s1 = s1 + weighted_pixel_sum(feats[sl], pix, one, valid)
            s2 = s2 + weighted_pixel_sum(feats[sl] * feats[sl], pix, one, valid)
            count = count + valid.sum(0)
        n = count.clamp(min=1)[:, None]
        mean = s1 / n
        var = (s2 / n - mean * mean).clamp(min=0)
        return mean, var, count

    def density(self, mean: torch.Tensor, var: torch.Tensor) -> torch.Tensor:
        """(P, C), (P, C) -> sigma (P,) >= 0 per metre."""
        return F.softplus(self.density_mlp(torch.cat([mean, var], -1))[:, 0])

    def forward(self, feats: torch.Tensor, topk_depth, topk_score, projection: torch.Tensor,
                points: torch.Tensor):
        """feats (N, C, h, w), projection (N, 3, 4), points (3, X, Y, Z)
        -> volume (C, X, Y, Z) = mean * opacity, valid (1, X, Y, Z)."""
        N, C = feats.shape[:2]
        if projection.shape != (N, 3, 4):
            raise ValueError(f'NeRFDetBackprojector: {N} feature maps but projection '
                             f'{tuple(projection.shape)}')
        X, Y, Z = points.shape[1:]
        mean, var, count = self.point_stats(feats, projection, points.reshape(3, -1).T)
        opacity = 1 - torch.exp(-self.density(mean, var) * self.voxel_extent)
        volume = mean * opacity[:, None]
        return volume.T.reshape(C, X, Y, Z), (count > 0).reshape(1, X, Y, Z)
