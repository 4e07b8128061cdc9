"""Pictures of one scene: predicted (class, score) and GT (class) boxes projected on views, a
bird's-eye view with both, and GT | predicted depth | absolute error with colour bars.

    python tools/visualize.py CONFIG CKPT --scene ID --out DIR [--score-thr 0.3] [--views 4]
"""
import argparse
import os
import os.path as osp
import sys

import numpy as np
import torch


def build(config, checkpoint, cfg_options=None):
    import mvsdet  # noqa: F401
    from mmdet3d.registry import DATASETS, MODELS
    from mmengine.config import Config
    from mmengine.registry import init_default_scope

    from mvsdet.engine.checkpoints import load_checked
    cfg = Config.fromfile(config)
    if cfg_options:
        cfg.merge_from_dict(cfg_options)
    init_default_scope(cfg.get('default_scope', 'mmdet3d'))
    model = MODELS.build(cfg.model)
    load_checked(model, checkpoint, 'CKPT')  # another model's weights are an error, not noise
    model.eval()
    ds = DATASETS.build(cfg.test_dataloader.dataset)
    return model, ds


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
    from mvsdet.visualization import draw_boxes
    tiles = []
    for v in views:
        img = x['imgs'][v].permute(1, 2, 0).numpy()
        K, P = x['cam2img'][v].numpy(), x['cam2world'][v].numpy()
        img = draw_boxes(img, b['g_corners'], K, P, b['g_labels'], classes, thickness=1)
        img = draw_boxes(img, b['p_corners'], K, P, b['p_labels'], classes, b['p_scores'],
                         thickness=2)
        tiles.append(img)
    return tiles


def compare_scene(models, scene_id, path, score_thr=0.3, n_views=3):
    """One picture, one row per model: its predictions (thick, class and score) and the GT
    (thin) on the same ``n_views`` views of ``scene_id``. models: {name: (model, dataset)}.
    -> {name: number of boxes drawn}."""
    import cv2
    from mvsdet.visualization import image_rows
    rows, counts = [], {}
    for name, (model, ds) in models.items():
        item, _, b = predict_scene(model, ds, scene_id, score_thr)
        x = item['inputs']
        views = np.linspace(0, len(x['imgs']) - 1, n_views).astype(int)
        rows.append((f'{name}: {len(b["p_labels"])} boxes > {score_thr}',
                     _view_tiles(x, b, ds.metainfo['classes'], views)))
        counts[name] = len(b['p_labels'])
    img = image_rows(rows, f'{scene_id}: predictions (thick, class and score) and GT (thin)')
    os.makedirs(osp.dirname(osp.abspath(path)), exist_ok=True)
    cv2.imwrite(path, img[..., ::-1])
    return counts


def visualize_scene(model, ds, scene_id, out_dir, score_thr=0.3, n_views=4):
    """Writes <scene>_views.png, <scene>_bev.png and <scene>_depth.png; returns their paths."""
    import cv2
    from mvsdet import geometry
    from mvsdet.visualization import birds_eye_view, depth_error, depth_figure
    item, sample, b = predict_scene(model, ds, scene_id, score_thr)
    x = item['inputs']
    classes = ds.metainfo['classes']
    p_corners, p_labels = b['p_corners'], b['p_labels']
    g_corners, g_labels = b['g_corners'], b['g_labels']
    os.makedirs(out_dir, exist_ok=True)
    tiles = _view_tiles(x, b, classes, np.linspace(0, len(x['imgs']) - 1, n_views).astype(int))
    views = osp.join(out_dir, f'{scene_id}_views.png')
    cv2.imwrite(views, np.concatenate(tiles, 1)[..., ::-1])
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


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument('config')
    p.add_argument('checkpoint')
    p.add_argument('--scene', required=True)
    p.add_argument('--out', required=True)
    p.add_argument('--score-thr', type=float, default=0.3)
    p.add_argument('--views', type=int, default=4)
    from mmengine.config import DictAction
    p.add_argument('--cfg-options', nargs='+', action=DictAction)
    a = p.parse_args(argv)
    model, ds = build(a.config, a.checkpoint, a.cfg_options)
    for path in visualize_scene(model, ds, a.scene, a.out, a.score_thr, a.views):
        print(path)
    return 0


if __name__ == '__main__':
    sys.exit(main())
