"""tools/analysis_tools/benchmark.py: every method of the main suite trains, tests and is
recorded with the options that rebuild it; seeds, resumes and test scoring keep their books."""
import copy
import json
import os
import os.path as osp
import subprocess
import sys

import pytest

from .. import ROOT, load_tool


def test_main_suite_quick(tmp_path):
    # the rows that differ from mvsdet by an option only (no_render, no_warp, ...) are the same
    # code path; the paper preset runs, to exercise its switches through the Runner
    names = ['mvsdet', 'mvsdet_paper', 'nerfdet', 'imvoxelnet']
    tmp = tmp_path / 'tmp'  # the quick suite's temporary data and runs: removed at its end
    tmp.mkdir()
    r = subprocess.run([sys.executable, osp.join(ROOT, 'tools/analysis_tools/benchmark.py'),
                        '--suite', 'main', '--quick', '--iters', '2', '--val-every', '2',
                        '--out-dir', str(tmp_path), '--only', *names],
                       capture_output=True, text=True, cwd=ROOT,
                       env=dict(os.environ, TMPDIR=str(tmp)))
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    assert not list(tmp.glob('mvsdet-bench-*'))
    out = json.loads((tmp_path / 'synthrooms_main_quick.json').read_text())
    assert set(out['methods']) == set(names)
    assert out['git_rev'] and 'tools/analysis_tools/benchmark.py' in out['command']
    for name, m in out['methods'].items():
        assert m['iters'] == 2 and m['params'] > 0 and m['train_s_per_iter'] > 0
        assert m['peak_train_gib'] > 0 and m['test_s_per_scene'] > 0
        assert m['git_rev'].split('+')[0] == out['git_rev'].split('+')[0]  # the training code
        for k in ('mAP_0.25', 'mAP_0.50'):
            assert m[k] is None or 0 <= m[k] <= 1
    for name in ('mvsdet', 'mvsdet_paper'):  # only MVSDet has depth
        mv = out['methods'][name]
        assert mv['depth_rmse'] > 0 and 0 < mv['depth_rmse_scene_constant'] \
            <= mv['depth_rmse_best_constant']
    assert 'depth_rmse' not in out['methods']['imvoxelnet']
    assert (tmp_path / 'synthrooms_main_quick.md').read_text().count('\n|') >= 5
    # --val-every: one curve per method, also on its own with the picture
    curves = json.loads((tmp_path / 'synthrooms_curves_quick.json').read_text())['curves']
    assert set(curves) == set(names)
    assert all([p['iter'] for p in c] == [2] and 'mAP_0.25' in c[0] for c in curves.values())
    assert 'depth_rmse' in curves['mvsdet'][0] and 'depth_rmse' not in curves['imvoxelnet'][0]
    assert (tmp_path / 'synthrooms_curves_quick.png').read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'


def test_ablation_runs_are_deduplicated_resumed_and_tabled(tmp_path):
    def bench(*names, resume=False):
        r = subprocess.run([sys.executable, osp.join(ROOT, 'tools/analysis_tools/benchmark.py'),
                            '--suite', 'ablations', '--quick', '--iters', '1', '--out-dir',
                            str(tmp_path),
                            '--only', *names] + (['--resume'] if resume else []),
                           capture_output=True, text=True, cwd=ROOT)
        assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
        return r.stdout, json.loads((tmp_path / 'synthrooms_ablations_quick.json').read_text())
    # M12_gs0 is ps1_sw1 spelled differently (num_planes=12 is the default): trained once
    log, out = bench('ps1_sw1', 'M12_gs0')
    assert log.count('iterations; ') == 1 and 'M12_gs0: same run as ps1_sw1' in log
    assert out['methods']['M12_gs0']['same_run_as'] == 'ps1_sw1' and out['partial'] is True
    first = out['methods']['ps1_sw1']
    # --resume keeps the finished run and trains only what is new; k3 is the default model
    log, out = bench('ps1_sw1', 'k3', 'ours_M12', resume=True)
    assert log.count('iterations; ') == 1 and 'ours_M12: same run as k3' in log
    assert out['methods']['ps1_sw1'] == first
    assert {'ps1_sw1', 'M12_gs0', 'k3', 'ours_M12', 'M12_gs1'} <= set(out['methods'])
    md = (tmp_path / 'synthrooms_ablations_quick.md').read_text()
    assert '## Number of planes M' in md and 'Δ train GiB' in md and '(= ps1_sw1)' in md


def _merged(config, options):
    from mmengine.config import Config
    cfg = Config.fromfile(osp.join(ROOT, config))
    cfg.merge_from_dict(options)
    return cfg.to_dict()


