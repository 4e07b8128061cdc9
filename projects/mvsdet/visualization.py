"""Pictures of scenes and predictions: boxes projected on views, a bird's-eye view, depth maps,
learning curves, and one scene of a dataset predicted and drawn (tools/demo.py,
tools/analysis_tools/visualize.py)."""
import os
import os.path as osp
from typing import Sequence

import cv2
import numpy as np
import torch

from . import geometry

# the default score above which boxes are drawn or returned (here and by inference_capture): the
# releases' top score per scene on make demo's val scenes is 0.11-0.30, so 0.2 or 0.3 drop most
SCORE_THR = 0.1

# corner order of mmdet3d's box corners: (x0y0z0, x0y0z1, x0y1z1, x0y1z0, x1y0z0, x1y0z1, x1y1z1, x1y1z0)
BOX_EDGES = ((0, 1), (1, 2), (2, 3), (3, 0), (4, 5), (5, 6), (6, 7), (7, 4),
             (0, 4), (1, 5), (2, 6), (3, 7))


def write_png(path: str, rgb: np.ndarray) -> None:
    """(H, W, 3) uint8 RGB -> a PNG at ``path``, written to a temporary file and renamed."""
    from .io import atomic_write_bytes
    ok, buf = cv2.imencode('.png', np.ascontiguousarray(rgb[..., ::-1]))
    if not ok:
        raise ValueError(f'{path}: the image could not be encoded as PNG')
    os.makedirs(osp.dirname(osp.abspath(path)), exist_ok=True)
    atomic_write_bytes(path, buf.tobytes())


def _save_figure(fig, path: str, **kwargs) -> None:
    """A matplotlib figure -> PNG at ``path`` (atomically), then closed."""
    import io

    import matplotlib.pyplot as plt

    from .io import atomic_write_bytes
    buf = io.BytesIO()
    fig.savefig(buf, format='png', **kwargs)
    plt.close(fig)
    atomic_write_bytes(path, buf.getvalue())


def class_color(label: int):
    """A stable, distinct BGR-free RGB colour per class index."""
    rng = np.random.default_rng(label * 7919 + 13)
    return tuple(int(c) for c in rng.integers(60, 256, 3))


def draw_boxes(img: np.ndarray, corners: np.ndarray, K: np.ndarray, cam2world: np.ndarray,
               labels: Sequence[int], names: Sequence[str] = None, scores=None,
               thickness: int = 1) -> np.ndarray:
    """Project 3D boxes into one view.

    Args:
        img (H, W, 3) uint8 RGB; corners (n, 8, 3) world (mmdet3d corner order); K (3, 3);
        cam2world (4, 4); labels (n,); names: class names; scores (n,) or None.
    Returns a copy of img with the box edges (parts behind the camera clipped away) and captions.
    """
    out = np.ascontiguousarray(img.copy())
    if len(corners) == 0:
        return out
    proj = geometry.projection_matrices(torch.as_tensor(K, dtype=torch.float64)[None],
                                        torch.as_tensor(cam2world, dtype=torch.float64)[None])
    pts = torch.as_tensor(np.asarray(corners).reshape(-1, 3), dtype=torch.float64)
    uv, d = geometry.project_points(pts, proj)
    uv, d = uv[0].reshape(-1, 8, 2).numpy(), d[0].reshape(-1, 8).numpy()
    for b in range(len(corners)):
        color = class_color(int(labels[b]))
        for i, j in BOX_EDGES:
            if d[b, i] > 0.05 and d[b, j] > 0.05:
                p, q = uv[b, i], uv[b, j]
                if np.all(np.abs(np.r_[p, q]) < 1e4):
                    cv2.line(out, tuple(int(round(x)) for x in p), tuple(int(round(x)) for x in q),
                             color, thickness, cv2.LINE_AA)
        if (d[b] > 0.05).all():
            top = uv[b][np.argmin(uv[b][:, 1])]
            text = names[int(labels[b])] if names is not None else str(int(labels[b]))
            if scores is not None:
                text += f' {float(scores[b]):.2f}'
            cv2.putText(out, text, (int(top[0]), max(int(top[1]) - 3, 8)),
                        cv2.FONT_HERSHEY_SIMPLEX, 0.33, color, 1, cv2.LINE_AA)
    return out


