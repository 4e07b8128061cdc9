import cv2
import numpy as np
from mmcv.transforms import BaseTransform
from mmdet3d.registry import TRANSFORMS


_LUMA = np.array([0.299, 0.587, 0.114], np.float32)  # ITU-R 601 luma of RGB


@TRANSFORMS.register_module()
class MultiViewPhotometricJitter(BaseTransform):
    """Random brightness, contrast, saturation and hue, then blur and sensor noise, on the source
    views (uint8 RGB, ``results['img']``), drawn per view (``per_view``, as auto-exposure and white
    balance vary along a real capture) or once for the scene. Geometry is untouched.

    Each factor is drawn uniformly: brightness and contrast multipliers in ``1 +- brightness`` /
    ``1 +- contrast`` (contrast about the view's mean grey), saturation ``1 +- saturation`` (a
    blend with the grey image), a hue rotation of ``+- hue`` turns; with probability
    ``blur_prob`` a Gaussian blur of sigma in ``blur_sigma`` pixels; Gaussian noise of standard
    deviation uniform in [0, ``noise_std``] grey levels. 0 turns a step off; ``prob`` is the
    chance that a scene is jittered at all (0: the transform is off).

    The photometric losses compare the jittered views: the warp loss compares sources with each
    other, and with ``targets=True`` the held-out targets are jittered too (their own draws), which
    the render loss then has to reproduce; ``targets=False`` (default) keeps them as captured.
    """

    def __init__(self, brightness: float = 0.2, contrast: float = 0.2, saturation: float = 0.2,
                 hue: float = 0.02, blur_prob: float = 0.2, blur_sigma=(0.3, 1.0),
                 noise_std: float = 3.0, per_view: bool = True, targets: bool = False,
                 prob: float = 1.0):
        for name, v, hi in (('prob', prob, 1), ('brightness', brightness, 1),
                            ('contrast', contrast, 1), ('saturation', saturation, 1),
                            ('hue', hue, 0.5),
                            ('blur_prob', blur_prob, 1), ('noise_std', noise_std, 255)):
            if not 0 <= v <= hi:
                raise ValueError(f'MultiViewPhotometricJitter: {name} must be in [0, {hi}], '
                                 f'got {v!r}')
        if not (len(blur_sigma) == 2 and 0 < blur_sigma[0] <= blur_sigma[1]):
            raise ValueError('MultiViewPhotometricJitter: blur_sigma must be (lo, hi) with '
                             f'0 < lo <= hi, got {blur_sigma!r}')
        self.brightness, self.contrast, self.saturation, self.hue = (brightness, contrast,
                                                                     saturation, hue)
        self.blur_prob, self.blur_sigma, self.noise_std = blur_prob, tuple(blur_sigma), noise_std
        self.per_view, self.targets, self.prob = per_view, targets, prob

    def draw(self) -> dict:
        """One view's random factors (np.random, which mmengine seeds per worker)."""
        u = np.random.uniform
        blur = u() < self.blur_prob if self.blur_prob else False
        return dict(brightness=u(1 - self.brightness, 1 + self.brightness),
                    contrast=u(1 - self.contrast, 1 + self.contrast),
                    saturation=u(1 - self.saturation, 1 + self.saturation),
                    hue=u(-self.hue, self.hue),
                    blur_sigma=u(*self.blur_sigma) if blur else 0.0,
                    noise_std=u(0, self.noise_std))

    @staticmethod
    def apply(img: np.ndarray, p: dict) -> np.ndarray:
        """(H, W, 3) uint8 RGB and one draw -> (H, W, 3) uint8 RGB."""
        x = img.astype(np.float32) * p['brightness']
        mean = float((x @ _LUMA).mean())
        x = (x - mean) * p['contrast'] + mean
        grey = (x @ _LUMA)[..., None]  # (H, W, 1)
        x = grey + (x - grey) * p['saturation']
        if p['hue']:
            # OpenCV's float HSV: H in degrees [0, 360), S and V as given (V may exceed 1 here)
            hsv = cv2.cvtColor(np.clip(x, 0, 255) / 255, cv2.COLOR_RGB2HSV)
            hsv[..., 0] = (hsv[..., 0] + 360 * p['hue']) % 360
            x = cv2.cvtColor(hsv, cv2.COLOR_HSV2RGB) * 255
        if p['blur_sigma'] > 0:
            x = cv2.GaussianBlur(np.clip(x, 0, 255), (0, 0), p['blur_sigma'])
        if p['noise_std'] > 0:
            x = x + np.random.normal(0, p['noise_std'], x.shape).astype(np.float32)
        return np.clip(np.rint(x), 0, 255).astype(np.uint8)

    def transform(self, results: dict) -> dict:
        if self.prob < 1 and not np.random.uniform() < self.prob:
            return results
        scene = self.draw()
        for key in ('img', 'target_img') if self.targets else ('img',):
            results[key] = [self.apply(im, self.draw() if self.per_view else scene)
                            for im in results.get(key, [])]
        return results
