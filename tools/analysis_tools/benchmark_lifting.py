"""Feature lifting at the paper's scale: time and peak memory, side by side in one process.

    python tools/analysis_tools/benchmark_lifting.py [--device cpu|cuda] [--out results/lifting_cpu.json]
    python tools/analysis_tools/benchmark_lifting.py --quick        # small sizes: a smoke test, not a result

Sizes (paper): N = 40 training views and N = 100 test views, C = 256 stride-4 features of 60 x 80
(240 x 320 inputs), M = 12 planes, k = 3, 40 x 40 x 16 voxels of 0.16 x 0.16 x 0.2 m. Cameras are
a handheld loop in a SynthRooms room (realistic overlap), features random. Measured:

  (a) naive back-projection (ImVoxelNet): the reference every ratio is taken to;
  (b) MVSNeck + PSSWBackprojector: the back-projector alone and with the neck, test (no grad) and
      train (forward + backward);
  (c) NeRF-Det's lifting (mean / variance prior + density MLP);
  (d) the original MVSDet algorithm written for comparison: one dense (C, voxels) volume per view,
      held for all N views, Python loops over views and proposals;
  (d') with ``--original-src FILE`` (the original repository's projects/NeRF-Det/nerfdet/mvsdet.py,
      not shipped here): the original's own ``backproject_Weigh`` and its caller's mean over views,
      run on the same inputs, so (d)'s cost can be told apart from the original code's;
  (e) the whole paper-scale test forward (ResNet-50 + FPN, 100 views of 240 x 320, backbone in view
      chunks) of MVSDet, NeRF-Det and ImVoxelNet, per scene, each in a fresh subprocess.

Memory is the peak resident set of this process during each block minus the resident set before
it (kernel high-water mark, reset per block; see mvsdet.engine.profiling); on CUDA,
torch.cuda.max_memory_allocated. The last line of the output is one JSON object with every figure.
"""
import argparse
import json
import math
import os
import os.path as osp
import sys

import numpy as np
import torch

ROOT = osp.dirname(osp.dirname(osp.dirname(osp.abspath(__file__))))
GIB = 2 ** 30


def dense_original(feats, topk_depth, topk_score, projection, points, delta=0.2):
    """The original MVSDet back-projection, for comparison only: per view a dense (C, P) volume of
    nearest-pixel features and a (P,) weight, stacked over all N views, loops over views and
    proposals. Same result as PSSWBackprojector. -> volume (C, X, Y, Z), valid (1, X, Y, Z)."""
    from mvsdet.geometry import nearest_pixels
    N, C, h, w = feats.shape
    X, Y, Z = points.shape[1:]
    pts = points.reshape(3, -1).T
    score = topk_score / topk_score.sum(1, keepdim=True).clamp(min=1e-12)
    vols, weights, masks = [], [], []
    for i in range(N):
        pix, d, valid = nearest_pixels(pts, projection[i:i + 1], h, w)
        pix, d, valid = pix[0], d[0], valid[0]
        vol = feats[i].flatten(1)[:, pix]  # (C, P)
        best = torch.full_like(d, float('inf'))
        wgt = torch.zeros_like(d)
        for j in range(topk_depth.shape[1]):
            dist = (d - topk_depth[i, j].flatten()[pix]).abs()
            take = dist < best
            best = torch.where(take, dist, best)
            wgt = torch.where(take, score[i, j].flatten()[pix], wgt)
        g = valid & (best <= delta)
        vols.append(vol)
        weights.append(wgt * g)
        masks.append(g)
    vols, weights, masks = torch.stack(vols), torch.stack(weights), torch.stack(masks)
    count = masks.sum(0)
    volume = torch.einsum('ncp,np->cp', vols, weights) / count.clamp(min=1)
    return volume.reshape(C, X, Y, Z), (count > 0).reshape(1, X, Y, Z)


ORIGINAL_FN = 'backproject_Weigh'


