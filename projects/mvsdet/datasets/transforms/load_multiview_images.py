import os.path as osp

import cv2
import numpy as np
from mmcv.transforms import BaseTransform
from mmdet3d.registry import TRANSFORMS


def _read(path, flag, scene, field):
    if not osp.isfile(path):
        raise FileNotFoundError(f'scene {scene}: {field} file {path} does not exist')
    img = cv2.imread(path, flag)
    if img is None:
        raise ValueError(f'scene {scene}: {field} file {path} could not be decoded')
    return img


@TRANSFORMS.register_module()
class LoadMultiViewImages(BaseTransform):
    """Load the chosen source (and target) views: RGB, optional depth, cameras.

    Adds ``img`` list of (H, W, 3) uint8 RGB, ``cam2img`` (N, 3, 3), ``cam2world`` (N, 4, 4)
    for the sources; ``depth`` list of (H, W) float32 metres (0 = invalid) with ``load_depth``;
    ``target_img`` / ``target_cam2img`` / ``target_cam2world`` for the targets.
    """

    def __init__(self, load_depth: bool = False):
        self.load_depth = load_depth

    def transform(self, results: dict) -> dict:
        scene = results.get('scene_id', '?')
        K = results['cam2img']
        P = results['cam2world']

        def load(idx, prefix):
            imgs = [_read(results['img_paths'][i], cv2.IMREAD_COLOR, scene, 'img_paths')[..., ::-1]
                    for i in idx]
            results[prefix + 'img'] = [np.ascontiguousarray(im) for im in imgs]
            results[prefix + 'cam2img'] = K[idx, :3, :3].astype(np.float32)
            results[prefix + 'cam2world'] = P[idx].astype(np.float32)
            results[prefix + 'ori_shape'] = [im.shape[:2] for im in imgs]
            return imgs

        imgs = load(results['view_idx'], '')
        load(results.get('target_idx', np.zeros(0, int)), 'target_')
        if self.load_depth:
            if not results.get('depth_paths'):
                raise KeyError(f'scene {scene}: load_depth=True but the info has no depth_paths')
            depth = []
            for i, im in zip(results['view_idx'], imgs):
                d = _read(results['depth_paths'][i], cv2.IMREAD_UNCHANGED, scene, 'depth_paths')
                if d.ndim != 2:
                    raise ValueError(f'scene {scene}: depth {results["depth_paths"][i]} must be a '
                                     f'single-channel 16-bit PNG, got shape {d.shape}')
                if d.shape != im.shape[:2]:
                    d = cv2.resize(d, im.shape[1::-1], interpolation=cv2.INTER_NEAREST)
                depth.append(d.astype(np.float32) / results.get('depth_shift', 1000.0))
            results['depth'] = depth
        results['img_shape'] = imgs[0].shape[:2]
        return results
