"""MVSNeck: per-view plane-sweep cost volume -> depth probability volume and depth proposals."""
from typing import Dict

import torch
import torch.nn.functional as F
from mmdet3d.registry import MODELS
from mmengine.model import BaseModule
from torch import nn
from torch.utils.checkpoint import checkpoint

from .. import geometry


def _gn(c):
    # per-sample normalisation: chunking the views over the cost volume changes nothing
    return nn.GroupNorm(min(4, c), c)


def _conv3d(cin, cout, stride=1):
    return nn.Sequential(nn.Conv3d(cin, cout, 3, stride, 1, bias=False), _gn(cout),
                         nn.ReLU(inplace=True))


class CostRegularizer(nn.Module):
    """Shallow 2-level 3D U-Net over (planes, h, w). (V, C, M, h, w) -> (V, 2, M, h, w):
    per-plane logit and raw offset."""

    def __init__(self, in_channels, channels=(8, 16)):
        super().__init__()
        c0, c1 = channels
        self.enc0 = _conv3d(in_channels, c0)
        self.enc1 = nn.Sequential(_conv3d(c0, c1, 2), _conv3d(c1, c1))
        self.up = nn.Sequential(nn.ConvTranspose3d(c1, c0, 2, 2, bias=False), _gn(c0),
                                nn.ReLU(inplace=True))
        self.head = nn.Conv3d(c0, 2, 3, 1, 1)

    def forward(self, x):
        s = self.enc0(x)
        y = self.up(self.enc1(s))
        # odd sizes: the transposed conv lands one short; pad to the skip's shape
        pad = [0, s.shape[-1] - y.shape[-1], 0, s.shape[-2] - y.shape[-2], 0,
               s.shape[-3] - y.shape[-3]]
        return self.head(s + F.pad(y, pad))


