"""tools/benchmark.py --quick: every method of the main suite trains, tests and is recorded."""
import json
import os.path as osp
import subprocess
import sys

ROOT = osp.dirname(osp.dirname(osp.dirname(osp.abspath(__file__))))


def test_main_suite_quick(tmp_path):
    # mvsdet_no_render is mvsdet with render_head=None, tested elsewhere; the GT-supervised
    # diagnostic runs, to exercise its loss through the Runner
    names = ['mvsdet', 'nerfdet', 'imvoxelnet', 'mvsdet_gt_depth_supervised']
    r = subprocess.run([sys.executable, osp.join(ROOT, 'tools/benchmark.py'), '--suite', 'main',
                        '--quick', '--iters', '2', '--out-dir', str(tmp_path), '--only', *names],
                       capture_output=True, text=True, cwd=ROOT)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    out = json.loads((tmp_path / 'synthrooms_main_quick.json').read_text())
    assert set(out['methods']) == set(names)
    assert out['git_rev'] and 'tools/benchmark.py' in out['command']
    for name, m in out['methods'].items():
        assert m['iters'] == 2 and m['params'] > 0 and m['train_s_per_iter'] > 0
        assert m['peak_train_gib'] > 0 and m['test_s_per_scene'] > 0
        for k in ('mAP_0.25', 'mAP_0.50'):
            assert m[k] is None or 0 <= m[k] <= 1
    mv = out['methods']['mvsdet']
    assert mv['depth_rmse'] > 0 and mv['depth_rmse_best_constant'] > 0  # only MVSDet has depth
    assert 'depth_rmse' not in out['methods']['imvoxelnet']
    assert (tmp_path / 'synthrooms_main_quick.md').read_text().count('\n|') >= 5


def test_ablation_runs_are_deduplicated_resumed_and_tabled(tmp_path):
    def bench(*names, resume=False):
        r = subprocess.run([sys.executable, osp.join(ROOT, 'tools/benchmark.py'), '--suite',
                            'ablations', '--quick', '--iters', '1', '--out-dir', str(tmp_path),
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
