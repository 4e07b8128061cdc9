"""Building a detector from a config and a checkpoint, the way the tools and the demo do, and
detecting objects in a user's posed capture through the config's own test pipeline."""
import copy
from typing import Optional, Union

import numpy as np
import torch
from mmengine.config import Config

from ..geometry import is_rotation, transform_points
from ..visualization import SCORE_THR


def load_config(config: Union[str, Config], cfg_options: Optional[dict] = None) -> Config:
    """A config path (or a Config, copied) with ``cfg_options`` merged as ``--cfg-options``
    merges them."""
    cfg = Config.fromfile(config) if isinstance(config, str) else copy.deepcopy(config)
    if cfg_options:
        cfg.merge_from_dict(cfg_options)
    return cfg


def init_detector(config: Union[str, Config], checkpoint: Optional[str] = None,
                  device: str = 'cpu', cfg_options: Optional[dict] = None) -> torch.nn.Module:
    """The config's model in eval mode on ``device``, its weights from ``checkpoint``.

    A checkpoint of another model (missing, unexpected or reshaped weights) is an error naming
    the file, not a silently half-random model; the training-only render head may be absent
    (releases leave it out). Without a checkpoint the backbone starts from its pretrained
    weights, as training would. The built config is kept as ``model.cfg``.
    """
    import mvsdet  # noqa: F401  (registers the plugin)
    from mmdet3d.registry import MODELS
    from mmengine.registry import init_default_scope

    from ..engine.checkpoints import load_checked
    cfg = load_config(config, cfg_options)
    init_default_scope(cfg.get('default_scope', 'mmdet3d'))
    model = MODELS.build(cfg.model)
    if checkpoint is None:
        model.init_weights()
    # with a checkpoint init_weights is not called: every weight comes from the file, and the
    # backbone's pretrained weights are never fetched
    else:
        load_checked(model, checkpoint, 'checkpoint')
    model.cfg = cfg
    return model.to(device).eval()


def build_test_dataset(cfg: Config):
    """The dataset of ``cfg.test_dataloader`` (its pipeline, data root and annotation file)."""
    from mmdet3d.registry import DATASETS
    return DATASETS.build(copy.deepcopy(cfg.test_dataloader.dataset))


# -- a user's capture ----------------------------------------------------------------------------
# a plausible room capture, in metres: the chosen views' median distance to their nearest other
# view, and the largest distance between two of them
BASELINE_RANGE = (0.02, 3.0)
EXTENT_RANGE = (0.3, 30.0)


def check_scale(centres: np.ndarray) -> None:
    """Refuse camera centres (V, 3) whose spacing is implausible for metric poses of a room
    (``BASELINE_RANGE``, ``EXTENT_RANGE``), naming ``--scale``. Catches millimetre or centimetre
    units and unit-normalised reconstructions; a wrongly scaled pose set inside both ranges passes
    (nothing in the poses alone tells it)."""
    d = np.linalg.norm(centres[:, None] - centres[None], axis=-1)
    np.fill_diagonal(d, np.inf)
    baseline = float(np.median(d.min(1)))
    np.fill_diagonal(d, 0)
    extent = float(d.max())
    if not (BASELINE_RANGE[0] <= baseline <= BASELINE_RANGE[1]
            and EXTENT_RANGE[0] <= extent <= EXTENT_RANGE[1]):
        raise ValueError(
            f'scale: the poses do not look metric: the chosen views lie {baseline:.4g} apart '
            f'(median nearest view) within {extent:.4g} (largest distance), expected '
            f'{BASELINE_RANGE[0]}-{BASELINE_RANGE[1]} and {EXTENT_RANGE[0]}-{EXTENT_RANGE[1]} m '
            'for a room; pass --scale S (metres per pose unit, e.g. --scale 0.001 for mm)')