def test_rows_are_named_by_what_they_train():
    """``mvsdet`` is the tiny config as it ships and ``mvsdet_paper`` the paper preset, with no
    option; every other main row differs from the shipped config by what its name says; every
    ablation row trains the paper's losses (no warp loss): the paper's tables."""
    from mmengine.config import Config
    benchmark = load_tool('analysis_tools/benchmark.py')
    main = {n: (c, o) for n, c, o in benchmark.SUITES['main']}
    tiny = Config.fromfile(osp.join(ROOT, benchmark.MV)).to_dict()
    assert tiny['model']['warp_loss']['type'] == 'PhotometricWarpLoss'
    assert main['mvsdet'] == (benchmark.MV, {})
    assert main['mvsdet_paper'] == (benchmark.MV_PAPER, {})
    assert main['mvsdet_aug'] == (benchmark.MV_AUG, {})  # the augmentation suite's row
    for name, (config, options) in main.items():
        if config != benchmark.MV:
            continue
        cfg = _merged(config, options)
        m = cfg['model']
        assert (m['warp_loss'] is None) == ('no_warp' in name), name
        assert (m['render_head'] is None) == ('no_render' in name), name
        if name == 'mvsdet_warp3':
            assert m['warp_loss']['loss_weight'] == 3.0
            m['warp_loss']['loss_weight'] = tiny['model']['warp_loss']['loss_weight']
        m['warp_loss'], m['render_head'] = tiny['model']['warp_loss'], tiny['model']['render_head']
        assert cfg == tiny, name  # nothing else differs
    for suite in ('ablations', 'gaussian'):
        for name, config, options in benchmark.SUITES[suite]:
            assert options['model.warp_loss'] is None, name
    # the augmentation rows: the shipped config without, and the augmented config with all or
    # one of its three augmentations on (the others at prob 0); nothing else differs
    aug = {n: (c, o) for n, c, o in benchmark.SUITES['augmentation']}
    assert aug['mvsdet'] == (benchmark.MV, {}) and aug['mvsdet_aug'] == (benchmark.MV_AUG, {})
    kinds = {'photometric': 'MultiViewPhotometricJitter', 'flip': 'MultiViewHorizontalFlip',
             'rotation': 'MultiViewGlobalRotation'}
    full = _merged(benchmark.MV_AUG, {})
    pipe = full['train_dataloader']['dataset']['pipeline']
    assert [t['type'] for t in pipe[2:5]] == list(kinds.values())
    assert all(t['prob'] > 0 for t in pipe[2:5])
    plain = copy.deepcopy(full)
    plain['train_dataloader']['dataset']['pipeline'] = plain['train_pipeline'] = \
        pipe[:2] + pipe[5:]
    assert plain == tiny  # the augmented config is the shipped one plus the three transforms
    for kind, transform in kinds.items():
        name = f'mvsdet_aug_{kind}_only'
        config, options = aug[name]
        on = [t['type'] for t in _merged(config, options)['train_dataloader']['dataset'][
            'pipeline'][2:5] if t['prob'] > 0]
        assert config == benchmark.MV_AUG and on == [transform], name


@pytest.mark.parametrize('stem', ['synthrooms_main', 'synthrooms_ablations'])
def test_results_rows_record_the_options_that_rebuild_them(stem):
    """Each row of a results file records its config and its complete cfg-options (per seed
    too), and those rebuild exactly the model the benchmark's row of that name trains: nothing
    is merged in behind the file's back."""
    import argparse
    import shlex

    from mmengine.config import DictAction
    benchmark = load_tool('analysis_tools/benchmark.py')
    path = osp.join(ROOT, 'results', stem + '.json')
    if stem != 'synthrooms_main' and not osp.exists(path):
        pytest.skip(f'no {stem}.json in results/')
    out = json.loads(open(path).read())
    suite = {n: (c, o) for n, c, o in benchmark.SUITES[out['suite']]}
    rows = {n: r for n, r in out['methods'].items() if 'same_run_as' not in r}
    assert rows

    def call_options(config, command):
        # what the training call added to every row, as benchmark.py parses it
        args = argparse.ArgumentParser(add_help=False)
        args.add_argument('--volume-center')
        args.add_argument('--cfg-options', nargs='+', action=DictAction, default={})
        a, _ = args.parse_known_args(shlex.split(command)[2:])
        return {**a.cfg_options, **benchmark.volume_center_options(config, a.volume_center)}
    for name, r in rows.items():
        assert name in suite, f'{stem}.json: row {name} is no row of the {out["suite"]} suite'
        config, options = suite[name]
        assert r['config'] == config, name
        for s in r.get('seeds', [r]):
            want = {**options, **call_options(config, s.get('command', out['command']))}
            assert s['config'] == config and s['options'] == want, (name, s['seed'])
        assert r['options'] == want, name
        assert _merged(r['config'], r['options']) == _merged(config, want)


