"""SynthRooms benchmark: MVSDet, NeRF-Det and ImVoxelNet side by side, and the paper's ablations.

    python tools/analysis_tools/benchmark.py --suite main [--only NAME ...] [--seeds 0 1 2]
                                             [--iters 3000] [--val-every 300] [--resume]
    python tools/analysis_tools/benchmark.py --suite ablations [--only NAME ...] ...
    python tools/analysis_tools/benchmark.py --suite augmentation --iters 600 --seeds 0 1 \
        --cfg-options val_dataloader.dataset.ann_file=synthrooms_infos_dev.pkl \
        test_dataloader.dataset.ann_file=synthrooms_infos_dev.pkl   # on the dev split
    python tools/analysis_tools/benchmark.py --suite main --score-test synthrooms_infos_test.pkl
    python tools/analysis_tools/benchmark.py --suite main --quick      # a smoke test, not a result

Every run trains one config from the same seed, on the same train split, with the same views and
iterations (default 3000: the converged schedule), then tests on the val split (views chosen
evenly: deterministic). Each run is its own subprocess, so its peak memory (the kernel's
resident-set high-water mark; CUDA: max allocated) is its own. Writes
``results/synthrooms_<suite>.json`` (metrics as fractions, the exact command, the git revision,
and each row's config and complete cfg-options) and ``results/synthrooms_<suite>.md``.
``--quick`` uses a generated 4 + 2 scene split and 4 iterations.

``--val-every N`` scores the val split every N iterations (learning curves:
``results/synthrooms_curves.json`` and ``.png``). Every run checkpoints a tenth of the way; a suite
stopped half-way and started again with ``--resume`` keeps its finished runs and continues the
interrupted one from its last checkpoint, ending with the weights of an uninterrupted run.
``--seeds`` trains each run once per seed and reports means, ``<metric>_std`` and the per-seed
figures. ``--resume --retrain SEED ...`` trains recorded seeds again, for a run whose final
checkpoint is gone before its test splits were scored; the new figures replace the recorded ones.

The data root holds SynthRooms of one ``--style`` (default v2; its missing train and val splits
are generated with the style's seeds, and a root or suite JSON of the other style is refused).
``--jobs 2`` trains two runs side by side, each with half the cores (more throughput on a 2-core
CPU); their rows carry ``side_by_side``, because their speed figures were measured beside another
run. ``--volume-center views|cameras`` sets every run's ``VolumeOrigin`` centre (what the cameras
look at, the SynthRooms configs' own, or the mean camera centre), as options recorded in each row.

``--cfg-options KEY=VALUE ...`` adds settings to every run of the suite, after the run's own
options (e.g. ``model.channels_last_3d=True`` to train the suite with a lever on); each row
records them among its options. Write such a suite to its own ``--out-dir``: ``--resume``
refuses a row trained with other options.

``--score-test ANN_FILE`` trains nothing: it scores the final checkpoint of every finished run of
the suite's JSON (``--only`` some) with ``tools/test.py`` on another split of ``--data-root`` and
records the figures under each run's (and seed's) ``test``, beside the val figures
(``--score-as ood_test``: under ``ood_test``, for an out-of-distribution test split). A test split
is scored once, after every choice was made on val (docs/results.md).

One call at a time writes a suite's JSON: a second one on the same ``--out-dir`` and suite
(scoring while another call trains, say) is refused before it does anything, as each writes the
whole suite it read at its start. Score a run once the call that trains it has ended.
"""
import argparse
import glob
import json
import os
import os.path as osp
import subprocess
import sys
import tempfile
import time

from mmengine.config import DictAction

from mvsdet.engine.provenance import git_revision

ROOT = osp.dirname(osp.dirname(osp.dirname(osp.abspath(__file__))))
MV = 'configs/mvsdet/mvsdet_tiny_synthrooms.py'
MV_PAPER = 'configs/mvsdet/mvsdet_tiny_synthrooms_paper.py'
NERFDET = 'configs/nerfdet/nerfdet_tiny_synthrooms.py'
IMVOXELNET = 'configs/imvoxelnet/imvoxelnet_tiny_synthrooms.py'
MV_AUG = 'configs/mvsdet/mvsdet_tiny_synthrooms_aug.py'
# the switch of each augmentation of MV_AUG (its train pipeline's transform at that index)
AUG_PROB = {'photometric': 'train_dataloader.dataset.pipeline.2.prob',
            'flip': 'train_dataloader.dataset.pipeline.3.prob',
            'rotation': 'train_dataloader.dataset.pipeline.4.prob'}

# MVSDet-tiny with the paper's losses: the shipped config without its photometric warp loss (a
# deviation, docs/method.md). The ablation rows are the paper's tables, measured with them.
NO_WARP = {'model.warp_loss': None}

