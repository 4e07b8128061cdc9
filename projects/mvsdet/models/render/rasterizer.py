"""Differentiable 3D Gaussian splatting: one function, two backends.

``rasterize_gaussians`` projects 3D Gaussians to the image (EWA: Sigma_2d = J W Sigma W^T J^T +
0.3 px^2), sorts them by camera depth and composites front to back,
``C = sum_i c_i a_i prod_{j<i} (1 - a_j)`` with ``a_i = min(0.99, o_i exp(-d^T Sigma_2d^-1 d / 2))``,
and ``a_i = 0`` where it falls below 1/255 (as 3DGS does). Each Gaussian's screen radius is where
its opacity reaches 1/255, so tiling drops nothing the dense sum keeps.

Backends:
  * ``'torch'``: pure PyTorch (CPU and GPU), tiled. The image is cut into ``tile_size`` tiles;
    each tile composites only the Gaussians whose 3-sigma box touches it, at most
    ``max_per_tile`` of them (the nearest; a cut is counted in ``info['dropped']`` and logged,
    never silent). ``tile_size=None`` gives the dense reference (every Gaussian on every pixel).
  * ``'gsplat'``: gsplat's CUDA ``rasterization`` (optional dependency), used by ``'auto'`` when
    CUDA tensors are given and gsplat imports.
"""
from typing import Dict, Optional, Tuple

import torch
from mmengine.logging import print_log

from ...geometry import full_precision, transform_points

ALPHA_MAX = 0.99
ALPHA_MIN = 1.0 / 255  # contributions below this are skipped (as 3DGS / gsplat)
DILATION = 0.3  # px^2 added to every 2D covariance (anti-aliasing, as 3DGS / gsplat)


