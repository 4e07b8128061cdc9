import torch
from mmdet3d.registry import MODELS
from mmengine.model import BaseModule

from ...geometry import nearest_pixels
from .common import weighted_pixel_sum


@MODELS.register_module()
class NaiveBackprojector(BaseModule):
    """ImVoxelNet's lifting: every voxel averages the nearest-pixel features of all views it
    projects into (in front of the camera, inside the map), with no depth awareness.

    Same call as :class:`PSSWBackprojector`; the proposals are accepted and ignored, so the two are
    interchangeable in the detector's back-projector slot.
    """

    def __init__(self, view_chunk: int = 8, init_cfg=None):
        super().__init__(init_cfg)
        self.view_chunk = view_chunk

    def select_proposals(self, depth_out):
        return None, None

    def forward(self, feats: torch.Tensor, topk_depth, topk_score, projection: torch.Tensor,
                points: torch.Tensor):
        """feats (N, C, h, w), projection (N, 3, 4), points (3, X, Y, Z)
        -> volume (C, X, Y, Z) mean over valid views, valid (1, X, Y, Z)."""
        N, C, h, w = feats.shape
        if projection.shape != (N, 3, 4):
            raise ValueError(f'NaiveBackprojector: {N} feature maps but projection '
                             f'{tuple(projection.shape)}')
        X, Y, Z = points.shape[1:]
        pts = points.reshape(3, -1).T
        num = feats.new_zeros(pts.shape[0], C)
        count = feats.new_zeros(pts.shape[0])
        for v0 in range(0, N, self.view_chunk):
            sl = slice(v0, min(N, v0 + self.view_chunk))
            pix, _, valid = nearest_pixels(pts, projection[sl], h, w)
            num = num + weighted_pixel_sum(feats[sl], pix, valid.to(feats.dtype), valid)
            count = count + valid.sum(0)
        volume = num / count.clamp(min=1)[:, None]
        return volume.T.reshape(C, X, Y, Z), (count > 0).reshape(1, X, Y, Z)