def birds_eye_view(path: str, points: np.ndarray, gt_corners: np.ndarray, gt_labels,
                   names, pred_corners: np.ndarray = None, pred_labels=None, cams=None,
                   title: str = '') -> None:
    """Top view (x right, y up): scene points, GT boxes (solid), predictions (dashed), cameras."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(6, 6), dpi=110)
    if len(points):
        ax.scatter(points[:, 0], points[:, 1], s=0.2, c=np.clip(points[:, 2] / 2.5, 0, 1),
                   cmap='Greys', alpha=0.5)
    for corners, labels, style in ((gt_corners, gt_labels, '-'),
                                   (pred_corners, pred_labels, '--')):
        if corners is None:
            continue
        for c, lab in zip(corners, labels):
            foot = c[[0, 3, 7, 4, 0], :2]  # bottom face of mmdet3d's corner order
            col = np.array(class_color(int(lab))) / 255
            ax.plot(foot[:, 0], foot[:, 1], style, color=col, lw=1.5)
            if style == '-':
                ax.text(*c[:, :2].mean(0), names[int(lab)], fontsize=6, color=col * 0.6,
                        ha='center')
    if cams is not None:
        ax.plot(cams[:, 0], cams[:, 1], '.-', color='tab:red', ms=3, lw=0.5, label='cameras')
        ax.legend(loc='upper right', fontsize=7)
    ax.set_aspect('equal')
    ax.set_title(title, fontsize=9)
    ax.set_xlabel('x (m)')
    ax.set_ylabel('y (m)')
    fig.tight_layout()
    _save_figure(fig, path)


def depth_error(pred: np.ndarray, gt: np.ndarray) -> np.ndarray:
    """|pred - gt| where the GT is valid (> 0), NaN elsewhere. (..., h, w) -> (..., h, w)."""
    pred, gt = np.asarray(pred, dtype=np.float64), np.asarray(gt, dtype=np.float64)
    return np.where(gt > 0, np.abs(pred - gt), np.nan)


def depth_figure(path: str, gt: np.ndarray, pred: np.ndarray, title: str = '',
                 max_depth: float = 6.0, max_error: float = 1.5) -> None:
    """One row per view: GT | predicted | absolute error, with a colour bar per quantity.

    gt, pred (V, h, w) metres (GT 0 = invalid, drawn grey). Depths share one scale (0 to
    ``max_depth``), errors another (0 to ``max_error``), so rows can be compared."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    gt, pred = np.asarray(gt), np.asarray(pred)
    if gt.ndim != 3 or gt.shape != pred.shape or len(gt) == 0:
        raise ValueError(f'depth_figure: gt and pred must both be (V >= 1, h, w), got '
                         f'{gt.shape} and {pred.shape}')
    V = len(gt)
    err = depth_error(pred, gt)
    cmap = plt.get_cmap('turbo').copy()
    cmap.set_bad('0.6')
    fig, axes = plt.subplots(V, 3, figsize=(9.6, 2.4 * V + 0.6), dpi=100, squeeze=False)
    for v in range(V):
        panels = ((np.where(gt[v] > 0, gt[v], np.nan), 'GT depth', max_depth),
                  (pred[v], 'predicted depth', max_depth),
                  (err[v], f'|error| (RMSE {np.sqrt(np.nanmean(err[v] ** 2)):.2f} m)', max_error))
        for c, (img, name, vmax) in enumerate(panels):
            _metre_panel(fig, axes[v, c], img, f'view {v}: {name}', vmax, cmap)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    _save_figure(fig, path)


def _metre_panel(fig, ax, img, title, vmax, cmap):
    """One map in metres on ``ax`` (0 to ``vmax``), titled, with its colour bar."""
    im = ax.imshow(img, cmap=cmap, vmin=0, vmax=vmax, interpolation='nearest')
    ax.set_title(title, fontsize=8)
    ax.set_xticks([])
    ax.set_yticks([])
    fig.colorbar(im, ax=ax, fraction=0.035, pad=0.02).set_label('m', fontsize=7)