def load_original(path: str, name: str = ORIGINAL_FN):
    """The original repository's lifting function, compiled from its source file alone: only the
    function's own text is executed (with torch, F and numpy in scope), so the original's other
    imports (torch_scatter, gs_src, ...) need not be installed."""
    import ast
    if not osp.isfile(path):
        raise FileNotFoundError(f'--original-src {path}: no such file (expected the original '
                                'MVSDet repository\'s projects/NeRF-Det/nerfdet/mvsdet.py)')
    with open(path) as f:
        src = f.read()
    fns = [n for n in ast.parse(src, path).body if isinstance(n, ast.FunctionDef)
           and n.name == name]
    if not fns:
        raise ValueError(f'--original-src {path}: defines no top-level function {name!r}')
    scope = dict(torch=torch, F=torch.nn.functional, np=np)
    exec(compile(ast.Module(body=fns, type_ignores=[]), path, 'exec'), scope)  # noqa: S102
    return scope[name]


def original_code(fn, feats, topk_depth, topk_score, projection, points, voxel_size):
    """Calls the original's ``backproject_Weigh`` as its detector does (proposals as
    (N, h*w, 1, k), then the volume summed over views and divided by the valid count).
    feats (N, C, h, w); topk_depth, topk_score (N, k, h, w); projection (N, 3, 4); points
    (3, X, Y, Z) -> volume (C, X, Y, Z), valid (1, X, Y, Z)."""
    as_rays = lambda t: t.flatten(2).transpose(1, 2).unsqueeze(2)  # noqa: E731
    volume, valid, _, _ = fn(feats, points, projection[:, :3], as_rays(topk_depth),
                             list(voxel_size), as_rays(topk_score))
    volume, valid = volume.sum(0), valid.sum(0)
    mean = volume / (valid + 1e-8)
    mean[:, valid[0] == 0] = 0
    return mean, valid > 0


def _row(name, sec, mem, ref=None):
    extra = mem.cuda_extra_gib if mem.cuda_extra_gib is not None else mem.extra_gib
    r = dict(seconds=sec, extra_gb=extra, peak_gb=mem.cuda_gib if mem.cuda_gib is not None
             else mem.gib)
    if ref is not None:
        r.update(time_ratio=sec / ref['seconds'], mem_ratio=extra / max(ref['extra_gb'], 1e-9))
    ratio = '' if ref is None else (f'   x{r["time_ratio"]:.2f} time, x{r["mem_ratio"]:.2f} '
                                    'memory vs (a)')
    print(f'  {name:<44s} {sec:8.3f} s  +{extra:6.3f} GB{ratio}', flush=True)
    return r


