"""Camera and projection math: the one copy used by the renderer, datasets, models and tools.

Conventions (shared by ScanNet, ARKitScenes and SynthRooms):
  * camera frame is OpenCV's: x right, y down, z forward (depth = z of the camera-frame point);
  * ``cam2world`` (..., 4, 4) maps camera points into the world (for the model: the axis-aligned
    frame, z up, metres); ``K`` (..., 3, 3) maps camera points to pixels, pixel centres at
    integer coordinates (u = column, v = row);
  * a ``projection`` (..., 3, 4) = K @ world2cam[:3] maps world points to (u*d, v*d, d).

All functions take torch tensors (``transform_points`` numpy arrays too) and broadcast over
leading batch dimensions. Under ``torch.autocast`` (mixed-precision training) the projection
math still runs in float32.
"""
import functools
from typing import Tuple

import numpy as np
import torch
import torch.nn.functional as F


def full_precision(fn):
    """Run ``fn`` in float32 even inside ``torch.autocast`` (half / bf16 tensor arguments are cast
    up): a half-precision projection is off by whole pixels at these image sizes, and
    ``linalg.solve`` has no half kernels. Also used by the sparse lifting and the rasterizer."""
    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        dev = next((a.device.type for a in args if torch.is_tensor(a)), 'cpu')
        if not torch.is_autocast_enabled(dev):
            return fn(*args, **kwargs)

        def cast(x):
            return x.float() if torch.is_tensor(x) and x.dtype in (torch.float16,
                                                                   torch.bfloat16) else x
        with torch.autocast(dev, enabled=False):
            return fn(*map(cast, args), **{k: cast(v) for k, v in kwargs.items()})
    return wrapper


@full_precision
def invert_rigid(T: torch.Tensor) -> torch.Tensor:
    """Inverse of rigid transforms. T (..., 4, 4) -> (..., 4, 4), exact for [R|t] (no matrix inverse)."""
    R = T[..., :3, :3]
    t = T[..., :3, 3:]
    Rt = R.transpose(-1, -2)
    out = torch.zeros_like(T)
    out[..., :3, :3] = Rt
    out[..., :3, 3:] = -Rt @ t
    out[..., 3, 3] = 1
    return out


def transform_points(points, T):
    """Points through one 4x4 rigid (or affine) transform. points (..., P, 3), T (4, 4) ->
    (..., P, 3); torch tensors or numpy arrays, without the homogeneous coordinate (no (P, 4)
    copy of a mesh's vertices)."""
    return points @ T[:3, :3].T + T[:3, 3]


def camera_centers(cam2world: torch.Tensor) -> torch.Tensor:
    """Camera centres in the world. cam2world (..., 4, 4) -> (..., 3)."""
    return cam2world[..., :3, 3]


def subsample_intrinsics(K: torch.Tensor, s: int) -> torch.Tensor:
    """Intrinsics of an ``[::s, ::s]`` pixel subsampling (pixel u' is pixel s u' of the original,
    unlike a resize). K (..., 3, 3) -> (..., 3, 3)."""
    K = K.clone()
    K[..., :2, :] /= s
    return K


def depth_at_pixels(depth: torch.Tensor, size) -> torch.Tensor:
    """Depth maps (N, H, W) sampled at the pixel centres of an (h, w) grid over the same image
    (nearest-exact: centre-aligned, no blending across depth edges) -> (N, h, w)."""
    return F.interpolate(depth[:, None], size=tuple(size), mode='nearest-exact')[:, 0]


def scale_intrinsics(K: torch.Tensor, sx: float, sy: float) -> torch.Tensor:
    """Intrinsics for an image resized by (sx, sy) (new = old * s). K (..., 3, 3) -> (..., 3, 3).

    With pixel centres at integer coordinates, a resize maps u -> (u + 0.5) * sx - 0.5, so the
    principal point moves by 0.5 * (s - 1) besides scaling.
    """
    K = K.clone()
    K[..., 0, 0] *= sx
    K[..., 0, 1] *= sx
    K[..., 0, 2] = (K[..., 0, 2] + 0.5) * sx - 0.5
    K[..., 1, 1] *= sy
    K[..., 1, 2] = (K[..., 1, 2] + 0.5) * sy - 0.5
    return K