# name -> (config, cfg-options): every option a row trains with is spelled out here and recorded
# as it is in the results file, so that config + options rebuild the row's model.
SUITES = {
    'main': [
        # MVSDet-tiny as its config ships
        ('mvsdet', MV, {}),
        # the same with the training augmentations (configs/mvsdet/mvsdet_tiny_synthrooms_aug.py)
        ('mvsdet_aug', MV_AUG, {}),
        # the paper's recipe (configs/mvsdet/mvsdet_tiny_synthrooms_paper.py)
        ('mvsdet_paper', MV_PAPER, {}),
        ('nerfdet', NERFDET, {}),
        ('imvoxelnet', IMVOXELNET, {}),
        # the rows below are named by what differs from the shipped config
        ('mvsdet_no_warp', MV, dict(NO_WARP)),
        ('mvsdet_warp3', MV, {'model.warp_loss': dict(type='PhotometricWarpLoss',
                                                      loss_weight=3.0)}),
        ('mvsdet_no_render', MV, {'model.render_head': None}),
        ('mvsdet_no_warp_no_render', MV, {**NO_WARP, 'model.render_head': None}),
    ],
    # the training augmentations (docs/data.md), each alone and all together, against none
    'augmentation': [
        ('mvsdet', MV, {}),
        ('mvsdet_aug', MV_AUG, {}),
        *[(f'mvsdet_aug_{kind}_only', MV_AUG, {key: 0.0 for other, key in AUG_PROB.items()
                                                if other != kind})
          for kind in AUG_PROB],
    ],
    # the paper's Gaussian table (Tab. 3) on its own
    'gaussian': [(f'M{m}_gs{int(gs)}', MV, {**NO_WARP, 'model.depth_neck.num_planes': m,
                                            **({} if gs else {'model.render_head': None})})
                 for m in (8, 12, 16) for gs in (False, True)],
    'ablations': [
        # probabilistic sampling / soft weighting (no render loss)
        ('ps0_sw0', MV, {**NO_WARP, 'model.render_head': None,
                         'model.backprojector.probabilistic_sampling': False,
                         'model.backprojector.soft_weighting': False}),
        ('ps1_sw0', MV, {**NO_WARP, 'model.render_head': None,
                         'model.backprojector.soft_weighting': False}),
        ('ps0_sw1', MV, {**NO_WARP, 'model.render_head': None,
                         'model.backprojector.probabilistic_sampling': False}),
        ('ps1_sw1', MV, {**NO_WARP, 'model.render_head': None}),
        # number of planes, with and without the Gaussian branch
        *[(f'M{m}_gs{int(gs)}', MV, {**NO_WARP, 'model.depth_neck.num_planes': m,
                                     **({} if gs else {'model.render_head': None})})
          for m in (8, 12, 16) for gs in (False, True)],
        # number of proposals
        *[(f'k{k}', MV, {**NO_WARP, 'model.depth_neck.topk': k, 'model.backprojector.topk': k})
          for k in (1, 3, 5)],
        # depth placement (paper Fig. 7): MVSNet-style single placement at the expected depth of
        # 16 planes, ours with 12 and 8 planes, and GT depth (the upper bound)
        ('mvsnet_M16', MV, {**NO_WARP, 'model.depth_neck.num_planes': 16,
                            'model.backprojector.probabilistic_sampling': False}),
        ('ours_M12', MV, dict(NO_WARP)),
        ('ours_M8', MV, {**NO_WARP, 'model.depth_neck.num_planes': 8}),
        ('gt_depth', MV, {**NO_WARP, 'model.proposals_from_gt_depth': True,
                          'model.render_head': None}),
    ],
}

# the keys a run's figures on a test split go under (--score-as)
SCORED_SPLITS = ('test', 'ood_test')
# what a run reports of the test metrics; with the costs, what several seeds average
ACCURACY_METRICS = ('mAP_0.25', 'mAP_0.50', 'depth_rmse', 'depth_absrel',
                    'depth_rmse_best_constant', 'depth_rmse_scene_constant')
SEED_METRICS = ACCURACY_METRICS + ('train_s_per_iter', 'test_s_per_scene', 'peak_train_gib',
                                   'peak_test_gib')


