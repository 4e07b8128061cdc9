"""tools/train.py and tools/test.py as a user runs them (subprocesses, real Runner checkpoints)."""
import os
import os.path as osp
import subprocess
import sys

ROOT = osp.dirname(osp.dirname(osp.dirname(osp.abspath(__file__))))
CFG = osp.join(ROOT, 'tests/engine/toy_config.py')


def _run(tool, *args):
    # as mmdet3d's dist_train.sh does, the repo root goes on PYTHONPATH for custom_imports
    env = dict(os.environ, PYTHONPATH=ROOT + os.pathsep + os.environ.get('PYTHONPATH', ''))
    r = subprocess.run([sys.executable, osp.join(ROOT, 'tools', tool), *args],
                       capture_output=True, text=True, cwd=ROOT, env=env)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    return r.stdout + r.stderr


def test_train_resume_and_test(tmp_path):
    wd = str(tmp_path / 'wd')
    _run('train.py', CFG, '--work-dir', wd, '--cfg-options', 'train_cfg.max_iters=3')
    assert osp.exists(osp.join(wd, 'iter_3.pth'))
    out = _run('train.py', CFG, '--work-dir', wd, '--resume')
    assert 'resumed epoch: 0, iter: 3' in out and osp.exists(osp.join(wd, 'iter_6.pth'))
    assert '[1][4/8]' in out and '[1][1/8]' not in out  # continues at iteration 4
    out = _run('test.py', CFG, osp.join(wd, 'iter_6.pth'), '--work-dir', str(tmp_path / 't'))
    assert 'mse:' in out
