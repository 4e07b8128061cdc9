"""Why does MVSNeck's depth learn so little? Measures, on val scenes, what limits plane sweeping.

    python tools/analysis_tools/diagnose_depth.py CONFIG [CKPT] [--data-root data/synthrooms_v2] [--scenes 10]
                                   [--match-size HxW] [--neighbors S | --neighbor-ranks R1,R2]
                                   [--depth-bins 1,2,3,4,5]

Per scene (views as the config's test pipeline picks them, depth at the feature map's size):
  covisible      share of pixels whose GT surface point is seen by at least one of the 2 nearest
                 views (inside the image, not occluded: its depth there agrees with that view's GT
                 depth within 5 %) -- the most any matching cost can explain;
  rgb_within1    share of pixels whose raw-RGB cost, exactly as the regulariser receives it
                 (MVSNeck.variance_cost on the same warps, 3 colour channels, with the
                 config's or --cost-samples' rule for samples outside a source), has its minimum
                 within one plane of the GT plane;
  rgb_within1_seen   the same with the (plane, pixel) pairs no source sees excluded;
  const_within1  the best constant plane's share (one plane for all pixels of the scene);
  net_within1    the network's probability volume (argmax), if CKPT given (else untrained);
  net_rmse / const_rmse   expected-depth RMSE of the network vs the best constant depth (the GT
                 mean of the scene), and rgb_rmse for the raw cost's argmin plane;
  net_mode_rmse / net_topk_rmse   the RMSE of the network's most probable plane (its depth with
                 offset) and of its top-k proposals' mean (scores renormalised over the k):
                 how much of net_rmse is the spread of the distribution rather than its ranking.
--match-size / --neighbors / --neighbor-ranks change only the raw-RGB rows (rgb_*, rgb_const_*:
matching on another map size, with more neighbours or with farther ones, against the best constant
at that size).
Where the network's depth error lies, pooled over the scenes' valid pixels, by GT depth in the
bins that ``--depth-bins`` edges make (below the first and from the last edge on are bins too):
each bin's share of the pixels and of the squared error, its mean GT and mean predicted depth,
and its RMSE (``depth_bins`` in the JSON). Per bin also:
  - the network's and the raw-RGB cost's within-one-plane shares (the latter with unseen planes
    excluded, and only without --match-size / --neighbors / --neighbor-ranks, at the same
    pixels): a bin's error reads as "matching cannot resolve it" or "the network does not use
    the match";
  - the mean and RMSE of the most probable plane and of the top-k mean (net_mode_rmse /
    net_topk_rmse per bin): a bias reads as a wrong ranking or as the spread of the
    distribution pulling its expectation;
  - the pixels split at the pooled median of their image texture (the mean RGB gradient
    magnitude over the pixel's footprint at full resolution, ``texture_at_pixels``): the bin's
    low-texture share and its RMSE on the low- and the high-texture half.
The raw-RGB matching gets its own breakdown at its map size and neighbours (``rgb_depth_bins``:
its argmin plane's RMSE, as rgb_rmse, and rgb_within1 / rgb_within1_seen per GT bin), so
--match-size / --neighbors / --neighbor-ranks show which depths a finer map, more views or wider
baselines would resolve.
Prints one table row per scene, the means and the bins; the last line is a JSON object.
"""
import argparse
import json
import os.path as osp
import sys

import torch

ROOT = osp.dirname(osp.dirname(osp.dirname(osp.abspath(__file__))))