def lifting(a, device):
    """(a)-(d) at N = train and test views. -> dict of figures."""
    from mvsdet import geometry
    from mvsdet.data_tools.synthrooms import camera_loop
    from mvsdet.engine.profiling import timed
    from mvsdet.models.backprojectors import (NaiveBackprojector, NeRFDetBackprojector,
                                              PSSWBackprojector)
    from mvsdet.models.mvs_neck import MVSNeck
    h, w = a.feat
    C = a.channels
    points_args = (a.n_voxels, (0.16, 0.16, 0.2))
    naive = NaiveBackprojector(view_chunk=a.view_chunk).to(device)
    pssw = PSSWBackprojector(topk=a.topk, delta=0.2, view_chunk=a.view_chunk).to(device)
    neck = MVSNeck(in_channels=C, match_channels=32, num_planes=a.planes, depth_range=(0.2, 5.0),
                   topk=a.topk, view_chunk=a.view_chunk).to(device)
    nerf = NeRFDetBackprojector(in_channels=C, hidden=64, view_chunk=a.view_chunk).to(device)
    out = {}
    original = load_original(a.original_src) if a.original_src else None
    runs = ((a.test_views, 'test'), (a.train_views, 'train'), (a.train_views, 'test'))
    for N, mode in runs[:1] if a.only_original else runs:
        torch.manual_seed(0)
        K, c2w, origin = camera_loop(N, image_hw=(4 * h, 4 * w))
        K = geometry.scale_intrinsics(K, w / (4 * w), h / (4 * h)).to(device)
        c2w, origin = c2w.to(device), origin.to(device)
        feats = torch.randn(N, C, h, w, device=device)
        proj = geometry.projection_matrices(K, c2w)
        pts = geometry.voxel_centers(origin, *points_args)
        with torch.no_grad():
            d = neck.eval()(feats, K, c2w)
        depth, score = pssw.select_proposals(d)
        key = f'{mode}_{N}'
        how = 'no grad' if mode == 'test' else 'forward + backward'
        print(f'[lifting] N = {N} views, {mode} ({how}), C = {C}, {h}x{w}, {a.planes} planes, '
              f'k = {a.topk}, '
              f'{"x".join(map(str, a.n_voxels))} voxels, {device}', flush=True)
        if mode == 'test':
            with torch.no_grad():
                run = lambda fn: timed(fn, a.repeats, warmup=1, device=device)  # noqa: E731
                s, m, ref_out = run(lambda: naive(feats, None, None, proj, pts))
                ref = out[f'{key}_naive'] = _row('(a) naive (ImVoxelNet)', s, m)
                if a.only_original:
                    originals(out, key, run, ref, original, feats, depth, score, proj, pts,
                              points_args[1])
                    continue
                s, m, ours = run(lambda: pssw(feats, depth, score, proj, pts))
                out[f'{key}_pssw'] = _row('(b) PSSWBackprojector', s, m, ref)
                s, m, _ = run(lambda: neck(feats, K, c2w))
                out[f'{key}_mvsneck'] = _row('(b) MVSNeck', s, m, ref)
                s, m, _ = run(lambda: pssw(feats, *pssw.select_proposals(neck(feats, K, c2w)),
                                           proj, pts))
                out[f'{key}_mvsneck_pssw'] = _row('(b) MVSNeck + PSSWBackprojector', s, m, ref)
                s, m, _ = run(lambda: nerf(feats, None, None, proj, pts))
                out[f'{key}_nerfdet'] = _row('(c) NeRF-Det lifting', s, m, ref)
                if not a.skip_original:
                    originals(out, key, run, ref, original, feats, depth, score, proj, pts,
                              points_args[1], ours=ours)
            continue
        feats.requires_grad_(True)
        neck.train()

        def train_step(lift, with_neck=False):
            def fn():
                dd, ss = (pssw.select_proposals(neck(feats, K, c2w)) if with_neck
                          else (depth, score))
                vol, _ = lift(feats, dd, ss, proj, pts)
                vol.square().mean().backward()
                feats.grad = None
                neck.zero_grad(set_to_none=True)
                nerf.zero_grad(set_to_none=True)
            return fn
        run = lambda fn: timed(fn, a.repeats, warmup=1, device=device)  # noqa: E731
        s, m, _ = run(train_step(naive))
        ref = out[f'{key}_naive'] = _row('(a) naive (ImVoxelNet)', s, m)
        s, m, _ = run(train_step(pssw))
        out[f'{key}_pssw'] = _row('(b) PSSWBackprojector', s, m, ref)
        s, m, _ = run(train_step(pssw, with_neck=True))
        out[f'{key}_mvsneck_pssw'] = _row('(b) MVSNeck + PSSWBackprojector', s, m, ref)
        neck.with_cp = True
        s, m, _ = run(train_step(pssw, with_neck=True))
        neck.with_cp = False
        out[f'{key}_mvsneck_pssw_cp'] = _row('(b) ... with checkpointed regulariser', s, m, ref)
        s, m, _ = run(train_step(nerf))
        out[f'{key}_nerfdet'] = _row('(c) NeRF-Det lifting', s, m, ref)
    return out


