"""Where one training iteration spends its time: data loading, forward (per top-level module),
backward and the optimizer step, on fixed batches of the train split; and, with ``--variant``,
how several settings of the same config compare, measured side by side in one process.

    python tools/analysis_tools/profile_train_iter.py [CONFIG] [--data-root data/synthrooms_v2]
        [--batches 5] [--repeats 2] [--threads 2] [--ops N] [--ceiling] [--work-dir DIR]
        [--cfg-options k=v ...] [--variant NAME [k=v ...]] ... [--record FILE --name NAME]

The first batch warms up and is not timed; torch's FLOP counter counts its multiply-accumulates
(forward and backward: those of convolutions and matrix products), which, over the timed
iterations' time, gives the rate the step reaches (compare ``--ceiling``). The other batches are
run ``--repeats`` times (the weights move: it is a training step). The render head's loss is
called through ``loss``, not ``forward``, so it is part of "forward rest". Prints a table per
variant and, last, one JSON line. Time it on a quiet machine: another process on the cores
changes every figure.

``--variant NAME k=v ...`` (repeatable) adds a setting: the config with ``--cfg-options`` and
then the variant's own options. Each variant builds its own model from the same seed and its
own optimizer; every batch is run by all variants in turn, in an order reversed at every other
batch, so that a machine that slows down over the run slows all of them alike. ``speedup`` is
the first variant's time per iteration over each one's. ``--record FILE --name NAME`` (exactly
two variants: before, after) merges ``NAME_s_per_iter_before``, ``NAME_s_per_iter_after``,
``NAME_speedup`` and ``NAME`` (the command, revision, options and every per-module figure) into
the JSON file FILE, written atomically.

``--ops N`` also records the timed iterations with ``torch.profiler`` and lists the N operators
(by name and input shapes, forward and backward alike) with the most self CPU time per
iteration: which convolution, which sampling, which copy. The profiler's own overhead makes the
phase times a few per cent higher than without it.

``--ceiling`` first measures what dense arithmetic reaches on this machine with the same
threads, in float32 and under bfloat16 autocast (``ceiling``): a 2048 x 2048 matrix product,
and one 3x3x3 convolution of the 3D neck's shape (32 channels over the 40x40x16 voxel grid,
forward and forward + backward), in multiply-accumulates per second. Set beside the step's
convolution time, it says whether a faster kernel could still help or only a smaller model.
"""
import argparse
import json
import os.path as osp
import shlex
import sys
import time
from collections import defaultdict

from mmengine.config import DictAction

ROOT = osp.dirname(osp.dirname(osp.dirname(osp.abspath(__file__))))


def ceiling_cases(n: int = 2048, grid=(40, 40, 16)):
    """-> [(name, run, macs)]: ``run()`` does the work once, ``macs`` its multiply-accumulates
    (one per weight use: GEMM n^3; a convolution outputs x C_in x kernel volume; forward +
    backward 3x the forward: the input and the weight gradient each cost one forward). Each case
    comes in float32 and under CPU bfloat16 autocast (the model's ``autocast='bfloat16'``). The
    defaults are the 3D neck's sizes; the tests pass smaller ones."""
    import torch
    g = torch.Generator().manual_seed(0)
    a, b = torch.randn(n, n, generator=g), torch.randn(n, n, generator=g)
    conv = torch.nn.Conv3d(32, 32, 3, padding=1)
    x = torch.randn(1, 32, *grid, generator=g)  # (B, C, X, Y, Z), the 3D neck's layout
    xg = x.clone().requires_grad_(True)
    conv_macs = grid[0] * grid[1] * grid[2] * 32 * 32 * 27
    shape = 'x'.join(map(str, grid))

    def under(dtype, fn):
        def run():
            with torch.autocast('cpu', dtype=dtype, enabled=dtype is not None):
                return fn()
        return run

    def fwd():
        with torch.no_grad():
            conv(x)

    def fwd_bwd():
        conv(xg).sum().backward()
    cases = []
    for tag, dtype in (('fp32', None), ('bf16', torch.bfloat16)):
        cases += [(f'gemm_{n}_{tag}', under(dtype, lambda: a @ b), n ** 3),
                  (f'conv3d_32ch_3x3x3_{shape}_forward_{tag}', under(dtype, fwd), conv_macs),
                  (f'conv3d_32ch_3x3x3_{shape}_forward_backward_{tag}', under(dtype, fwd_bwd),
                   3 * conv_macs)]
    return cases


