"""Anchor-free indoor 3D detection head (ImVoxelNet / NeRF-Det style) that trains and predicts on
the CPU: FCOS-like assignment over the neck's levels, focal classification, centerness and an IoU
box loss, per-class 3D NMS."""
from typing import List

import torch
import torch.nn.functional as F
from mmcv.cnn import Scale
from mmdet.utils import reduce_mean
from mmdet3d.registry import MODELS
from mmdet3d.structures import DepthInstance3DBoxes
from mmengine.model import BaseModule, bias_init_with_prob, normal_init
from mmengine.structures import InstanceData
from torch import nn

from ... import geometry
from ..precision import conv_autocast, to_float
from .box_ops import nms_3d


@MODELS.register_module()
class IndoorAnchorFreeHead(BaseModule):
    """Per voxel of each level: class logits, centerness and box regression.

    Regression: 6 face distances (exp, metres) in the box frame, plus (sin, cos) of the yaw for
    ``with_yaw`` (ARKitScenes-style oriented boxes; IoU loss on rotated boxes, so the 180 degree
    ambiguity costs nothing). Assignment follows ImVoxelNet's rule: a voxel centre is a
    candidate for a box it lies inside; each box uses the coarsest-but-one level where it still has
    at least ``pts_assign_threshold`` candidates (or the last); of those the
    ``pts_center_threshold`` most central are positives; a voxel claimed by several boxes takes
    the smallest. Voxels no view sees (``valid`` false) are left out of losses and predictions.

    Args:
        n_voxels, voxel_size: the level-0 grid (from the config: same as the detector's volume).
        with_yaw: oriented variant.
        loss_bbox: an IoU loss on (x1, y1, z1, x2, y2, z2) for aligned boxes (mmdet3d
            ``AxisAlignedIoULoss``) or on [x, y, z, dx, dy, dz, yaw] for oriented ones
            (``TorchRotatedIoU3DLoss``).

    Attribute ``autocast`` (None, or a torch dtype; :class:`MVSDet` sets it): the dtype of the
    three output convolutions; the decoding, the assignment and the losses are float32.
    """

    autocast = None

    def __init__(self, num_classes: int, in_channels: int, n_voxels, voxel_size,
                 n_levels: int = 3, with_yaw: bool = False, pts_assign_threshold: int = 27,
                 pts_center_threshold: int = 18,
                 loss_cls=dict(type='mmdet.FocalLoss', use_sigmoid=True, gamma=2.0, alpha=0.25,
                               loss_weight=1.0),
                 loss_center=dict(type='mmdet.CrossEntropyLoss', use_sigmoid=True,
                                  loss_weight=1.0),
                 loss_bbox=None, train_cfg=None, test_cfg=None, init_cfg=None):
        super().__init__(init_cfg)
        self.num_classes, self.with_yaw, self.n_levels = num_classes, with_yaw, n_levels
        self.n_voxels, self.voxel_size = tuple(n_voxels), tuple(voxel_size)
        self.pts_assign_threshold = pts_assign_threshold
        self.pts_center_threshold = pts_center_threshold
        if loss_bbox is None:
            loss_bbox = dict(type='TorchRotatedIoU3DLoss') if with_yaw else \
                dict(type='AxisAlignedIoULoss')
        self.loss_cls = MODELS.build(loss_cls)
        self.loss_center = MODELS.build(loss_center)
        self.loss_bbox = MODELS.build(loss_bbox)
        self.test_cfg = test_cfg or dict(nms_pre=1000, iou_thr=0.25, score_thr=0.01,
                                         max_per_scene=200)
        self.conv_center = nn.Conv3d(in_channels, 1, 3, padding=1, bias=False)
        self.conv_reg = nn.Conv3d(in_channels, 8 if with_yaw else 6, 3, padding=1, bias=False)
        self.conv_cls = nn.Conv3d(in_channels, num_classes, 3, padding=1)
        self.scales = nn.ModuleList(Scale(1.0) for _ in range(n_levels))

    def init_weights(self):
        super().init_weights()
        normal_init(self.conv_center, std=0.01)
        normal_init(self.conv_reg, std=0.01)
        normal_init(self.conv_cls, std=0.01, bias=bias_init_with_prob(0.01))

    # -- geometry -------------------------------------------------------------------------------
    def level_points(self, origin: torch.Tensor, level: int, shape) -> torch.Tensor:
        """Voxel centres of a level. origin (3,) -> (X_l * Y_l * Z_l, 3).

        The neck halves each level with stride-2, padding-1 3x3 convolutions, so voxel i of level
        l is centred on voxel i * 2^l of level 0.
        """
        s = 2 ** level
        axes = [((torch.arange(n, device=origin.device, dtype=origin.dtype) * s)
                 - (n0 - 1) / 2) * vs + o for n, n0, vs, o in
                zip(shape, self.n_voxels, self.voxel_size, origin)]
        return torch.stack(torch.meshgrid(*axes, indexing='ij'), -1).reshape(-1, 3)

    def decode(self, points: torch.Tensor, reg: torch.Tensor) -> torch.Tensor:
        """points (P, 3), reg (P, 6|8) -> boxes (P, 6|7) [x, y, z, dx, dy, dz(, yaw)]."""
        d = reg[:, :6]
        shift = torch.stack([(d[:, 1] - d[:, 0]) / 2, (d[:, 3] - d[:, 2]) / 2,
                             (d[:, 5] - d[:, 4]) / 2], 1)
        dims = torch.stack([d[:, 0] + d[:, 1], d[:, 2] + d[:, 3], d[:, 4] + d[:, 5]], 1)
        if not self.with_yaw:
            return torch.cat([points + shift, dims], 1)
        yaw = torch.atan2(reg[:, 6], reg[:, 7])
        R = geometry.yaw_rotation(yaw)
        return torch.cat([points + (R @ shift[:, :, None])[:, :, 0], dims, yaw[:, None]], 1)

    @staticmethod
    def face_distances(points: torch.Tensor, boxes: torch.Tensor) -> torch.Tensor:
        """Distances from points (P, 3) to the 6 faces of boxes (G, 7), in each box's frame
        -> (P, G, 6) ordered (-x, +x, -y, +y, -z, +z)."""
        rel = points[:, None] - boxes[None, :, :3]
        c, s = torch.cos(boxes[:, 6]), torch.sin(boxes[:, 6])
        lx = c * rel[..., 0] + s * rel[..., 1]
        ly = -s * rel[..., 0] + c * rel[..., 1]
        lz = rel[..., 2]
        h = boxes[None, :, 3:6] / 2
        return torch.stack([lx + h[..., 0], h[..., 0] - lx, ly + h[..., 1], h[..., 1] - ly,
                            lz + h[..., 2], h[..., 2] - lz], -1)

    @staticmethod
    def centerness(fd: torch.Tensor) -> torch.Tensor:
        """FCOS-3D centerness of face distances (..., 6) -> (...)."""
        r = [torch.min(fd[..., i], fd[..., i + 1]) / torch.max(fd[..., i], fd[..., i + 1]).clamp(
            min=1e-9) for i in (0, 2, 4)]
        return torch.sqrt((r[0] * r[1] * r[2]).clamp(min=0))

    # -- forward --------------------------------------------------------------------------------
    def forward(self, feats: List[torch.Tensor]):
        """feats: per level (B, C, X_l, Y_l, Z_l) -> per level (cls, center, reg) volumes."""
        out = []
        for lvl, x in enumerate(feats):
            with conv_autocast(self.autocast, x.device):
                cls, ctr, reg = to_float((self.conv_cls(x), self.conv_center(x), self.conv_reg(x)))
            dist = torch.exp(self.scales[lvl](reg[:, :6]).clamp(max=6.0))
            reg = torch.cat([dist, reg[:, 6:]], 1)
            out.append((cls, ctr, reg))
        return out

    def _flatten(self, outs, origin, valids, b):
        """One scene's predictions over all levels -> points, cls, center, reg, level, valid."""
        pts, cls, ctr, reg, lvl, val = [], [], [], [], [], []
        for l, (c, z, r) in enumerate(outs):
            shape = c.shape[2:]
            pts.append(self.level_points(origin, l, shape))
            cls.append(c[b].reshape(self.num_classes, -1).T)
            ctr.append(z[b].reshape(-1))
            reg.append(r[b].reshape(r.shape[1], -1).T)
            lvl.append(torch.full((shape.numel(),), l, dtype=torch.long, device=c.device))
            v = valids[b].float()[None]
            if v.shape[2:] != shape:
                v = F.adaptive_max_pool3d(v, shape)
            val.append(v.reshape(-1) > 0)
        return [torch.cat(t) for t in (pts, cls, ctr, reg, lvl, val)]

    def get_targets(self, points, levels, gt_boxes, gt_labels):
        """ImVoxelNet-style assignment. -> cls (P,) (-1 background), center (P,), boxes (P, 7)."""
        P = points.shape[0]
        if gt_boxes.shape[0] == 0 or P == 0:  # nothing to detect, or no voxel any view sees
            return (gt_labels.new_full((P,), -1), points.new_zeros(P), points.new_zeros(P, 7))
        boxes = gt_boxes if gt_boxes.shape[1] == 7 else \
            torch.cat([gt_boxes, gt_boxes.new_zeros(len(gt_boxes), 1)], 1)
        fd = self.face_distances(points, boxes)  # (P, G, 6)
        inside = fd.min(-1).values > 0
        # the level of each box: the last one where it still has enough candidate points
        per_level = torch.stack([inside[levels == l].sum(0) for l in range(self.n_levels)])
        too_few = per_level < self.pts_assign_threshold  # (L, G)
        lower = (torch.argmax(too_few.int(), 0) - 1).clamp(min=0)
        best = torch.where(too_few.any(0), lower, torch.full_like(lower, self.n_levels - 1))
        at_level = levels[:, None] == best[None]
        cness = torch.where(inside & at_level, self.centerness(fd), torch.full_like(fd[..., 0], -1))
        k = min(self.pts_center_threshold + 1, P)
        kth = cness.topk(k, dim=0).values[-1]
        top = cness > kth[None]
        vol = boxes[:, 3:6].prod(1)[None].expand(P, -1)
        vol = torch.where(inside & at_level & top, vol, torch.full_like(vol, float('inf')))
        min_vol, idx = vol.min(1)
        ar = torch.arange(P, device=points.device)
        labels = torch.where(torch.isinf(min_vol), torch.full_like(idx, -1), gt_labels[idx])
        return labels, cness[ar, idx].clamp(min=0), boxes[idx]

    def _boxes_for_loss(self, b):
        if self.with_yaw:
            return b
        c, d = b[:, :3], b[:, 3:6]
        return torch.cat([c - d / 2, c + d / 2], 1)

    def loss(self, feats, valids, origins, batch_gt_instances):
        outs = self(feats)
        cls_all, cls_tgt, pos_pred, pos_tgt, ctr_pred, ctr_tgt = [], [], [], [], [], []
        for b, gt in enumerate(batch_gt_instances):
            pts, cls, ctr, reg, lvl, val = self._flatten(outs, origins[b], valids, b)
            gboxes = gt.bboxes_3d
            gt_t = torch.cat([gboxes.gravity_center, gboxes.tensor[:, 3:6],
                              gboxes.tensor[:, 6:7] if self.with_yaw else
                              gboxes.tensor.new_zeros(len(gboxes), 1)], 1).to(pts)
            labels, cness, tboxes = self.get_targets(pts[val], lvl[val], gt_t,
                                                     gt.labels_3d.to(pts.device))
            cls_all.append(cls[val])
            cls_tgt.append(labels)
            pos = labels >= 0
            ctr_pred.append(ctr[val][pos])
            ctr_tgt.append(cness[pos])
            pos_pred.append(self.decode(pts[val][pos], reg[val][pos]))
            pos_tgt.append(tboxes[pos] if self.with_yaw else tboxes[pos, :6])
        cls_all, cls_tgt = torch.cat(cls_all), torch.cat(cls_tgt)
        ctr_pred, ctr_tgt = torch.cat(ctr_pred), torch.cat(ctr_tgt)
        pos_pred, pos_tgt = torch.cat(pos_pred), torch.cat(pos_tgt)
        n_pos = max(reduce_mean(torch.tensor(float(len(ctr_tgt)), device=cls_all.device)).item(),
                    1.0)
        loss_cls = self.loss_cls(cls_all, cls_tgt, avg_factor=n_pos)
        if len(ctr_tgt):
            ctr_den = max(reduce_mean(ctr_tgt.sum().detach()).item(), 1e-6)
            loss_center = self.loss_center(ctr_pred, ctr_tgt, avg_factor=n_pos)
            loss_bbox = self.loss_bbox(self._boxes_for_loss(pos_pred), self._boxes_for_loss(pos_tgt),
                                       weight=ctr_tgt, avg_factor=ctr_den)
        else:  # no positive voxel in the batch: zero losses that keep the graph
            loss_center = ctr_pred.sum() * 0 + cls_all.sum() * 0
            loss_bbox = loss_center
        return dict(loss_cls=loss_cls, loss_center=loss_center, loss_bbox=loss_bbox)

    @torch.no_grad()
    def predict(self, feats, valids, origins) -> List[InstanceData]:
        outs = self(feats)
        cfg = self.test_cfg
        results = []
        for b in range(outs[0][0].shape[0]):
            pts, cls, ctr, reg, lvl, val = self._flatten(outs, origins[b], valids, b)
            scores = (cls.sigmoid() * ctr.sigmoid()[:, None])[val]
            pts, reg = pts[val], reg[val]
            best = scores.max(1).values
            if len(best) > cfg['nms_pre']:
                keep = best.topk(cfg['nms_pre']).indices
                scores, pts, reg = scores[keep], pts[keep], reg[keep]
            boxes = self.decode(pts, reg)
            out_b, out_s, out_l = [], [], []
            for c in range(self.num_classes):
                m = scores[:, c] > cfg['score_thr']
                if not m.any():
                    continue
                k = nms_3d(boxes[m], scores[m, c], cfg['iou_thr'])
                out_b.append(boxes[m][k])
                out_s.append(scores[m, c][k])
                out_l.append(torch.full((len(k),), c, dtype=torch.long, device=boxes.device))
            dim = boxes.shape[1]
            bx = torch.cat(out_b) if out_b else boxes.new_zeros(0, dim)
            sc = torch.cat(out_s) if out_s else boxes.new_zeros(0)
            lb = torch.cat(out_l) if out_l else torch.zeros(0, dtype=torch.long)
            if len(sc) > cfg.get('max_per_scene', 200):
                top = sc.topk(cfg['max_per_scene']).indices
                bx, sc, lb = bx[top], sc[top], lb[top]
            if not self.with_yaw:
                bx = torch.cat([bx, bx.new_zeros(len(bx), 1)], 1)
            res = InstanceData()
            res.bboxes_3d = DepthInstance3DBoxes(bx, box_dim=7, with_yaw=self.with_yaw,
                                                 origin=(0.5, 0.5, 0.5))
            res.scores_3d = sc
            res.labels_3d = lb
            results.append(res)
        return results
