import numpy as np
from mmcv.transforms import BaseTransform
from mmdet3d.registry import TRANSFORMS


def _about_cameras(results: dict) -> np.ndarray:
    """(3,) the pivot of the scene-level augmentations: the source cameras' mean centre in x, y
    (z = 0), so that the scene stays where the cameras are."""
    c = results['cam2world'][:, :3, 3].astype(np.float64).mean(0)
    return np.array([c[0], c[1], 0.0])


def transform_scene(results: dict, A: np.ndarray, pivot: np.ndarray, box_fn,
                    camera_side: np.ndarray = None) -> dict:
    """Move every camera of the scene (sources and targets) by the world map x -> A (x - pivot)
    + pivot (A (3, 3): a rotation, or a reflection that the caller pairs with flipped images),
    each camera's rotation R becoming A R ``camera_side`` (a mirror of the camera's own axes
    turns a reflected A back into a rotation; None: the identity), and the GT boxes by
    ``box_fn`` ((n, 7) float64 (x, y, z bottom centre, dx, dy, dz, yaw; yaw 0 for aligned
    boxes), with_yaw -> (n, 7))."""
    F = np.eye(3) if camera_side is None else camera_side
    for key in ('cam2world', 'target_cam2world'):
        if key in results and len(results[key]):
            T = results[key].astype(np.float64).copy()
            T[:, :3, :3] = A @ T[:, :3, :3] @ F
            T[:, :3, 3] = (T[:, :3, 3] - pivot) @ A.T + pivot
            results[key] = T.astype(np.float32)
    for key in ('ann_info', 'eval_ann_info'):
        ann = results.get(key)
        if ann is not None and len(ann['gt_bboxes_3d']):
            boxes = ann['gt_bboxes_3d']
            t = box_fn(boxes.tensor.double().numpy().copy(), boxes.with_yaw)
            ann['gt_bboxes_3d'] = type(boxes)(t.astype(np.float32), box_dim=boxes.box_dim,
                                              with_yaw=boxes.with_yaw)
    return results


@TRANSFORMS.register_module()
class MultiViewGlobalRotation(BaseTransform):
    """Rotate the whole scene about gravity (the z axis through the cameras' mean centre): the
    cameras and the GT boxes together, so every image still shows what it showed. Place it before
    ``VolumeOrigin``.

    Args:
        mode: 'quarter' turns by 0, 90, 180 or 270 degrees (an axis-aligned box stays an
            axis-aligned box of the same size: the default, for aligned boxes); 'any' by an angle
            uniform in [-pi, pi) (boxes with yaw only: an aligned box cannot follow).
        prob: the chance that a scene is turned at all (0: the transform is off).
    """

    def __init__(self, mode: str = 'quarter', prob: float = 1.0):
        if mode not in ('quarter', 'any'):
            raise ValueError(f"MultiViewGlobalRotation: mode must be 'quarter' or 'any', got "
                             f'{mode!r}')
        if not 0 <= prob <= 1:
            raise ValueError(f'MultiViewGlobalRotation: prob must be in [0, 1], got {prob!r}')
        self.mode, self.prob = mode, prob

    def transform(self, results: dict) -> dict:
        if self.prob < 1 and not np.random.uniform() < self.prob:
            results['rotation_angle'] = 0.0
            return results
        if self.mode == 'quarter':
            k = np.random.randint(4)
            angle = k * np.pi / 2
        else:
            angle = np.random.uniform(-np.pi, np.pi)
        c, s = np.cos(angle), np.sin(angle)
        if self.mode == 'quarter':  # exact quarter turns: no rounding in the box corners
            c, s = np.rint(c), np.rint(s)
        A = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
        pivot = _about_cameras(results)

        def rotate_boxes(t, with_yaw):
            if not with_yaw and self.mode == 'any':
                raise ValueError(f"scene {results.get('scene_id', '?')}: "
                                 "MultiViewGlobalRotation(mode='any') needs boxes with yaw; "
                                 "axis-aligned boxes take mode='quarter'")
            t[:, :3] = (t[:, :3] - pivot) @ A.T + pivot
            if with_yaw:
                t[:, 6] = (t[:, 6] + angle + np.pi) % (2 * np.pi) - np.pi
            elif k % 2:  # a quarter turn swaps an aligned box's x and y extents
                t[:, [3, 4]] = t[:, [4, 3]]
            return t
        results['rotation_angle'] = float(angle)
        return transform_scene(results, A, pivot, rotate_boxes)