@full_precision
def projection_matrices(K: torch.Tensor, cam2world: torch.Tensor) -> torch.Tensor:
    """World -> pixel projections. K (..., 3, 3), cam2world (..., 4, 4) -> (..., 3, 4)."""
    return K @ invert_rigid(cam2world)[..., :3, :]


@full_precision
def project_points(points: torch.Tensor, projection: torch.Tensor,
                   eps: float = 1e-6) -> Tuple[torch.Tensor, torch.Tensor]:
    """Project world points into views.

    Args:
        points: (P, 3) world points.
        projection: (N, 3, 4) from :func:`projection_matrices`.
    Returns:
        uv (N, P, 2) pixel coordinates (u = column, v = row), depth (N, P) camera z. Points with
        depth <= eps get uv from a clamped depth; callers mask them with ``depth > 0``.
    """
    hom = projection[:, :, :3] @ points.T.unsqueeze(0) + projection[:, :, 3:]  # (N, 3, P)
    depth = hom[:, 2]
    uv = hom[:, :2] / depth.clamp(min=eps).unsqueeze(1)
    return uv.transpose(1, 2), depth


def pixel_grid(h: int, w: int, dtype=torch.float32, device=None) -> torch.Tensor:
    """Homogeneous pixel centres. -> (3, h*w) rows (u, v, 1), row-major over (v, u)."""
    v, u = torch.meshgrid(torch.arange(h, dtype=dtype, device=device),
                          torch.arange(w, dtype=dtype, device=device), indexing='ij')
    return torch.stack([u.reshape(-1), v.reshape(-1), torch.ones(h * w, dtype=dtype,
                                                                 device=device)])


@full_precision
def pixel_rays(K: torch.Tensor, cam2world: torch.Tensor, h: int,
               w: int) -> Tuple[torch.Tensor, torch.Tensor]:
    """World-space rays through pixel centres.

    Args:
        K (N, 3, 3), cam2world (N, 4, 4).
    Returns:
        origins (N, 3) and directions (N, h*w, 3), scaled so that the camera-frame z of each
        direction is 1 (a point at depth d is origin + d * direction).
    """
    q = pixel_grid(h, w, K.dtype, K.device)  # (3, P)
    dirs_cam = torch.linalg.solve(K, q.unsqueeze(0).expand(K.shape[0], -1, -1))  # (N, 3, P)
    dirs_cam = dirs_cam / dirs_cam[:, 2:3]
    dirs = cam2world[:, :3, :3] @ dirs_cam
    return cam2world[:, :3, 3], dirs.transpose(1, 2)


@full_precision
def depth_to_points(depth: torch.Tensor, K: torch.Tensor, cam2world: torch.Tensor) -> torch.Tensor:
    """Back-project depth maps. depth (N, h, w), K (N, 3, 3), cam2world (N, 4, 4) -> (N, h, w, 3)."""
    N, h, w = depth.shape
    o, d = pixel_rays(K, cam2world, h, w)
    pts = o[:, None] + d * depth.reshape(N, -1, 1)
    return pts.reshape(N, h, w, 3)


def nearest_views(cam2world: torch.Tensor, k: int) -> torch.Tensor:
    """The k nearest other views of each view by camera-centre distance.

    cam2world (N, 4, 4) -> long (N, min(k, N-1)); ties broken by index. With N = 1 the result has
    zero columns and callers fall back to a single-view cost (see MVSNeck).
    """
    c = camera_centers(cam2world)
    N = c.shape[0]
    k = min(k, N - 1)
    dist = torch.cdist(c[None].double(), c[None].double())[0]
    dist.fill_diagonal_(float('inf'))
    # stable sort: equal distances keep index order, so the choice is deterministic
    return torch.sort(dist, dim=1, stable=True).indices[:, :k]


