"""The MVSDet detector: wires backbone, depth neck, back-projector, 3D neck and head. Nothing
method-specific lives here: the lifting is whatever the ``backprojector`` slot holds."""
from typing import List

import torch
from mmdet3d.models.detectors import Base3DDetector
from mmdet3d.registry import MODELS
from mmengine.logging import print_log

from .. import geometry
from .precision import (autocast_dtype, check_cpu_bf16, conv_autocast, norms_in_float32,
                        to_float)


@MODELS.register_module()
class MVSDet(Base3DDetector):
    """Multi-view indoor 3D detection from posed RGB images.

    Args:
        backbone, neck: 2D feature extractor; FPN level 0 (stride 4) is used.
        depth_neck: :class:`MVSNeck` config, or None for liftings that need no depth (ImVoxelNet).
        backprojector: a back-projector config (PSSW, naive, ...), same call for all.
        neck_3d: mmdet3d ``IndoorImVoxelNeck``; bbox_head: :class:`IndoorAnchorFreeHead`.
        render_head: a render branch (training only): the Gaussian render head (MVSDet) or the
            NeRF render head (NeRF-Det, through the lifting's density field); None = off.
        n_voxels, voxel_size: the volume (paper: 40 x 40 x 16 of 0.16 x 0.16 x 0.2 m), centred on
            each scene's ``origin`` (set by the ``VolumeOrigin`` transform).
        feature_stride: stride of FPN level 0 w.r.t. the input images.
        backbone_view_chunk: views per backbone pass (memory knob for 100-view test scenes).
        allow_scratch_backbone: when the backbone's pretrained weights cannot be loaded, train from
            scratch (with a warning) instead of raising.
        proposals_from_gt_depth: ablation upper bound: the back-projector gets the GT depth (at
            the feature map's pixel centres, one proposal of score 1) instead of MVSNeck's.
        depth_supervision_weight: diagnostic only, never a default (MVSDet learns its depth
            without GT): > 0 adds ``loss_depth`` = weight * (cross-entropy of the GT's nearest
            plane + L1 of the expected depth), on pixels whose GT lies in the planes' range, which
            bounds what the neck can learn at a resolution and budget (the official code's
            ``depth_supervise`` switch).
        warp_loss: a :class:`PhotometricWarpLoss` config (training only, needs a depth_neck):
            ``loss_warp``, each input view's nearest views warped onto it at MVSNeck's expected
            depth; None = off, the paper's losses (a deviation from the paper: docs/method.md).
        autocast: None (float32) or 'bfloat16' / 'float16': the convolution stacks (backbone
            and FPN, MVSNeck's reduction and 3D U-Net, the 3D neck, the head's convolutions)
            run under ``torch.autocast`` at that dtype, on the inputs' device; everything
            between them stays float32, and so do the normalisation layers inside them
            (:mod:`mvsdet.models.precision`). Set on the depth neck and the head too.
        channels_last_3d: True = the voxel volume enters the 3D neck channels-last, so that the
            3D neck and the head convolve in oneDNN's channels-last layout; False (default) =
            the contiguous layout. The same function either way, up to float rounding
            (docs/results.md, "Training speed on the CPU", has what it saves).
    """

    # channels-last backbone input: oneDNN's CPU convolutions run faster on it; the values do not
    # change beyond float rounding (tests/models/test_mvsdet.py compares with the default
    # layout)
    memory_format_2d = torch.channels_last

    def __init__(self, backbone, neck, backprojector, neck_3d, bbox_head, n_voxels, voxel_size,
                 depth_neck=None, render_head=None, render_loss_weight: float = 1.0,
                 feature_stride: int = 4, backbone_view_chunk: int = 20,
                 allow_scratch_backbone: bool = False, proposals_from_gt_depth: bool = False,
                 depth_supervision_weight: float = 0.0, detach_proposal_scores: bool = False,
                 warp_loss=None, autocast=None, channels_last_3d: bool = False,
                 data_preprocessor=None, train_cfg=None,
                 test_cfg=None, init_cfg=None):
        super().__init__(data_preprocessor=data_preprocessor, init_cfg=init_cfg)
        self.backbone = MODELS.build(backbone)
        self.neck = MODELS.build(neck)
        # only FPN level 0 feeds the lifting: the output convs of the other levels would hold
        # parameters that never get a gradient (DDP would need find_unused_parameters) and cost
        # FLOPs at every view; the lateral convs of all levels still feed level 0
        for i in range(1, len(getattr(self.neck, 'fpn_convs', ()))):
            self.neck.fpn_convs[i] = torch.nn.Identity()
        self.depth_neck = MODELS.build(depth_neck) if depth_neck else None
        self.backprojector = MODELS.build(backprojector)
        self.neck_3d = MODELS.build(neck_3d)
        bbox_head.update(n_voxels=n_voxels, voxel_size=voxel_size)
        self.bbox_head = MODELS.build(bbox_head)
        self.render_head = MODELS.build(render_head) if render_head else None
        self.render_loss_weight = render_loss_weight
        self.n_voxels, self.voxel_size = tuple(n_voxels), tuple(voxel_size)
        self.feature_stride = feature_stride
        self.backbone_view_chunk = backbone_view_chunk
        self.allow_scratch_backbone = allow_scratch_backbone
        self.proposals_from_gt_depth = proposals_from_gt_depth
        if not depth_supervision_weight >= 0:
            raise ValueError('MVSDet: depth_supervision_weight must be >= 0, got '
                             f'{depth_supervision_weight!r}')
        if depth_supervision_weight and self.depth_neck is None:
            raise ValueError('MVSDet: depth_supervision_weight > 0 needs a depth_neck')
        self.depth_supervision_weight = depth_supervision_weight
        if not isinstance(detach_proposal_scores, bool):
            raise ValueError('MVSDet: detach_proposal_scores must be True or False, got '
                             f'{detach_proposal_scores!r}')
        self.detach_proposal_scores = detach_proposal_scores
        if warp_loss and self.depth_neck is None:
            raise ValueError('MVSDet: warp_loss needs a depth_neck (it warps at its depth)')
        self.warp_loss = MODELS.build(warp_loss) if warp_loss else None
        self.autocast = autocast_dtype(autocast, 'MVSDet')
        if not isinstance(channels_last_3d, bool):
            raise ValueError('MVSDet: channels_last_3d must be True or False, got '
                             f'{channels_last_3d!r}')
        self.memory_format_3d = (torch.channels_last_3d if channels_last_3d
                                 else torch.contiguous_format)
        for m in (self.depth_neck, self.bbox_head):  # the stacks inside them run alike
            if m is not None and hasattr(m, 'autocast'):
                m.autocast = self.autocast
        if self.autocast is not None:
            norms_in_float32(self)

    def init_weights(self):
        try:
            super().init_weights()
        except Exception as e:  # noqa: BLE001  (weights that cannot be fetched or read)
            if not self.allow_scratch_backbone:
                raise RuntimeError(
                    f'MVSDet: the pretrained backbone weights could not be loaded ({e!r}). Make '
                    'them available, or pass --cfg-options model.allow_scratch_backbone=True to '
                    'train the backbone from scratch.') from e
            print_log(f'MVSDet: pretrained backbone weights unavailable ({e!r}); training the '
                      'backbone FROM SCRATCH (allow_scratch_backbone=True)', 'current',
                      level=30)
            self.backbone.init_cfg = None
            if hasattr(self.backbone, 'pretrained'):
                self.backbone.pretrained = False
            self.backbone._is_init = False
            super().init_weights()

    # -- features ---------------------------------------------------------------------------------
    def extract_2d(self, imgs: torch.Tensor, with_stage0: bool = False):
        """(N, 3, H, W) normalised images -> (N, C, H/4, W/4) FPN level 0, in view chunks; with
        ``with_stage0`` also the backbone's first output stage (N, C0, H/4, W/4), as a tuple."""
        outs = [None, None]
        for v0 in range(0, imgs.shape[0], self.backbone_view_chunk):
            with conv_autocast(self.autocast, imgs.device):
                b = self.backbone(imgs[v0:v0 + self.backbone_view_chunk].contiguous(
                    memory_format=self.memory_format_2d))
                xs = (self.neck(b)[0], b[0].detach()) if with_stage0 else (self.neck(b)[0],)
            xs = to_float(xs)
            if v0 == 0 and xs[0].shape[0] == imgs.shape[0]:
                return xs if with_stage0 else xs[0]
            for i, x in enumerate(xs):
                if outs[i] is None:  # filled in place: a list + cat would hold the maps twice
                    outs[i] = x.new_empty((imgs.shape[0], *x.shape[1:]))
                outs[i][v0:v0 + x.shape[0]] = x
        return tuple(outs) if with_stage0 else outs[0]

    def extract_depth(self, imgs, K, cam2world):
        """One scene's 2D features and MVSNeck output: imgs (N, 3, H, W) normalised, K (N, 3, 3)
        at (H, W), cam2world (N, 4, 4) -> feats (N, C, h, w), K_feat (N, 3, 3) at (h, w), depth_out
        (:meth:`MVSNeck.forward`'s dict, or None without a depth neck)."""
        N, _, H, W = imgs.shape
        geometry.check_cameras(N, K, cam2world, 'MVSDet')
        image_prior = getattr(self.depth_neck, 'prior_source', None) == 'image'
        feats = self.extract_2d(imgs, with_stage0=image_prior)
        prior_feats = None
        if image_prior:
            feats, stage0 = feats
            if stage0.shape[-2:] != feats.shape[-2:]:
                raise ValueError("MVSDet: MVSNeck(prior_source='image') needs the backbone's "
                                 f'first output at the FPN level-0 size {tuple(feats.shape[-2:])}'
                                 f', got {tuple(stage0.shape[-2:])}: set the backbone\'s '
                                 'out_indices to start at a stride-4 stage')
            prior_feats = self.depth_neck.image_prior_features(imgs, stage0)
        h, w = feats.shape[-2:]
        K_feat = geometry.scale_intrinsics(K, w / W, h / H)
        depth_out = self.depth_neck(feats, K_feat, cam2world, prior_feats) \
            if self.depth_neck else None
        return feats, K_feat, depth_out

    def lift_scene(self, imgs, K, cam2world, origin, gt_depth=None):
        """One scene: -> volume (C, X, Y, Z), valid (1, X, Y, Z) and a dict with the 2D ``feats``
        (N, C, h, w), ``depth_out`` (MVSNeck output or None), ``K`` (N, 3, 3) at (h, w) and, for
        a lifting that reads colours, :meth:`lifting_images`' ``rgb`` and ``rgb_projection``."""
        feats, K_feat, depth_out = self.extract_depth(imgs, K, cam2world)
        h, w = feats.shape[-2:]
        topk_depth, topk_score = self.backprojector.select_proposals(depth_out)
        if self.detach_proposal_scores and topk_score is not None:
            topk_score = topk_score.detach()
        if self.proposals_from_gt_depth:
            if gt_depth is None:
                raise KeyError('proposals_from_gt_depth needs depth maps: LoadMultiViewImages('
                               'load_depth=True)')
            topk_depth = geometry.depth_at_pixels(gt_depth, (h, w))[:, None]
            topk_score = torch.ones_like(topk_depth)
        projection = geometry.projection_matrices(K_feat, cam2world)
        points = geometry.voxel_centers(origin.to(feats.dtype), self.n_voxels, self.voxel_size)
        extra = self.lifting_images(imgs, K, cam2world)
        volume, valid = self.backprojector(feats, topk_depth, topk_score, projection, points,
                                           **extra)
        return volume, valid, dict(feats=feats, depth_out=depth_out, K=K_feat, **extra)

    def lifting_images(self, imgs, K, cam2world) -> dict:
        """What a lifting that reads the source colours (``needs_images``: NeRF-Det's colour
        statistics) takes besides the features: rgb (N, 3, H, W) in [0, 1] and rgb_projection
        (N, 3, 4) to its pixels; {} for every other lifting."""
        if not getattr(self.backprojector, 'needs_images', False):
            return {}
        return dict(rgb=self.unnormalised_rgb(imgs),
                    rgb_projection=geometry.projection_matrices(K, cam2world))

    def unnormalised_rgb(self, imgs: torch.Tensor) -> torch.Tensor:
        """(N, 3, H, W) images as the data preprocessor normalised them -> colours in [0, 1]."""
        pre = self.data_preprocessor
        return ((imgs * pre.std + pre.mean) / 255).clamp(0, 1)

    def extract_feat(self, batch_inputs_dict: dict, batch_data_samples):
        """-> 3D neck levels, valid masks (B, 1, X, Y, Z), origins (B, 3), per-scene dicts
        (see :meth:`lift_scene`)."""
        imgs = batch_inputs_dict['imgs']
        check_cpu_bf16(self.autocast, imgs.device, 'MVSDet')
        # a NaN pixel would flow silently into every voxel that view sees: in predict mode that
        # means no detections and no error at all (training at least stops at the loss check)
        finite = torch.isfinite(imgs.flatten(2)).all(-1)  # (B, N)
        if not finite.all():
            b, v = (int(i) for i in (~finite).nonzero()[0])
            raise ValueError(f'MVSDet: view {v} of scene '
                             f'{batch_data_samples[b].metainfo.get("scene_id", b)!r} has non-'
                             'finite pixel values (NaN/inf) after the data preprocessor')
        vols, valids, scenes = [], [], []
        origins = torch.stack([torch.as_tensor(s.metainfo['origin'], device=imgs.device)
                               for s in batch_data_samples]).float()
        for b in range(imgs.shape[0]):
            gt = batch_inputs_dict['depths'][b] if 'depths' in batch_inputs_dict else None
            v, m, sc = self.lift_scene(imgs[b], batch_inputs_dict['cam2img'][b],
                                       batch_inputs_dict['cam2world'][b], origins[b], gt)
            vols.append(v)
            valids.append(m)
            scenes.append(sc)
        with conv_autocast(self.autocast, imgs.device):
            x = self.neck_3d(torch.stack(vols).contiguous(memory_format=self.memory_format_3d))
        return to_float(x), torch.stack(valids), origins, scenes

    # -- modes --------------------------------------------------------------------------------------
    def loss(self, batch_inputs_dict: dict, batch_data_samples: List, **kwargs) -> dict:
        x, valids, origins, scenes = self.extract_feat(batch_inputs_dict, batch_data_samples)
        losses = self.bbox_head.loss(x, valids, origins,
                                     [s.gt_instances_3d for s in batch_data_samples])
        if self.depth_supervision_weight:
            losses['loss_depth'] = self.depth_supervision_weight * self.depth_loss(
                scenes, batch_inputs_dict)
        if self.render_head is not None or self.warp_loss is not None:
            for b, sc in enumerate(scenes):  # the source images in [0, 1] for the colours
                if 'rgb' not in sc:  # the lifting may have taken them already
                    sc['rgb'] = self.unnormalised_rgb(batch_inputs_dict['imgs'][b])
        if self.warp_loss is not None:
            losses['loss_warp'] = sum(
                self.warp_loss(sc['depth_out']['depth'], sc['rgb'], batch_inputs_dict['cam2img'][b],
                               batch_inputs_dict['cam2world'][b])
                for b, sc in enumerate(scenes)) / len(scenes)
        if self.render_head is not None:
            r = self.render_head.loss(scenes, batch_inputs_dict, self.backprojector)
            losses.update({k: v * self.render_loss_weight if k.startswith('loss') else v
                           for k, v in r.items()})
        for k, v in losses.items():
            if k.startswith('loss') and not torch.isfinite(v).all():
                names = [s.metainfo.get('scene_id') for s in batch_data_samples]
                raise FloatingPointError(f'MVSDet: {k} is not finite on scenes {names}')
        return losses

    def depth_loss(self, scenes: List[dict], batch_inputs_dict: dict) -> torch.Tensor:
        """GT-depth supervision of MVSNeck (diagnostic; see :meth:`MVSNeck.gt_depth_loss`), GT at
        the feature map's pixel centres, averaged over scenes."""
        if 'depths' not in batch_inputs_dict:
            raise KeyError('depth_supervision_weight needs depth maps: LoadMultiViewImages('
                           'load_depth=True) in the training pipeline')
        total = 0
        for b, sc in enumerate(scenes):
            out = sc['depth_out']
            gt = geometry.depth_at_pixels(batch_inputs_dict['depths'][b], out['depth'].shape[-2:])
            total = total + self.depth_neck.gt_depth_loss(out, gt)
        return total / len(scenes)

    def predict(self, batch_inputs_dict: dict, batch_data_samples: List, **kwargs):
        x, valids, origins, scenes = self.extract_feat(batch_inputs_dict, batch_data_samples)
        results = self.bbox_head.predict(x, valids, origins)
        samples = self.add_pred_to_datasample(batch_data_samples, results)
        gt_depth = batch_inputs_dict.get('depths')
        for b, s in enumerate(samples):
            if scenes[b]['depth_out'] is None:
                continue
            s.pred_depth = scenes[b]['depth_out']['depth'].detach()
            if gt_depth is not None:
                s.gt_depth = geometry.depth_at_pixels(gt_depth[b], s.pred_depth.shape[-2:])
        return samples

    def _forward(self, batch_inputs_dict: dict, batch_data_samples=None, **kwargs):
        x, *_ = self.extract_feat(batch_inputs_dict, batch_data_samples)
        return self.bbox_head(x)