def quat_to_rotmat(q: torch.Tensor) -> torch.Tensor:
    """(G, 4) quaternions (w, x, y, z), any norm -> (G, 3, 3) rotations."""
    q = q / q.norm(dim=-1, keepdim=True).clamp(min=1e-12)
    w, x, y, z = q.unbind(-1)
    return torch.stack([
        1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
        2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
        2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1).reshape(-1, 3, 3)


def covariance_3d(quats: torch.Tensor, scales: torch.Tensor) -> torch.Tensor:
    """Sigma = R S S^T R^T. quats (G, 4), scales (G, 3) -> (G, 3, 3)."""
    M = quat_to_rotmat(quats) * scales[:, None, :]
    return M @ M.transpose(1, 2)


def project_gaussians(means, covs, viewmat, K, opacities, near: float = 0.05):
    """-> mean2d (G, 2), conic (G, 3) (inverse 2D covariance a, b, c), depth (G,), radius (G,)
    (pixels beyond it see opacity < 1/255), visible (G,) bool (in front of ``near``, and opaque
    enough to show at all)."""
    R = viewmat[:3, :3]
    cam = transform_points(means, viewmat)
    z = cam[:, 2]
    visible = z > near
    zc = torch.where(visible, z, torch.full_like(z, near))
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    x, y = cam[:, 0], cam[:, 1]
    zero = torch.zeros_like(zc)
    J = torch.stack([fx / zc, zero, -fx * x / zc ** 2, zero, fy / zc, -fy * y / zc ** 2],
                    -1).reshape(-1, 2, 3)
    cov_cam = R @ covs @ R.T
    cov2d = J @ cov_cam @ J.transpose(1, 2)
    a = cov2d[:, 0, 0] + DILATION
    b = cov2d[:, 0, 1]
    c = cov2d[:, 1, 1] + DILATION
    det = (a * c - b * b).clamp(min=1e-12)
    conic = torch.stack([c / det, -b / det, a / det], -1)
    mean2d = torch.stack([fx * x / zc + cx, fy * y / zc + cy], -1)
    mid = 0.5 * (a + c)
    lam = mid + torch.sqrt((mid * mid - det).clamp(min=0.0))
    o = opacities.detach().clamp(max=ALPHA_MAX)
    k2 = 2 * torch.log((o / ALPHA_MIN).clamp(min=1.0))
    radius = torch.sqrt(k2 * lam) + 1.0  # +1 px: pixel centres vs the tile test
    visible = visible & (o >= ALPHA_MIN)
    return mean2d, conic, z, radius, visible


def _alpha(mean2d, conic, opac, px):
    """Opacity of Gaussians at pixels. mean2d (..., K, 2), conic (..., K, 3), opac (..., K),
    px (..., P, 2) -> (..., K, P)."""
    d = px.unsqueeze(-3) - mean2d.unsqueeze(-2)  # (..., K, P, 2)
    dx, dy = d[..., 0], d[..., 1]
    power = -0.5 * (conic[..., 0:1] * dx * dx + conic[..., 2:3] * dy * dy) - \
        conic[..., 1:2] * dx * dy
    a = (opac.unsqueeze(-1) * torch.exp(power.clamp(max=0))).clamp(max=ALPHA_MAX)
    return torch.where(a >= ALPHA_MIN, a, torch.zeros_like(a))


def _composite(alpha, colors):
    """Front-to-back compositing along dim -2 (sorted Gaussians).
    alpha (..., K, P), colors (..., K, 3) -> rgb (..., P, 3), acc (..., P)."""
    one_minus = 1 - alpha
    trans = torch.cumprod(torch.cat([torch.ones_like(one_minus[..., :1, :]),
                                     one_minus[..., :-1, :]], -2), -2)
    w = alpha * trans
    rgb = torch.einsum('...kp,...kc->...pc', w, colors)
    return rgb, w.sum(-2)


def _pixel_centres(h, w, dtype, device):
    v, u = torch.meshgrid(torch.arange(h, dtype=dtype, device=device),
                          torch.arange(w, dtype=dtype, device=device), indexing='ij')
    return torch.stack([u, v], -1).reshape(-1, 2)


def _render_dense(mean2d, conic, opac, colors, order, H, W):
    px = _pixel_centres(H, W, mean2d.dtype, mean2d.device)
    m, cn, o, c = mean2d[order], conic[order], opac[order], colors[order]
    alpha = _alpha(m, cn, o, px)  # (G, P)
    rgb, acc = _composite(alpha, c)
    return rgb.reshape(H, W, 3), acc.reshape(H, W), 0


def _render_tiled(mean2d, conic, opac, colors, radius, idx, H, W, tile, max_per_tile,
                  tile_chunk):
    device = mean2d.device
    tw, th = (W + tile - 1) // tile, (H + tile - 1) // tile
    n_tiles = tw * th
    m, r = mean2d[idx].detach(), radius[idx].detach()
    tx0 = ((m[:, 0] - r) / tile).floor().clamp(0, tw - 1).long()
    tx1 = ((m[:, 0] + r) / tile).floor().clamp(0, tw - 1).long()
    ty0 = ((m[:, 1] - r) / tile).floor().clamp(0, th - 1).long()
    ty1 = ((m[:, 1] + r) / tile).floor().clamp(0, th - 1).long()
    on = (m[:, 0] + r >= 0) & (m[:, 0] - r <= W - 1) & (m[:, 1] + r >= 0) & (m[:, 1] - r <= H - 1)
    nx, ny = (tx1 - tx0 + 1) * on, (ty1 - ty0 + 1) * on
    cnt = nx * ny
    g = torch.repeat_interleave(torch.arange(len(idx), device=device), cnt)
    if g.numel() == 0:
        z = mean2d.sum() * 0
        return colors.new_zeros(H, W, 3) + z, colors.new_zeros(H, W) + z, 0
    start = torch.cumsum(cnt, 0) - cnt
    k = torch.arange(g.numel(), device=device) - start[g]
    tiles = (ty0[g] + k // nx[g]) * tw + tx0[g] + k % nx[g]
    # order (tile, depth): Gaussians arrive depth-sorted in idx, so a stable sort by tile keeps it
    srt = torch.sort(tiles, stable=True)
    tiles, g = srt.values, g[srt.indices]
    per_tile = torch.bincount(tiles, minlength=n_tiles)
    first = torch.cumsum(per_tile, 0) - per_tile
    pos = torch.arange(tiles.numel(), device=device) - first[tiles]
    keep = pos < max_per_tile
    dropped = int((~keep).sum())
    kmax = int(min(per_tile.max().item(), max_per_tile))
    table = torch.full((n_tiles, kmax), -1, dtype=torch.long, device=device)
    table[tiles[keep], pos[keep]] = idx[g[keep]]
    # pixel centres of each tile, (n_tiles, tile*tile, 2); pixels past the border are masked
    ly, lx = torch.meshgrid(torch.arange(tile, device=device), torch.arange(tile, device=device),
                            indexing='ij')
    tyy = torch.arange(th, device=device).repeat_interleave(tw)
    txx = torch.arange(tw, device=device).repeat(th)
    pu = txx[:, None] * tile + lx.reshape(1, -1)
    pv = tyy[:, None] * tile + ly.reshape(1, -1)
    inside = (pu < W) & (pv < H)
    px = torch.stack([pu, pv], -1).to(mean2d.dtype)
    outs_rgb, outs_acc = [], []
    for t0 in range(0, n_tiles, tile_chunk):
        sl = slice(t0, min(n_tiles, t0 + tile_chunk))
        tab = table[sl]
        valid = tab >= 0
        ti = tab.clamp(min=0)
        o = torch.where(valid, opac[ti], torch.zeros_like(opac[ti]))
        alpha = _alpha(mean2d[ti], conic[ti], o, px[sl])
        c, a = _composite(alpha, colors[ti])
        outs_rgb.append(c)
        outs_acc.append(a)
    rgb = torch.cat(outs_rgb)
    acc = torch.cat(outs_acc)
    # scatter tiles back to the image
    flat = (pv * W + pu)[inside]
    img = colors.new_zeros(H * W, 3).index_copy(0, flat, rgb[inside])
    alp = colors.new_zeros(H * W).index_copy(0, flat, acc[inside])
    return img.reshape(H, W, 3), alp.reshape(H, W), dropped


@full_precision  # alpha compositing of thousands of terms is not safe in half precision
def rasterize_gaussians(means: torch.Tensor, quats: torch.Tensor, scales: torch.Tensor,
                        opacities: torch.Tensor, colors: torch.Tensor, viewmat: torch.Tensor,
                        K: torch.Tensor, width: int, height: int, backend: str = 'auto',
                        tile_size: Optional[int] = 8, max_per_tile: int = 4096,
                        tile_chunk: int = 64, near: float = 0.05,
                        background: Optional[torch.Tensor] = None
                        ) -> Tuple[torch.Tensor, torch.Tensor, Dict]:
    """Render one view.

    Args:
        means (G, 3) world centres; quats (G, 4) (w, x, y, z); scales (G, 3) standard deviations
        in metres; opacities (G,) in [0, 1]; colors (G, 3); viewmat (4, 4) world -> camera (OpenCV);
        K (3, 3); width, height: image size.
        backend: 'torch', 'gsplat' or 'auto' (gsplat for CUDA tensors when it imports).
        tile_size: tile edge in pixels (None: dense reference); max_per_tile: Gaussians composited
        per tile at most (nearest first).
    Returns:
        image (H, W, 3), alpha (H, W) accumulated opacity, info dict (``dropped``: tile entries
        cut by ``max_per_tile``; ``backend``).
    """
    if backend == 'auto':
        backend = 'torch'
        if means.is_cuda:
            try:
                import gsplat  # noqa: F401
                backend = 'gsplat'
            except ImportError:
                pass
    if backend == 'gsplat':
        return _rasterize_gsplat(means, quats, scales, opacities, colors, viewmat, K, width,
                                 height, near, background)
    if backend != 'torch':
        raise ValueError(f"backend must be 'auto', 'torch' or 'gsplat', got {backend!r}")
    covs = covariance_3d(quats, scales)
    mean2d, conic, depth, radius, visible = project_gaussians(means, covs, viewmat, K, opacities,
                                                              near)
    idx = visible.nonzero(as_tuple=True)[0]
    idx = idx[torch.argsort(depth[idx].detach(), stable=True)]  # front to back
    if tile_size is None:
        img, acc, dropped = _render_dense(mean2d, conic, opacities, colors, idx, height, width)
    else:
        img, acc, dropped = _render_tiled(mean2d, conic, opacities, colors, radius, idx,
                                          height, width, tile_size, max_per_tile, tile_chunk)
    if dropped:
        print_log(f'rasterize_gaussians: {dropped} tile entries beyond max_per_tile='
                  f'{max_per_tile} were not composited', 'current', level=30)
    if background is not None:
        img = img + (1 - acc)[..., None] * background
    return img, acc, dict(dropped=dropped, backend='torch')


def _rasterize_gsplat(means, quats, scales, opacities, colors, viewmat, K, width, height, near,
                      background):
    from gsplat import rasterization
    q = quats / quats.norm(dim=-1, keepdim=True)
    img, alpha, _ = rasterization(means, q, scales, opacities, colors, viewmat[None], K[None],
                                  width, height, near_plane=near, eps2d=DILATION,
                                  backgrounds=None if background is None else background[None],
                                  packed=False)
    return img[0], alpha[0, ..., 0], dict(dropped=0, backend='gsplat')