@MODELS.register_module()
class MVSNeck(BaseModule):
    """Plane sweep against each view's nearest views, variance cost, 3D CNN, depth proposals.

    For every reference view: its ``num_neighbors`` nearest views by camera-centre distance are
    warped onto ``num_planes`` fronto-parallel planes uniform on ``depth_range`` with the planar
    homographies (``geometry.plane_sweep_grid``); the variance over the reference and the
    warped sources that see each (plane, pixel) (running sums: no stack of warped volumes), with
    that visibility as one more channel, goes through a shallow 3D U-Net giving per-plane logits
    and offsets. ``prob`` = softmax over planes; ``plane_depth`` = d_m + offset_m with
    offset_m = (sigmoid - 0.5) * plane spacing (so each plane moves within its own bin); the
    expected depth is sum_m prob_m * plane_depth_m; proposals are the ``topk`` most probable planes.

    N = 1 (no neighbour): the cost is the zero variance of the reference alone, so the
    distribution is whatever the regulariser makes of an uninformative volume (near-uniform at
    init); detection then leans on the soft weights rather than on matching.

    Args:
        in_channels: channels of the stride-4 input features.
        match_channels: features are reduced to this many channels before matching.
        view_chunk: reference views per cost-volume chunk (memory knob, results do not depend on it).
        with_cp: activation checkpointing of the regulariser (training memory).
    """

    def __init__(self, in_channels: int = 256, match_channels: int = 32, num_planes: int = 12,
                 depth_range=(0.2, 5.0), num_neighbors: int = 2, topk: int = 3,
                 reg_channels=(8, 16), view_chunk: int = 8, with_cp: bool = False,
                 init_cfg=None):
        super().__init__(init_cfg)
        if num_planes < 2 or not 0 < depth_range[0] < depth_range[1]:
            raise ValueError(f'need num_planes >= 2 and 0 < d_min < d_max, got {num_planes}, '
                             f'{depth_range}')
        self.num_planes, self.depth_range = num_planes, tuple(depth_range)
        self.num_neighbors, self.topk = num_neighbors, min(topk, num_planes)
        self.view_chunk, self.with_cp = view_chunk, with_cp
        self.reduce = nn.Sequential(nn.Conv2d(in_channels, match_channels, 3, 1, 1, bias=False),
                                    nn.BatchNorm2d(match_channels), nn.ReLU(inplace=True),
                                    nn.Conv2d(match_channels, match_channels, 1))
        # + 1 input channel: the visibility of each (plane, pixel) in the sources
        self.regularizer = CostRegularizer(match_channels + 1, reg_channels)
        self.register_buffer('planes', torch.linspace(*self.depth_range, num_planes),
                             persistent=False)

    @property
    def spacing(self) -> float:
        return (self.depth_range[1] - self.depth_range[0]) / (self.num_planes - 1)

    def variance_cost(self, f: torch.Tensor, K: torch.Tensor, cam2world: torch.Tensor,
                      ref: torch.Tensor, neighbors: torch.Tensor):
        """Variance cost of reference views ``ref`` (V,) against their ``neighbors`` (V, S).

        Only source samples that land inside the source image (and in front of it) count: a
        plane whose warp leaves a source image is not penalised by zero padding there.

        f (N, C, h, w) matching features, K (N, 3, 3) at feature resolution, cam2world (N, 4, 4)
        -> cost (V, C, M, h, w) and visibility (V, 1, M, h, w): the fraction of the S sources
        that see each (plane, pixel) (0 where none does, and the cost is then 0).
        """
        V, S = neighbors.shape
        C, h, w = f.shape[1:]
        M = self.num_planes
        # without autograd (test) the sums accumulate in place: two (V, C, M, h, w) buffers
        # instead of a fresh tensor per operation
        inplace = not torch.is_grad_enabled()
        x = f[ref].unsqueeze(2).expand(V, C, M, h, w)
        total, total_sq = (x.clone(), x * x) if inplace else (x, x * x)
        count = torch.ones(V, 1, M, h, w, dtype=f.dtype, device=f.device)
        if S:
            ref2src = geometry.invert_rigid(cam2world[neighbors]) @ cam2world[ref][:, None]
            grid, front = geometry.plane_sweep_grid(K[ref], K[neighbors], ref2src,
                                                    self.planes.to(f.dtype), h, w)
            inside = front & (grid.abs() <= 1).all(-1)  # (V, S, M, h, w)
            for s in range(S):
                warped = F.grid_sample(f[neighbors[:, s]], grid[:, s].reshape(V, M * h, w, 2),
                                       mode='bilinear', padding_mode='zeros',
                                       align_corners=True).view(V, C, M, h, w)
                m = inside[:, s].unsqueeze(1).to(f.dtype)
                if inplace:  # m is 0 / 1, so (warped m)^2 = warped^2 m
                    warped.mul_(m)
                    total.add_(warped)
                    total_sq.addcmul_(warped, warped)
                    count.add_(m)
                else:
                    total = total + warped * m
                    total_sq = total_sq + warped * warped * m
                    count = count + m
                del warped
        if inplace:
            mean = total.div_(count)
            var = total_sq.div_(count).sub_(mean * mean).clamp_(min=0)
        else:
            mean = total / count
            var = (total_sq / count - mean * mean).clamp(min=0)
        return var, (count - 1) / max(S, 1)

    def forward(self, feats: torch.Tensor, K: torch.Tensor,
                cam2world: torch.Tensor) -> Dict[str, torch.Tensor]:
        """One scene.

        Args:
            feats (N, C, h, w) stride-4 features; K (N, 3, 3) intrinsics at the feature map's
            resolution; cam2world (N, 4, 4).
        Returns:
            dict: prob (N, M, h, w) softmax over planes; plane_depth (N, M, h, w) with offsets;
            depth (N, h, w) expected depth; topk_depth, topk_score (N, k, h, w) (raw
            probabilities, highest first).
        """
        N, _, h, w = feats.shape
        geometry.check_cameras(N, K, cam2world, 'MVSNeck', 'feature maps')
        if self.training:  # BatchNorm statistics over all views, as in an unchunked pass
            f = self.reduce(feats)
        else:  # running statistics: chunking is exact, and avoids a copy of all N input maps
            f = torch.cat([self.reduce(feats[v0:v0 + self.view_chunk])
                           for v0 in range(0, N, self.view_chunk)])
        nb = geometry.nearest_views(cam2world, self.num_neighbors).to(feats.device)
        out = []
        for r0 in range(0, N, self.view_chunk):
            ref = torch.arange(r0, min(N, r0 + self.view_chunk), device=feats.device)
            cost, vis = self.variance_cost(f, K, cam2world, ref, nb[ref])
            cost = torch.cat([cost, vis], 1)
            if self.with_cp and self.training:
                out.append(checkpoint(self.regularizer, cost, use_reentrant=False))
            else:
                out.append(self.regularizer(cost))
        reg = torch.cat(out)  # (N, 2, M, h, w)
        prob = reg[:, 0].softmax(1)
        offset = (torch.sigmoid(reg[:, 1]) - 0.5) * self.spacing
        plane_depth = self.planes.view(1, -1, 1, 1).to(offset.dtype) + offset
        depth = (prob * plane_depth).sum(1)
        score, idx = prob.topk(self.topk, dim=1)
        return dict(prob=prob, plane_depth=plane_depth, depth=depth,
                    topk_depth=plane_depth.gather(1, idx), topk_score=score)
