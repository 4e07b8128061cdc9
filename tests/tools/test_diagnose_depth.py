"""tools/diagnose_depth.py on a generated scene: it runs, and its figures are consistent."""
import json
import os.path as osp
import subprocess
import sys

ROOT = osp.dirname(osp.dirname(osp.dirname(osp.abspath(__file__))))


def _run(root, *extra):
    r = subprocess.run([sys.executable, osp.join(ROOT, 'tools/diagnose_depth.py'),
                        osp.join(ROOT, 'configs/mvsdet/mvsdet_tiny_synthrooms.py'), '--data-root',
                        root, '--ann-file', 'synthrooms_infos_tiny.pkl', '--scenes', '1', *extra],
                       capture_output=True, text=True, cwd=ROOT)
    assert r.returncode == 0, r.stderr[-3000:]
    return json.loads(r.stdout.strip().splitlines()[-1])['mean']


def test_diagnose_depth_reports_matching_and_constants(tiny_split):
    root, _ = tiny_split
    base = _run(root)
    for k in ('covisible', 'rgb_within1', 'rgb_within1_seen', 'const_within1', 'net_within1'):
        assert 0 <= base[k] <= 1, k
    assert base['const_rmse'] > 0 and base['rgb_rmse'] > 0
    # matching on another map / with more neighbours: own constant rows at that size
    other = _run(root, '--match-size', '60x80', '--neighbors', '3')
    assert 0 <= other['rgb_const_within1'] <= 1 and other['rgb_const_rmse'] > 0
    # the network rows do not change (the untrained net is seeded); the constant at 60x80 is
    # the same scene's depth spread sampled finer
    assert other['net_rmse'] == base['net_rmse'] and other['const_rmse'] == base['const_rmse']
    assert abs(other['rgb_const_rmse'] - base['const_rmse']) < 0.1 * base['const_rmse']
    r = subprocess.run([sys.executable, osp.join(ROOT, 'tools/diagnose_depth.py'), 'x.py',
                        '--match-size', '60by80'], capture_output=True, text=True, cwd=ROOT)
    assert r.returncode == 2 and '--match-size expects HxW' in r.stderr