def _test_transforms(cfg):
    """The config's test pipeline after its loading step, built: resize / pad, volume origin,
    packing. -> (the number of views it samples, [transforms])."""
    from mmdet3d.registry import TRANSFORMS
    steps = [dict(t) for t in cfg.test_dataloader.dataset.pipeline]
    names = [t['type'] for t in steps]
    for need in ('MultiViewSampleViews', 'LoadMultiViewImages'):
        if need not in names:
            raise ValueError(f'{cfg.filename}: its test pipeline has no {need}; expected '
                             "this project's multi-view pipeline")
    num_views = steps[names.index('MultiViewSampleViews')]['num_views']
    after = steps[names.index('LoadMultiViewImages') + 1:]
    return num_views, [TRANSFORMS.build(t) for t in after]


def _load_views(capture, idx, progress):
    from ..datasets.transforms.load_multiview_images import _read
    imgs = []
    for k, i in enumerate(idx):
        im = _read(capture.img_paths[i], 1, capture.source, 'image')[..., ::-1]
        if tuple(im.shape[:2]) != tuple(capture.image_sizes[i]):
            raise ValueError(f'{capture.img_paths[i]}: decoded as {im.shape[0]}x{im.shape[1]}, '
                             f'its header says {tuple(capture.image_sizes[i])}')
        imgs.append(np.ascontiguousarray(im))
        if progress:
            progress(k + 1, len(idx))
    return imgs


def _pack(model, transforms, imgs, K, cam2world, scene):
    from mmengine.dataset import pseudo_collate
    results = dict(img=[im.copy() for im in imgs], cam2img=K.astype(np.float32),
                   cam2world=cam2world.astype(np.float32),
                   ori_shape=[im.shape[:2] for im in imgs], scene_id=scene,
                   view_idx=np.arange(len(imgs)), target_idx=np.zeros(0, int),
                   target_img=[], target_cam2img=np.zeros((0, 3, 3), np.float32))
    for t in transforms:
        results = t(results)
    return model.data_preprocessor(pseudo_collate([results]), False)


def _feature_valid(sizes, pad, stride):
    """Per view, the feature-map pixels that cover the image rather than its padding."""
    H, W = pad
    out = []
    for h, w in sizes:
        s = min(H / h, W / w)
        out.append((int(np.ceil(round(h * s) / stride)), int(np.ceil(round(w * s) / stride))))
    return out


