import cv2
import numpy as np
import torch
from mmcv.transforms import BaseTransform
from mmdet3d.registry import TRANSFORMS

from ...geometry import scale_intrinsics


@TRANSFORMS.register_module()
class MultiViewResizePad(BaseTransform):
    """Resize every view to fit ``img_scale`` (H, W) keeping its aspect ratio, then pad at the
    bottom / right to ``img_scale``; intrinsics follow the resize (padding does not move pixels).

    Depth is resized with nearest neighbour (no blending across depth edges). Target views are
    resized to ``target_scale`` (defaults to ``img_scale``).
    """

    def __init__(self, img_scale=(240, 320), target_scale=None):
        self.img_scale = tuple(img_scale)
        self.target_scale = tuple(target_scale) if target_scale else self.img_scale

    @staticmethod
    def _fit(img, K, scale, interp):
        H, W = scale
        h, w = img.shape[:2]
        s = min(H / h, W / w)
        nh, nw = int(round(h * s)), int(round(w * s))
        if (nh, nw) != (h, w):
            img = cv2.resize(img, (nw, nh), interpolation=interp)
            K = scale_intrinsics(torch.as_tensor(K), nw / w, nh / h).numpy()
        out = np.zeros((H, W) + img.shape[2:], img.dtype)
        out[:nh, :nw] = img
        return out, K, (nh, nw)

    def transform(self, results: dict) -> dict:
        for prefix, scale in (('', self.img_scale), ('target_', self.target_scale)):
            imgs, Ks = [], []
            for im, K in zip(results[prefix + 'img'], results[prefix + 'cam2img']):
                im, K, valid = self._fit(im, K, scale, cv2.INTER_LINEAR)
                imgs.append(im)
                Ks.append(K)
            results[prefix + 'img'] = imgs
            if Ks:
                results[prefix + 'cam2img'] = np.stack(Ks).astype(np.float32)
            if prefix == '' and imgs:
                results['img_shape'] = scale
                results['valid_shape'] = valid  # the unpadded part
        if 'depth' in results:
            results['depth'] = [self._fit(d, np.eye(3), self.img_scale, cv2.INTER_NEAREST)[0]
                                for d in results['depth']]
        results['pad_shape'] = self.img_scale
        return results
