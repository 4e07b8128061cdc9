"""tools/analysis_tools/results_table.py: the cells are the files' figures, the depth ratio is the
RMSE over the same split's per-scene constant, rows without test figures are left out."""
import json
import os.path as osp

import pytest

from .. import load_tool


def _row(name, val, test, seeds=(0, 1), options=None):
    return dict(name=name, options=options or {}, seeds=[dict(seed=s) for s in seeds],
                test=test, **val)


def test_cells_ratios_and_rows():
    rt = load_tool('analysis_tools/results_table.py')
    main = dict(methods={
        'imvoxelnet': _row('imvoxelnet', {'mAP_0.25': 0.4, 'mAP_0.50': 0.2},
                           {'mAP_0.25': 0.45, 'mAP_0.25_std': 0.01, 'mAP_0.50': 0.25,
                            'mAP_0.50_std': 0.02}),
        'mvsdet': _row('mvsdet', {'mAP_0.25': 0.5, 'mAP_0.50': 0.3, 'depth_rmse': 0.4},
                       {'mAP_0.25': 0.55, 'mAP_0.25_std': 0.03, 'mAP_0.50': 0.35,
                        'mAP_0.50_std': 0.04, 'depth_rmse': 0.45}, seeds=(0, 1, 2)),
        'mvsdet_paper': dict(name='mvsdet_paper', options={}, **{'mAP_0.25': 0.1})},  # no test
        references=dict(val=dict(depth_rmse_scene_constant=0.8),
                        test=dict(depth_rmse_scene_constant=0.9)))
    bound = dict(methods={'gt_depth': _row(
        'gt_depth', {'mAP_0.25': 0.6, 'mAP_0.50': 0.4, 'depth_rmse': 0.9},
        {'mAP_0.25': 0.65, 'mAP_0.50': 0.45, 'depth_rmse': 0.95},
        options={'model.proposals_from_gt_depth': True})}, references={})
    lines = rt.table(main, bound).splitlines()
    body = [ln for ln in lines[2:] if ln.startswith('|')]
    assert [ln.split('|')[2].strip() for ln in body] == ['`mvsdet`', '`imvoxelnet`',
                                                         '`gt_depth`']
    mv = [c.strip() for c in body[0].split('|')[3:-1]]
    assert mv == ['3', '0.550 ± 0.030 (0.500)', '0.350 ± 0.040 (0.300)', '0.450 (0.400)',
                  f'{0.45 / 0.9:.2f} ({0.4 / 0.8:.2f})']
    imv = [c.strip() for c in body[1].split('|')[3:-1]]
    assert imv[1:] == ['0.450 ± 0.010 (0.400)', '0.250 ± 0.020 (0.200)', '-', '-']
    # the bound places at GT depth: its neck's depth is not what it uses
    assert [c.strip() for c in body[2].split('|')[-3:-1]] == ['-', '-']
    assert 'test 0.900 m, val 0.800 m' in lines[-1]


def test_ood_columns_are_the_ood_figures_over_their_own_references():
    rt = load_tool('analysis_tools/results_table.py')
    test = {'mAP_0.25': 0.5, 'mAP_0.50': 0.3, 'depth_rmse': 0.4, 'depth_rmse_scene_constant': 0.8}
    ood = {'mAP_0.25': 0.4, 'mAP_0.25_std': 0.02, 'mAP_0.50': 0.2, 'depth_rmse': 0.6,
           'depth_rmse_scene_constant': 1.2}
    main = dict(methods={'mvsdet': dict(_row('mvsdet', {'mAP_0.25': 0.5}, test), ood_test=ood),
                         'nerfdet': _row('nerfdet', {'mAP_0.25': 0.3}, test)}, references={})
    lines = rt.table(main).splitlines()
    assert lines[0].endswith('| ood / test @0.25 | ood RMSE / per-scene constant |')
    mv = [c.strip() for c in lines[2].split('|')[3:-1]]
    assert mv[5:] == ['0.400 ± 0.020', '0.200', f'{0.4 / 0.5:.2f}', f'{0.6 / 1.2:.2f}']
    assert [c.strip() for c in lines[3].split('|')[-5:-1]] == ['-'] * 4  # never scored there
    assert all(ln.count('|') == lines[0].count('|') for ln in lines[:4])
    # one seed has no spread: its recorded std of 0 is not printed as one
    one = dict(_row('mvsdet', {'mAP_0.25': 0.5}, dict(test, **{'mAP_0.25_std': 0.0}), seeds=(0,)),
               ood_test=ood)
    cells = [c.strip() for c in rt.table(dict(methods={'mvsdet': one}, references={}))
             .splitlines()[2].split('|')[3:-1]]
    assert cells[:2] == ['1', '0.500 (0.500)'] and cells[5] == '0.400'
    # without any ood figures the table keeps its columns
    del main['methods']['mvsdet']['ood_test']
    assert 'ood' not in rt.table(main)


def test_the_bound_comes_from_the_same_benchmark(tmp_path, capsys):
    """--ablations defaults to the file beside --main, and a bound trained on other data is
    refused rather than shown as this benchmark's."""
    rt = load_tool('analysis_tools/results_table.py')
    test = {'mAP_0.25': 0.5, 'mAP_0.50': 0.3}
    main = dict(methods={'mvsdet': _row('mvsdet', {'mAP_0.25': 0.5}, test)}, references={},
                data_root='data/synthrooms_v2')
    bound = dict(methods={'gt_depth': _row('gt_depth', {'mAP_0.25': 0.6}, dict(test, **{
        'mAP_0.25': 0.7}), options={'model.proposals_from_gt_depth': True})}, references={},
        data_root=osp.join(rt.ROOT, 'data', 'synthrooms_v2'))  # the same root, spelt absolute
    (tmp_path / 'synthrooms_main.json').write_text(json.dumps(main))
    (tmp_path / 'synthrooms_ablations.json').write_text(json.dumps(bound))
    assert rt.main(['--main', str(tmp_path / 'synthrooms_main.json')]) == 0
    assert '`gt_depth`' in capsys.readouterr().out
    bound['data_root'] = 'data/synthrooms'
    (tmp_path / 'synthrooms_ablations.json').write_text(json.dumps(bound))
    with pytest.raises(SystemExit) as e:
        rt.main(['--main', str(tmp_path / 'synthrooms_main.json')])
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert 'synthrooms_ablations.json' in err and "data_root 'data/synthrooms'" in err
    # no ablation suite beside it: the main rows alone
    (tmp_path / 'synthrooms_ablations.json').unlink()
    assert rt.main(['--main', str(tmp_path / 'synthrooms_main.json')]) == 0
    assert '`gt_depth`' not in capsys.readouterr().out