@full_precision
def plane_sweep_grid(K_ref: torch.Tensor, K_src: torch.Tensor, ref2src: torch.Tensor,
                     depths: torch.Tensor, h: int, w: int) -> torch.Tensor:
    """Sampling grid that warps source features onto fronto-parallel planes of the reference view.

    For reference pixel q and plane depth d_m the source pixel is
    K_src [R|t]_{ref->src} (d_m K_ref^-1 q) (the planar homography of each plane).

    Args:
        K_ref (V, 3, 3), K_src (V, S, 3, 3): intrinsics at the feature-map resolution.
        ref2src (V, S, 4, 4): reference-camera -> source-camera transforms.
        depths (M,) or (V, M, h, w): plane depths (per-pixel depths allow offsets).
    Returns:
        grid (V, S, M, h, w, 2) in grid_sample's normalised [-1, 1] coordinates
        (align_corners=True), and a validity mask (V, S, M, h, w) for points in front of the source.
    """
    V, S = K_src.shape[:2]
    q = pixel_grid(h, w, K_ref.dtype, K_ref.device)  # (3, P)
    # the 3x3 inverse times the pixels: a batched solve with P right-hand sides costs ~10x more
    rays = torch.linalg.inv(K_ref) @ q  # (V, 3, P), z = 1
    if depths.dim() == 1:
        d = depths.view(1, -1, 1).expand(V, -1, h * w)
    else:
        d = depths.reshape(V, depths.shape[1], h * w)
    M = d.shape[1]
    pts = rays.unsqueeze(1) * d.unsqueeze(2)  # (V, M, 3, P)
    R = ref2src[..., :3, :3]  # (V, S, 3, 3)
    t = ref2src[..., :3, 3:]
    cam = R.unsqueeze(2) @ pts.unsqueeze(1) + t.unsqueeze(2)  # (V, S, M, 3, P)
    pix = K_src.unsqueeze(2) @ cam
    z = pix[:, :, :, 2]
    valid = z > 1e-6
    uv = pix[:, :, :, :2] / z.clamp(min=1e-6).unsqueeze(3)
    gx = uv[:, :, :, 0] / max(w - 1, 1) * 2 - 1
    gy = uv[:, :, :, 1] / max(h - 1, 1) * 2 - 1
    grid = torch.stack([gx, gy], dim=-1).reshape(V, S, M, h, w, 2)
    return grid, valid.reshape(V, S, M, h, w)


def voxel_centers(origin: torch.Tensor, n_voxels, voxel_size) -> torch.Tensor:
    """Voxel centres of a grid centred on ``origin``. origin (3,) -> (3, X, Y, Z).

    Matches mmdet3d's ImVoxelNet: ``n_voxels * voxel_size`` metres, centred at origin.
    """
    n = torch.as_tensor(n_voxels, device=origin.device)
    size = torch.as_tensor(voxel_size, dtype=origin.dtype, device=origin.device)
    axes = [(torch.arange(int(n[i]), dtype=origin.dtype, device=origin.device) - (n[i] - 1) / 2)
            * size[i] + origin[i] for i in range(3)]
    return torch.stack(torch.meshgrid(*axes, indexing='ij'))


def is_rotation(R: np.ndarray, tol: float = 1e-3) -> bool:
    """True when R (3, 3) is a proper rotation (orthonormal, det +1) within ``tol``."""
    R = np.asarray(R, dtype=np.float64)
    return bool(np.all(np.isfinite(R)) and np.abs(R @ R.T - np.eye(3)).max() < tol
                and abs(np.linalg.det(R) - 1) < tol)


def yaw_rotation(yaw: torch.Tensor) -> torch.Tensor:
    """Rotations about +z. yaw (...,) -> (..., 3, 3)."""
    c, s = torch.cos(yaw), torch.sin(yaw)
    z, o = torch.zeros_like(yaw), torch.ones_like(yaw)
    return torch.stack([c, -s, z, s, c, z, z, z, o], -1).reshape(*yaw.shape, 3, 3)


