"""The prepared GPU check (run by tools/misc/gpu_check.sh): every figure we want from a lent CUDA machine,
in one run of a few minutes, written as one JSON file. On a CPU-only machine it runs the same
steps at small sizes and skips the CUDA-only parts with the reason, so CI exercises it.

    python tools/misc/gpu_check.py --out DIR [--quick]

Steps (each ``ok``, ``skipped`` with a reason, or ``failed`` with the error):
  env          torch / CUDA / GPU / gsplat / mmcv-ops facts;
  lifting      tools/analysis_tools/benchmark_lifting.py at the paper's sizes (CUDA) or --quick (CPU);
  train_step   one paper-scale MVSDet training iteration (ResNet-50 + FPN, 40 views of 240 x 320,
               Gaussian branch rendering 2 targets of 120 x 160) per rasterizer backend (torch,
               gsplat), with time and peak memory, and the two backends' losses and gradients
               compared; the same iteration with ``channels_last_3d=True`` against the default
               layout;
  rasterizer   the same Gaussians through both backends: image and gradient differences;
  amp          the training iteration under autocast (bf16; fp16 on CUDA) against float32: the
               whole forward under autocast (what an AMP optimizer wrapper does), and the
               model's own ``autocast='bfloat16'`` (the convolution stacks only).
Exit status 1 if a step failed.
"""
import argparse
import json
import os
import os.path as osp
import platform
import subprocess
import sys
import time
import traceback

import torch

ROOT = osp.dirname(osp.dirname(osp.dirname(osp.abspath(__file__))))


def _step(results, name, fn):
    t = time.time()
    print(f'[gpu_check] {name} ...', flush=True)
    try:
        out = fn()
        out = out if isinstance(out, dict) else {}
        out.setdefault('status', 'ok')
    except Exception as e:  # noqa: BLE001  (a failed step must not hide the others)
        out = dict(status='failed', error=f'{type(e).__name__}: {e}',
                   traceback=traceback.format_exc()[-3000:])
    out['seconds'] = round(time.time() - t, 2)
    results['steps'][name] = out
    print(f'[gpu_check] {name}: {out["status"]}' + (f' ({out.get("reason") or out.get("error")})'
                                                    if out['status'] != 'ok' else ''),
          flush=True)


def _gsplat():
    try:
        import gsplat
        return getattr(gsplat, '__version__', 'unknown')
    except Exception:  # noqa: BLE001
        return None


def env_facts(device):
    facts = dict(python=platform.python_version(), torch=torch.__version__,
                 cuda_available=torch.cuda.is_available(), gsplat=_gsplat())
    if device.type == 'cuda':
        facts.update(gpu=torch.cuda.get_device_name(device), cuda=torch.version.cuda,
                     capability='.'.join(map(str, torch.cuda.get_device_capability(device))))
    try:
        import mmcv
        from mmcv.ops import box_iou_rotated  # noqa: F401
        facts['mmcv'] = mmcv.__version__
    except Exception as e:  # noqa: BLE001
        facts['mmcv'] = f'unavailable: {e}'
    return facts


def lifting(device, quick, out_dir):
    cmd = [sys.executable, osp.join(ROOT, 'tools/analysis_tools/benchmark_lifting.py'), '--device', str(device),
           '--out', osp.join(out_dir, f'lifting_{device.type}.json')] + (['--quick'] if quick
                                                                          else [])
    p = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT)
    if p.returncode != 0:
        raise RuntimeError(f'benchmark_lifting exit {p.returncode}: {p.stderr[-2000:]}')
    full = json.loads(p.stdout.strip().splitlines()[-1])
    return dict(summary=full['summary'], targets=full['targets'], quick=quick,
                log_tail=p.stdout[-1500:])