def predicted_depth_figure(path: str, pred: np.ndarray, title: str = '',
                           max_depth: float = 6.0) -> None:
    """One panel per view of a predicted depth (no GT to compare with: a user's capture).
    pred (V, h, w) metres (<= 0: none, drawn grey), one colour scale 0 to ``max_depth``."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    pred = np.asarray(pred, dtype=np.float64)
    if pred.ndim != 3 or len(pred) == 0:
        raise ValueError(f'predicted_depth_figure: pred must be (V >= 1, h, w), got {pred.shape}')
    cmap = plt.get_cmap('turbo').copy()
    cmap.set_bad('0.6')
    fig, axes = plt.subplots(1, len(pred), figsize=(3.2 * len(pred) + 0.6, 2.8), dpi=100,
                             squeeze=False)
    for v, ax in enumerate(axes[0]):
        _metre_panel(fig, ax, np.where(pred[v] > 0, pred[v], np.nan), f'view {v}', max_depth,
                     cmap)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    _save_figure(fig, path)


CURVE_PANELS = (('mAP_0.25', 'mAP@0.25'), ('mAP_0.50', 'mAP@0.5'),
                ('depth_rmse', 'depth RMSE (m)'))


def curve_styles(labels) -> dict:
    """``{label: (colour, linestyle)}`` for learning-curve labels ``'<method>'`` or
    ``'<method> (seed <k>)'``: one colour per method (in order of first appearance), the seeds of a
    method told apart by line style, so a plot with several seeds per method still reads by
    method."""
    import matplotlib
    palette = matplotlib.colormaps['tab10'].colors
    styles = ('-', '--', ':', '-.')
    methods, seen, out = {}, {}, {}
    for label in labels:
        method = label.split(' (seed ')[0]
        colour = palette[methods.setdefault(method, len(methods)) % len(palette)]
        k = seen.get(method, 0)
        seen[method] = k + 1
        out[label] = (colour, styles[k % len(styles)])
    return out


def learning_curve_figure(path: str, curves: dict, title: str = '') -> None:
    """Validation metrics against the training iteration, one panel per metric.

    curves: ``{label: [{'iter': i, 'mAP_0.25': .., 'mAP_0.50': .., 'depth_rmse': ..}, ...]}``
    (``LearningCurveHook``'s points; missing or null values are skipped). Written to a temporary
    file and renamed, so ``path`` is never half-written."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    if not curves or any(not isinstance(c, list) or
                         any(not isinstance(p, dict) or 'iter' not in p for p in c)
                         for c in curves.values()):
        raise ValueError("learning_curve_figure: curves must map labels to non-empty lists of "
                         "{'iter': ..., <metric>: ...} dicts")
    panels = [(k, name) for k, name in CURVE_PANELS
              if any(p.get(k) is not None for c in curves.values() for p in c)]
    if not panels:
        raise ValueError(f'learning_curve_figure: no point has any of '
                         f'{[k for k, _ in CURVE_PANELS]}')
    fig, axes = plt.subplots(1, len(panels), figsize=(4.2 * len(panels), 3.4), dpi=100,
                             squeeze=False)
    style = curve_styles(curves)
    for ax, (key, name) in zip(axes[0], panels):
        for label, points in curves.items():
            xy = sorted((p['iter'], p[key]) for p in points if p.get(key) is not None)
            if xy:
                ax.plot(*zip(*xy), marker='o', markersize=3, label=label, color=style[label][0],
                        linestyle=style[label][1])
        ax.set_xlabel('training iteration')
        ax.set_ylabel(name)
        ax.set_title(name, fontsize=9)
        ax.grid(alpha=0.3)
    # one legend beside the panels: a dozen runs' legend inside a panel hides its curves
    handles = {}
    for ax in axes[0]:
        for h, label in zip(*ax.get_legend_handles_labels()):
            handles.setdefault(label, h)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.legend(list(handles.values()), list(handles), loc='center left', fontsize=7,
               bbox_to_anchor=(1.0, 0.5), ncol=1 + len(handles) // 16)
    _save_figure(fig, path, bbox_inches='tight')


def image_rows(rows, title: str = '') -> np.ndarray:
    """Rows of equally sized RGB tiles under a title, each row captioned on a strip above it.

    rows: [(caption, [(H, W, 3) uint8, ...]), ...] (same tile size and count per row)
    -> (H_total, W_total, 3) uint8 RGB.
    """
    strip, white = 18, (255, 255, 255)
    width = sum(t.shape[1] for t in rows[0][1])
    parts = []
    if title:
        head = np.zeros((strip + 4, width, 3), np.uint8)
        cv2.putText(head, title, (4, strip - 2), cv2.FONT_HERSHEY_SIMPLEX, 0.45, white, 1,
                    cv2.LINE_AA)
        parts.append(head)
    for caption, tiles in rows:
        bar = np.full((strip, width, 3), 40, np.uint8)
        cv2.putText(bar, caption, (4, strip - 5), cv2.FONT_HERSHEY_SIMPLEX, 0.42, white, 1,
                    cv2.LINE_AA)
        parts += [bar, np.concatenate(tiles, 1)]
    return np.concatenate(parts, 0)


# -- one scene of a dataset, predicted and drawn ---------------------------------------------------
def predict_scene(model, ds, scene_id, score_thr):
    """-> (the dataset item, the predicted sample, dict of numpy arrays: p_corners (n, 8, 3),
    p_labels, p_scores of the predictions above ``score_thr``, g_corners, g_labels of the GT)."""
    from mmengine.dataset import pseudo_collate
    ids = [ds.get_data_info(i)['scene_id'] for i in range(len(ds))]
    if scene_id not in ids:
        raise KeyError(f'scene {scene_id!r} is not in {ds.ann_file} (it has {ids[:5]}...)')
    item = ds[ids.index(scene_id)]
    batch = model.data_preprocessor(pseudo_collate([item]), False)
    with torch.no_grad():
        sample = model(**batch, mode='predict')[0]
    pred = sample.pred_instances_3d
    keep = pred.scores_3d > score_thr
    gt = sample.eval_ann_info
    boxes = dict(p_corners=pred.bboxes_3d.corners[keep].numpy(),
                 p_labels=pred.labels_3d[keep].numpy(), p_scores=pred.scores_3d[keep].numpy(),
                 g_corners=gt['gt_bboxes_3d'].corners.numpy(), g_labels=gt['gt_labels_3d'])
    return item, sample, boxes


def _view_tiles(x, b, classes, views):
    """GT (thin) and predicted (thick, with scores) boxes on the given view indices."""
    tiles = []
    for v in views:
        img = x['imgs'][v].permute(1, 2, 0).numpy()
        K, P = x['cam2img'][v].numpy(), x['cam2world'][v].numpy()
        img = draw_boxes(img, b['g_corners'], K, P, b['g_labels'], classes, thickness=1)
        img = draw_boxes(img, b['p_corners'], K, P, b['p_labels'], classes, b['p_scores'],
                         thickness=2)
        tiles.append(img)
    return tiles


def compare_scene(models, scene_id, path, score_thr=SCORE_THR, n_views=3):
    """One picture, one row per model: its predictions (thick, class and score) and the GT
    (thin) on the same ``n_views`` views of ``scene_id``. models: {name: (model, dataset)}.
    -> {name: number of boxes drawn}."""
    rows, counts = [], {}
    for name, (model, ds) in models.items():
        item, _, b = predict_scene(model, ds, scene_id, score_thr)
        x = item['inputs']
        views = np.linspace(0, len(x['imgs']) - 1, n_views).astype(int)
        rows.append((f'{name}: {len(b["p_labels"])} boxes > {score_thr}',
                     _view_tiles(x, b, ds.metainfo['classes'], views)))
        counts[name] = len(b['p_labels'])
    write_png(path, image_rows(rows, f'{scene_id}: predictions (thick, class and score) and GT '
                                     '(thin)'))
    return counts


def visualize_scene(model, ds, scene_id, out_dir, score_thr=SCORE_THR, n_views=4):
    """Writes <scene>_views.png, <scene>_bev.png and <scene>_depth.png; returns their paths."""
    item, sample, b = predict_scene(model, ds, scene_id, score_thr)
    x = item['inputs']
    classes = ds.metainfo['classes']
    p_corners, p_labels = b['p_corners'], b['p_labels']
    g_corners, g_labels = b['g_corners'], b['g_labels']
    os.makedirs(out_dir, exist_ok=True)
    tiles = _view_tiles(x, b, classes, np.linspace(0, len(x['imgs']) - 1, n_views).astype(int))
    views = osp.join(out_dir, f'{scene_id}_views.png')
    write_png(views, np.concatenate(tiles, 1))
    pts = geometry.depth_to_points(x['depths'][:, ::4, ::4],
                                   geometry.subsample_intrinsics(x['cam2img'], 4),
                                   x['cam2world']).reshape(-1, 3).numpy()
    bev = osp.join(out_dir, f'{scene_id}_bev.png')
    birds_eye_view(bev, pts[(pts[:, 2] < 2.2) & (pts[:, 2] > 0.05)], g_corners, g_labels, classes,
                   p_corners, p_labels, cams=x['cam2world'][:, :3, 3].numpy(),
                   title=f'{scene_id}: GT (solid) and predictions > {score_thr} (dashed)')
    paths = [views, bev]
    if 'pred_depth' in sample:
        pd, gd = sample.pred_depth.numpy(), sample.gt_depth.numpy()
        idx = np.linspace(0, len(pd) - 1, n_views).astype(int)
        depth = osp.join(out_dir, f'{scene_id}_depth.png')
        rmse = float(np.sqrt(np.nanmean(depth_error(pd, gd) ** 2)))
        depth_figure(depth, gd[idx], pd[idx], f'{scene_id}: MVSNeck expected depth at the '
                     f'feature map ({pd.shape[1]}x{pd.shape[2]}), RMSE over all views {rmse:.2f} m')
        paths.append(depth)
    return paths