def test_partial_header_names_the_runs_never_trained(tmp_path):
    """A suite trained one ``--only`` at a time stays partial when a run is never trained: its
    Markdown names that run, and
    says "still running" only while every run has figures but more are to come."""
    benchmark = load_tool('analysis_tools/benchmark.py')
    row = dict(iters=2, params=1, train_s_per_iter=1.0, peak_train_gib=1.0,
               test_s_per_scene=1.0, peak_test_gib=1.0, **{'mAP_0.25': 0.5, 'mAP_0.50': 0.25})
    names = [r[0] for r in benchmark.SUITES['main']]
    stem = str(tmp_path / 'synthrooms_main')

    def head(methods, partial):
        out = dict(methods=methods, command='c', git_rev='r', partial=partial)
        benchmark._write_md(stem, 'main', out, 2)
        return (tmp_path / 'synthrooms_main.md').read_text().splitlines()[0]
    assert head({n: row for n in names[:-1]}, True) == \
        f'# SynthRooms main suite (partial: not run: {names[-1]})'
    assert head({n: row for n in names}, True) == '# SynthRooms main suite (partial: still running)'
    assert head({n: row for n in names}, False) == '# SynthRooms main suite'


class _Interrupted(Exception):
    pass


def test_resumed_run_ends_with_the_uninterrupted_weights(tiny_split, tmp_path):
    """A run stopped half-way (one iteration past its iteration-2 checkpoint) and started again
    with ``resume`` ends with the same weights, and the same learning curve, as one that never
    stopped: bitwise, on one thread. (On two, the CPU kernels' reduction order varies between
    runs: two uninterrupted MVSDet-tiny runs differ by 1e-6 in the second iteration's loss, and
    the focal loss grows that to 10 % by the fourth, so only a one-thread run can tell a resume
    fault from rounding.)"""
    import torch
    from mmengine.hooks import Hook
    from mmdet3d.registry import HOOKS
    benchmark = load_tool('analysis_tools/benchmark.py')

    trained = []  # the iterations each run's process trains

    @HOOKS.register_module(force=True)
    class _StopAfter(Hook):
        priority = 'LOWEST'  # after the CheckpointHook has written that iteration

        def __init__(self, at=None):
            self.at = at

        def after_train_iter(self, runner, batch_idx, data_batch=None, outputs=None):
            trained.append(runner.iter)
            if runner.iter + 1 == self.at:
                raise _Interrupted

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        _resume_check(tiny_split, tmp_path, trained, benchmark)
    finally:
        torch.set_num_threads(threads)


def _resume_check(tiny_split, tmp_path, trained, benchmark):
    import torch
    root, _ = tiny_split
    tiny = {f'{s}_dataloader.dataset.ann_file': 'synthrooms_infos_tiny.pkl'
            for s in ('train', 'val', 'test')}
    tiny.update({f'{s}_dataloader.dataset.indices': 1 for s in ('val', 'test')})  # one scene
    # ImVoxelNet-tiny: what is resumed (weights, optimizer, scheduler, iteration, data order) is
    # the same for every model, and it trains 2-3x faster than MVSDet-tiny
    kw = dict(name='imvoxelnet', config='configs/imvoxelnet/imvoxelnet_tiny_synthrooms.py',
              data_root=root, iters=4, seed=0, val_every=2, ckpt_every=2)
    whole = benchmark.run_one(options=tiny, work_dir=str(tmp_path / 'whole'), **kw)
    with pytest.raises(_Interrupted):
        benchmark.run_one(options=dict(tiny, custom_hooks=[dict(type='_StopAfter', at=3)]),
                          work_dir=str(tmp_path / 'split'), **kw)
    assert not (tmp_path / 'split' / 'iter_4.pth').exists()
    assert trained == [0, 1, 2]
    trained.clear()
    resumed = benchmark.run_one(options=dict(tiny, custom_hooks=[dict(type='_StopAfter')]),
                                work_dir=str(tmp_path / 'split'), resume=True, **kw)
    assert trained == [2, 3]  # continued, not restarted
    assert resumed['resumed_from_iter'] == 2 and 'resumed_from_iter' not in whole

    def weights(d):
        return torch.load(tmp_path / d / 'iter_4.pth', map_location='cpu',
                          weights_only=False)['state_dict']
    a, b = weights('whole'), weights('split')
    assert a.keys() == b.keys()
    assert all(torch.equal(a[k], b[k]) for k in a), [k for k in a if not torch.equal(a[k], b[k])]
    assert [p['iter'] for p in whole['curve']] == [p['iter'] for p in resumed['curve']] == [2, 4]
    for p, q in zip(whole['curve'], resumed['curve']):
        assert p.keys() == q.keys() and 'mAP_0.25' in p and 'mAP_0.50' in p
        assert p == q
    assert resumed['mAP_0.25'] == whole['mAP_0.25']


