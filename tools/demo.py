"""`make demo`: the project's main job on the embedded SynthRooms benchmark, end to end.

Generates a small SynthRooms train/val split (``--style``, default v2, the benchmark's; reused
when present) and checks it: statistics, the multi-view depth consistency of its depth maps,
pictures of its GT boxes. Then the released checkpoints in checkpoints/ (those present): the
MVSDet-tiny release is evaluated on that val split (seed 2; the releases were trained on the
benchmark's train split, seed 101) and its detections drawn, and every release present predicts
the same val scene side by side in one picture. Then it trains MVSDet-tiny
(configs/mvsdet/mvsdet_tiny_synthrooms.py) for a short CPU budget with mmengine's Runner,
evaluates it with MultiViewIndoorMetric (mmdet3d's IndoorMetric, means over the classes in the
GT) and our DepthMetric, prints the measured table and writes prediction pictures. Every number
printed is computed in this run.
"""
import argparse
import copy
import os
import os.path as osp
import sys
import time

import numpy as np
import torch

ROOT = osp.dirname(osp.dirname(osp.abspath(__file__)))


def _dataset(cfg_path, root, split, test_mode):
    from mmdet3d.registry import DATASETS
    from mmengine.config import Config
    cfg = Config.fromfile(cfg_path)
    d = copy.deepcopy((cfg.val_dataloader if test_mode else cfg.train_dataloader)['dataset'])
    d.update(data_root=root, ann_file=f'synthrooms_infos_{split}.pkl')
    return DATASETS.build(d)