def originals(out, key, run, ref, original, feats, depth, score, proj, pts, voxel_size,
              ours=None):
    """(d), checked against PSSW's volume ``ours`` when given, and (d') when ``original`` (the
    original's function) is given: rows into ``out`` under ``key``."""
    s, m, orig = run(lambda: dense_original(feats, depth, score, proj, pts))
    out[f'{key}_original'] = _row('(d) original dense per-view volume', s, m, ref)
    if ours is not None:
        err = (orig[0] - ours[0]).abs().max().item()
        out[f'{key}_original_max_abs_diff'] = err
        print(f'  (d) and (b) volumes agree to {err:.2e}', flush=True)
    if original is not None:
        s, m, code = run(lambda: original_code(original, feats, depth, score, proj, pts,
                                               voxel_size))
        out[f'{key}_original_code'] = _row("(d') the original's own code", s, m, ref)
        out[f'{key}_original_code_agreement'] = _agreement(code, orig)


def _agreement(code, ours):
    """How far (d') is from (d): the original keeps, per voxel, the largest score of the
    proposals within the window, (d) the nearest proposal's score, so they differ where two
    proposals of a pixel both lie within +-delta of a voxel."""
    (vc, mc), (vo, mo) = code, ours
    same = (vc - vo).abs().amax(0) <= 1e-5 * vo.abs().amax().clamp(min=1)
    r = dict(valid_agree=float((mc == mo).float().mean()),
             voxels_equal=float(same.float().mean()))
    print(f"  (d') vs (d): valid masks agree on {100 * r['valid_agree']:.2f} % of the voxels, "
          f"features equal on {100 * r['voxels_equal']:.2f} %", flush=True)
    return r


MODELS_E = (('mvsdet', 'configs/mvsdet/mvsdet_r50_scannet.py'),
            ('nerfdet', 'configs/nerfdet/nerfdet_r50_scannet.py'),
            ('imvoxelnet', 'configs/imvoxelnet/imvoxelnet_r50_scannet.py'))


def whole_model(a, device):
    """(e) each model in a fresh subprocess: a process that already ran (a)-(d) or another model
    keeps allocator state (fragmented arenas, kernel caches) that moves a later peak by tenths of
    a GB, enough to reorder models whose peaks are close. ``--quick`` (a smoke test of the path,
    whose figures are no result) runs them in this process instead, sparing three starts of the
    stack."""
    import subprocess
    out = {}
    for name, _ in MODELS_E:
        if a.quick:
            out[name] = _whole_model_one(a, device, name)
        else:
            cmd = [sys.executable, osp.abspath(__file__), '--device', str(device), '--model-one',
                   name, '--test-views', str(a.test_views), '--feat', *map(str, a.feat)]
            p = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT)
            if p.returncode != 0:
                raise RuntimeError(f'(e) {name} failed: {p.stderr[-2000:]}')
            out[name] = json.loads(p.stdout.strip().splitlines()[-1])
        r = out[name]
        print(f'  (e) {name:<12s} {a.test_views} views {4 * a.feat[0]}x{4 * a.feat[1]}: '
              f'{r["seconds_per_scene"]:7.2f} s/scene, peak {r["peak_gb"]:.2f} GB '
              f'(+{r["extra_gb"]:.2f} GB over the loaded model)', flush=True)
    return out