def test_seeds_are_averaged_and_resumed_per_seed(tmp_path, monkeypatch):
    """--seeds: a method's figures are the means over its seeds with <metric>_std and the
    per-seed figures; --resume with one more seed trains only that one. The suite's bookkeeping
    alone: each child run is replaced by a figure that depends on its seed (the training itself
    is what the other tests run)."""
    import statistics
    import types
    benchmark = load_tool('analysis_tools/benchmark.py')
    calls = []

    def fake_run(cmd, **kw):
        seed = int(cmd[cmd.index('--seed') + 1])
        calls.append((seed, cmd[cmd.index('--work-dir') + 1], '--resume' in cmd))
        options = json.loads(cmd[cmd.index('--run-one') + 1])[2]
        r = dict(name='imvoxelnet', options=options, iters=1, params=10,
                 train_s_per_iter=1.0 + seed,
                 peak_train_gib=2.0, git_rev=f'rev{seed}',
                 **{'mAP_0.25': 0.1 * seed, 'mAP_0.50': None})
        return types.SimpleNamespace(returncode=0, stdout='BENCHMARK_RESULT ' + json.dumps(r),
                                     stderr='')
    monkeypatch.setattr(benchmark.subprocess, 'run', fake_run)
    monkeypatch.setattr(benchmark, '_ensure_data', lambda *a: None)
    monkeypatch.setattr(benchmark, 'git_revision', lambda: 'test')
    args = ['--suite', 'main', '--iters', '1', '--out-dir', str(tmp_path), '--work-dir',
            str(tmp_path / 'w'), '--only', 'imvoxelnet', '--seeds']

    def result():
        return json.loads((tmp_path / 'synthrooms_main.json').read_text())
    benchmark.main(args + ['0', '1'])
    out = result()
    m = out['methods']['imvoxelnet']
    assert out['seeds'] == [0, 1] and [s['seed'] for s in m['seeds']] == [0, 1]
    assert [c[1] for c in calls] == [str(tmp_path / 'w' / 'imvoxelnet' / f'seed{i}')
                                     for i in (0, 1)]
    assert m['train_s_per_iter'] == 1.5 and m['train_s_per_iter_std'] == pytest.approx(
        statistics.stdev([1.0, 2.0]))
    assert m['mAP_0.25'] == pytest.approx(0.05) and m['peak_train_gib_std'] == 0
    assert m['mAP_0.50'] is None and m['mAP_0.50_std'] is None  # a seed predicted nothing
    # each seed names the code that trained it; the mean names none (seeds may differ)
    assert [s['git_rev'] for s in m['seeds']] == ['rev0', 'rev1'] and 'git_rev' not in m
    assert all(s['command'].endswith('--seeds 0 1') for s in m['seeds']) and 'command' not in m
    # a resumed suite keeps the file's references as they are
    refs = {'val': {'depth_rmse_scene_constant': 0.8}}
    (tmp_path / 'synthrooms_main.json').write_text(json.dumps(dict(result(), references=refs)))
    calls.clear()
    benchmark.main(args + ['0', '1', '2', '--resume'])
    assert [c[0] for c in calls] == [2] and calls[0][2]  # only the new seed, resumable
    assert result()['references'] == refs
    m2 = result()['methods']['imvoxelnet']
    assert [s['seed'] for s in m2['seeds']] == [0, 1, 2] and m2['seeds'][:2] == m['seeds']
    assert m2['train_s_per_iter'] == 2.0
    # --retrain 1: seed 1 is trained again (its figures replaced), seeds 0 and 2 kept as they are
    calls.clear()
    benchmark.main(args + ['0', '1', '2', '--resume', '--retrain', '1'])
    assert [c[0] for c in calls] == [1] and calls[0][2]
    m3 = result()['methods']['imvoxelnet']
    assert [s['seed'] for s in m3['seeds']] == [0, 1, 2]
    assert m3['seeds'][0] == m2['seeds'][0] and m3['seeds'][2] == m2['seeds'][2]
    assert m3['seeds'][1]['command'].endswith('--retrain 1')
    for bad in (['0', '1', '--retrain', '1'], ['0', '1', '--resume', '--retrain', '2']):
        with pytest.raises(SystemExit, match='--retrain'):
            benchmark.main(args + bad)