def _model_and_batch(device, quick, backend, **model_options):
    """The paper-scale MVSDet (quick: the tiny config on a coarse 20 x 20 x 8 grid of the same
    room, 4 views), with ``model_options`` set on its config (e.g. ``autocast='bfloat16'``), and
    a synthetic posed batch of one scene."""
    from mmdet3d.registry import MODELS
    from mmdet3d.structures import Det3DDataSample, DepthInstance3DBoxes
    from mmengine.config import Config
    from mmengine.structures import InstanceData

    from mvsdet import geometry
    from mvsdet.data_tools.synthrooms import camera_loop
    if quick:
        cfg = Config.fromfile(osp.join(ROOT, 'configs/mvsdet/mvsdet_tiny_synthrooms.py'))
        cfg.model.backbone.pretrained = False
        # a CPU without native bf16 emulates it tens of times slower than float32: the amp
        # step's 3D convolutions would take minutes on the full grid
        cfg.model.n_voxels, cfg.model.voxel_size = [20, 20, 8], [0.32, 0.32, 0.4]
        N, (H, W), (Ht, Wt) = 4, (120, 160), (60, 80)
    else:
        cfg = Config.fromfile(osp.join(ROOT, 'configs/mvsdet/mvsdet_r50_scannet.py'))
        cfg.model.backbone.init_cfg = None  # no weights offline; the cost does not depend on them
        N, (H, W), (Ht, Wt) = 40, (240, 320), (120, 160)
    cfg.model.render_head.backend = backend
    cfg.model.update(model_options)
    torch.manual_seed(0)
    model = MODELS.build(cfg.model)
    model.init_weights()
    model.to(device).train()
    K, c2w, _ = camera_loop(N + 2, seed=0, image_hw=(H, W))
    src, tgt = [i for i in range(N + 2) if i not in (N // 3, 2 * N // 3)], [N // 3, 2 * N // 3]
    g = torch.Generator().manual_seed(0)
    inputs = dict(imgs=torch.randn(1, N, 3, H, W, generator=g), cam2img=K[src][None],
                  cam2world=c2w[src][None], target_imgs=torch.rand(1, 2, 3, Ht, Wt, generator=g),
                  target_cam2img=geometry.scale_intrinsics(K[tgt], Wt / W, Ht / H)[None],
                  target_cam2world=c2w[tgt][None])
    inputs = {k: v.to(device) for k, v in inputs.items()}
    boxes = torch.tensor([[0.5, 0.3, 0.5, 1.0, 0.8, 1.0], [-1.0, 0.8, 0.4, 0.6, 0.6, 0.8],
                          [0.2, -1.2, 0.9, 1.6, 0.5, 1.8]])
    gt = InstanceData(bboxes_3d=DepthInstance3DBoxes(boxes, box_dim=6, with_yaw=False,
                                                     origin=(0.5, 0.5, 0.5)).to(device),
                      labels_3d=torch.tensor([3, 4, 10], device=device))
    sample = Det3DDataSample(metainfo=dict(origin=[0., 0., 1.6], scene_id='gpu_check'))
    sample.gt_instances_3d = gt
    return model, inputs, [sample]


def _train_iteration(device, quick, backend, amp=None, **model_options):
    from mvsdet.engine.profiling import PeakMemory
    model, inputs, samples = _model_and_batch(device, quick, backend, **model_options)
    with PeakMemory(device) as mem:
        t = time.perf_counter()
        with torch.autocast(device.type, dtype=amp or torch.bfloat16, enabled=amp is not None):
            losses = model(inputs, samples, mode='loss')
        total = sum(v for k, v in losses.items() if k.startswith('loss'))
        total.backward()
        if device.type == 'cuda':
            torch.cuda.synchronize()
        sec = time.perf_counter() - t
    grads = {n: p.grad.detach().float().cpu() for n, p in model.named_parameters()
             if p.grad is not None}
    return dict(seconds=sec, peak_gb=mem.cuda_gib if mem.cuda_gib is not None else mem.gib,
                losses={k: float(v.detach()) for k, v in losses.items()}), grads


def _against(got, got_g, ref, ref_g):
    """One iteration's figures beside the reference's: ``got`` with each loss's relative
    difference (``loss_rel``) and the per-group gradient agreement (``grads``)."""
    from mvsdet.models.precision import compare_gradients
    return dict(got, loss_rel={k: abs(got['losses'][k] - v) / max(abs(v), 1e-12)
                               for k, v in ref['losses'].items()},
                grads=compare_gradients(got_g, ref_g))


def train_step(device, quick):
    from mvsdet.models.precision import compare_gradients
    out = {}
    ref, ref_g = _train_iteration(device, quick, 'torch')
    out['torch'] = ref
    # the voxel volume channels-last into the 3D neck and head: its time against the default
    # layout's, and the same losses and gradients up to float rounding
    out['channels_last_3d'] = _against(
        *_train_iteration(device, quick, 'torch', channels_last_3d=True), ref, ref_g)
    if device.type != 'cuda':
        out['gsplat'] = dict(status='skipped', reason='gsplat needs CUDA')
        return out
    if _gsplat() is None:
        out['gsplat'] = dict(status='skipped', reason='gsplat is not installed')
        return out
    gs, gs_g = _train_iteration(device, quick, 'gsplat')
    out['gsplat'] = gs
    out['compare'] = dict(
        loss_render_rel=abs(gs['losses']['loss_render'] - ref['losses']['loss_render'])
        / max(abs(ref['losses']['loss_render']), 1e-12),
        grads=compare_gradients(gs_g, ref_g, ('render_head', 'depth_neck')))
    return out


def rasterizer(device):
    if device.type != 'cuda':
        return dict(status='skipped', reason='gsplat needs CUDA')
    if _gsplat() is None:
        return dict(status='skipped', reason='gsplat is not installed')
    from mvsdet.models.render import rasterize_gaussians
    torch.manual_seed(0)
    n = 100
    K = torch.tensor([[140., 0, 79.5], [0, 140., 59.5], [0, 0, 1]], device=device)
    v, u = torch.meshgrid(torch.linspace(0, 119, n), torch.linspace(0, 159, n), indexing='ij')
    z = 2 + 2 * torch.rand(n, n)
    means = torch.stack([(u - 79.5) / 140 * z, (v - 59.5) / 140 * z, z], -1).reshape(-1, 3)
    G = means.shape[0]
    leaves = [means, torch.randn(G, 4), 0.01 + 0.02 * torch.rand(G, 3), 0.2 + 0.7 * torch.rand(G),
              torch.rand(G, 3)]
    res = {}
    for backend in ('torch', 'gsplat'):
        ts = [t.clone().to(device).requires_grad_(True) for t in leaves]
        img, _, _ = rasterize_gaussians(*ts, torch.eye(4, device=device), K, 160, 120,
                                        backend=backend, max_per_tile=100000)
        (img * torch.linspace(0, 1, 3, device=device)).sum().backward()
        res[backend] = (img.detach().cpu(), [t.grad.detach().cpu() for t in ts])
    (a, ga), (b, gb) = res['torch'], res['gsplat']
    names = ['means', 'quats', 'scales', 'opacities', 'colors']
    return dict(gaussians=G, image_max_abs_diff=float((a - b).abs().max()),
                image_mean_abs_diff=float((a - b).abs().mean()),
                grad_rel_l2={nm: float((x - y).norm() / y.norm().clamp(min=1e-30))
                             for nm, x, y in zip(names, ga, gb)})


def amp(device, quick):
    """Autocast against float32 on the same batch and weights: losses, and gradient agreement per
    module (cosine, relative L2) -- what mixed precision does to this model's training signal."""
    ref, ref_g = _train_iteration(device, quick, 'torch')
    out = dict(fp32=ref)
    runs = [(dtype, dict(amp=getattr(torch, dtype))) for dtype in (
        ('bfloat16', 'float16') if device.type == 'cuda' else ('bfloat16',))]
    runs.append(('model_autocast_bfloat16', dict(autocast='bfloat16')))
    for name, kw in runs:
        out[name] = _against(*_train_iteration(device, quick, 'torch', **kw), ref, ref_g)
    return out


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument('--out', required=True, help='folder for gpu_check.json (and lifting JSON)')
    p.add_argument('--device', default='cuda' if torch.cuda.is_available() else 'cpu')
    p.add_argument('--quick', action='store_true',
                   help='small sizes (the default on a machine without CUDA)')
    a = p.parse_args(argv)
    device = torch.device(a.device)
    quick = a.quick or device.type != 'cuda'
    os.makedirs(a.out, exist_ok=True)
    import mvsdet  # noqa: F401
    from mmengine.registry import init_default_scope
    init_default_scope('mmdet3d')
    results = dict(device=str(device), quick=quick, steps={}, started=time.strftime('%F %T'))
    _step(results, 'env', lambda: env_facts(device))
    _step(results, 'lifting', lambda: lifting(device, quick, a.out))
    _step(results, 'train_step', lambda: train_step(device, quick))
    _step(results, 'rasterizer', lambda: rasterizer(device))
    _step(results, 'amp', lambda: amp(device, quick))
    from mvsdet.io import atomic_write_bytes
    path = osp.join(a.out, 'gpu_check.json')
    atomic_write_bytes(path, json.dumps(results, indent=1).encode())
    failed = [k for k, v in results['steps'].items() if v['status'] == 'failed']
    print(f'[gpu_check] wrote {path}; ' + (f'FAILED: {failed}' if failed else 'no step failed'))
    return 1 if failed else 0


if __name__ == '__main__':
    sys.exit(main())
