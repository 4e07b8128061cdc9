import numpy as np
from mmcv.transforms import BaseTransform
from mmdet3d.registry import TRANSFORMS

from .multiview_global_rotation import _about_cameras, transform_scene

# mirror of the world's y axis, and of the camera's x axis (the image's horizontal axis)
_MIRROR_WORLD = np.diag([1.0, -1.0, 1.0])
_MIRROR_CAMERA = np.diag([-1.0, 1.0, 1.0])


@TRANSFORMS.register_module()
class MultiViewHorizontalFlip(BaseTransform):
    """With probability ``prob``, the mirror image of the scene: every image (sources, targets,
    depth maps) flipped left-right, and the world mirrored in y about the cameras' mean centre,
    cameras and GT boxes alike. A mirror is no rigid motion: each camera's rotation R becomes
    M R F (M mirrors the world's y, F the camera's x), which is a rotation again and sees the
    mirrored world as the flipped image; the principal point moves to W - 1 - cx (pixel centres
    at integers). Place it before ``MultiViewResizePad``, on the images as loaded.
    """

    def __init__(self, prob: float = 0.5):
        if not 0 <= prob <= 1:
            raise ValueError(f'MultiViewHorizontalFlip: prob must be in [0, 1], got {prob!r}')
        self.prob = prob

    def transform(self, results: dict) -> dict:
        flip = bool(np.random.uniform() < self.prob)
        results['flip'] = flip
        if not flip:
            return results
        if 'valid_shape' in results:
            raise ValueError('MultiViewHorizontalFlip: place it before MultiViewResizePad (a '
                             'padded image would move its padding to the left)')
        for prefix in ('', 'target_'):
            imgs = results.get(prefix + 'img', [])
            if not len(imgs):
                continue
            K = results[prefix + 'cam2img'].astype(np.float64).copy()
            widths = np.array([im.shape[1] for im in imgs], np.float64)
            K[:, 0, 2] = widths - 1 - K[:, 0, 2]
            K[:, 0, 1] = -K[:, 0, 1]
            results[prefix + 'cam2img'] = K.astype(np.float32)
            results[prefix + 'img'] = [np.ascontiguousarray(im[:, ::-1]) for im in imgs]
        if 'depth' in results:
            results['depth'] = [np.ascontiguousarray(d[:, ::-1]) for d in results['depth']]
        pivot = _about_cameras(results)

        def mirror_boxes(t, with_yaw):
            t[:, 1] = 2 * pivot[1] - t[:, 1]
            if with_yaw:
                t[:, 6] = -t[:, 6]
            return t
        return transform_scene(results, _MIRROR_WORLD, pivot, mirror_boxes,
                               camera_side=_MIRROR_CAMERA)
