"""The anchor-free head: exact decode of assigned targets, ImVoxelNet's assignment rules, losses
on empty scenes, and predictions through mmdet3d boxes."""
import math

import pytest
import torch
from mmdet3d.structures import DepthInstance3DBoxes
from mmengine.structures import InstanceData

from mvsdet.models.heads import IndoorAnchorFreeHead

NV, VS = (20, 20, 8), (0.16, 0.16, 0.2)


def _head(with_yaw=False, **kw):
    h = IndoorAnchorFreeHead(num_classes=5, in_channels=8, n_voxels=NV, voxel_size=VS,
                             with_yaw=with_yaw, **kw)
    h.init_weights()
    return h


def test_level_points_follow_stride_two_convolutions():
    h = _head()
    o = torch.tensor([0.5, -0.2, 1.0])
    p0 = h.level_points(o, 0, NV).reshape(*NV, 3)
    p1 = h.level_points(o, 1, (10, 10, 4)).reshape(10, 10, 4, 3)
    torch.testing.assert_close(p0.mean((0, 1, 2)), o)  # centred on the origin
    torch.testing.assert_close(p1[3, 4, 1], p0[6, 8, 2])  # voxel i of level 1 = voxel 2i of level 0


@pytest.mark.parametrize('with_yaw', [False, True])
def test_decode_inverts_face_distances(with_yaw):
    h = _head(with_yaw)
    g = torch.Generator().manual_seed(0)
    boxes = torch.cat([torch.randn(7, 3, generator=g), 0.3 + torch.rand(7, 3, generator=g),
                       (torch.rand(7, 1, generator=g) - 0.5) * (6 if with_yaw else 0)], 1)
    pts = boxes[:, :3] + 0.1 * torch.randn(7, 3, generator=g)
    fd = h.face_distances(pts, boxes)[torch.arange(7), torch.arange(7)]  # (7, 6)
    reg = torch.cat([fd, torch.sin(boxes[:, 6:]), torch.cos(boxes[:, 6:])], 1) if with_yaw else fd
    dec = h.decode(pts, reg)
    torch.testing.assert_close(dec, boxes if with_yaw else boxes[:, :6], atol=1e-5, rtol=1e-5)


def test_assignment_rules():
    h = _head(pts_assign_threshold=5, pts_center_threshold=3)
    o = torch.zeros(3)
    pts = torch.cat([h.level_points(o, l, tuple(n // 2 ** l for n in NV)) for l in range(3)])
    lvl = torch.cat([torch.full((math.prod(n // 2 ** l for n in NV),), l) for l in range(3)])
    big = torch.tensor([0.0, 0.0, 0.0, 1.2, 1.2, 1.0, 0.0])
    small = torch.tensor([0.8, 0.8, 0.1, 0.3, 0.3, 0.3, 0.0])
    labels, cness, tb = h.get_targets(pts, lvl, torch.stack([big, small]), torch.tensor([1, 3]))
    for k, box in enumerate([big, small]):
        mine = labels == [1, 3][k]
        assert 0 < mine.sum() <= 3  # at most pts_center_threshold positives per box
        assert (lvl[mine] == lvl[mine][0]).all()  # one level per box
        inside = (h.face_distances(pts[mine], box[None]).min(-1).values > 0).all()
        assert inside
    # the big box lives on a coarser level than the small one
    assert lvl[labels == 1][0] > lvl[labels == 3][0]
    assert (labels == -1).sum() == len(labels) - (labels >= 0).sum()
    empty = h.get_targets(pts, lvl, torch.zeros(0, 7), torch.zeros(0, dtype=torch.long))
    assert (empty[0] == -1).all()


def _feats(B=1, C=8):
    return [torch.randn(B, C, *(n // 2 ** l for n in NV)) for l in range(3)]


@pytest.mark.parametrize('with_yaw', [False, True])
def test_losses_finite_with_and_without_boxes(with_yaw):
    h = _head(with_yaw)
    feats = [f.requires_grad_(True) for f in _feats(2)]
    valid = torch.ones(2, 1, *NV, dtype=torch.bool)
    valid[1, :, :5] = False
    box = torch.tensor([[0.2, 0.1, 0.0, 0.8, 0.6, 0.9, 0.3 if with_yaw else 0.0]])
    gts = [InstanceData(bboxes_3d=DepthInstance3DBoxes(box, origin=(0.5, 0.5, 0.5)),
                        labels_3d=torch.tensor([2])),
           InstanceData(bboxes_3d=DepthInstance3DBoxes(torch.zeros(0, 7)),
                        labels_3d=torch.zeros(0, dtype=torch.long))]
    losses = h.loss(feats, valid, torch.zeros(2, 3), gts)
    total = sum(losses.values())
    assert all(torch.isfinite(v) for v in losses.values()) and losses['loss_bbox'] > 0
    total.backward()
    assert all(torch.isfinite(f.grad).all() for f in feats)
    losses = h.loss(_feats(1), valid[:1], torch.zeros(1, 3), gts[1:])  # no box at all
    assert losses['loss_bbox'] == 0 and torch.isfinite(losses['loss_cls'])


@pytest.mark.parametrize('with_yaw', [False, True])
def test_predict_returns_mmdet3d_boxes(with_yaw):
    h = _head(with_yaw).eval()
    valid = torch.ones(1, 1, *NV, dtype=torch.bool)
    res = h.predict(_feats(), valid, torch.zeros(1, 3))[0]
    assert isinstance(res.bboxes_3d, DepthInstance3DBoxes) and res.bboxes_3d.with_yaw == with_yaw
    assert len(res.scores_3d) == len(res.labels_3d) == len(res.bboxes_3d)
    none = h.predict(_feats(), torch.zeros_like(valid), torch.zeros(1, 3))[0]
    assert len(none.scores_3d) == 0  # no voxel seen by any view: nothing predicted
