import numpy as np
from mmcv.transforms import BaseTransform
from mmdet3d.registry import TRANSFORMS


@TRANSFORMS.register_module()
class VolumeOrigin(BaseTransform):
    """Place the voxel volume: centred in x, y on where the cameras are (``center='cameras'``: the
    mean camera centre) or on what they look at (``'views'``: the mean of the points
    ``view_distance`` metres along each camera's optical axis), at ``z_center`` in height (the
    axis-aligned frames put the floor at z = 0), plus a uniform random shift for training.

    ``'cameras'`` suits a scan that walks around the room; a scan made from one side of it (a sweep
    from a doorway, a walk along a wall) puts the mean camera near a wall and half the volume
    outside the room, where ``'views'`` stays on the room. Uses only the cameras (no boxes), so
    the same rule holds at test time. Adds ``origin`` (3,).

    Args:
        z_center: volume centre height in metres (paper volume: 16 x 0.2 m = 3.2 m, so 1.6).
        random_shift: (sx, sy, sz) half-ranges of a uniform shift in metres (0 = none).
        center: 'cameras' | 'views'.
        view_distance: metres along the optical axes (``center='views'``).
    """

    def __init__(self, z_center: float = 1.6, random_shift=(0.0, 0.0, 0.0), center: str = 'cameras',
                 view_distance: float = 2.0):
        if center not in ('cameras', 'views'):
            raise ValueError(f"VolumeOrigin: center must be 'cameras' or 'views', got {center!r}")
        self.z_center = z_center
        self.random_shift = np.asarray(random_shift, dtype=np.float64)
        self.center, self.view_distance = center, float(view_distance)

    def transform(self, results: dict) -> dict:
        c2w = results['cam2world'].astype(np.float64)  # (N, 4, 4)
        points = c2w[:, :3, 3]
        if self.center == 'views':  # OpenCV cameras look along their z axis
            points = points + self.view_distance * c2w[:, :3, 2]
        c = points.mean(0)
        origin = np.array([c[0], c[1], self.z_center])
        if np.any(self.random_shift > 0):
            origin = origin + np.random.uniform(-self.random_shift, self.random_shift)
        results['origin'] = origin.astype(np.float32)
        return results