def depth_consistency(x):
    """Median |depth error| (m) of view i's depth reprojected into view i+1, over visible pixels."""
    from mvsdet import geometry
    d, K, P = x['depths'], x['cam2img'], x['cam2world']
    errs = []
    for i in range(len(d) - 1):
        pts = geometry.depth_to_points(d[i:i + 1], K[i:i + 1], P[i:i + 1]).reshape(-1, 3)
        proj = geometry.projection_matrices(K[i + 1:i + 2], P[i + 1:i + 2])
        uv, z = geometry.project_points(pts, proj)
        u, v = uv[0, :, 0].round().long(), uv[0, :, 1].round().long()
        H, W = d.shape[1:]
        ok = (z[0] > 0.1) & (u >= 0) & (u < W) & (v >= 0) & (v < H)
        seen = d[i + 1][v[ok], u[ok]]
        zz = z[0][ok]
        vis = zz < seen + 0.05  # not occluded in view i+1
        errs.append((zz[vis] - seen[vis]).abs())
    return torch.cat(errs).median().item() if errs else float('nan')


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument('--out', default=osp.join(ROOT, 'demo_out'))
    p.add_argument('--train-scenes', type=int, default=30)
    p.add_argument('--val-scenes', type=int, default=10)
    p.add_argument('--views', type=int, default=16,
                   help='views per generated scene (the tiny config trains on 12 + 2 targets)')
    p.add_argument('--epochs', type=int, default=5, help='training epochs over the train split')
    p.add_argument('--style', choices=['v1', 'v2', 'ood'], default='v2',
                   help='the SynthRooms style of the generated splits (docs/data.md)')
    p.add_argument('--skip-train', action='store_true',
                   help='only the released checkpoints: no short training run')
    p.add_argument('--checkpoints', default=osp.join(ROOT, 'checkpoints'),
                   help='the folder of the released checkpoints')
    p.add_argument('--score-thr', type=float, default=0.1,
                   help='boxes drawn above this score (default: %(default)s)')
    a = p.parse_args(argv)
    import cv2
    import mvsdet  # noqa: F401
    from mmdet3d.structures import DepthInstance3DBoxes
    from mmengine.registry import init_default_scope
    from mvsdet.data_tools.synthrooms import create_split
    from mvsdet.visualization import birds_eye_view, draw_boxes, write_png
    from mmengine.logging import MMLogger
    init_default_scope('mmdet3d')
    MMLogger.get_instance('mvsdet_demo', log_level='WARNING')  # keep dataset tables out of the way
    t0 = time.time()
    data = osp.join(a.out, f'synthrooms_{a.style}')
    os.makedirs(a.out, exist_ok=True)
    for split, n, seed in (('train', a.train_scenes, 1), ('val', a.val_scenes, 2)):
        info = osp.join(data, f'synthrooms_infos_{split}.pkl')
        if osp.exists(info):
            print(f'[demo] {info} exists, reusing it')
        else:
            print(f'[demo] generating SynthRooms {a.style} {split}: {n} scenes x {a.views} views '
                  f'(seed {seed})')
            create_split(data, split, n, a.views, seed, 'aligned', (240, 320), workers=2,
                         style=a.style)
    cfg = osp.join(ROOT, 'configs/_base_/datasets/synthrooms.py')
    train = _dataset(cfg, data, 'train', False)
    val = _dataset(cfg, data, 'val', True)
    classes = val.metainfo['classes']
    counts = np.zeros(len(classes), int)
    errs, n_boxes = [], 0
    for ds in (train, val):
        for i in range(len(ds)):
            info = ds.get_data_info(i)
            for inst in info['instances']:
                counts[inst['bbox_label_3d']] += 1
                n_boxes += 1
    for i in range(len(val)):
        errs.append(depth_consistency(val[i]['inputs']))
    print('\n[demo] SynthRooms (measured on the generated splits)')
    print(f'  scenes: {len(train)} train / {len(val)} val, {a.views} frames each, 240x320')
    print(f'  GT boxes: {n_boxes} ({n_boxes / (len(train) + len(val)):.1f} per scene)')
    print('  per class: ' + ', '.join(f'{c} {n}' for c, n in zip(classes, counts) if n))
    print(f'  multi-view depth consistency (median |reprojected - observed| depth, val, '
          f'consecutive views): {1000 * np.median(errs):.1f} mm')
    # pictures of the first val scene
    item = val[0]
    x, s = item['inputs'], item['data_samples']
    gt = s.eval_ann_info
    boxes = DepthInstance3DBoxes(gt['gt_bboxes_3d'].tensor, box_dim=7, origin=(0.5, 0.5, 0.5))
    corners = boxes.corners.numpy()
    labels = gt['gt_labels_3d']
    tiles, dtiles = [], []
    for v in np.linspace(0, len(x['imgs']) - 1, 4).astype(int):
        img = x['imgs'][v].permute(1, 2, 0).numpy()
        tiles.append(draw_boxes(img, corners, x['cam2img'][v].numpy(), x['cam2world'][v].numpy(),
                                labels, classes))
        dep = x['depths'][v].numpy()
        dtiles.append(cv2.applyColorMap(np.clip(dep / 6 * 255, 0, 255).astype(np.uint8),
                                        cv2.COLORMAP_TURBO)[..., ::-1])
    grid = np.concatenate([np.concatenate(tiles, 1), np.concatenate(dtiles, 1)], 0)
    views_png = osp.join(a.out, 'gt_boxes_views.png')
    write_png(views_png, grid)
    from mvsdet import geometry
    pts = geometry.depth_to_points(x['depths'][:, ::8, ::8],
                                   geometry.subsample_intrinsics(x['cam2img'], 8),
                                   x['cam2world']).reshape(-1, 3).numpy()
    bev_png = osp.join(a.out, 'gt_boxes_bev.png')
    birds_eye_view(bev_png, pts[pts[:, 2] < 2.2], corners, labels, classes,
                   cams=x['cam2world'][:, :3, 3].numpy(),
                   title=f'{s.metainfo["scene_id"]}: GT boxes and depth points')
    print(f'\n[demo] pictures: {views_png} (GT boxes on 4 views, depth below), {bev_png}')
    from mvsdet.visualization import compare_scene, visualize_scene
    scene0 = val.get_data_info(0)['scene_id']
    released = [(name, cfg_path, osp.join(a.checkpoints, fname))
                for name, cfg_path, fname in RELEASES
                if osp.isfile(osp.join(a.checkpoints, fname))]
    missing = [fname for _, _, fname in RELEASES if not osp.isfile(osp.join(a.checkpoints, fname))]
    if missing:
        print(f'\n[demo] not in {a.checkpoints}: {", ".join(missing)}')
    if released and released[0][0] == RELEASES[0][0]:
        name, cfg_path, path = released[0]
        t = time.time()
        m = test_checkpoint(cfg_path, path, data, osp.join(a.out, 'work_dir_release'))
        print(f'\n[demo] released {name} ({osp.relpath(path, ROOT)}) on this SynthRooms val '
              f'split ({len(val)} scenes, measured now in {time.time() - t:.0f}s)')
        print('  | mAP@0.25 | mAP@0.5 | depth RMSE (m) | per-scene constant depth RMSE (m) |')
        print('  | --- | --- | --- | --- |')
        print(f'  | {m["mAP_0.25"]:.4f} | {m["mAP_0.50"]:.4f} | {m["depth_rmse"]:.3f} '
              f'| {m["depth_rmse_scene_constant"]:.3f} |')
        model, ds = build(cfg_path, path, data)
        paths = visualize_scene(model, ds, scene0, osp.join(a.out, 'released'),
                                score_thr=a.score_thr)
        print('[demo] its pictures: ' + ', '.join(paths))
    if released:
        models = {}
        for name, cfg_path, path in released:
            models[name] = build(cfg_path, path, data)
        png = osp.join(a.out, f'{scene0}_compare.png')
        counts = compare_scene(models, scene0, png, score_thr=a.score_thr)
        print(f'[demo] the releases side by side on {scene0}: {png} (boxes above '
              f'{a.score_thr}: ' + ', '.join(f'{k} {v}' for k, v in counts.items()) + ')')
    if a.skip_train:
        print(f'[demo] --skip-train: no training run; done in {time.time() - t0:.0f}s')
        return 0
    metrics, timing, ckpt = train_and_test(data, osp.join(a.out, 'work_dir'), a.epochs)
    print('\n[demo] MVSDet-tiny on SynthRooms val (measured in this run)')
    per_iter = timing['train_s'] / timing['iters']
    print(f'  trained {timing["iters"]} iterations ({a.epochs} epochs x {len(train)} scenes, '
          f'12 views at 120x160) in {timing["train_s"]:.0f}s ({per_iter:.2f} s/iter)')
    print('  | mAP@0.25 | mAP@0.5 | depth RMSE (m) | per-scene constant depth RMSE (m) '
          '| depth AbsRel | test s/scene |')
    print('  | --- | --- | --- | --- | --- | --- |')
    m = metrics
    print(f'  | {m["mAP_0.25"]:.4f} | {m["mAP_0.50"]:.4f} | {m["depth_rmse"]:.3f} '
          f'| {m["depth_rmse_scene_constant"]:.3f} | {m["depth_absrel"]:.3f} '
          f'| {timing["test_s"] / len(val):.2f} |')
    print('  (a short CPU schedule, far from converged: docs/results.md has the converged '
          'figures)')
    model, ds = build(TINY, ckpt, data)
    paths = visualize_scene(model, ds, scene0, a.out, score_thr=a.score_thr)
    print('[demo] prediction pictures: ' + ', '.join(paths))
    print(f'[demo] done in {time.time() - t0:.0f}s')
    return 0