def test_score_test_gives_the_runs_own_figures_on_its_split(tiny_split, tmp_path):
    """--score-test: tools/test.py, in its own process, on a finished run's final checkpoint
    file, scores the split the run tested on as the run itself did (its depth RMSE, a continuous
    function of every weight, to rounding), and the suite JSON gains the run's ``test`` figures
    while keeping its training command; a run without its checkpoint is an error naming it."""
    root, _ = tiny_split
    benchmark = load_tool('analysis_tools/benchmark.py')
    tiny = {f'{s}_dataloader.dataset.ann_file': 'synthrooms_infos_tiny.pkl'
            for s in ('train', 'val', 'test')}
    tiny['test_dataloader.dataset.indices'] = 1
    work, out_dir = tmp_path / 'work', tmp_path / 'out'
    r = benchmark.run_one('mvsdet', benchmark.MV, tiny, root, 2, str(work / 'mvsdet'), seed=0,
                          ckpt_every=2)
    out_dir.mkdir()
    suite = dict(suite='main', methods={'mvsdet': dict(r, seed=0)}, iters=2, command='train it',
                 git_rev='trained-at', seeds=[0], partial=True)
    (out_dir / 'synthrooms_main.json').write_text(json.dumps(suite))
    args = ['--suite', 'main', '--iters', '2', '--data-root', root, '--work-dir', str(work),
            '--out-dir', str(out_dir), '--score-test', 'synthrooms_infos_tiny.pkl']
    assert benchmark.main(args) == 0
    out = json.loads((out_dir / 'synthrooms_main.json').read_text())
    assert out['command'] == 'train it' and out['git_rev'] == 'trained-at'
    t = out['methods']['mvsdet']['test']
    assert t['ann_file'] == 'synthrooms_infos_tiny.pkl' and 'tools/test.py' in t['command']
    assert r['depth_rmse'] > 0 and t['depth_rmse'] == pytest.approx(r['depth_rmse'], rel=1e-3)
    for k in ('depth_rmse_best_constant', 'depth_rmse_scene_constant'):  # the same GT pixels
        assert t[k] == pytest.approx(r[k], rel=1e-6)
    for k in ('mAP_0.25', 'mAP_0.50'):
        assert (t[k] is None) == (r[k] is None) and (t[k] is None or abs(t[k] - r[k]) < 0.01)
    # and per class: every class with a GT box in the split, at both thresholds, and only
    # classes of the dataset (mmdet3d reports the classes that are predicted or present)
    import mmengine
    from mvsdet.classes import SCANNET_CLASSES as classes
    infos = mmengine.load(osp.join(root, 'synthrooms_infos_tiny.pkl'))['data_list']
    # the one scene the run tests (indices=1)
    present = {classes[i['bbox_label_3d']] for x in infos[:1] for i in x['instances']}
    keys = {k for k in t if '_AP_' in k}
    assert present and {f'{c}_AP_{th}' for c in present for th in ('0.25', '0.50')} <= keys
    assert keys <= {f'{c}_AP_{th}' for c in classes for th in ('0.25', '0.50')}
    md = (out_dir / 'synthrooms_main.md').read_text()
    assert '--score-test' in md and '| mvsdet | test: synthrooms_infos_tiny.pkl |' in md
    with pytest.raises(SystemExit, match='no final checkpoint of mvsdet'):
        benchmark.main(args[:7] + [str(tmp_path / 'elsewhere')] + args[8:])
    with pytest.raises(SystemExit, match=r"no finished run \['nerfdet'\]"):
        benchmark.main(args + ['--only', 'nerfdet'])
    # over seeds: the means and sample deviations of the per-seed test figures
    m = benchmark._mean_test([{'test': {'ann_file': 'a', 'mAP_0.25': 0.1, 'mAP_0.50': None}},
                              {'test': {'ann_file': 'a', 'mAP_0.25': 0.3, 'mAP_0.50': 0.2}}])
    assert m['mAP_0.25'] == pytest.approx(0.2) and m['mAP_0.25_std'] == pytest.approx(0.02 ** 0.5)
    assert m['mAP_0.50'] is None and m['mAP_0.50_std'] is None and m['ann_file'] == 'a'


def test_score_test_seeds_scores_only_those_seeds(tmp_path, monkeypatch):
    """--score-test --seeds 2: only seed 2's checkpoint is scored; seeds 0 and 1 keep the test
    figures recorded when their (since deleted) checkpoints were scored, and the method's test
    mean is over all three. A seed outside --seeds without test figures, or a --seeds seed the
    run never finished, is an error naming it."""
    benchmark = load_tool('analysis_tools/benchmark.py')
    scored = []

    def fake_score(config, options, data_root, ckpt, ann_file, work_dir, per_class=False):
        scored.append(ckpt)
        return {'ann_file': ann_file, 'mAP_0.25': 0.6, 'mAP_0.50': 0.3, 'depth_rmse': 0.9}

    monkeypatch.setattr(benchmark, 'score_test', fake_score)
    monkeypatch.setattr(benchmark, '_final_checkpoint',
                        lambda work, name, seed, iters: f'{name}/seed{seed}/iter_{iters}.pth')
    old = {'ann_file': 't.pkl', 'mAP_0.25': 0.3, 'mAP_0.50': 0.1, 'depth_rmse': 0.6}
    seeds = [dict(seed=s, config='c.py', options=None, **{'mAP_0.25': 0.5})
             for s in (0, 1, 2)]
    seeds[0]['test'], seeds[1]['test'] = dict(old), dict(old, **{'mAP_0.25': 0.6})
    suite = dict(suite='main', iters=2, command='train it', git_rev='r', seeds=[0, 1, 2],
                 partial=True, methods={'nerfdet': dict(config='c.py', seeds=seeds)})
    (tmp_path / 'synthrooms_main.json').write_text(json.dumps(suite))
    (tmp_path / 't.pkl').write_bytes(b'')
    args = ['--suite', 'main', '--iters', '2', '--data-root', str(tmp_path), '--out-dir',
            str(tmp_path), '--score-test', 't.pkl', '--only', 'nerfdet']
    with pytest.raises(SystemExit, match=r'nerfdet has no finished seed \[3\]'):
        benchmark.main(args + ['--seeds', '2', '3'])
    assert benchmark.main(args + ['--seeds', '2']) == 0
    assert scored == ['nerfdet/seed2/iter_2.pth']
    r = json.loads((tmp_path / 'synthrooms_main.json').read_text())['methods']['nerfdet']
    assert [x['test']['mAP_0.25'] for x in r['seeds']] == [0.3, 0.6, 0.6]
    assert r['test']['mAP_0.25'] == pytest.approx(0.5) and r['test']['depth_rmse'] == \
        pytest.approx(0.7)
    del r['seeds'][1]['test']
    (tmp_path / 'synthrooms_main.json').write_text(json.dumps(dict(suite, methods={'nerfdet': r})))
    with pytest.raises(SystemExit, match=r'nerfdet seed \[1\] has no test figures yet'):
        benchmark.main(args + ['--seeds', '2'])