def error_by_depth_bin(pred: torch.Tensor, gt: torch.Tensor, edges, means=None) -> list:
    """pred, gt (P,) depths of valid pixels, edges ascending (E,) -> E + 1 dicts, one per GT bin
    [0, e_0), [e_0, e_1), ..., [e_{E-1}, inf) (lo, hi; hi None for the last): pixel share,
    share of the squared error, mean GT, mean prediction, RMSE (the last three None for an
    empty bin). ``means``: optional {name: (P,) tensor}; each bin also gets the mean of each
    over its pixels under that name (None for an empty bin)."""
    e = torch.as_tensor(list(edges), dtype=torch.float64)
    pred, gt = pred.double().flatten(), gt.double().flatten()
    sq = (pred - gt) ** 2
    which = torch.bucketize(gt, e, right=True)  # bin b holds e[b-1] <= gt < e[b]
    n = torch.bincount(which, minlength=len(e) + 1).double()
    means = {k: v.double().flatten() for k, v in (means or {}).items()}
    for k, v in means.items():
        if v.shape != gt.shape:
            raise ValueError(f'error_by_depth_bin: means[{k!r}] has {v.numel()} values, expected '
                             f'one per pixel ({gt.numel()})')
    sums = [torch.zeros(len(e) + 1, dtype=torch.float64).index_add_(0, which, v)
            for v in (sq, gt, pred, *means.values())]
    total_n, total_sq = max(gt.numel(), 1), float(sq.sum())
    bounds = [0.0] + e.tolist() + [None]
    out = []
    for b in range(len(e) + 1):
        k = float(n[b])
        out.append(dict(lo=bounds[b], hi=bounds[b + 1], pixel_share=k / total_n,
                        error_share=float(sums[0][b]) / total_sq if total_sq else 0.0,
                        mean_gt=float(sums[1][b]) / k if k else None,
                        mean_pred=float(sums[2][b]) / k if k else None,
                        rmse=(float(sums[0][b]) / k) ** 0.5 if k else None))
        out[-1].update({name: float(sums[3 + j][b]) / k if k else None
                        for j, name in enumerate(means)})
    return out


def _bin_label(b: dict) -> str:
    return f'[{b["lo"]:g}, ' + ('inf)' if b['hi'] is None else f'{b["hi"]:g})')


