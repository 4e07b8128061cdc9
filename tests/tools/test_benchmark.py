"""tools/benchmark.py --quick: every method of the main suite trains, tests and is recorded."""
import json
import os.path as osp
import subprocess
import sys

ROOT = osp.dirname(osp.dirname(osp.dirname(osp.abspath(__file__))))


def test_main_suite_quick(tmp_path):
    r = subprocess.run([sys.executable, osp.join(ROOT, 'tools/benchmark.py'), '--suite', 'main',
                        '--quick', '--iters', '2', '--out-dir', str(tmp_path)],
                       capture_output=True, text=True, cwd=ROOT)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    out = json.loads((tmp_path / 'synthrooms_main_quick.json').read_text())
    assert set(out['methods']) == {'mvsdet', 'nerfdet', 'imvoxelnet'}
    assert out['git_rev'] and 'tools/benchmark.py' in out['command']
    for name, m in out['methods'].items():
        assert m['iters'] == 2 and m['params'] > 0 and m['train_s_per_iter'] > 0
        assert m['peak_train_gib'] > 0 and m['test_s_per_scene'] > 0
        for k in ('mAP_0.25', 'mAP_0.50'):
            assert m[k] is None or 0 <= m[k] <= 1
    assert out['methods']['mvsdet']['depth_rmse'] > 0  # only MVSDet predicts depth
    assert 'depth_rmse' not in out['methods']['imvoxelnet']
    assert (tmp_path / 'synthrooms_main_quick.md').read_text().count('\n|') >= 4
