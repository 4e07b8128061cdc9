"""Photometric image losses for the render branch: L1 + SSIM as self-supervised depth uses it."""
from typing import Optional

import torch
import torch.nn.functional as F


def ssim(x: torch.Tensor, y: torch.Tensor, window: int = 3, c1: float = 0.01 ** 2,
         c2: float = 0.03 ** 2) -> torch.Tensor:
    """Per-pixel structural similarity of images in [0, 1] over ``window`` x ``window``
    neighbourhoods (box filter, reflection padding at the border).

    x, y (B, 3, H, W) -> (B, 3, H, W), 1 where the local statistics agree.
    """
    pad = window // 2
    x = F.pad(x, (pad,) * 4, mode='reflect')
    y = F.pad(y, (pad,) * 4, mode='reflect')

    def mean(t):
        return F.avg_pool2d(t, window, 1)
    mx, my = mean(x), mean(y)
    vx = mean(x * x) - mx * mx
    vy = mean(y * y) - my * my
    cxy = mean(x * y) - mx * my
    return ((2 * mx * my + c1) * (2 * cxy + c2)) / ((mx * mx + my * my + c1) * (vx + vy + c2))


def gaussian_blur(x: torch.Tensor, sigma: float) -> torch.Tensor:
    """Separable Gaussian low-pass of images, truncated at 3 sigma, replicate padding (so a
    constant image stays constant up to its border).

    x (B, C, H, W) -> (B, C, H, W); sigma in pixels (0: x itself).
    """
    if sigma <= 0:
        return x
    r = max(1, int(3 * sigma + 0.5))
    t = torch.arange(-r, r + 1, dtype=x.dtype, device=x.device)
    k = (-t * t / (2 * sigma * sigma)).exp()
    k = k / k.sum()
    C = x.shape[1]
    row, col = k.view(1, 1, 1, -1).expand(C, 1, 1, -1), k.view(1, 1, -1, 1).expand(C, 1, -1, 1)
    x = F.conv2d(F.pad(x, (r, r, 0, 0), mode='replicate'), row, groups=C)
    return F.conv2d(F.pad(x, (0, 0, r, r), mode='replicate'), col, groups=C)


def photometric_loss(pred: torch.Tensor, target: torch.Tensor, mask: Optional[torch.Tensor] = None,
                     ssim_weight: float = 0.85) -> torch.Tensor:
    """(1 - w) L1 + w (1 - SSIM) / 2, averaged over the pixels of ``mask``.

    L1 alone cannot tell a blurred colour from a misplaced one on smooth texture; SSIM compares
    local structure and is insensitive to the exposure drift between views.

    pred, target (B, 3, H, W) in [0, 1]; mask (B, 1, H, W) bool / 0-1 or None (all pixels)
    -> scalar (0 when the mask is empty, still connected to ``pred``).
    """
    err = (1 - ssim_weight) * (pred - target).abs()
    if ssim_weight:
        err = err + ssim_weight * (1 - ssim(pred, target)).clamp(0, 2) / 2
    err = err.mean(1, keepdim=True)
    if mask is None:
        return err.mean()
    m = mask.to(err.dtype)
    return (err * m).sum() / m.sum().clamp(min=1)