def run_one(name, config, options, data_root, iters, work_dir, seed, resume=False, val_every=0,
            ckpt_every=None):
    """Train + test one config in this process; returns its figures.

    A checkpoint is written every ``ckpt_every`` iterations (default: a tenth of the run; only
    the last is kept). With ``resume`` the run continues from the latest checkpoint in
    ``work_dir`` (model, optimizer, scheduler and iteration; mmengine replays the data order),
    so a long run survives an interruption; without one it starts afresh. With ``val_every``
    > 0 the val split is scored every that many iterations (``LearningCurveHook``) and the
    figures gain ``curve``: a list of ``{'iter', <metric>...}``.
    """
    import mvsdet  # noqa: F401
    import torch
    from mmengine.config import Config
    from mmengine.runner import Runner, find_latest_checkpoint

    from mvsdet.engine.profiling import PeakMemory
    cfg = Config.fromfile(osp.join(ROOT, config))
    cfg.merge_from_dict(options)
    for loader in ('train_dataloader', 'val_dataloader', 'test_dataloader'):
        cfg[loader].dataset.data_root = data_root
    cfg.train_cfg = dict(type='IterBasedTrainLoop', max_iters=iters,
                         val_interval=val_every if val_every > 0 else iters + 1)
    cfg.param_scheduler = [dict(type='MultiStepLR', by_epoch=False, begin=0, end=iters,
                                milestones=[int(iters * 0.75), int(iters * 0.92)], gamma=0.1)]
    cfg.default_hooks.checkpoint = dict(type='CheckpointHook', by_epoch=False, max_keep_ckpts=1,
                                        interval=ckpt_every or max(1, iters // 10))
    cfg.default_hooks.logger = dict(type='LoggerHook', interval=max(1, min(50, iters // 10)))
    if val_every > 0:
        cfg.custom_hooks = list(cfg.get('custom_hooks', [])) + [dict(type='LearningCurveHook')]
    cfg.log_processor = dict(by_epoch=False)
    cfg.randomness = dict(seed=seed)
    cfg.work_dir = work_dir
    start = 0
    if resume:
        last = find_latest_checkpoint(work_dir) if osp.isdir(work_dir) else None
        if last:
            # mmap: only the meta is read here; the Runner loads the weights when it resumes
            start = int(torch.load(last, map_location='cpu', weights_only=False,
                                   mmap=True)['meta']['iter'])
        cfg.resume = True
    runner = Runner.from_cfg(cfg)
    params = sum(p.numel() for p in runner.model.parameters())
    with PeakMemory() as mem_train:
        t = time.time()
        runner.train()
        train_s = time.time() - t
    with PeakMemory() as mem_test:
        t = time.time()
        metrics = runner.test()
        test_s = time.time() - t
    n_test = len(runner.test_dataloader.dataset)
    out = dict(name=name, config=config, options=options, iters=iters, params=params,
               # the iterations this process trained (a resumed run also replays the data order
               # and, with val_every, validates: then this is not a speed figure)
               train_s_per_iter=train_s / max(1, iters - start), test_s_per_scene=test_s / n_test,
               peak_train_gib=mem_train.gib, peak_test_gib=mem_test.gib,
               peak_train_cuda_gib=mem_train.cuda_gib, peak_test_cuda_gib=mem_test.cuda_gib,
               # the code that trained (finished) this run: seeds trained at different times can
               # come from different revisions
               git_rev=git_revision(),
               **{k: _finite(metrics[k]) for k in ACCURACY_METRICS if k in metrics})
    if start:
        out['resumed_from_iter'] = start
    if val_every > 0:
        with open(osp.join(work_dir, 'learning_curve.json')) as f:
            out['curve'] = json.load(f)
    del torch
    return out


def _run_key(config, options):
    """The merged config as text: runs that differ only in how a default is spelled are one run."""
    from mmengine.config import Config
    cfg = Config.fromfile(osp.join(ROOT, config))
    cfg.merge_from_dict(options)
    return cfg.pretty_text


def _finite(v):
    """IndoorMetric reports NaN when a run predicts nothing: keep it as null in the JSON."""
    v = float(v)
    return v if v == v else None


def _cfg_options(options, prefix=''):
    """``--cfg-options`` words for tools/test.py that rebuild ``options`` as the run's
    ``cfg.merge_from_dict`` applied them: mmengine's DictAction reads None, booleans, numbers and
    flat lists back as they were; a dict value becomes one word per leaf (``key.sub=...``),
    which ``merge_from_dict`` merges key by key exactly as it merges the nested dict."""
    flat = (bool, int, float, str)
    words = []
    for k, value in options.items():
        key = prefix + k
        if value is None or isinstance(value, flat):
            words.append(f'{key}={value}')
        elif isinstance(value, (list, tuple)) and all(isinstance(v, flat) for v in value):
            words.append(f'{key}=[{",".join(map(str, value))}]')
        elif isinstance(value, dict) and value:
            words += _cfg_options(value, key + '.')
        else:
            raise SystemExit(f'[benchmark] --score-test: the run option {key}={value!r} cannot '
                             'be passed to tools/test.py; expected None, a bool, a number, a '
                             'string, a flat list or a non-empty dict of these')
    return words


def score_test(config, options, data_root, checkpoint, ann_file, work_dir, per_class=False):
    """``tools/test.py`` on ``checkpoint`` (a run of ``config`` with ``options``), its test loader
    reading ``ann_file`` in ``data_root`` -> ``{'ann_file', 'command', 'git_rev', <metric>...}``
    (the ``ACCURACY_METRICS`` it reports, and with ``per_class`` each ``<class>_AP_<thr>``), read
    from the JSON that mmengine's logger writes in ``work_dir`` (emptied first, so the one JSON
    there is this call's)."""
    import shutil
    if osp.isdir(work_dir):
        shutil.rmtree(work_dir)
    cmd = [sys.executable, osp.join(ROOT, 'tools/test.py'), osp.join(ROOT, config), checkpoint,
           '--work-dir', work_dir, '--cfg-options',
           f'test_dataloader.dataset.data_root={data_root}',
           f'test_dataloader.dataset.ann_file={ann_file}',
           *_cfg_options(options)]
    proc = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT)
    found = sorted(glob.glob(osp.join(work_dir, '*', '*.json')))
    if proc.returncode != 0 or not found:
        sys.stderr.write(proc.stdout[-4000:] + proc.stderr[-4000:])
        raise SystemExit(f'[benchmark] --score-test: tools/test.py on {checkpoint} failed '
                         f'(exit {proc.returncode}; metrics JSON in {work_dir}: {found})')
    with open(found[-1]) as f:
        metrics = json.load(f)
    rel = [osp.relpath(c, ROOT) if osp.isabs(c) and c.startswith(ROOT) else c for c in cmd]
    return dict(ann_file=ann_file, command=' '.join(['python'] + rel[1:]), git_rev=git_revision(),
                **{k: _finite(v) for k, v in metrics.items()
                   if k in ACCURACY_METRICS or (per_class and '_AP_' in k)})


def _final_checkpoint(work_root, name, seed, iters):
    """The run's last checkpoint under ``--work-dir`` (``<name>/`` for a single-seed call,
    ``<name>/seed<s>/`` for several), checked against the seed its meta records."""
    import torch
    cands = [osp.join(work_root, name, f'seed{seed}', f'iter_{iters}.pth'),
             osp.join(work_root, name, f'iter_{iters}.pth')]
    for c in cands:
        if osp.isfile(c):
            meta = torch.load(c, map_location='cpu', weights_only=False, mmap=True).get('meta')
            if (meta or {}).get('seed') == seed:
                return c
    raise SystemExit(f'[benchmark] --score-test: no final checkpoint of {name} (seed {seed}, '
                     f'{iters} iterations) in {cands}: expected the iter_{iters}.pth of the run '
                     f'trained with this --work-dir, its meta seed {seed}')


def _mean_test(per_seed, key='test'):
    """The per-seed ``key`` figures (a test split's) -> their means with ``<metric>_std`` (as
    ``_over_seeds``)."""
    tests = [x[key] for x in per_seed]
    return dict(ann_file=tests[0]['ann_file'], **_means(tests, ACCURACY_METRICS))


_LOCKS = []  # the open lock files of this call: a lock lasts as long as its file is open


def _lock_suite(stem):
    """Make this call the only writer of ``stem``.json until :func:`main` returns. Every writer
    (training or ``--score-test``) holds the suite in memory from its start and writes all of it
    after each run, so a second writer's figures would be overwritten by the first's next write.
    Creates the folder of ``stem``, where the JSON goes."""
    import fcntl
    os.makedirs(osp.dirname(stem) or '.', exist_ok=True)
    f = open(stem + '.json.lock', 'a')
    try:
        fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        f.close()
        raise SystemExit(f'[benchmark] {stem}.json: another benchmark.py writes it now (training '
                         'or --score-test; a second writer would lose the other\'s figures): '
                         'wait until it ends, or give another --out-dir')
    _LOCKS.append(f)


def _score_test_suite(a, stem, iters):
    """``--score-test``: the final checkpoints of the suite JSON's finished runs on another split;
    the JSON keeps its training command and revision, each scored run (and seed) gains
    ``--score-as`` (``test``, or ``ood_test`` for the out-of-distribution test split): the
    ``ACCURACY_METRICS`` and, per seed, each ``<class>_AP_<thr>``."""
    key = a.score_as
    if not osp.exists(stem + '.json'):
        raise SystemExit(f'[benchmark] --score-test: {stem}.json not found: train the suite '
                         'first (the same --out-dir and --iters)')
    _lock_suite(stem)
    out = _read_suite(stem, iters, '--score-test')
    results = out['methods']
    missing = [n for n in a.only or () if n not in results]
    if missing:
        raise SystemExit(f'[benchmark] --score-test: no finished run {missing} in {stem}.json')
    for name in a.only or list(results):
        r = results[name]
        if 'same_run_as' in r:
            continue
        per_seed = r.get('seeds', [r])
        # --seeds: score only these; the other seeds keep their recorded test figures
        to_score = [x for x in per_seed if not a.seeds or x['seed'] in a.seeds]
        if a.seeds:
            absent = sorted(set(a.seeds) - _seeds_done(r))
            if absent:
                raise SystemExit(f'[benchmark] --score-test --seeds: {name} has no finished '
                                 f'seed {absent} in {stem}.json')
            unscored = sorted(x['seed'] for x in per_seed
                              if x['seed'] not in a.seeds and key not in x)
            if unscored:
                raise SystemExit(f'[benchmark] --score-test --seeds: {name} seed {unscored} '
                                 f'has no {key} figures yet: add it to --seeds')
        for x in to_score:
            ckpt = _final_checkpoint(a.work_dir, name, x['seed'], iters)
            print(f'[benchmark] --score-test {a.score_test}: {name} (seed {x["seed"]}) {ckpt}',
                  flush=True)
            # per class too: what transfers to another split is read class by class
            x[key] = score_test(x['config'], x['options'], a.data_root, ckpt, a.score_test,
                                osp.join(a.work_dir, 'score_test', name, f'seed{x["seed"]}'),
                                per_class=True)
        if 'seeds' in r:
            r[key] = _mean_test(per_seed, key)
    for name, r in list(results.items()):  # aliases follow the run they are
        if 'same_run_as' in r and r['same_run_as'] in results:
            results[name] = dict(results[r['same_run_as']], name=name,
                                 same_run_as=r['same_run_as'])
    from mvsdet.io import atomic_write_bytes
    atomic_write_bytes(stem + '.json', json.dumps(out, indent=1).encode())
    _write_md(stem, a.suite, out, iters)
    print(_test_table(results))
    return 0


def _test_table(results):
    """Markdown: the ``--score-test`` figures (each scored split) beside the val ones."""
    lines = ['| run | split | mAP@0.25 | mAP@0.5 | depth RMSE (m) | per-scene constant (m) | '
             'split constant (m) |', '| --- | --- | --- | --- | --- | --- | --- |']
    for name, r in results.items():
        scored = [(f'{k}: {r[k]["ann_file"]}', r[k]) for k in SCORED_SPLITS if k in r]
        if not scored:
            continue
        for split, x in scored + [('val', r)]:
            cells = []
            for key, fmt in (('mAP_0.25', '{:.4f}'), ('mAP_0.50', '{:.4f}'),
                             ('depth_rmse', '{:.3f}'), ('depth_rmse_scene_constant', '{:.3f}'),
                             ('depth_rmse_best_constant', '{:.3f}')):
                v, sd = x.get(key), x.get(key + '_std')
                cells.append('-' if v is None else fmt.format(v) + (
                    '' if sd is None or 'seeds' not in r else ' ± ' + fmt.format(sd)))
            lines.append(f'| {name} | {split} | ' + ' | '.join(cells) + ' |')
    return '\n'.join(lines)


DEFAULT_SPLITS = {'v1': (('train', 200, 1), ('val', 50, 2)),
                  'v2': (('train', 200, 101), ('val', 50, 102))}


def volume_center_options(config, center):
    """The run options that set every loader's ``VolumeOrigin.center`` of ``config`` (none for
    ``center=None``: the config's own): ``{'<loader>.dataset.pipeline.<i>.center': center}``."""
    if center is None:
        return {}
    from mmengine.config import Config
    cfg = Config.fromfile(osp.join(ROOT, config))
    out = {}
    for loader in ('train_dataloader', 'val_dataloader', 'test_dataloader'):
        ds, path = cfg[loader].dataset, f'{loader}.dataset'
        while 'pipeline' not in ds and 'dataset' in ds:  # dataset wrappers
            ds, path = ds.dataset, path + '.dataset'
        idx = [i for i, t in enumerate(ds.pipeline) if t['type'] == 'VolumeOrigin']
        if len(idx) != 1:
            raise SystemExit(f'[benchmark] --volume-center: {config} {loader} has {len(idx)} '
                             'VolumeOrigin transforms, expected one')
        out[f'{path}.pipeline.{idx[0]}.center'] = center
    return out


def _ensure_data(data_root, quick, style='v2'):
    """Generate the style's missing default splits; refuse splits of another style."""
    import pickle

    from mvsdet.data_tools.synthrooms import create_split
    if quick:
        for split, n, seed in (('train', 4, 1), ('val', 2, 2)):
            create_split(data_root, split, n, 12, seed, workers=1, progress=False, style=style)
        return
    for split, n, seed in DEFAULT_SPLITS[style]:
        info = osp.join(data_root, f'synthrooms_infos_{split}.pkl')
        if not osp.exists(info):
            print(f'[benchmark] generating the default SynthRooms {style} {split} split (seed {seed})')
            create_split(data_root, split, n, 50, seed, style=style)
            continue
        with open(info, 'rb') as f:
            have = pickle.load(f)['metainfo'].get('style', 'v1')
        if have != style:
            raise SystemExit(f'[benchmark] {info}: a SynthRooms {have} split, this call gives '
                             f'--style {style}')


# the paper's ablation tables (Sec. 4.4, Tab. 3-5, Fig. 7): title, runs, memory reference run
SECTIONS = {
    'gaussian': [
        ('Number of planes M, with (gs1) and without (gs0) the Gaussian branch',
         [f'M{m}_gs{g}' for m in (8, 12, 16) for g in (0, 1)], 'M12_gs0'),
    ],
    'ablations': [
        ('Probabilistic sampling (PS) / soft weighting (SW), no render loss',
         ['ps0_sw0', 'ps1_sw0', 'ps0_sw1', 'ps1_sw1'], None),
        ('Number of planes M, with (gs1) and without (gs0) the Gaussian branch',
         [f'M{m}_gs{g}' for m in (8, 12, 16) for g in (0, 1)], 'M12_gs0'),
        ('Number of depth proposals k', ['k1', 'k3', 'k5'], None),
        ('Depth placement (paper Fig. 7); gt_depth places at GT depth, its RMSE column is the '
         'unsupervised neck beside it', ['mvsnet_M16', 'ours_M12', 'ours_M8', 'gt_depth'],
         None),
    ],
}


def _table(results, suite):
    """Markdown: one table for the main suite, the paper's tables for the ablations."""
    if suite not in SECTIONS:
        return _one_table(results, None)
    parts = []
    for title, names, ref in SECTIONS[suite]:
        rows = {n: results[n] for n in names if n in results}
        if rows:
            parts.append(f'## {title}\n\n' + _one_table(rows, results.get(ref) if ref else None))
    return '\n\n'.join(parts)


def _one_table(results, ref):
    cols = [('mAP@0.25', 'mAP_0.25', '{:.4f}'), ('mAP@0.5', 'mAP_0.50', '{:.4f}'),
            ('depth RMSE (m)', 'depth_rmse', '{:.3f}'),
            ('per-scene constant (m)', 'depth_rmse_scene_constant', '{:.3f}'),
            ('split constant (m)', 'depth_rmse_best_constant', '{:.3f}'),
            ('train s/iter', 'train_s_per_iter', '{:.2f}'),
            ('peak train GiB', 'peak_train_gib', '{:.2f}'), ('test s/scene', 'test_s_per_scene',
                                                             '{:.2f}'),
            ('peak test GiB', 'peak_test_gib', '{:.2f}'), ('params (M)', 'params', None)]
    if ref is not None:  # the paper reports the memory cost of more planes as a delta
        at = [c[1] for c in cols].index('peak_train_gib') + 1
        cols.insert(at, ('Δ train GiB', 'delta_train_gib', '{:+.2f}'))
    lines = ['| run | ' + ' | '.join(c[0] for c in cols) + ' |',
             '| --- |' + ' --- |' * len(cols)]
    for name, r in results.items():
        cells = []
        if ref is not None:
            r = dict(r, delta_train_gib=r['peak_train_gib'] - ref['peak_train_gib'])
        for _, key, fmt in cols:
            v = r.get(key)
            cells.append('-' if v is None else (f'{v / 1e6:.2f}' if key == 'params'
                                                 else fmt.format(v)))
        if r.get('same_run_as'):
            name = f'{name} (= {r["same_run_as"]})'
        lines.append(f'| {name} | ' + ' | '.join(cells) + ' |')
    return '\n'.join(lines)


def main(argv=None):
    try:
        return _main(argv)
    finally:  # the suite's lock ends with the call (a test calls main several times)
        while _LOCKS:
            _LOCKS.pop().close()


def _main(argv):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument('--suite', choices=sorted(SUITES), default='main')
    p.add_argument('--iters', type=int, default=None,
                   help='iterations per run (default 3000, the converged schedule)')
    p.add_argument('--data-root', default=osp.join(ROOT, 'data/synthrooms_v2'))
    p.add_argument('--out-dir', default=osp.join(ROOT, 'results'))
    p.add_argument('--work-dir', default=osp.join(ROOT, 'work_dirs/benchmark'))
    p.add_argument('--seed', type=int, default=0)
    p.add_argument('--seeds', type=int, nargs='+',
                   help='training seeds per run (default: --seed alone). With several, a '
                   "method's figures are the means over its seeds, with <metric>_std (sample "
                   'standard deviation) and a "seeds" list of the per-seed figures. With '
                   '--score-test: score only these seeds (the others keep their test figures)')
    p.add_argument('--only', nargs='+', help='run only these names of the suite, in this order')
    p.add_argument('--quick', action='store_true', help='tiny data, 4 iterations: a smoke test')
    p.add_argument('--resume', action='store_true',
                   help='keep the finished runs of results/synthrooms_<suite>.json, run the rest; '
                   'a run stopped half-way continues from its last checkpoint in --work-dir')
    p.add_argument('--val-every', type=int, default=0,
                   help='score the val split every N iterations: learning curves in the suite '
                   'JSON and in results/synthrooms_curves.{json,png} (main; other suites: '
                   'synthrooms_<suite>_curves.*) (0: only at the end)')
    p.add_argument('--score-test', metavar='ANN_FILE',
                   help='train nothing: score the final checkpoints of the finished runs in the '
                   "suite's JSON (--only some) with tools/test.py on this annotation file of "
                   '--data-root (a test split) and record them under each run\'s "test" (or '
                   '--score-as)')
    p.add_argument('--retrain', type=int, nargs='+', metavar='SEED',
                   help='with --resume and --only: train these of --seeds again although the '
                   "suite JSON records them (a run whose final checkpoint is gone, to be scored "
                   'on a test split); the new figures replace the recorded ones. With the same code, '
                   'data and threads per run, training is deterministic: the same figures')
    p.add_argument('--cfg-options', nargs='+', action=DictAction, metavar='KEY=VALUE',
                   help="added to every run's options, after its own (recorded in each row)")
    p.add_argument('--score-as', choices=SCORED_SPLITS, default='test',
                   help='with --score-test: the key the figures go under (ood_test: the '
                   'out-of-distribution test split)')
    p.add_argument('--style', choices=['v1', 'v2'], default='v2',
                   help='the SynthRooms style of --data-root: missing default splits are '
                        'generated in it (v1: train seed 1, val seed 2; v2: seeds 101, 102), and '
                        'a data root or suite JSON of the other style is refused')
    p.add_argument('--volume-center', choices=['cameras', 'views'], default=None,
                   help="VolumeOrigin's centre in every run, recorded in each row's options "
                        "(default: the configs' own, views: what the cameras look at; cameras: "
                        'the mean camera centre)')
    p.add_argument('--jobs', type=int, default=1,
                   help='train this many runs side by side, each with its share of the cores '
                        '(two 1-thread runs gave 1.23x the throughput of one 2-thread run: '
                        'results/profile_threads_cpu.json); their rows gain side_by_side, as '
                        'their speed figures were measured beside each other')
    p.add_argument('--run-one', help=argparse.SUPPRESS)
    a = p.parse_args(argv)
    if a.run_one:  # child process: one run, JSON on the last line of stdout
        name, config, options = json.loads(a.run_one)
        r = run_one(name, config, options, a.data_root, a.iters, a.work_dir, a.seed,
                    resume=a.resume, val_every=a.val_every)
        print('BENCHMARK_RESULT ' + json.dumps(r))
        return 0
    iters = a.iters or (4 if a.quick else 3000)
    if a.score_test:
        if a.quick:
            p.error('--score-test: not with --quick (a quick suite keeps no checkpoints)')
        if not osp.isfile(osp.join(a.data_root, a.score_test)):
            p.error(f'--score-test {a.score_test}: no such annotation file in --data-root '
                    f'{a.data_root} (generate the split with tools/create_data.py)')
        return _score_test_suite(a, osp.join(a.out_dir, f'synthrooms_{a.suite}'), iters)
    if not a.quick:
        return _train_suite(a, argv, iters)
    # a quick suite's data and runs live in a temporary folder, removed when it ends
    import shutil
    tmp = tempfile.mkdtemp(prefix='mvsdet-bench-')
    a.data_root = osp.join(tmp, 'data')
    a.work_dir = osp.join(tmp, 'work')
    try:
        return _train_suite(a, argv, iters)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def _train_suite(a, argv, iters):
    """Train (or resume) the suite's runs and write its JSON and Markdown."""
    stem = osp.join(a.out_dir, f'synthrooms_{a.suite}' + ('_quick' if a.quick else ''))
    _lock_suite(stem)  # before anything runs: a refused call costs nothing
    _ensure_data(a.data_root, a.quick, a.style)
    suite = [(name, config, {**options, **(a.cfg_options or {}),
                             **volume_center_options(config, a.volume_center)})
             for name, config, options in SUITES[a.suite]]
    by_name = {r[0]: r for r in suite}
    unknown = [n for n in a.only or () if n not in by_name]
    if unknown:
        raise SystemExit(f'[benchmark] not in the {a.suite} suite: {unknown}')
    runs = [by_name[n] for n in a.only] if a.only else suite  # --only: in its order
    keys = {name: _run_key(config, options) for name, config, options in suite}
    results, kept = {}, {}
    done = {}  # identical (config, options) across the paper's tables are trained once
    t0 = time.time()
    if a.resume and osp.exists(stem + '.json'):
        prev = _read_suite(stem, iters, '--resume')
        if prev.get('style', 'v1') != a.style:
            raise SystemExit(f'[benchmark] --resume: {stem}.json holds SynthRooms '
                             f'{prev.get("style", "v1")} runs, this call gives --style {a.style}; '
                             'write it to another --out-dir')
        kept = {k: prev[k] for k in KEPT_KEYS if k in prev}
        for name, r in prev['methods'].items():
            if 'same_run_as' not in r:
                # JSON round trip: the options as the file holds them (tuples become lists)
                if name in by_name and r.get('options') != json.loads(
                        json.dumps(by_name[name][2])):
                    raise SystemExit(
                        f'[benchmark] --resume: {stem}.json: run {name!r} was trained with the '
                        f'options {r.get("options")}, this call gives {by_name[name][2]}; '
                        'write it to another --out-dir')
                if 'seed' not in r and 'seeds' not in r:  # files written before --seeds
                    r = dict(r, seed=prev.get('seeds', [a.seed])[0])
                results[name] = r
                done[keys[name]] = name
        print(f'[benchmark] --resume: {sorted(results)} from {stem}.json')
    seeds = a.seeds = a.seeds or [a.seed]
    if len(set(seeds)) != len(seeds):
        raise SystemExit(f'[benchmark] --seeds: each seed once, got {seeds}')
    retrain = set(a.retrain or ())
    if retrain and (not a.resume or not a.only or not retrain <= set(seeds)):
        raise SystemExit(f'[benchmark] --retrain {sorted(retrain)}: expected --resume, --only '
                         f'and seeds among --seeds {seeds}')
    # which name trains each distinct (config, options); the other names are aliases of it
    owner, tasks, per_seed = dict(done), [], {}
    for i, (name, config, options) in enumerate(runs):
        key = keys[name]
        if key in owner and owner[key] != name:
            continue
        owner[key] = name
        per_seed[name] = [r for r in (results[name].get('seeds', [results[name]])
                                      if name in results else [])
                          if r.get('seed') in seeds and r.get('seed') not in retrain]
        have = {r['seed'] for r in per_seed[name]}
        tasks += [(i, name, config, options, seed) for seed in seeds if seed not in have]
    jobs = max(1, a.jobs)
    # side by side, each run gets its share of the cores (one process per core measured faster)
    env = None if jobs == 1 else dict(os.environ, OMP_NUM_THREADS=str(max(1, (os.cpu_count() or 1) // jobs)))

    def train(task):
        i, name, config, options, seed = task
        # one write per line: runs side by side print from their own threads
        sys.stdout.write(f'[benchmark] {i + 1}/{len(runs)} {name} (seed {seed}): {config} '
                         f'{options or ""} ({iters} iterations; {time.time() - t0:.0f}s elapsed)\n')
        sys.stdout.flush()
        wd = osp.join(a.work_dir, name) if len(seeds) == 1 else osp.join(a.work_dir, name, f'seed{seed}')
        cmd = [sys.executable, osp.abspath(__file__), '--run-one',
               json.dumps([name, config, options]), '--iters', str(iters), '--data-root',
               a.data_root, '--work-dir', wd, '--seed', str(seed),
               '--val-every', str(a.val_every)] + (['--resume'] if a.resume else [])
        return subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT, env=env)

    from concurrent.futures import FIRST_COMPLETED, ThreadPoolExecutor, wait
    failed = None
    with ThreadPoolExecutor(jobs) as pool:
        queue, running = list(tasks), {}
        while queue or running:
            while queue and len(running) < jobs and failed is None:
                task = queue.pop(0)
                running[pool.submit(train, task)] = task
            if not running:
                break
            finished, _ = wait(running, return_when=FIRST_COMPLETED)
            for fut in finished:
                _, name, _, _, seed = running.pop(fut)
                proc = fut.result()
                lines = [ln for ln in proc.stdout.splitlines() if ln.startswith('BENCHMARK_RESULT ')]
                if proc.returncode != 0 or not lines:
                    sys.stderr.write(proc.stdout[-4000:] + proc.stderr[-4000:])
                    failed = failed or f'[benchmark] run {name} (seed {seed}) failed (exit {proc.returncode})'
                    continue
                r = dict(json.loads(lines[-1][len('BENCHMARK_RESULT '):]), seed=seed,
                         command=_command(argv))
                if jobs > 1:  # its speed figures were measured beside other runs
                    r['side_by_side'] = jobs
                per_seed[name].append(r)  # _over_seeds puts them in seed order
                results[name] = per_seed[name][0] if len(seeds) == 1 else _over_seeds(per_seed[name])
                _write(stem, a, argv, results, iters, t0, partial=True, kept=kept)
    if failed:
        raise SystemExit(failed)
    for name, config, options in runs:
        key = keys[name]
        if owner[key] != name and owner[key] in results:
            results[name] = dict(results[owner[key]], name=name, same_run_as=owner[key])
            print(f'[benchmark] {name}: same run as {owner[key]}', flush=True)
    done.update({k: n for k, n in owner.items() if n in results})
    if not a.only or a.resume:  # the aliases of runs trained under another name
        for name, key in keys.items():
            if name not in results and key in done:
                results[name] = dict(results[done[key]], name=name, same_run_as=done[key])
        results = {n: results[n] for n in by_name if n in results}  # the suite's order
    _write(stem, a, argv, results, iters, t0, partial=any(n not in results for n in by_name),
           kept=kept)
    print(_table(results, a.suite))
    print(f'[benchmark] wrote {stem}.json and {stem}.md in {time.time() - t0:.0f}s')
    return 0


def _read_suite(stem, iters, flag):
    """The suite JSON ``stem``.json, refused when its runs have another iteration count."""
    with open(stem + '.json') as f:
        out = json.load(f)
    if out.get('iters') != iters:
        raise SystemExit(f'[benchmark] {flag}: {stem}.json has {out.get("iters")} '
                         f'iterations per run, this call {iters}')
    return out


def _seeds_done(r):
    return {x.get('seed') for x in r.get('seeds', [r])}


def _over_seeds(per_seed):
    """Per-seed figures (each with ``seed``) -> the method's: the first seed's description,
    each of ``SEED_METRICS`` the mean over seeds with ``<metric>_std`` (sample standard deviation,
    ddof 1; 0 for one seed), ``seeds`` the per-seed dicts in seed order (each keeps its own
    ``git_rev`` and ``test``). A metric that some seed
    could not compute (null: nothing predicted) is null in the mean too."""
    per_seed = sorted(per_seed, key=lambda r: r['seed'])
    out = {k: v for k, v in per_seed[0].items()
           if k not in SEED_METRICS + ('curve', 'seed', 'git_rev', 'command') + SCORED_SPLITS}
    out.update(_means(per_seed, SEED_METRICS))
    out['seeds'] = per_seed
    return out


def _means(dicts, keys):
    """``{k: mean, k_std: sample std (ddof 1; 0 for one)}`` over ``dicts`` for each of ``keys``
    that some dict has; null (both) where any dict lacks the figure or holds null."""
    import statistics
    out = {}
    for k in keys:
        vals = [d.get(k) for d in dicts]
        if all(v is None for v in vals) and k not in dicts[0]:
            continue
        ok = None not in vals
        out[k] = statistics.fmean(vals) if ok else None
        out[k + '_std'] = (statistics.stdev(vals) if len(vals) > 1 else 0.0) if ok else None
    return out


def _write_md(stem, suite, out, iters):
    from mvsdet.io import atomic_write_bytes
    results = out['methods']
    # a suite trained one --only at a time stays partial for good when a run is never trained:
    # say which, rather than suggesting it is still running
    missing = [r[0] for r in SUITES[suite] if r[0] not in results]
    partial = ''
    if out['partial']:
        partial = f' (partial: not run: {", ".join(missing)})' if missing else \
            ' (partial: still running)'
    head = (f'# SynthRooms {suite} suite{partial}'
            + f'\n\n`{out["command"]}` at {out["git_rev"]}, {iters} iterations per run\n\n')
    tail = ''
    if any(k in r for r in results.values() for k in SCORED_SPLITS):
        tail = ('\n\n## Final checkpoints on the test splits (`--score-test`), val beside\n\n'
                + _test_table(results))
    atomic_write_bytes(stem + '.md', (head + _table(results, suite) + tail + '\n').encode())


def _command(argv):
    return ' '.join([osp.relpath(sys.executable, ROOT) if sys.executable.startswith(ROOT)
                     else 'python', 'tools/analysis_tools/benchmark.py']
                    + list(argv if argv is not None else sys.argv[1:]))


# top-level entries of a suite file that a resumed suite keeps as they are
KEPT_KEYS = ('references', 'names')


def _write(stem, a, argv, results, iters, t0, partial, kept=None):
    """Results so far, atomically: a run stopped half-way still leaves every finished figure.
    ``command`` and ``git_rev`` are this call's; each seed records the command that trained it."""
    from mvsdet.io import atomic_write_bytes
    out = dict(suite=a.suite, methods=results, iters=iters, quick=a.quick, style=a.style,
               command=_command(argv), git_rev=git_revision(), data_root=a.data_root,
               seconds=time.time() - t0, seeds=a.seeds, partial=partial, **(kept or {}))
    atomic_write_bytes(stem + '.json', json.dumps(out, indent=1).encode())
    _write_md(stem, a.suite, out, iters)
    curves = {}
    for n, r in results.items():
        if 'same_run_as' in r:
            continue
        for x in r.get('seeds', [r]):
            if x.get('curve'):
                curves[n if 'seeds' not in r else f'{n} (seed {x["seed"]})'] = x['curve']
    if curves:  # validated every --val-every iterations
        from mvsdet.visualization import learning_curve_figure
        name = 'synthrooms_curves' if a.suite == 'main' else f'synthrooms_{a.suite}_curves'
        cstem = osp.join(a.out_dir, name + ('_quick' if a.quick else ''))
        atomic_write_bytes(cstem + '.json', json.dumps(dict(
            suite=a.suite, iters=iters, val_every=a.val_every, seeds=a.seeds,
            git_rev=out['git_rev'],
            curves=curves), indent=1).encode())
        learning_curve_figure(cstem + '.png', curves,
                              f'SynthRooms {a.suite} suite: val split during training')


if __name__ == '__main__':
    sys.exit(main())