def _whole_model_one(a, device, name):
    """One model of (e) in this process -> its figures."""
    from mmdet3d.registry import MODELS
    from mmdet3d.structures import Det3DDataSample
    from mmengine.config import Config

    from mvsdet.data_tools.synthrooms import camera_loop
    from mvsdet.engine.profiling import timed
    out = {}
    H, W = 4 * a.feat[0], 4 * a.feat[1]
    for _, path in [m for m in MODELS_E if m[0] == name]:
        cfg = Config.fromfile(osp.join(ROOT, path))
        cfg.model.backbone.init_cfg = None  # weights do not change the cost; none are offline
        if a.quick:
            cfg.model.backbone.depth = 18
            cfg.model.neck.in_channels = [64, 128, 256, 512]
        model = MODELS.build(cfg.model).to(device).eval()
        torch.manual_seed(0)
        K, c2w, origin = camera_loop(a.test_views, image_hw=(H, W))
        imgs = torch.randn(1, a.test_views, 3, H, W, device=device)
        inputs = dict(imgs=imgs, cam2img=K[None].to(device), cam2world=c2w[None].to(device))
        sample = Det3DDataSample(metainfo=dict(origin=origin.tolist()))
        with torch.no_grad():
            s, m, _ = timed(lambda md=model, x=inputs: md.predict(x, [sample]), repeats=1,
                            device=device)
        extra = m.cuda_extra_gib if m.cuda_extra_gib is not None else m.extra_gib
        out = dict(seconds_per_scene=s, extra_gb=extra, peak_gb=m.cuda_gib or m.gib,
                   backbone_view_chunk=model.backbone_view_chunk)
    return out


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument('--device', default='cuda' if torch.cuda.is_available() else 'cpu')
    p.add_argument('--train-views', type=int, default=40)
    p.add_argument('--test-views', type=int, default=100)
    p.add_argument('--channels', type=int, default=256)
    p.add_argument('--feat', type=int, nargs=2, default=(60, 80), metavar=('H', 'W'))
    p.add_argument('--planes', type=int, default=12)
    p.add_argument('--topk', type=int, default=3)
    p.add_argument('--n-voxels', type=int, nargs=3, default=(40, 40, 16))
    p.add_argument('--view-chunk', type=int, default=8)
    p.add_argument('--repeats', type=int, default=3)
    p.add_argument('--skip-model', action='store_true', help='skip (e), the whole-model forward')
    p.add_argument('--skip-original', action='store_true', help='skip (d)')
    p.add_argument('--only-model', action='store_true', help='only (e) (no summary of (a)-(d))')
    p.add_argument('--original-src', help="the original repository's "
                   'projects/NeRF-Det/nerfdet/mvsdet.py: adds (d\'), its own lifting code')
    p.add_argument('--only-original', action='store_true',
                   help="only (a), (d) and (d') at the test views (needs --original-src)")
    p.add_argument('--model-one', help=argparse.SUPPRESS)  # child process of (e)
    p.add_argument('--quick', action='store_true', help='small sizes (CI smoke test)')
    p.add_argument('--out', help='also write the JSON here')
    a = p.parse_args(argv)
    if a.only_original and not a.original_src:
        p.error('--only-original needs --original-src')
    if a.quick:
        a.train_views, a.test_views, a.channels, a.feat = 6, 10, 16, (15, 20)
        a.n_voxels, a.repeats = (10, 10, 4), 1
    import mvsdet  # noqa: F401
    from mmengine.registry import init_default_scope
    init_default_scope('mmdet3d')
    device = torch.device(a.device)
    res = dict(device=str(device), torch_threads=torch.get_num_threads(), sizes=dict(
        train_views=a.train_views, test_views=a.test_views, channels=a.channels,
        feat=list(a.feat), planes=a.planes, topk=a.topk, n_voxels=list(a.n_voxels),
        view_chunk=a.view_chunk), quick=a.quick)
    if device.type == 'cuda':
        res['gpu'] = torch.cuda.get_device_name(device)
    if a.model_one:
        print(json.dumps(_whole_model_one(a, device, a.model_one)))
        return 0
    if a.only_model:
        res['model'] = whole_model(a, device)
        m = res['model']
        res['targets'] = dict(model_100views_within_8_gb=m['mvsdet']['peak_gb'] <= 8,
                              model_not_above_nerfdet=m['mvsdet']['peak_gb']
                              <= m['nerfdet']['peak_gb'])
        res['command'] = 'python tools/analysis_tools/benchmark_lifting.py ' + ' '.join(
            argv if argv is not None else sys.argv[1:])
        if a.out:
            from mvsdet.io import atomic_write_bytes
            atomic_write_bytes(a.out, json.dumps(res, indent=1).encode())
        print(json.dumps(res))
        return 0
    res['lifting'] = lifting(a, device)
    if a.only_original:
        from mvsdet.engine.provenance import git_revision
        res.update(git_rev=git_revision(), command='python tools/analysis_tools/benchmark_lifting.py ' + ' '.join(
            argv if argv is not None else sys.argv[1:]))
        if a.out:
            from mvsdet.io import atomic_write_bytes
            os.makedirs(osp.dirname(osp.abspath(a.out)), exist_ok=True)
            atomic_write_bytes(a.out, json.dumps(res, indent=1).encode())
        print(json.dumps(res))
        return 0
    if not a.skip_model:
        print(f'[lifting] (e) whole test forward, {a.test_views} views', flush=True)
        res['model'] = whole_model(a, device)
    L, T = res['lifting'], f'test_{a.test_views}'
    summary = dict(
        pssw_over_naive_time=L[f'{T}_pssw']['time_ratio'],
        pssw_over_naive_mem=L[f'{T}_pssw']['mem_ratio'],
        pssw_100views_extra_gb=L[f'{T}_pssw']['extra_gb'],
        pssw_40views_extra_gb=L[f'test_{a.train_views}_pssw']['extra_gb'],
        pssw_100views_seconds=L[f'{T}_pssw']['seconds'],
        mvsneck_pssw_over_naive_time=L[f'{T}_mvsneck_pssw']['time_ratio'],
        mvsneck_100views_peak_gb=L[f'{T}_mvsneck']['peak_gb'],
        mvsneck_100views_extra_gb=L[f'{T}_mvsneck']['extra_gb'],
        nerfdet_lifting_100views_extra_gb=L[f'{T}_nerfdet']['extra_gb'],
        train_40views_mvsneck_pssw_extra_gb=L[f'train_{a.train_views}_mvsneck_pssw']['extra_gb'],
        train_40views_mvsneck_pssw_seconds=L[f'train_{a.train_views}_mvsneck_pssw']['seconds'])
    if not a.skip_original:
        summary.update(original_100views_seconds=L[f'{T}_original']['seconds'],
                       original_100views_extra_gb=L[f'{T}_original']['extra_gb'])
        if f'{T}_original_code' in L:
            summary.update(original_code_100views_seconds=L[f'{T}_original_code']['seconds'],
                           original_code_100views_extra_gb=L[f'{T}_original_code']['extra_gb'])
    if 'model' in res:
        summary.update(model_100views_peak_gb=res['model']['mvsdet']['peak_gb'],
                       model_100views_seconds=res['model']['mvsdet']['seconds_per_scene'],
                       nerfdet_model_100views_peak_gb=res['model']['nerfdet']['peak_gb'],
                       imvoxelnet_model_100views_peak_gb=res['model']['imvoxelnet']['peak_gb'])
    # the lifting's targets, evaluated on the measured figures (only meaningful at paper sizes)
    targets = dict(
        pssw_time_within_1_5x_naive=summary['pssw_over_naive_time'] <= 1.5,
        pssw_mem_within_1_5x_naive=summary['pssw_over_naive_mem'] <= 1.5,
        pssw_100views_within_0_5_gb=summary['pssw_100views_extra_gb'] <= 0.5,
        mvsneck_100views_within_8_gb=summary['mvsneck_100views_peak_gb'] <= 8)
    if 'model' in res:
        targets.update(model_100views_within_8_gb=summary['model_100views_peak_gb'] <= 8,
                       model_not_above_nerfdet=summary['model_100views_peak_gb']
                       <= summary['nerfdet_model_100views_peak_gb'])
    from mvsdet.engine.provenance import git_revision
    res.update(summary=summary, targets=targets, git_rev=git_revision(),
               command='python tools/analysis_tools/benchmark_lifting.py '
               + ' '.join(argv if argv is not None else sys.argv[1:]))
    print('[lifting] targets: ' + ', '.join(f'{k} {"met" if v else "MISSED"}'
                                            for k, v in targets.items()))
    line = json.dumps(dict(res, **summary), allow_nan=False,
                      default=lambda v: None if isinstance(v, float) and math.isnan(v) else v)
    if a.out:
        from mvsdet.io import atomic_write_bytes
        os.makedirs(osp.dirname(osp.abspath(a.out)), exist_ok=True)
        atomic_write_bytes(a.out, json.dumps(json.loads(line), indent=1).encode())
    print(line)
    return 0


if __name__ == '__main__':
    sys.exit(main())