@torch.no_grad()
def inference_capture(model, capture, views: int = None, align='auto', scale: float = None,
                      score_thr: float = SCORE_THR, progress=None) -> dict:
    """Detect objects in a :class:`~mvsdet.apis.capture.Capture` with a model from
    :func:`init_detector`, through the config's own test pipeline.

    Args:
        views: frames to use, picked evenly over the capture (default: the config's test count).
        align: 'auto' (estimated from the images, the cameras and the predicted depth,
            :mod:`mvsdet.apis.alignment`), 'none' (the capture's world is the detection frame) or
            a (4, 4) array (capture world -> detection frame).
        scale: metres per pose unit; None: the poses are metric, checked by :func:`check_scale`.
        score_thr: boxes above this score are returned (after the model's NMS).
        progress: ``progress(done, total)`` while views load.
    Returns:
        dict: ``classes``; ``align`` (4, 4); ``boxes`` (list of dicts: ``label``, ``score``,
        ``center`` (gravity centre), ``size``, ``yaw`` in the detection frame, ``corners_world``
        (8, 3) in the capture's world); ``view_idx`` and ``frame_ids`` of the views used;
        ``alignment`` (the estimate's evidence, or None); and for pictures ``imgs`` (V, H, W, 3)
        uint8 as the model saw them, ``cam2img`` (V, 3, 3) at that size, ``cam2world`` (V, 4, 4)
        in the detection frame, ``depth`` (V, h, w) predicted (None without a depth neck),
        ``corners`` (n, 8, 3) in the detection frame, ``labels``, ``scores``.
    """
    from ..datasets.transforms import MultiViewSampleViews
    from .alignment import estimate_alignment
    cfg = model.cfg
    n_cfg, transforms = _test_transforms(cfg)
    n = views or n_cfg
    if n < 2:
        raise ValueError(f'--views must be >= 2, got {n}')
    pick = MultiViewSampleViews(num_views=min(n, len(capture)), mode='even')
    idx = pick(dict(img_paths=capture.img_paths, scene_id=capture.source))['view_idx']
    cam2world = capture.cam2world[idx].copy()
    if scale is not None:
        if not scale > 0:
            raise ValueError(f'--scale must be > 0, got {scale}')
        cam2world[:, :3, 3] *= scale
    else:
        check_scale(cam2world[:, :3, 3])
    imgs = _load_views(capture, idx, progress)
    K = capture.K[idx]
    estimate = None
    if isinstance(align, str) and align == 'auto':
        if getattr(model, 'depth_neck', None) is None:
            raise ValueError("--align auto places the floor with MVSNeck's depth, which this "
                             'model has none of: pass --align none or --align FILE')
        # the predicted depth does not depend on the world frame (the sweep uses relative poses)
        batch = _pack(model, transforms, imgs, K, cam2world, capture.source)
        x = batch['inputs']
        _, K_feat, out = model.extract_depth(x['imgs'][0], x['cam2img'][0], x['cam2world'][0])
        depth = out['depth'].clone()
        for v, (h, w) in enumerate(_feature_valid(capture.image_sizes[idx], x['imgs'].shape[-2:],
                                                  model.feature_stride)):
            depth[v, h:], depth[v, :, w:] = 0, 0
        estimate = estimate_alignment(imgs, K, cam2world, depth, K_feat)
        align_m = estimate['align']
    elif isinstance(align, str) and align == 'none':
        align_m = np.eye(4)
    else:
        align_m = np.asarray(align, dtype=np.float64)
        if align_m.shape != (4, 4) or not np.isfinite(align_m).all():
            raise ValueError('--align must be auto, none or a file with a finite 4x4 matrix')
        if not is_rotation(align_m[:3, :3]) or np.abs(align_m[3] - [0, 0, 0, 1]).max() > 1e-6:
            raise ValueError('--align: the 4x4 matrix must be rigid (a rotation and a '
                             'translation, last row 0 0 0 1)')
    det_c2w = align_m[None] @ cam2world
    batch = _pack(model, transforms, imgs, K, det_c2w, capture.source)
    sample = model(**batch, mode='predict')[0]
    pred = sample.pred_instances_3d
    keep = pred.scores_3d > score_thr
    bx = pred.bboxes_3d[keep]
    corners = bx.corners.double().numpy().reshape(-1, 8, 3)
    corners_world = transform_points(corners, np.linalg.inv(align_m))
    classes = _class_names(cfg)
    centers = bx.gravity_center.double().numpy()
    dims = bx.dims.double().numpy()
    yaws = bx.yaw.double().numpy()
    labels = pred.labels_3d[keep].numpy()
    scores = pred.scores_3d[keep].double().numpy()
    boxes = [dict(label=classes[int(l)], label_index=int(l), score=float(s),
                  center=c.tolist(), size=d.tolist(), yaw=float(y), corners_world=cw.tolist())
             for l, s, c, d, y, cw in zip(labels, scores, centers, dims, yaws, corners_world)]
    x = batch['inputs']
    imgs_in = (x['imgs'][0] * model.data_preprocessor.std + model.data_preprocessor.mean)
    return dict(classes=classes, align=align_m, boxes=boxes, view_idx=[int(i) for i in idx],
                frame_ids=[capture.frame_ids[i] for i in idx] if capture.frame_ids else None,
                alignment=estimate, scale=scale, source=capture.source, kind=capture.kind,
                imgs=imgs_in.clamp(0, 255).byte().permute(0, 2, 3, 1).numpy(),
                cam2img=x['cam2img'][0].numpy(), cam2world=x['cam2world'][0].numpy(),
                depth=sample.pred_depth.numpy() if 'pred_depth' in sample else None,
                corners=corners, labels=labels, scores=scores)


def _class_names(cfg):
    from ..classes import ARKITSCENES_CLASSES, SCANNET_CLASSES
    taxonomy = cfg.test_dataloader.dataset.get('taxonomy', 'scannet')
    return list(ARKITSCENES_CLASSES if taxonomy == 'arkitscenes' else SCANNET_CLASSES)
