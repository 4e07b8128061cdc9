"""CPU box ops against mmdet3d's own IoU (what IndoorMetric uses) and brute-force NMS."""
import numpy as np
import pytest
import torch
from mmdet3d.structures import DepthInstance3DBoxes

from mvsdet.models.heads.box_ops import (aligned_iou_matrix, nms_3d, rotated_iou_3d,
                                         rotated_iou_matrix)


def _boxes(n, seed, yaw=True):
    g = torch.Generator().manual_seed(seed)
    c = torch.rand(n, 3, generator=g, dtype=torch.float64) * 1.5
    d = 0.3 + torch.rand(n, 3, generator=g, dtype=torch.float64)
    y = (torch.rand(n, 1, generator=g, dtype=torch.float64) - 0.5) * 2 * np.pi
    return torch.cat([c, d, y if yaw else torch.zeros_like(y)], 1)


def _mmdet3d_iou(a, b):
    A = DepthInstance3DBoxes(a.float(), box_dim=7, origin=(0.5, 0.5, 0.5))
    B = DepthInstance3DBoxes(b.float(), box_dim=7, origin=(0.5, 0.5, 0.5))
    return DepthInstance3DBoxes.overlaps(A, B).double()


def test_rotated_iou_matches_mmdet3d():
    a, b = _boxes(200, 0), _boxes(200, 1)
    b[:50] = a[:50] + 0.05 * torch.randn(50, 7, dtype=torch.float64)  # many real overlaps
    ref = _mmdet3d_iou(a, b)
    torch.testing.assert_close(rotated_iou_3d(a, b), ref.diagonal(), atol=2e-4, rtol=1e-3)
    torch.testing.assert_close(rotated_iou_matrix(a, b), ref, atol=2e-4, rtol=1e-3)
    assert (ref.diagonal()[:50] > 0.3).float().mean() > 0.5


def test_rotated_iou_special_cases_and_gradient():
    a = torch.tensor([[0, 0, 0, 2, 1, 1, 0.3]], dtype=torch.float64)
    torch.testing.assert_close(rotated_iou_3d(a, a), torch.ones(1, dtype=torch.float64))
    far = a.clone()
    far[0, 0] = 10
    assert rotated_iou_3d(a, far).item() == 0
    inner = torch.tensor([[0, 0, 0, 1, 0.5, 0.5, 0.3]], dtype=torch.float64)  # nested
    torch.testing.assert_close(rotated_iou_3d(a, inner), torch.tensor([0.125], dtype=torch.float64))
    p = _boxes(6, 3).requires_grad_(True)
    q = p.detach() + 0.1
    torch.autograd.gradcheck(lambda x: rotated_iou_3d(x, q), (p,), eps=1e-6, atol=1e-5)


def test_aligned_iou_matches_mmdet3d():
    a, b = _boxes(50, 4, yaw=False), _boxes(60, 5, yaw=False)
    torch.testing.assert_close(aligned_iou_matrix(a, b), _mmdet3d_iou(a, b), atol=1e-5, rtol=1e-4)


@pytest.mark.parametrize('yaw', [False, True])
def test_nms_matches_brute_force(yaw):
    boxes = _boxes(80, 6, yaw)
    if not yaw:
        boxes = boxes[:, :6]
    scores = torch.rand(80, generator=torch.Generator().manual_seed(7), dtype=torch.float64)
    keep = nms_3d(boxes, scores, 0.3)
    full = boxes if yaw else torch.cat([boxes, torch.zeros(80, 1, dtype=torch.float64)], 1)
    iou = _mmdet3d_iou(full, full)
    ref = []
    for i in scores.argsort(descending=True).tolist():  # textbook greedy NMS
        if all(iou[i, j] <= 0.3 for j in ref):
            ref.append(i)
    assert keep.tolist() == ref
