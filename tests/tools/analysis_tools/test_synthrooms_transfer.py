"""tools/analysis_tools/synthrooms_transfer.py: figures averaged over seeds by hand, the median
seed, the classes that lose most first, errors naming the missing field, and the lifting of a
checkpoint whose weight is 1 on every seen voxel (AUC exactly 0.5)."""
import json
import os.path as osp

import pytest
import torch

from .. import load_tool


def _tool():
    return load_tool('analysis_tools/synthrooms_transfer.py')


def _split(ann, m, chair, door=None):
    x = {'ann_file': ann, 'mAP_0.25': m, 'mAP_0.50': m / 2, 'depth_rmse': 0.5,
         'depth_rmse_scene_constant': 1.0, 'chair_AP_0.25': chair, 'chair_AP_0.50': 0.0}
    if door is not None:
        x['door_AP_0.25'] = door
    return x


def _run(config, tests, oods, vals):
    return dict(config=config, options=None, seeds=[
        dict(seed=s, config=config, options=None, test=t, ood_test=o, **{'mAP_0.25': v})
        for s, (t, o, v) in enumerate(zip(tests, oods, vals))])


def test_figures_are_seed_means_and_the_worst_class_comes_first(tmp_path):
    tool = _tool()
    run = _run('c.py', [_split('t.pkl', 0.6, 0.9, 0.4), _split('t.pkl', 0.4, 0.7)],
               [_split('o.pkl', 0.3, 0.2, 0.4), _split('o.pkl', 0.2, 0.4)], [0.5, 0.7])
    fig = tool.split_figures(run, 'suite.json', 'mvsdet')
    assert fig['test']['mAP_0.25'] == pytest.approx(0.5)
    assert fig['ood_test']['chair_AP_0.25'] == pytest.approx(0.3)
    assert fig['test']['door_AP_0.25'] == pytest.approx(0.4)  # the one seed that reports it
    assert fig['ood_test']['ann_file'] == 'o.pkl'
    t = tool.transfer(fig)
    assert t['mAP_0.25'] == pytest.approx((0.5, 0.25, 0.5))
    assert t['chair_AP_0.25'] == pytest.approx((0.8, 0.3, 0.375))
    # the lower middle of an even count; of three, the middle one by val mAP@0.25
    assert tool.median_seed(run) == 0
    run['seeds'].append(dict(run['seeds'][0], seed=2, **{'mAP_0.25': 0.9}))
    assert tool.median_seed(run) == 1
    md = tool.table(dict(commands=['python x'], git_rev='r', suite='s.json', suite_git_rev='q',
                         scenes=3, rows={'mvsdet': dict(figures=fig)}))
    assert '| mvsdet | ood / test | 0.50 | 0.50 | 1.00 | | | |' in md
    assert '| mvsdet | test | 0.500 | 0.250 | 0.500 | 0.50 | - | - |' in md
    per_class = md[md.index('AP@0.25 per class'):]
    assert per_class.index('| chair |') < per_class.index('| door |')
    assert '| chair | 0.800 -> 0.300 | -0.500 |' in md
    assert '| door | 0.400 -> 0.400 | +0.000 |' in md


def test_missing_figures_name_the_run_and_the_field():
    tool = _tool()
    run = _run('c.py', [_split('t.pkl', 0.6, 0.9)], [_split('o.pkl', 0.3, 0.2)], [0.5])
    del run['seeds'][0]['ood_test']
    with pytest.raises(SystemExit, match=r'suite.json: run .mvsdet. seed \[0\] has no '
                                         r'"ood_test".*--score-as ood_test'):
        tool.split_figures(run, 'suite.json', 'mvsdet')
    run['seeds'][0]['ood_test'] = {'ann_file': 'o.pkl', 'mAP_0.25': 0.3}
    with pytest.raises(SystemExit, match='"ood_test" has no per-class figures'):
        tool.split_figures(run, 'suite.json', 'mvsdet')


def test_lifting_of_the_median_seed_and_the_resumed_run(tiny_split, tiny_model, tmp_path,
                                                        monkeypatch):
    """ImVoxelNet's lifting weighs every seen voxel 1, so both AUCs are exactly 0.5; a second
    call with the same checkpoint keeps the figures without measuring again."""
    root, _ = tiny_split
    tool = _tool()
    cfg = 'configs/imvoxelnet/imvoxelnet_tiny_synthrooms.py'
    work = tmp_path / 'work'
    for seed in (0, 1):
        (work / 'imvoxelnet' / f'seed{seed}').mkdir(parents=True)
        torch.manual_seed(seed)
        torch.save(dict(state_dict=tiny_model(cfg, seed=seed).state_dict(), meta={'seed': seed}),
                   str(work / 'imvoxelnet' / f'seed{seed}' / 'iter_2.pth'))
    ann = 'synthrooms_infos_tiny.pkl'
    run = _run(cfg, [_split(ann, 0.6, 0.9)] * 2, [_split(ann, 0.3, 0.2)] * 2, [0.7, 0.4])
    suite = tmp_path / 'suite.json'
    suite.write_text(json.dumps(dict(suite='main', iters=2, git_rev='q',
                                     methods={'imvoxelnet': run})))
    out = tmp_path / 'transfer.json'
    args = ['--suite', str(suite), '--methods', 'imvoxelnet', '--bound', '--work-dir', str(work),
            '--data-root', root, '--scenes', '1', '--out', str(out)]
    assert tool.main(args) == 0
    r = json.loads(out.read_text())['rows']['imvoxelnet']
    lift = r['lifting']
    assert lift['seed'] == 1 and lift['checkpoint'].endswith(osp.join('seed1', 'iter_2.pth'))
    for split in ('test', 'ood_test'):
        assert lift[split]['auc_surface_vs_free'] == 0.5
        assert lift[split]['auc_surface_vs_behind'] == 0.5 and lift[split]['n_surface'] > 0
    assert (tmp_path / 'transfer.md').read_text().count('| imvoxelnet | test |') == 1

    def never(*args, **kwargs):
        raise AssertionError('measured again')
    monkeypatch.setattr(tool, '_load_sibling', lambda name: {
        'benchmark': load_tool('analysis_tools/benchmark.py'),
        'diagnose_lifting': type('M', (), {'measure': never})}[name])
    assert tool.main(args) == 0
    assert json.loads(out.read_text())['rows']['imvoxelnet']['lifting'] == lift
    with pytest.raises(SystemExit, match=r"no run \['nerfdet'\]"):
        tool.main(args[:2] + ['--methods', 'nerfdet'] + args[4:])
