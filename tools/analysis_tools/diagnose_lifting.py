"""Does a lifting put its weight where the surfaces are? Measures, on val scenes, how well the
per-voxel weight of a detector's back-projector separates surface voxels from empty space.

    python tools/analysis_tools/diagnose_lifting.py CONFIG CKPT [--data-root data/synthrooms_v2] [--scenes 5]
                                     [--ann-file synthrooms_infos_val.pkl]
                                     [--surface-tol 0.2] [--free-margin 0.3]
                                     [--cfg-options KEY=VALUE ...]

The weight a lifting gives a voxel that some view sees:
  PSSW (MVSDet)    the surface score s: the mean, over the views whose proposal accepts the voxel,
                   of that proposal's renormalised score (0 where none accepts it); the lifting
                   run on all-ones features returns exactly that;
  naive (ImVoxelNet)   1 on every seen voxel (the same all-ones pass);
  NeRF-Det         the opacity 1 - exp(-sigma * voxel_extent) of its density MLP.
Voxels are classed by the GT depth maps at the images' resolution, over the views that see the
voxel (inside the image, in front of the camera, GT depth > 0):
  surface   |z - GT depth| < --surface-tol in at least one such view;
  free      in front of the GT surface by more than --free-margin in every such view;
  behind    every other seen voxel (hidden behind a surface in some view).
Per scene and pooled: the voxel counts, each class's mean weight, and the AUC (the probability
that a random surface voxel outweighs a random free / behind voxel, ties counting half: 0.5 is no
separation, 1 is perfect). The last line is a JSON object.
"""
import argparse
import json
import os.path as osp
import sys

import torch
from mmengine.config import DictAction

ROOT = osp.dirname(osp.dirname(osp.dirname(osp.abspath(__file__))))


def auc(pos: torch.Tensor, neg: torch.Tensor):
    """pos (A,), neg (B,) scores -> P(pos > neg) + P(pos == neg) / 2 over all A x B pairs (the
    Mann-Whitney statistic, exactly, by sorting), or None if either is empty."""
    if pos.numel() == 0 or neg.numel() == 0:
        return None
    neg = neg.sort().values.double()
    pos = pos.double()
    below = torch.searchsorted(neg, pos, right=False)
    not_above = torch.searchsorted(neg, pos, right=True)
    # counts in float64: 0.5 * an integer tensor would be float32
    wins = below.double() + 0.5 * (not_above - below).double()
    return float(wins.sum() / (pos.numel() * neg.numel()))


def classify_voxels(points: torch.Tensor, projection: torch.Tensor, gt_depth: torch.Tensor,
                    surface_tol: float, free_margin: float):
    """points (P, 3) world, projection (N, 3, 4) to the GT maps' pixels, gt_depth (N, H, W) (0 =
    no depth) -> surface, free, behind (P,) bool, disjoint; a voxel no view sees with a GT depth
    is in none of them."""
    from mvsdet import geometry
    H, W = gt_depth.shape[-2:]
    pix, z, valid = geometry.nearest_pixels(points, projection, H, W)  # (N, P)
    g = gt_depth.flatten(1).gather(1, pix)
    ok = valid & (g > 0)
    seen = ok.any(0)
    surface = (ok & ((z - g).abs() < surface_tol)).any(0)
    free = seen & ~surface & ((~ok) | (z < g - free_margin)).all(0)
    behind = seen & ~surface & ~free
    return surface, free, behind


def voxel_weights(model, imgs, K, cam2world, origin):
    """One scene through the detector's 2D and depth stages -> the lifting's weight per voxel
    (P,) (see the module docstring) and its valid mask (P,) (seen by at least one view)."""
    from mvsdet import geometry
    if getattr(model, 'proposals_from_gt_depth', False):
        raise ValueError('diagnose_lifting: the config places at GT depth '
                         '(proposals_from_gt_depth); this tool measures learned liftings')
    feats, K_feat, depth_out = model.extract_depth(imgs, K, cam2world)
    bp = model.backprojector
    topk_depth, topk_score = bp.select_proposals(depth_out)
    projection = geometry.projection_matrices(K_feat, cam2world)
    points = geometry.voxel_centers(origin.to(feats.dtype), model.n_voxels, model.voxel_size)
    if hasattr(bp, 'point_stats'):  # NeRF-Det: the density depends on the features themselves
        mean, var, count = bp.point_stats(feats, projection, points.reshape(3, -1).T,
                                          **model.lifting_images(imgs, K, cam2world))
        return bp.opacity(mean, var) * (count > 0), count > 0
    ones = feats.new_ones(feats.shape[0], 1, *feats.shape[-2:])
    vol, _ = bp(ones, topk_depth, topk_score, projection, points)
    _, _, seen = geometry.nearest_pixels(points.reshape(3, -1).T, projection, *feats.shape[-2:])
    return vol.reshape(-1), seen.any(0)


def summarise(weight, surface, free, behind) -> dict:
    """(P,) weight and class masks -> counts, mean weights, AUCs."""
    out = {}
    for name, m in (('surface', surface), ('free', free), ('behind', behind)):
        out[f'n_{name}'] = int(m.sum())
        out[f'mean_{name}'] = float(weight[m].mean()) if m.any() else None
    out['auc_surface_vs_free'] = auc(weight[surface], weight[free])
    out['auc_surface_vs_behind'] = auc(weight[surface], weight[behind])
    return out