def test_score_test_options_rebuild_the_runs_config():
    """Every option of the suites, passed to tools/test.py as --cfg-options words (parsed by
    mmengine's DictAction, as tools/test.py does), merges into the config exactly as the run's
    ``cfg.merge_from_dict(options)`` did, dict-valued ones (the warp loss) included; an option
    that the words cannot carry is an error naming it."""
    import argparse

    from mmengine.config import Config, DictAction
    benchmark = load_tool('analysis_tools/benchmark.py')
    runs = [r for suite in benchmark.SUITES.values() for r in suite]
    assert any(isinstance(v, dict) for _, _, o in runs for v in o.values())
    parser = argparse.ArgumentParser()
    parser.add_argument('--cfg-options', nargs='+', action=DictAction)
    for name, config, options in runs:
        if not options:
            continue
        want = Config.fromfile(osp.join(ROOT, config))
        want.merge_from_dict(options)
        words = benchmark._cfg_options(options)
        got = Config.fromfile(osp.join(ROOT, config))
        got.merge_from_dict(parser.parse_args(['--cfg-options', *words]).cfg_options)
        assert got.to_dict() == want.to_dict(), name
    assert benchmark._cfg_options({'model.warp_loss': dict(type='L', loss_weight=3.0)}) == [
        'model.warp_loss.type=L', 'model.warp_loss.loss_weight=3.0']
    for bad in ({}, [dict(a=1)]):
        with pytest.raises(SystemExit, match='model.x='):
            benchmark._cfg_options({'model.x': bad})


def test_cfg_options_reach_every_run_and_its_row(tmp_path, monkeypatch):
    """--cfg-options: each child run gets the row's own options and then these, its row records
    them, and --resume refuses a file whose rows were trained with other options. The children
    are replaced by a figure (the training is what the other tests run)."""
    import types
    benchmark = load_tool('analysis_tools/benchmark.py')
    sent = []

    def fake_run(cmd, **kw):
        name, config, options = json.loads(cmd[cmd.index('--run-one') + 1])
        sent.append((name, options))
        r = dict(name=name, config=config, options=options, iters=1, params=10,
                 train_s_per_iter=1.0, git_rev='rev', **{'mAP_0.25': 0.1, 'mAP_0.50': 0.0})
        return types.SimpleNamespace(returncode=0, stdout='BENCHMARK_RESULT ' + json.dumps(r),
                                     stderr='')
    monkeypatch.setattr(benchmark.subprocess, 'run', fake_run)
    monkeypatch.setattr(benchmark, '_ensure_data', lambda *a: None)
    monkeypatch.setattr(benchmark, 'git_revision', lambda: 'test')
    own = {n: o for n, _, o in benchmark.SUITES['main']}
    assert own['mvsdet_no_warp'] == {'model.warp_loss': None}
    args = ['--suite', 'main', '--iters', '1', '--out-dir', str(tmp_path), '--work-dir',
            str(tmp_path / 'w'), '--only', 'mvsdet_no_warp', 'imvoxelnet']
    benchmark.main(args + ['--cfg-options', 'model.channels_last_3d=True'])
    want = {n: {**own[n], 'model.channels_last_3d': True} for n in ('mvsdet_no_warp',
                                                                     'imvoxelnet')}
    assert sent == list(want.items())
    out = json.loads((tmp_path / 'synthrooms_main.json').read_text())
    assert {n: out['methods'][n]['options'] for n in want} == want
    assert '--cfg-options model.channels_last_3d=True' in out['command']
    with pytest.raises(SystemExit, match="run 'mvsdet_no_warp' was trained with the options"):
        benchmark.main(args + ['--resume'])
    sent.clear()
    benchmark.main(args + ['--resume', '--cfg-options', 'model.channels_last_3d=True'])
    assert sent == []  # the same options: both rows kept