def look_at(eye: torch.Tensor, target: torch.Tensor, up: torch.Tensor = None) -> torch.Tensor:
    """OpenCV-convention camera-to-world poses looking from eye to target. (..., 3) -> (..., 4, 4)."""
    if up is None:
        up = torch.tensor([0., 0., 1.], dtype=eye.dtype, device=eye.device).expand_as(eye)
    z = torch.nn.functional.normalize(target - eye, dim=-1)
    x = torch.nn.functional.normalize(torch.cross(z, up, dim=-1), dim=-1)
    y = torch.cross(z, x, dim=-1)
    T = torch.zeros(*eye.shape[:-1], 4, 4, dtype=eye.dtype, device=eye.device)
    T[..., :3, 0], T[..., :3, 1], T[..., :3, 2], T[..., :3, 3] = x, y, z, eye
    T[..., 3, 3] = 1
    return T


def cube_face_poses(center: torch.Tensor) -> torch.Tensor:
    """Camera-to-world poses (6, 4, 4) of the 90-degree faces of a cube map at center (3,).

    Face f looks along world axis f // 2, towards its negative end when f is odd (+x, -x, +y,
    -y, +z, -z); the side faces keep +z up, the up and down faces +y.
    """
    fwd = torch.tensor([[1., 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]],
                       dtype=center.dtype, device=center.device)
    up = torch.tensor([[0., 0, 1]] * 4 + [[0, 1, 0]] * 2, dtype=center.dtype,
                      device=center.device)
    eye = center.expand(6, 3)
    return look_at(eye, eye + fwd, up)


def cube_face_intrinsics(size: int, dtype=torch.float64) -> torch.Tensor:
    """K (3, 3) of one size x size face of a cube map: a 90-degree field of view, so the focal
    length is half the size."""
    return torch.tensor([[size / 2, 0, (size - 1) / 2], [0, size / 2, (size - 1) / 2], [0, 0, 1]],
                        dtype=dtype)


@full_precision
def cube_map_project(points: torch.Tensor, faces: torch.Tensor, size: int,
                     eps: float = 1e-6) -> Tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """The face of a cube map that sees each point, and where on it.

    Each point goes to one face only, the one along the major axis of its direction from the
    centre: projecting into all six and keeping the visible ones costs six times as much and
    leaves the points on a face's edge to two.

    Args:
        points (P, 3) world points; faces (6, 4, 4) from :func:`cube_face_poses`; size texels per
        face side (:func:`cube_face_intrinsics`).
    Returns:
        face (P,) long in [0, 6), uv (P, 2) texel coordinates on it (u = column, v = row, in
        [-0.5, size - 0.5] up to rounding), depth (P,) its camera z, >= 0 (0 only at the
        centre, where uv comes from a clamped depth).
    """
    R, eye = faces[:, :3, :3], faces[0, :3, 3]
    rel = points - eye
    a = rel.abs()
    axis = torch.where((a[:, 0] >= a[:, 1]) & (a[:, 0] >= a[:, 2]), 0,
                       torch.where(a[:, 1] >= a[:, 2], 1, 2))
    face = 2 * axis + (rel.gather(1, axis[:, None])[:, 0] < 0).long()
    cam = torch.einsum('pji,pj->pi', R[face], rel)  # (P, 3): R^T (p - eye), one face per point
    depth = cam[:, 2]
    uv = cam[:, :2] / depth.clamp(min=eps)[:, None] * (size / 2) + (size - 1) / 2
    return face, uv, depth


