from typing import Tuple

import torch
from mmdet3d.registry import MODELS
from mmengine.model import BaseModule

from ...geometry import nearest_pixels
from .common import weighted_pixel_sum


@MODELS.register_module()
class PSSWBackprojector(BaseModule):
    """MVSDet's probabilistic sampling + soft weighting lifting of pixel features into voxels.

    Per view i and voxel centre p at depth d(p): p takes the nearest pixel's feature f_i only if
    d(p) lies within ``delta`` of one of the pixel's k depth proposals (g_i = 1); its weight w_i is
    the renormalised score of the proposal nearest to d(p) (ties: the higher-ranked proposal).
    Then v_hat = sum g w f / sum g w, s = sum g w / sum g (0 without a valid view), v = s v_hat.

    Since s * v_hat = sum g w f / sum g, we accumulate only ``sum g w f`` and ``sum g`` while
    streaming over view chunks (see ``common.py``): the per-view volume is never built.

    Args:
        topk: proposals per pixel (paper: 3).
        delta: acceptance half-width in metres (paper: 0.2).
        soft_weighting: False uses weight 1 for every accepted view (ablation).
        probabilistic_sampling: False uses a single proposal, the expected depth, weighted by the
            maximum probability (no renormalisation) (ablation).
        view_chunk: views per accumulation step (memory knob; results do not depend on it).
    """

    def __init__(self, topk: int = 3, delta: float = 0.2, soft_weighting: bool = True,
                 probabilistic_sampling: bool = True, view_chunk: int = 8, init_cfg=None):
        super().__init__(init_cfg)
        # a negative topk slices silently ([:, :-1]) and a delta <= 0 accepts no voxel, so the
        # detector would train on an empty volume with every loss 0
        for name, v in (('topk', topk), ('view_chunk', view_chunk)):
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ValueError(f'PSSWBackprojector: {name} must be an integer >= 1, got {v!r}')
        if isinstance(delta, bool) or not isinstance(delta, (int, float)) or not delta > 0 \
                or delta == float('inf'):
            raise ValueError(f'PSSWBackprojector: delta must be a finite number > 0 (metres), '
                             f'got {delta!r}')
        self.topk, self.delta = topk, float(delta)
        self.soft_weighting, self.probabilistic_sampling = soft_weighting, probabilistic_sampling
        self.view_chunk = view_chunk

    def select_proposals(self, depth_out: dict) -> Tuple[torch.Tensor, torch.Tensor]:
        """The proposals this lifting uses, from MVSNeck's output.

        -> (N, k, h, w) depths and raw scores: the top-``topk`` planes, or with
        ``probabilistic_sampling=False`` the expected depth and max probability (k = 1).
        """
        if not self.probabilistic_sampling:
            return depth_out['depth'][:, None], depth_out['prob'].max(1, keepdim=True).values
        if depth_out['topk_depth'].shape[1] < self.topk:
            raise ValueError(f'MVSNeck gives {depth_out["topk_depth"].shape[1]} proposals, the '
                             f'back-projector needs topk={self.topk}')
        return depth_out['topk_depth'][:, :self.topk], depth_out['topk_score'][:, :self.topk]

    def forward(self, feats: torch.Tensor, topk_depth: torch.Tensor, topk_score: torch.Tensor,
                projection: torch.Tensor, points: torch.Tensor):
        """Lift one scene.

        Args:
            feats (N, C, h, w); topk_depth, topk_score (N, k, h, w) raw probabilities
            (renormalised over k here, unless probabilistic sampling is off);
            projection (N, 3, 4) world -> feature-map pixels; points (3, X, Y, Z) voxel centres.
        Returns:
            volume (C, X, Y, Z) = s * v_hat, valid (1, X, Y, Z) bool (at least one view accepted).
        """
        N, C, h, w = feats.shape
        if topk_depth.shape[0] != N or topk_score.shape != topk_depth.shape or \
                projection.shape != (N, 3, 4):
            raise ValueError(f'PSSWBackprojector: feats {tuple(feats.shape)}, topk_depth '
                             f'{tuple(topk_depth.shape)}, topk_score {tuple(topk_score.shape)} and '
                             f'projection {tuple(projection.shape)} disagree on the views')
        X, Y, Z = points.shape[1:]
        pts = points.reshape(3, -1).T
        k = topk_depth.shape[1]
        score = topk_score
        if self.probabilistic_sampling:
            score = topk_score / topk_score.sum(1, keepdim=True).clamp(min=1e-12)
        num = feats.new_zeros(pts.shape[0], C)
        count = feats.new_zeros(pts.shape[0])
        for v0 in range(0, N, self.view_chunk):
            sl = slice(v0, min(N, v0 + self.view_chunk))
            pix, d, valid = nearest_pixels(pts, projection[sl], h, w)  # (V, P)
            idx = pix[:, None].expand(-1, k, -1)
            prop_d = topk_depth[sl].flatten(2).gather(2, idx)  # (V, k, P)
            prop_s = score[sl].flatten(2).gather(2, idx)
            dist, phi = (d[:, None] - prop_d).abs().min(1)  # first index on ties
            g = valid & (dist <= self.delta)
            wgt = prop_s.gather(1, phi[:, None])[:, 0] if self.soft_weighting else \
                torch.ones_like(d)
            num = num + weighted_pixel_sum(feats[sl], pix, wgt, g)
            count = count + g.sum(0)
        volume = num / count.clamp(min=1)[:, None]
        return volume.T.reshape(C, X, Y, Z), (count > 0).reshape(1, X, Y, Z)