def test_score_as_ood_test_keeps_the_test_figures(tmp_path, monkeypatch):
    """--score-as ood_test: the figures of a second test split go under ``ood_test`` (per seed,
    and their mean), beside the ``test`` ones, which stay as they were; the markdown lists both
    splits and val."""
    benchmark = load_tool('analysis_tools/benchmark.py')

    def fake_score(config, options, data_root, ckpt, ann_file, work_dir, per_class=False):
        return {'ann_file': ann_file, 'mAP_0.25': 0.2 + 0.1 * int(ckpt[-1]),
                'mAP_0.50': 0.1, 'depth_rmse': 0.9}
    monkeypatch.setattr(benchmark, 'score_test', fake_score)
    monkeypatch.setattr(benchmark, '_final_checkpoint',
                        lambda work, name, seed, iters: f'{name}/iter_{iters}/seed{seed}')
    test = {'ann_file': 't.pkl', 'mAP_0.25': 0.5, 'mAP_0.50': 0.3, 'depth_rmse': 0.6}
    seeds = [dict(seed=s, config='c.py', options=None, test=dict(test), **{'mAP_0.25': 0.55})
             for s in (0, 1)]
    suite = dict(suite='main', iters=2, command='train it', git_rev='r', seeds=[0, 1],
                 partial=True, methods={'mvsdet': dict(config='c.py', seeds=seeds,
                                                       test=dict(test), **{'mAP_0.25': 0.55})})
    (tmp_path / 'synthrooms_main.json').write_text(json.dumps(suite))
    (tmp_path / 'ood.pkl').write_bytes(b'')
    assert benchmark.main(['--suite', 'main', '--iters', '2', '--data-root', str(tmp_path),
                           '--out-dir', str(tmp_path), '--score-test', 'ood.pkl',
                           '--score-as', 'ood_test']) == 0
    r = json.loads((tmp_path / 'synthrooms_main.json').read_text())['methods']['mvsdet']
    assert [x['ood_test']['mAP_0.25'] for x in r['seeds']] == pytest.approx([0.2, 0.3])
    assert r['ood_test']['mAP_0.25'] == pytest.approx(0.25) and r['ood_test']['ann_file'] == \
        'ood.pkl'
    assert r['test'] == test and all(x['test'] == test for x in r['seeds'])
    md = (tmp_path / 'synthrooms_main.md').read_text()
    assert '| mvsdet | test: t.pkl |' in md and '| mvsdet | ood_test: ood.pkl |' in md
    assert '| mvsdet | val |' in md


def test_style_guards_the_data_root_and_the_resumed_suite(tmp_path):
    from mvsdet.data_tools.synthrooms import create_split
    bench = load_tool('analysis_tools/benchmark.py')
    root = str(tmp_path / 'data')
    for split in ('train', 'val'):
        create_split(root, split, 1, 2, seed=1, workers=1, progress=False, style='v2')
    with pytest.raises(SystemExit, match='a SynthRooms v2 split, this call gives --style v1'):
        bench._ensure_data(root, False, 'v1')
    bench._ensure_data(root, False, 'v2')  # its own style: nothing to generate, nothing refused
    out = tmp_path / 'out'
    out.mkdir()
    (out / 'synthrooms_main.json').write_text(json.dumps(dict(iters=3000, methods={})))
    for style in (['--style', 'v2'], []):  # v2 is the default
        with pytest.raises(SystemExit, match='holds SynthRooms v1 runs, this call gives '
                                              '--style v2'):
            bench.main(['--suite', 'main', '--data-root', root, '--out-dir', str(out), '--resume',
                        *style])