TINY = osp.join(ROOT, 'configs/mvsdet/mvsdet_tiny_synthrooms.py')
# the released checkpoints: name, config, file in checkpoints/
RELEASES = (('MVSDet-tiny', TINY, 'mvsdet_tiny_synthrooms.pth'),
            ('ImVoxelNet-tiny', osp.join(ROOT, 'configs/imvoxelnet/imvoxelnet_tiny_synthrooms.py'),
             'imvoxelnet_tiny_synthrooms.pth'),
            ('NeRF-Det-tiny', osp.join(ROOT, 'configs/nerfdet/nerfdet_tiny_synthrooms.py'),
             'nerfdet_tiny_synthrooms.pth'))


def build(config, checkpoint, data):
    """The detector of ``config`` with ``checkpoint``'s weights, and its test dataset read from
    ``data`` (the demo's val split)."""
    from mvsdet.apis import build_test_dataset, init_detector
    model = init_detector(config, checkpoint,
                          cfg_options={'test_dataloader.dataset.data_root': data})
    return model, build_test_dataset(model.cfg)


def test_checkpoint(config, checkpoint, data, work_dir):
    """mmengine's Runner.test of ``checkpoint`` on the val split in ``data`` -> its metrics."""
    from mmengine.config import Config
    from mmengine.runner import Runner
    cfg = Config.fromfile(config)
    for loader in ('train_dataloader', 'val_dataloader', 'test_dataloader'):
        cfg[loader].dataset.data_root = data
    cfg.load_from = checkpoint
    cfg.work_dir = work_dir
    return Runner.from_cfg(cfg).test()


def train_and_test(data, work_dir, epochs):
    """Train the tiny config on ``data`` with mmengine's Runner, then test it."""
    from mmengine.config import Config
    from mmengine.runner import Runner
    cfg = Config.fromfile(TINY)
    for loader in ('train_dataloader', 'val_dataloader', 'test_dataloader'):
        cfg[loader].dataset.data_root = data
    cfg.train_cfg = dict(type='EpochBasedTrainLoop', max_epochs=epochs, val_interval=epochs + 1)
    cfg.param_scheduler = [dict(type='MultiStepLR', begin=0, end=epochs, by_epoch=True,
                                milestones=[max(1, epochs - 1)], gamma=0.1)]
    cfg.default_hooks.checkpoint = dict(type='CheckpointHook', interval=epochs, max_keep_ckpts=1)
    cfg.default_hooks.logger = dict(type='LoggerHook', interval=20)
    cfg.work_dir = work_dir
    runner = Runner.from_cfg(cfg)
    t = time.time()
    runner.train()
    train_s = time.time() - t
    iters = runner.iter
    t = time.time()
    metrics = runner.test()
    test_s = time.time() - t
    return metrics, dict(train_s=train_s, test_s=test_s, iters=iters), \
        osp.join(work_dir, f'epoch_{epochs}.pth')


if __name__ == '__main__':
    sys.exit(main())
