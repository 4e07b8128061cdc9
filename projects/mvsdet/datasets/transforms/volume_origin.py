import numpy as np
from mmcv.transforms import BaseTransform
from mmdet3d.registry import TRANSFORMS


@TRANSFORMS.register_module()
class VolumeOrigin(BaseTransform):
    """Place the voxel volume: centred on the mean camera centre in x, y and at ``z_center``
    (the axis-aligned frames put the floor at z = 0), plus a uniform random shift for training.

    Uses only the cameras (no boxes), so the same rule holds at test time. Adds ``origin`` (3,).

    Args:
        z_center: volume centre height in metres (paper volume: 16 x 0.2 m = 3.2 m, so 1.6).
        random_shift: (sx, sy, sz) half-ranges of a uniform shift in metres (0 = none).
    """

    def __init__(self, z_center: float = 1.6, random_shift=(0.0, 0.0, 0.0)):
        self.z_center = z_center
        self.random_shift = np.asarray(random_shift, dtype=np.float64)

    def transform(self, results: dict) -> dict:
        c = results['cam2world'][:, :3, 3].astype(np.float64).mean(0)
        origin = np.array([c[0], c[1], self.z_center])
        if np.any(self.random_shift > 0):
            origin = origin + np.random.uniform(-self.random_shift, self.random_shift)
        results['origin'] = origin.astype(np.float32)
        return results