def test_jobs_train_side_by_side_with_a_share_of_the_cores(tmp_path, monkeypatch):
    """--jobs 2: two child runs at once, each told to use half the cores; the figures are the
    ones --jobs 1 gives, plus side_by_side on each seed."""
    import threading
    import types
    benchmark = load_tool('analysis_tools/benchmark.py')
    lock, state = threading.Lock(), dict(now=0, peak=0, threads=set())

    def fake_run(cmd, env=None, **kw):
        with lock:
            state['now'] += 1
            state['peak'] = max(state['peak'], state['now'])
            state['threads'].add(None if env is None else env.get('OMP_NUM_THREADS'))
        import time
        time.sleep(0.3)
        with lock:
            state['now'] -= 1
        seed = int(cmd[cmd.index('--seed') + 1])
        name, _, options = json.loads(cmd[cmd.index('--run-one') + 1])
        r = dict(name=name, options=options, iters=1, params=10, train_s_per_iter=1.0,
                 git_rev='r', **{'mAP_0.25': 0.1 * seed + (0.5 if name == 'nerfdet' else 0)})
        return types.SimpleNamespace(returncode=0, stdout='BENCHMARK_RESULT ' + json.dumps(r),
                                     stderr='')
    monkeypatch.setattr(benchmark.subprocess, 'run', fake_run)
    monkeypatch.setattr(benchmark, '_ensure_data', lambda *a: None)
    monkeypatch.setattr(benchmark, 'git_revision', lambda: 'test')
    outs = {}
    for jobs in (1, 2):
        state.update(now=0, peak=0, threads=set())
        out = tmp_path / f'j{jobs}'
        benchmark.main(['--suite', 'main', '--iters', '1', '--out-dir', str(out), '--work-dir',
                        str(tmp_path / 'w'), '--only', 'imvoxelnet', 'nerfdet', '--seeds', '0', '1',
                        '--jobs', str(jobs)])
        outs[jobs] = json.loads((out / 'synthrooms_main.json').read_text())['methods']
        assert state['peak'] == jobs
        assert state['threads'] == ({None} if jobs == 1 else {str(max(1, (os.cpu_count() or 1) // 2))})
    for name in ('imvoxelnet', 'nerfdet'):
        one, two = outs[1][name], outs[2][name]
        assert [s['seed'] for s in two['seeds']] == [0, 1]
        assert two['side_by_side'] == 2 and all(s['side_by_side'] == 2 for s in two['seeds'])
        assert 'side_by_side' not in one and not any('side_by_side' in s for s in one['seeds'])
        strip = lambda m: {k: v for k, v in m.items() if k not in ('seeds', 'side_by_side')}  # noqa: E731
        assert strip(one) == strip(two) and one['mAP_0.25'] == pytest.approx(
            0.05 + (0.5 if name == 'nerfdet' else 0))


def test_volume_center_options_reach_every_loader():
    """--volume-center cameras|views: one recorded option per loader, which merged into the
    config sets exactly the VolumeOrigin transforms' centre (the aug config has more transforms);
    without the flag, no option: the config's own centre."""
    from mmengine.config import Config
    benchmark = load_tool('analysis_tools/benchmark.py')
    assert benchmark.volume_center_options('configs/mvsdet/mvsdet_tiny_synthrooms.py', None) == {}
    for config in ('configs/mvsdet/mvsdet_tiny_synthrooms.py', 'configs/mvsdet/mvsdet_tiny_synthrooms_aug.py',
                   'configs/imvoxelnet/imvoxelnet_tiny_synthrooms.py'):
        for center in ('cameras', 'views'):
            opts = benchmark.volume_center_options(config, center)
            assert len(opts) == 3 and set(opts.values()) == {center}
            cfg = Config.fromfile(osp.join(ROOT, config))
            cfg.merge_from_dict(opts)
            for loader in ('train_dataloader', 'val_dataloader', 'test_dataloader'):
                ts = [t for t in cfg[loader].dataset.pipeline if t['type'] == 'VolumeOrigin']
                assert [t.get('center') for t in ts] == [center]


def test_a_second_writer_of_a_suite_json_is_refused(tmp_path):
    """Each writer holds the suite in memory and writes all of it after every run, so a second
    one (scoring while another trains, say) would lose figures: it must stop before writing, and
    the lock must end with the call that held it."""
    import fcntl

    import pytest
    benchmark = load_tool('analysis_tools/benchmark.py')
    stem = str(tmp_path / 'synthrooms_main')
    (tmp_path / 'synthrooms_main.json').write_text('{"iters": 1, "methods": {}}')
    (tmp_path / 'x.pkl').write_bytes(b'')  # --score-test checks that its split exists
    other = open(stem + '.json.lock', 'a')  # the other writer (flock: per open file)
    fcntl.flock(other, fcntl.LOCK_EX | fcntl.LOCK_NB)
    args = ['--iters', '1', '--out-dir', str(tmp_path), '--work-dir', str(tmp_path / 'w')]
    with pytest.raises(SystemExit, match='another benchmark.py writes it'):
        benchmark.main(args + ['--score-test', 'x.pkl', '--data-root', str(tmp_path)])
    with pytest.raises(SystemExit, match='another benchmark.py writes it'):
        benchmark.main(args + ['--only', 'imvoxelnet', '--data-root', str(tmp_path)])
    assert (tmp_path / 'synthrooms_main.json').read_text() == '{"iters": 1, "methods": {}}'
    other.close()
    # free again, and released by each call: two scoring calls in a row both get past the lock
    for _ in range(2):
        with pytest.raises(SystemExit, match='no finished run'):
            benchmark.main(args + ['--score-test', 'x.pkl', '--data-root', str(tmp_path),
                                   '--only', 'mvsdet'])