def texture_at_pixels(imgs: torch.Tensor, size) -> torch.Tensor:
    """imgs (N, C, H, W), size (h, w) with H, W multiples of h, w -> (N, h, w): the mean image
    gradient magnitude (of the channel mean; forward differences, the last row / column
    repeating the one before, so a linear ramp has the same gradient everywhere) over each
    output pixel's (H / h) x (W / w) footprint. Taken at full resolution because the learned
    features see texture finer than their own grid."""
    import torch.nn.functional as F
    g = imgs.float().mean(1)  # (N, H, W)
    gx, gy = g[..., :, 1:] - g[..., :, :-1], g[..., 1:, :] - g[..., :-1, :]
    gx = torch.cat([gx, gx[..., :, -1:]], -1)
    gy = torch.cat([gy, gy[..., -1:, :]], -2)
    mag = (gx.square() + gy.square()).sqrt()
    H, W = mag.shape[-2:]
    if H % size[0] or W % size[1]:
        raise ValueError(f'texture_at_pixels: image {H}x{W} is not a multiple of the map '
                         f'{size[0]}x{size[1]}')
    return F.avg_pool2d(mag[:, None], (H // size[0], W // size[1]))[:, 0]


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument('config')
    p.add_argument('checkpoint', nargs='?')
    p.add_argument('--data-root', default=osp.join(ROOT, 'data/synthrooms_v2'))
    p.add_argument('--ann-file', default='synthrooms_infos_val.pkl')
    p.add_argument('--scenes', type=int, default=10)
    p.add_argument('--match-size', default=None,
                   help='HxW of the raw-RGB matching (default: the feature map size)')
    p.add_argument('--neighbors', type=int, default=None,
                   help='source views of the raw-RGB matching (default: the neck\'s)')
    p.add_argument('--neighbor-ranks', default=None, metavar='R1,R2,...',
                   help='the raw-RGB matching\'s sources by rank in camera-centre distance (0 = '
                   'the nearest; default: the --neighbors nearest): wider baselines')
    p.add_argument('--cost-samples', choices=['seen', 'all'], default=None,
                   help="which samples the raw-RGB cost counts (MVSNeck's cost_samples; default: "
                   "the config's)")
    p.add_argument('--depth-bins', default='1,2,3,4,5', metavar='E1,E2,...',
                   help='ascending GT-depth bin edges (m) of the network\'s error breakdown')
    a = p.parse_args(argv)
    try:
        edges = [float(v) for v in a.depth_bins.split(',')]
        assert edges and all(x < y for x, y in zip(edges, edges[1:]))
    except (ValueError, AssertionError):
        p.error(f'--depth-bins expects ascending edges in metres, e.g. 1,2,3,4,5, got '
                f'{a.depth_bins!r}')
    if a.neighbors is not None and a.neighbors < 1:
        p.error(f'--neighbors must be >= 1, got {a.neighbors}')
    ranks = None
    if a.neighbor_ranks is not None:
        try:
            ranks = [int(v) for v in a.neighbor_ranks.split(',')]
            assert ranks and min(ranks) >= 0 and len(set(ranks)) == len(ranks)
        except (ValueError, AssertionError):
            p.error('--neighbor-ranks expects distinct ranks >= 0, e.g. 2,3, got '
                    f'{a.neighbor_ranks!r}')
        if a.neighbors is not None:
            p.error('--neighbor-ranks and --neighbors: give one of them')
    try:
        match_size = None if a.match_size is None else tuple(
            int(v) for v in a.match_size.lower().split('x'))
        assert match_size is None or (len(match_size) == 2 and min(match_size) >= 4)
    except (ValueError, AssertionError):
        p.error(f'--match-size expects HxW, e.g. 60x80, got {a.match_size!r}')
    import torch.nn.functional as F
    from mmdet3d.registry import DATASETS, MODELS
    from mmengine.config import Config
    from mmengine.dataset import pseudo_collate
    from mmengine.registry import init_default_scope

    from mvsdet import geometry
    from mvsdet.engine.checkpoints import load_checked
    from mvsdet.models.mvs_neck import MVSNeck
    init_default_scope('mmdet3d')
    torch.manual_seed(0)  # the untrained network is then the same in every run
    cfg = Config.fromfile(a.config)
    if a.checkpoint:  # every weight comes from the checkpoint
        cfg.model.backbone.pretrained = False
    model = MODELS.build(cfg.model)
    if a.checkpoint:
        # a release has no render head (training only; this tool never renders)
        load_checked(model, a.checkpoint, 'CKPT')
    else:  # the untrained network, as training starts from it
        model.init_weights()
    model.eval()
    ds_cfg = cfg.test_dataloader.dataset
    ds_cfg.update(data_root=a.data_root, ann_file=a.ann_file)
    ds = DATASETS.build(ds_cfg)
    neck = model.depth_neck
    rgb_neck = MVSNeck(in_channels=3, match_channels=3, num_planes=neck.num_planes,
                       depth_range=neck.depth_range,
                       num_neighbors=len(ranks) if ranks else a.neighbors or neck.num_neighbors,
                       cost_samples=a.cost_samples or neck.cost_samples)
    other_sources = bool(match_size or a.neighbors or ranks)  # the raw-RGB rows differ
    planes = neck.planes
    rows, net_pred, net_gt = [], [], []
    # (P,) per scene, pooled at the end: at the network's pixels, and raw RGB's at its own size
    per_pixel = dict(net_within1=[], tex=[], mode=[], topk=[])
    rgb_pixels = dict(pred=[], gt=[], ok=[], ok_seen=[])
    for i in range(min(a.scenes, len(ds))):
        batch = model.data_preprocessor(pseudo_collate([ds[i]]), False)
        x = batch['inputs']
        imgs, K, c2w = x['imgs'][0], x['cam2img'][0], x['cam2world'][0]
        N, _, H, W = imgs.shape
        with torch.no_grad():
            feats, Kf, out = model.extract_depth(imgs, K, c2w)
            h, w = feats.shape[-2:]
            gt = geometry.depth_at_pixels(x['depths'][0], (h, w))
            valid = gt > 0
            # co-visibility of the GT surface in the 2 nearest views
            nb = geometry.nearest_views(c2w, neck.num_neighbors)
            pts = geometry.depth_to_points(gt, Kf, c2w)  # (N, h, w, 3)
            proj = geometry.projection_matrices(Kf, c2w)
            seen = torch.zeros_like(valid)
            for s in range(nb.shape[1]):
                j = nb[:, s]
                uv, d = zip(*[geometry.project_points(pts[v].reshape(-1, 3), proj[j[v]][None])
                              for v in range(N)])
                uv, d = torch.cat(uv), torch.cat(d)  # (N, P, 2), (N, P)
                col, row = uv[..., 0].round(), uv[..., 1].round()
                inside = (d > 0) & (col >= 0) & (col <= w - 1) & (row >= 0) & (row <= h - 1)
                idx = (row.clamp(0, h - 1) * w + col.clamp(0, w - 1)).long()
                there = gt[j].reshape(N, -1).gather(1, idx)
                ok = inside & (there > 0) & ((there - d).abs() <= 0.05 * d)
                seen |= ok.reshape(N, h, w)
            gt_plane = (gt[:, None] - planes.view(1, -1, 1, 1)).abs().argmin(1)
            hm, wm = match_size or (h, w)
            Km = geometry.scale_intrinsics(K, wm / W, hm / H)
            gt_m = geometry.depth_at_pixels(x['depths'][0], (hm, wm))
            valid_m = gt_m > 0
            gt_plane_m = (gt_m[:, None] - planes.view(1, -1, 1, 1)).abs().argmin(1)
            if ranks:
                if max(ranks) >= N - 1:
                    raise SystemExit(f'diagnose_depth: --neighbor-ranks {a.neighbor_ranks}: '
                                     f'scene {i} has {N} views, so ranks 0..{N - 2}')
                nb_m = geometry.nearest_views(c2w, max(ranks) + 1)[:, ranks]
            else:
                nb_m = geometry.nearest_views(c2w, rgb_neck.num_neighbors)
            small = F.interpolate(imgs, size=(hm, wm), mode='area')
            cost, vis = rgb_neck.variance_cost(small, Km, c2w, torch.arange(N), nb_m)
            score = cost.mean(1)  # (N, M, hm, wm): what the regulariser receives
            seen_only = torch.where(vis[:, 0] > 0, score, torch.full_like(score, float('inf')))

            def near(plane, ref=gt_plane, mask=valid):  # (P,) 1 where within one plane of GT
                return ((plane - ref).abs() <= 1)[mask].float()

            def within1(plane, ref=gt_plane, mask=valid):
                return float(near(plane, ref, mask).mean())
            dv, dv_m = gt[valid], gt_m[valid_m]
            net_plane = out['prob'].argmax(1)
            rgb_plane, rgb_plane_seen = score.argmin(1), seen_only.argmin(1)
            net_ok = near(net_plane)
            rgb_ok, rgb_ok_seen = (near(rgb_plane, gt_plane_m, valid_m),
                                   near(rgb_plane_seen, gt_plane_m, valid_m))
            rgb_depth = planes[rgb_plane][valid_m]
            # the distribution's other summaries: its most probable plane (with that plane's
            # offset) and the mean of its top-k proposals renormalised over the k
            mode_depth = out['plane_depth'].gather(1, net_plane[:, None])[:, 0]
            w_k = out['topk_score'] / out['topk_score'].sum(1, keepdim=True)
            topk_depth = (w_k * out['topk_depth']).sum(1)
            net_pred.append(out['depth'][valid])
            net_gt.append(dv)
            per_pixel['mode'].append(mode_depth[valid])
            per_pixel['topk'].append(topk_depth[valid])
            per_pixel['net_within1'].append(net_ok)
            per_pixel['tex'].append(texture_at_pixels(imgs, (h, w))[valid])
            for k, v in dict(pred=rgb_depth, gt=dv_m, ok=rgb_ok, ok_seen=rgb_ok_seen).items():
                rgb_pixels[k].append(v)
            row = dict(scene=ds[i]['data_samples'].metainfo['scene_id'],
                       covisible=float(seen[valid].float().mean()),
                       rgb_within1=float(rgb_ok.mean()),
                       rgb_within1_seen=float(rgb_ok_seen.mean()),
                       const_within1=max(within1(torch.full_like(gt_plane, m))
                                         for m in range(len(planes))),
                       net_within1=float(net_ok.mean()),
                       rgb_rmse=float((rgb_depth - dv_m).square().mean().sqrt()),
                       net_rmse=float((out['depth'][valid] - dv).square().mean().sqrt()),
                       net_mode_rmse=float((mode_depth[valid] - dv).square().mean().sqrt()),
                       net_topk_rmse=float((topk_depth[valid] - dv).square().mean().sqrt()),
                       const_rmse=float((dv - dv.mean()).square().mean().sqrt()))
            if other_sources:  # the constant at the matching's own pixels
                row.update(rgb_const_within1=max(
                    within1(torch.full_like(gt_plane_m, m), gt_plane_m, valid_m)
                    for m in range(len(planes))),
                    rgb_const_rmse=float((dv_m - dv_m.mean()).square().mean().sqrt()))
        rows.append(row)
        print(' '.join(f'{k}={v:.3f}' if isinstance(v, float) else f'{k}={v}'
                       for k, v in row.items()), flush=True)
    keys = [k for k in rows[0] if k != 'scene']
    mean = {k: sum(r[k] for r in rows) / len(rows) for k in keys}
    print('mean: ' + ' '.join(f'{k}={v:.3f}' for k, v in mean.items()))
    pred, gt = torch.cat(net_pred), torch.cat(net_gt)
    pooled = {k: torch.cat(v) for k, v in per_pixel.items()}
    rgb_pooled = {k: torch.cat(v) for k, v in rgb_pixels.items()}
    threshold = float(pooled['tex'].median())
    low = pooled['tex'] < threshold
    means = dict(net_within1=pooled['net_within1'], low_texture=low)
    if not other_sources:  # raw RGB at the network's own pixels
        means['rgb_within1_seen'] = rgb_pooled['ok_seen']
    bins = error_by_depth_bin(pred, gt, edges, means)
    for half, sel in (('low', low), ('high', ~low)):
        for b, sub in zip(bins, error_by_depth_bin(pred[sel], gt[sel], edges)):
            b[f'rmse_{half}_texture'] = sub['rmse']
    for name in ('mode', 'topk'):  # the same pixels, another summary of the distribution
        for b, sub in zip(bins, error_by_depth_bin(pooled[name], gt, edges)):
            b.update({f'rmse_{name}': sub['rmse'], f'mean_{name}': sub['mean_pred']})
    print('network depth error by GT depth (m), all scenes\' valid pixels pooled '
          f'(low texture: below the median gradient {threshold:.4f}):')
    for b in bins:
        stats = (f'mean GT {b["mean_gt"]:.2f}, mean predicted {b["mean_pred"]:.2f}, '
                 f'RMSE {b["rmse"]:.3f}' if b['rmse'] is not None else 'no pixels')
        if b['rmse'] is not None:
            stats += (f' (most probable plane: mean {b["mean_mode"]:.2f}, RMSE '
                      f'{b["rmse_mode"]:.3f}; top-k mean: {b["mean_topk"]:.2f}, '
                      f'{b["rmse_topk"]:.3f})')
            stats += f'; within one plane: network {b["net_within1"]:.3f}'
            if 'rgb_within1_seen' in b:
                stats += f', raw RGB (seen planes) {b["rgb_within1_seen"]:.3f}'
            stats += f'; low texture {b["low_texture"]:.3f}, RMSE low / high ' + ' / '.join(
                '-' if b[k] is None else f'{b[k]:.3f}'
                for k in ('rmse_low_texture', 'rmse_high_texture'))
        print(f'  {_bin_label(b)}: pixels {b["pixel_share"]:.3f}, squared error '
              f'{b["error_share"]:.3f}, {stats}')
    rgb_bins = error_by_depth_bin(rgb_pooled['pred'], rgb_pooled['gt'], edges,
                                  dict(rgb_within1=rgb_pooled['ok'],
                                       rgb_within1_seen=rgb_pooled['ok_seen']))
    sources = (f'neighbours of ranks {a.neighbor_ranks}' if ranks
               else f'{rgb_neck.num_neighbors} neighbours')
    print(f'raw-RGB matching ({hm}x{wm}, {sources}; unseen planes '
          'excluded) by GT depth: ' + ', '.join(
              f'{_bin_label(b)} within one plane {b["rgb_within1_seen"]:.3f}, argmin RMSE '
              f'{b["rmse"]:.3f}' for b in rgb_bins if b['rmse'] is not None))
    from mvsdet.engine.provenance import git_revision
    command = ' '.join(['python', 'tools/analysis_tools/diagnose_depth.py']
                       + (sys.argv[1:] if argv is None else list(argv)))
    print(json.dumps(dict(command=command, git_rev=git_revision(), config=a.config,
                          checkpoint=a.checkpoint, cost_samples=rgb_neck.cost_samples,
                          mean=mean, rows=rows, depth_bins=bins, texture_threshold=threshold,
                          rgb_depth_bins=rgb_bins)))
    return 0


if __name__ == '__main__':
    sys.exit(main())