def ceiling(repeats: int = 5, **sizes) -> dict:
    """The rate of each of ``ceiling_cases(**sizes)`` on the current threads: {name: dict(macs,
    s, gmac_per_s)}, s the median of ``repeats`` runs after 2 warm-ups; and ``bf16_native``.
    Without native bf16 kernels the bf16 cases are emulated (minutes at the default sizes): they
    run once, after one warm-up, at an eighth of the work (n / 2, the grid halved per axis; the
    names say the sizes)."""
    from mvsdet.models.precision import bf16_native
    native = bf16_native()
    cases = [c for c in ceiling_cases(**sizes) if native or c[0].endswith('_fp32')]
    if not native:
        n, grid = sizes.get('n', 2048), sizes.get('grid', (40, 40, 16))
        cases += [c for c in ceiling_cases(max(n // 2, 2), tuple(max(g // 2, 1) for g in grid))
                  if c[0].endswith('_bf16')]
    out = {}
    for name, run, macs in cases:
        slow = name.endswith('_bf16') and not native
        for _ in range(1 if slow else 2):
            run()
        ts = []
        for _ in range(1 if slow else repeats):
            t = time.perf_counter()
            run()
            ts.append(time.perf_counter() - t)
        s = sorted(ts)[len(ts) // 2]
        out[name] = dict(macs=macs, s=s, gmac_per_s=macs / s / 1e9)
    out['bf16_native'] = native
    return out


def _options(p, tokens, what):
    """'k=v' tokens -> a dict, parsed as --cfg-options are."""
    ns = argparse.Namespace(opts=None)
    bad = [t for t in tokens if '=' not in t]
    if bad:
        p.error(f'{what}: expected KEY=VALUE, got {bad[0]!r}')
    DictAction(option_strings=[], dest='opts')(p, ns, tokens)
    return ns.opts or {}


class _Variant:
    """One setting under test: its model, optimizer wrapper and accumulated times."""

    def __init__(self, name, options, cfg, work_dir):
        import torch
        from mmengine.runner import Runner
        self.name, self.options = name, options
        cfg = cfg.copy()
        cfg.merge_from_dict(options)
        cfg.work_dir = work_dir
        self.runner = Runner.from_cfg(cfg)
        self.model = self.runner.model
        torch.manual_seed(0)  # the same initial weights for every variant of one config
        self.model.init_weights()
        self.model.train()
        self.ow = self.runner.build_optim_wrapper(cfg.optim_wrapper)
        self.phase_s = defaultdict(float)
        self.module_s = defaultdict(float)
        for child_name, child in self.model.named_children():
            pre, post = self._timed(child_name)
            child.register_forward_pre_hook(pre)
            child.register_forward_hook(post)

    def _timed(self, name):
        def pre(m, args):
            m._t0 = time.perf_counter()

        def post(m, args, out):
            self.module_s[name] += time.perf_counter() - m._t0
        return pre, post

    def step(self, batch):
        t0 = time.perf_counter()
        data = self.model.data_preprocessor(batch, True)
        losses = self.model(**data, mode='loss')
        loss, _ = self.model.parse_losses(losses)
        t1 = time.perf_counter()
        self.ow.backward(loss)
        t2 = time.perf_counter()
        self.ow.step()
        self.ow.zero_grad()
        t3 = time.perf_counter()
        self.phase_s['forward'] += t1 - t0
        self.phase_s['backward'] += t2 - t1
        self.phase_s['step'] += t3 - t2

    def summary(self, n):
        phases = {k: v / n for k, v in self.phase_s.items()}
        modules = {k: v / n for k, v in sorted(self.module_s.items(), key=lambda kv: -kv[1])}
        modules['forward rest'] = phases['forward'] - sum(modules.values())
        total = sum(phases.values())
        return dict(options=self.options, total_s=total, gmac_per_iter=self.gmac,
                    gmac_per_s=self.gmac / total,
                    **{f'{k}_s': v for k, v in phases.items()}, forward_modules_s=modules)


def _cpu_model() -> str:
    """The CPU's model name and core count, as /proc/cpuinfo gives them ('' elsewhere)."""
    try:
        with open('/proc/cpuinfo') as f:
            names = [ln.split(':', 1)[1].strip() for ln in f if ln.startswith('model name')]
    except OSError:
        return ''
    return f'{names[0]} x {len(names)}' if names else ''


def _record(path, name, line):
    """Merge one config's before/after figures into the JSON file at ``path`` (atomically)."""
    from mvsdet.io import atomic_write_bytes
    before, after = (line['variants'][k] for k in line['variants'])
    data = {}
    if osp.exists(path):
        with open(path) as f:
            data = json.load(f)
    data.update({f'{name}_s_per_iter_before': before['total_s'],
                 f'{name}_s_per_iter_after': after['total_s'],
                 f'{name}_speedup': before['total_s'] / after['total_s'],
                 name: line})
    atomic_write_bytes(path, (json.dumps(data, indent=1) + '\n').encode())


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument('config', nargs='?', default='configs/mvsdet/mvsdet_tiny_synthrooms.py')
    p.add_argument('--data-root', default=osp.join(ROOT, 'data/synthrooms_v2'))
    p.add_argument('--batches', type=int, default=5, help='timed batches (after one warm-up)')
    p.add_argument('--repeats', type=int, default=2, help='passes over the timed batches')
    p.add_argument('--threads', type=int, default=2)
    p.add_argument('--ops', type=int, default=0, metavar='N',
                   help='list the N operators with the most self CPU time (torch.profiler)')
    p.add_argument('--ceiling', action='store_true',
                   help='first measure this machine\'s GEMM / 3D-convolution rates')
    p.add_argument('--work-dir', default=osp.join(ROOT, 'work_dirs', 'profile'))
    p.add_argument('--cfg-options', nargs='+', action=DictAction, metavar='KEY=VALUE')
    p.add_argument('--variant', nargs='+', action='append', metavar='NAME [KEY=VALUE',
                   help='a setting to compare: a name and its options (repeatable)')
    p.add_argument('--record', metavar='FILE', help='merge the before/after figures into FILE')
    p.add_argument('--name', help='the key prefix in --record\'s file (e.g. mvsdet_tiny)')
    a = p.parse_args(argv)
    if a.batches < 1 or a.repeats < 1 or a.threads < 1 or a.ops < 0:
        raise SystemExit('[profile] --batches, --repeats and --threads must be >= 1, --ops >= 0')
    variants = [(v[0], _options(p, v[1:], f'--variant {v[0]}')) for v in a.variant or []] \
        or [('default', {})]
    if len({v[0] for v in variants}) != len(variants):
        raise SystemExit('[profile] --variant names must differ')
    if a.record and (len(variants) != 2 or not a.name):
        raise SystemExit('[profile] --record needs --name and exactly two --variant (before, '
                         'after)')
    import mvsdet  # noqa: F401
    import torch
    from mmengine.config import Config
    torch.set_num_threads(a.threads)
    peak = ceiling() if a.ceiling else None  # before the model, on an idle process
    cfg = Config.fromfile(a.config if osp.isabs(a.config) else osp.join(ROOT, a.config))
    if a.cfg_options:
        cfg.merge_from_dict(a.cfg_options)
    for loader in ('train_dataloader', 'val_dataloader', 'test_dataloader'):
        cfg[loader].dataset.data_root = a.data_root
    ann = osp.join(a.data_root, cfg.train_dataloader.dataset.ann_file)
    if not osp.exists(ann):
        raise SystemExit(f'[profile] {ann}: no train split there (tools/create_data.py '
                         'synthrooms, or --data-root)')
    cfg.randomness = dict(seed=0)
    cfg.train_cfg = dict(type='IterBasedTrainLoop', max_iters=1, val_interval=2)
    cfg.param_scheduler = []
    runs = [_Variant(name, opts, cfg, osp.join(a.work_dir, name)) for name, opts in variants]
    it = iter(runs[0].runner.build_dataloader(cfg.train_dataloader))
    t = time.perf_counter()
    batches = [next(it) for _ in range(a.batches + 1)]
    data_s = (time.perf_counter() - t) / len(batches)

    order = batches[:1] + batches[1:] * a.repeats
    prof = None
    if a.ops:
        from torch.profiler import ProfilerActivity, profile
        prof = profile(activities=[ProfilerActivity.CPU], record_shapes=True)
    for k, batch in enumerate(order):
        if k == 1:  # the warm-up batch is not counted
            for r in runs:
                r.phase_s.clear()
                r.module_s.clear()
            if prof is not None:
                prof.start()
        for r in (runs if k % 2 == 0 else runs[::-1]):
            if k == 0:  # the warm-up step also counts the multiply-accumulates of a step
                from torch.utils.flop_counter import FlopCounterMode
                with FlopCounterMode(display=False) as counter:
                    r.step(batch)
                r.gmac = counter.get_total_flops() / 2e9
            else:
                r.step(batch)
    n = len(order) - 1
    ops = []
    if prof is not None:
        prof.stop()
        events = sorted(prof.key_averages(group_by_input_shape=True),
                        key=lambda e: -e.self_cpu_time_total)[:a.ops]
        ops = [dict(op=e.key, self_s=e.self_cpu_time_total / 1e6 / n / len(runs),
                    calls=e.count / n / len(runs), input_shapes=e.input_shapes) for e in events]
    summaries = {r.name: r.summary(n) for r in runs}
    print(f'[profile] {a.config}, {a.threads} threads, {n} timed iterations per variant')
    print(f'data loading (not in the total) {data_s:.3f} s/iter')
    base = summaries[runs[0].name]['total_s']
    for name, sm in summaries.items():
        if len(runs) > 1:
            print(f'-- {name} {sm["options"]}: {base / sm["total_s"]:.2f}x the first')
        for k in ('forward', 'backward', 'step'):
            print(f'{k:<10} {sm[k + "_s"]:.3f} s')
        print(f'{"total":<10} {sm["total_s"]:.3f} s/iter; {sm["gmac_per_iter"]:.1f} G '
              f'multiply-accumulates per iteration (torch\'s FLOP counter, the warm-up step), '
              f'{sm["gmac_per_s"]:.1f} G/s')
        print('forward by module: ' + ', '.join(f'{k} {v:.3f}'
                                                 for k, v in sm['forward_modules_s'].items()))
    if ops:
        print(f'top {len(ops)} operators by self CPU time per iteration (forward + backward'
              + (', the mean over the variants' if len(runs) > 1 else '') + '):')
        for o in ops:
            shapes = ', '.join(str(tuple(x)) for x in o['input_shapes'] if x)
            print(f'  {o["self_s"]:7.3f} s  {o["calls"]:6.1f} calls  {o["op"]:<32s} {shapes}')
    if peak:
        print('this machine, dense arithmetic (G multiply-accumulates/s): ' + ', '.join(
            f'{k} {v["gmac_per_s"]:.1f}' for k, v in peak.items() if k != 'bf16_native')
            + f'; native bf16 kernels: {peak["bf16_native"]}')
    extra = dict(**({'ops': ops} if a.ops else {}), **({'ceiling': peak} if peak else {}))
    if len(runs) == 1:
        sm = summaries[runs[0].name]
        sm.pop('options')
        line = dict(config=a.config, threads=a.threads, iters=n, data_s=data_s, **sm, **extra)
    else:
        line = dict(config=a.config, cfg_options=a.cfg_options or {}, threads=a.threads,
                    iters=n, data_s=data_s, variants=summaries,
                    speedup={k: base / v['total_s'] for k, v in summaries.items()}, **extra)
    from mvsdet.engine.provenance import git_revision
    command = 'python tools/analysis_tools/profile_train_iter.py ' + ' '.join(
        shlex.quote(x) for x in (sys.argv[1:] if argv is None else argv))
    line.update(command=command, revision=git_revision(), cpu=_cpu_model())
    print(json.dumps(line))
    if a.record:
        _record(a.record, a.name, line)
        print(f'[profile] recorded {a.name} in {a.record}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
