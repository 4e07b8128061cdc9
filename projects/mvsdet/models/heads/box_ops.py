"""CPU-capable 3D box operations for the indoor heads: IoU (axis-aligned and rotated, the rotated
one differentiable) and 3D NMS. mmcv 2.1.0 has CUDA kernels only for 3D NMS and the
differentiable rotated IoU; here they are pure torch (plus mmcv's ``box_iou_rotated``, which has
both CPU and CUDA kernels), device-agnostic, so CPU and GPU give the same results.

Boxes are (n, 6) ``[x, y, z, dx, dy, dz]`` or (n, 7) ``+ yaw`` (gravity centre, mmdet3d depth-box
convention: yaw counter-clockwise from +x, dx along the heading).
"""
import torch


def to_min_max(boxes: torch.Tensor) -> torch.Tensor:
    """(n, >=6) centre + size -> (n, 6) [x1, y1, z1, x2, y2, z2]."""
    c, d = boxes[:, :3], boxes[:, 3:6]
    return torch.cat([c - d / 2, c + d / 2], 1)


def aligned_iou_matrix(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Pairwise IoU of axis-aligned boxes. a (n, >=6), b (m, >=6) -> (n, m)."""
    A, B = to_min_max(a), to_min_max(b)
    lo = torch.maximum(A[:, None, :3], B[None, :, :3])
    hi = torch.minimum(A[:, None, 3:], B[None, :, 3:])
    inter = (hi - lo).clamp(min=0).prod(-1)
    va, vb = a[:, 3:6].prod(-1), b[:, 3:6].prod(-1)
    return inter / (va[:, None] + vb[None] - inter).clamp(min=1e-9)


def bev_corners(boxes: torch.Tensor) -> torch.Tensor:
    """(n, 7) -> (n, 4, 2) counter-clockwise footprint corners."""
    c, s = torch.cos(boxes[:, 6]), torch.sin(boxes[:, 6])
    hx, hy = boxes[:, 3] / 2, boxes[:, 4] / 2
    lx = torch.stack([hx, -hx, -hx, hx], 1)
    ly = torch.stack([hy, hy, -hy, -hy], 1)
    x = boxes[:, None, 0] + c[:, None] * lx - s[:, None] * ly
    y = boxes[:, None, 1] + s[:, None] * lx + c[:, None] * ly
    return torch.stack([x, y], -1)


def _inside(pts: torch.Tensor, boxes: torch.Tensor, eps: float = 1e-6) -> torch.Tensor:
    """pts (n, k, 2) inside footprint of boxes (n, 7) -> (n, k) bool."""
    c, s = torch.cos(boxes[:, 6])[:, None], torch.sin(boxes[:, 6])[:, None]
    rel = pts - boxes[:, None, :2]
    lx = c * rel[..., 0] + s * rel[..., 1]
    ly = -s * rel[..., 0] + c * rel[..., 1]
    return (lx.abs() <= boxes[:, None, 3] / 2 + eps) & (ly.abs() <= boxes[:, None, 4] / 2 + eps)


def rotated_bev_intersection(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Differentiable footprint intersection areas of paired rotated boxes. a, b (n, 7) -> (n,).

    The intersection polygon's vertices are the corners of each box inside the other and the
    edge-edge crossings (at most 24 candidates); valid ones are sorted by angle about their mean
    and the shoelace formula gives the area. Invalid candidates repeat the first vertex, adding
    nothing to the area, so everything stays a fixed-shape tensor op.
    """
    ca, cb = bev_corners(a), bev_corners(b)
    ea = torch.roll(ca, -1, 1) - ca  # (n, 4, 2) edges
    eb = torch.roll(cb, -1, 1) - cb
    p, r = ca[:, :, None], ea[:, :, None]  # (n, 4, 1, 2)
    q, sv = cb[:, None], eb[:, None]  # (n, 1, 4, 2)
    cross = lambda u, v: u[..., 0] * v[..., 1] - u[..., 1] * v[..., 0]  # noqa: E731
    denom = cross(r, sv)
    ok_den = denom.abs() > 1e-9
    den = torch.where(ok_den, denom, torch.ones_like(denom))
    t = cross(q - p, sv) / den
    u = cross(q - p, r) / den
    hit = ok_den & (t >= 0) & (t <= 1) & (u >= 0) & (u <= 1)
    xpts = (p + t[..., None] * r).reshape(-1, 16, 2)
    cand = torch.cat([ca, cb, xpts], 1)  # (n, 24, 2)
    mask = torch.cat([_inside(ca, b), _inside(cb, a), hit.reshape(-1, 16)], 1)
    cnt = mask.sum(1, keepdim=True)
    centre = (cand * mask[..., None]).sum(1) / cnt.clamp(min=1)
    rel = cand - centre[:, None]
    ang = torch.atan2(rel[..., 1], rel[..., 0]).detach()
    ang = torch.where(mask, ang, torch.full_like(ang, 10.0))  # invalid ones sort last
    order = ang.argsort(1)
    pts = cand.gather(1, order[..., None].expand(-1, -1, 2))
    valid = mask.gather(1, order)
    pts = torch.where(valid[..., None], pts, pts[:, :1].expand_as(pts))
    nxt = torch.roll(pts, -1, 1)
    area = 0.5 * cross(pts, nxt).sum(1).abs()
    return torch.where(cnt[:, 0] >= 3, area, torch.zeros_like(area))


def rotated_iou_3d(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Differentiable 3D IoU of paired boxes a, b (n, 7) -> (n,)."""
    inter_bev = rotated_bev_intersection(a, b)
    za0, za1 = a[:, 2] - a[:, 5] / 2, a[:, 2] + a[:, 5] / 2
    zb0, zb1 = b[:, 2] - b[:, 5] / 2, b[:, 2] + b[:, 5] / 2
    h = (torch.minimum(za1, zb1) - torch.maximum(za0, zb0)).clamp(min=0)
    inter = inter_bev * h
    va, vb = a[:, 3:6].prod(1), b[:, 3:6].prod(1)
    return inter / (va + vb - inter).clamp(min=1e-9)


def rotated_iou_matrix(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Pairwise 3D IoU of rotated boxes (not differentiable; for NMS). (n, 7), (m, 7) -> (n, m)."""
    from mmcv.ops import box_iou_rotated
    bev_a = torch.cat([a[:, :2], a[:, 3:5].clamp(min=1e-4), a[:, 6:7]], 1)
    bev_b = torch.cat([b[:, :2], b[:, 3:5].clamp(min=1e-4), b[:, 6:7]], 1)
    # mmcv's default angle convention matches counter-clockwise yaw here (as mmdet3d uses it)
    iou2d = box_iou_rotated(bev_a.float(), bev_b.float()).to(a.dtype)
    area_a, area_b = bev_a[:, 2] * bev_a[:, 3], bev_b[:, 2] * bev_b[:, 3]
    inter_bev = iou2d * (area_a[:, None] + area_b[None]) / (1 + iou2d)
    h = (torch.minimum(a[:, None, 2] + a[:, None, 5] / 2, b[None, :, 2] + b[None, :, 5] / 2) -
         torch.maximum(a[:, None, 2] - a[:, None, 5] / 2, b[None, :, 2] - b[None, :, 5] / 2))
    inter = inter_bev * h.clamp(min=0)
    va, vb = a[:, 3:6].prod(1), b[:, 3:6].prod(1)
    return inter / (va[:, None] + vb[None] - inter).clamp(min=1e-9)


def nms_3d(boxes: torch.Tensor, scores: torch.Tensor, iou_thr: float) -> torch.Tensor:
    """Greedy 3D NMS. boxes (n, 6|7), scores (n,) -> kept indices, highest score first.

    Suppression uses the true 3D IoU (rotated: mmcv's ``box_iou_rotated``, which has CPU and CUDA
    kernels). mmcv's CUDA ``nms3d`` / ``nms3d_normal`` suppress by bird's-eye-view IoU only, so
    using them on GPU would make GPU and CPU predictions differ; this one gives the same boxes
    on both. The greedy pass walks the score order (the few hundred pre-NMS boxes).
    """
    if boxes.numel() == 0:
        return boxes.new_zeros(0, dtype=torch.long)
    with_yaw = boxes.shape[1] == 7
    order = scores.argsort(descending=True)
    b = boxes[order]
    iou = rotated_iou_matrix(b, b) if with_yaw else aligned_iou_matrix(b, b)
    n = len(order)
    keep = torch.ones(n, dtype=torch.bool, device=boxes.device)
    over = (iou > iou_thr).triu(1)
    for i in range(n):  # over boxes in score order, not over voxels
        if keep[i]:
            keep &= ~over[i]
    return order[keep]