def _line(r: dict) -> str:
    f = lambda v: '-' if v is None else f'{v:.3f}'  # noqa: E731
    return (f"surface / free / behind voxels {r['n_surface']} / {r['n_free']} / {r['n_behind']}, "
            f"mean weight {f(r['mean_surface'])} / {f(r['mean_free'])} / {f(r['mean_behind'])}, "
            f"AUC surface > free {f(r['auc_surface_vs_free'])}, > behind "
            f"{f(r['auc_surface_vs_behind'])}")


def measure(config, checkpoint, data_root, ann_file, scenes=5, surface_tol=0.2, free_margin=0.3,
            cfg_options=None, log=print):
    """The first ``scenes`` scenes of ``ann_file`` in ``data_root`` through ``checkpoint`` (a run
    of ``config`` with ``cfg_options``) -> (pooled, per-scene rows), the ``summarise`` dicts; each
    scene's line goes to ``log``."""
    from mmdet3d.registry import DATASETS, MODELS
    from mmengine.config import Config
    from mmengine.dataset import pseudo_collate
    from mmengine.registry import init_default_scope

    from mvsdet import geometry
    from mvsdet.engine.checkpoints import load_checked
    init_default_scope('mmdet3d')
    cfg = Config.fromfile(config)
    if cfg_options:
        cfg.merge_from_dict(cfg_options)
    cfg.model.backbone.pretrained = False  # every weight comes from the checkpoint
    model = MODELS.build(cfg.model)
    load_checked(model, checkpoint, 'CKPT')
    model.eval()
    ds_cfg = cfg.test_dataloader.dataset
    ds_cfg.update(data_root=data_root, ann_file=ann_file)
    ds = DATASETS.build(ds_cfg)
    pooled = dict(weight=[], surface=[], free=[], behind=[])
    rows = []
    for i in range(min(scenes, len(ds))):
        batch = model.data_preprocessor(pseudo_collate([ds[i]]), False)
        x, sample = batch['inputs'], batch['data_samples'][0]
        if 'depths' not in x:
            raise KeyError(f'diagnose_lifting: {config}: the test pipeline loads no depth maps '
                           '(LoadMultiViewImages(load_depth=True))')
        imgs, K, c2w = x['imgs'][0], x['cam2img'][0], x['cam2world'][0]
        origin = torch.as_tensor(sample.metainfo['origin'], dtype=imgs.dtype)
        with torch.no_grad():
            weight, seen = voxel_weights(model, imgs, K, c2w, origin)
        pts = geometry.voxel_centers(origin, model.n_voxels, model.voxel_size).reshape(3, -1).T
        classes = classify_voxels(pts, geometry.projection_matrices(K, c2w), x['depths'][0],
                                  surface_tol, free_margin)
        # only voxels the lifting itself sees (its feature map can clip a border pixel)
        surface, free, behind = (m & seen for m in classes)
        row = dict(scene=sample.metainfo.get('scene_id', i),
                   **summarise(weight, surface, free, behind))
        rows.append(row)
        for k, v in zip(pooled, (weight, surface, free, behind)):
            pooled[k].append(v)
        log(f"{row['scene']}: {_line(row)}")
    return summarise(*(torch.cat(v) for v in pooled.values())), rows


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument('config')
    p.add_argument('checkpoint')
    p.add_argument('--data-root', default=osp.join(ROOT, 'data/synthrooms_v2'))
    p.add_argument('--ann-file', default='synthrooms_infos_val.pkl')
    p.add_argument('--scenes', type=int, default=5)
    p.add_argument('--surface-tol', type=float, default=0.2,
                   help='metres from the GT depth that count as the surface')
    p.add_argument('--free-margin', type=float, default=0.3,
                   help='metres in front of the GT surface, in every view, that count as free')
    p.add_argument('--cfg-options', nargs='+', action=DictAction, metavar='KEY=VALUE',
                   help='config overrides the checkpoint was trained with, as tools/train.py '
                   'takes them')
    a = p.parse_args(argv)
    if not (a.surface_tol > 0 and a.free_margin >= a.surface_tol):
        p.error(f'need --surface-tol > 0 and --free-margin >= --surface-tol, got '
                f'{a.surface_tol} and {a.free_margin}')
    if a.scenes < 1:
        p.error(f'--scenes must be >= 1, got {a.scenes}')
    total, rows = measure(a.config, a.checkpoint, a.data_root, a.ann_file, a.scenes,
                          a.surface_tol, a.free_margin, a.cfg_options,
                          log=lambda line: print(line, flush=True))
    print(f'pooled over {len(rows)} scenes: {_line(total)}')
    # the path alone does not say which weights: a release can be replaced under its name
    from mvsdet.engine.provenance import file_sha256, git_revision
    command = ' '.join(['python', 'tools/analysis_tools/diagnose_lifting.py']
                       + (sys.argv[1:] if argv is None else list(argv)))
    print(json.dumps(dict(command=command, git_rev=git_revision(), config=a.config,
                          checkpoint=a.checkpoint,
                          checkpoint_sha256=file_sha256(a.checkpoint), ann_file=a.ann_file,
                          cfg_options=a.cfg_options or {}, surface_tol=a.surface_tol,
                          free_margin=a.free_margin, pooled=total, scenes=rows)))


if __name__ == '__main__':
    main()