def nearest_pixels(points: torch.Tensor, projection: torch.Tensor, h: int,
                   w: int) -> Tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Nearest feature-map pixel of every point in every view (the paper's nearest interpolation).

    Args:
        points (P, 3) world points; projection (N, 3, 4) world -> feature-map pixels; map size h x w.
    Returns:
        pix (N, P) long flat index row * w + col (row = round(v), col = round(u); 0 where invalid),
        depth (N, P) camera z, valid (N, P) bool: in front of the camera and inside the map.
    """
    uv, depth = project_points(points, projection)
    col = torch.round(uv[..., 0])
    row = torch.round(uv[..., 1])
    valid = (depth > 0) & (col >= 0) & (col <= w - 1) & (row >= 0) & (row <= h - 1)
    valid &= torch.isfinite(uv).all(-1)
    pix = torch.where(valid, row * w + col, torch.zeros_like(col)).long()
    return pix, depth, valid


def check_cameras(n: int, K: torch.Tensor, cam2world: torch.Tensor, who: str,
                  what: str = 'images') -> None:
    """Raise a ValueError naming ``who`` unless K is (n, 3, 3) finite and invertible and cam2world
    is (n, 4, 4) finite."""
    if K.shape != (n, 3, 3) or cam2world.shape != (n, 4, 4):
        raise ValueError(f'{who}: {n} {what} but cam2img {tuple(K.shape)} and cam2world '
                         f'{tuple(cam2world.shape)}')
    if not (torch.isfinite(K).all() and torch.isfinite(cam2world).all()):
        raise ValueError(f'{who}: non-finite camera matrices')
    if torch.linalg.det(K.double()).abs().min() < 1e-12:
        raise ValueError(f'{who}: singular intrinsics')
    # invert_rigid (used for every projection) is exact only for [R|t]: a scaled or sheared pose
    # would project to the wrong pixels without any error
    T = cam2world.detach().double()
    R = T[:, :3, :3]
    eye = torch.eye(3, dtype=R.dtype, device=R.device)
    ortho = (R @ R.transpose(1, 2) - eye).abs().amax((1, 2))
    det = torch.linalg.det(R)
    row = (T[:, 3] - torch.tensor([0., 0., 0., 1.], dtype=T.dtype, device=T.device)).abs().amax(1)
    bad = (ortho > 1e-3) | ((det - 1).abs() > 1e-3) | (row > 1e-6)
    if bad.any():
        v = int(bad.nonzero()[0])
        raise ValueError(f'{who}: cam2world of view {v} is not a rigid transform [R|t; 0 0 0 1] '
                         f'(|R R^T - I| {float(ortho[v]):.2g}, det R {float(det[v]):.4g})')


# camera axes of OpenGL / nerfstudio / instant-ngp (x right, y up, z back) -> OpenCV's
OPENGL_TO_OPENCV = np.diag([1.0, -1.0, -1.0, 1.0])


def opengl_to_opencv(cam2world: np.ndarray) -> np.ndarray:
    """Camera-to-world poses with OpenGL camera axes -> the same cameras with OpenCV axes (the
    world frame is unchanged: the camera's y and z columns flip). (..., 4, 4) -> (..., 4, 4)."""
    return np.asarray(cam2world, dtype=np.float64) @ OPENGL_TO_OPENCV


@full_precision
def depth_normals(depth: torch.Tensor, K: torch.Tensor, max_jump: float = 0.1):
    """Surface normals of depth maps, in each camera's frame, from central differences of the
    back-projected points.

    depth (N, h, w) metres (<= 0: none); K (N, 3, 3) at (h, w) -> normals (N, h, w, 3) unit,
    turned toward the camera, and valid (N, h, w): the pixel and its 4 neighbours have depth and
    no neighbour's depth differs from the pixel's by more than ``max_jump`` of it (a depth edge
    has no surface normal). The one-pixel border is invalid.
    """
    N, h, w = depth.shape
    rays = torch.linalg.inv(K) @ pixel_grid(h, w, depth.dtype, depth.device)  # (N, 3, h*w)
    pts = (rays * depth.reshape(N, 1, -1)).reshape(N, 3, h, w).permute(0, 2, 3, 1)
    du = pts[:, 1:-1, 2:] - pts[:, 1:-1, :-2]
    dv = pts[:, 2:, 1:-1] - pts[:, :-2, 1:-1]
    n = F.normalize(torch.cross(dv, du, dim=-1), dim=-1)
    c = pts[:, 1:-1, 1:-1]
    n = torch.where((n * c).sum(-1, keepdim=True) > 0, -n, n)
    d0 = depth[:, 1:-1, 1:-1]
    ok = d0 > 0
    for nb in (depth[:, 1:-1, 2:], depth[:, 1:-1, :-2], depth[:, 2:, 1:-1], depth[:, :-2, 1:-1]):
        ok &= (nb > 0) & ((nb - d0).abs() <= max_jump * d0)
    normals = depth.new_zeros(N, h, w, 3)
    valid = torch.zeros(N, h, w, dtype=torch.bool, device=depth.device)
    normals[:, 1:-1, 1:-1] = n
    valid[:, 1:-1, 1:-1] = ok & torch.isfinite(n).all(-1)
    return normals, valid
