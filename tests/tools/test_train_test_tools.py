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


def test_published_checkpoint_tests_as_the_original(tmp_path):
    """tools/misc/publish_checkpoint.py: the release drops the optimizer state, adds the config, the
    commit and the scores to its meta, prints its real sha256, and tools/test.py scores it as the
    training checkpoint."""
    import hashlib
    import json
    import re

    import torch
    wd = str(tmp_path / 'wd')
    _run('train.py', CFG, '--work-dir', wd, '--cfg-options', 'train_cfg.max_iters=3')
    src, dst = osp.join(wd, 'iter_3.pth'), str(tmp_path / 'release' / 'toy.pth')
    scores = tmp_path / 'scores.json'
    scores.write_text(json.dumps({'mse': 1.5}))
    out = _run('misc/publish_checkpoint.py', src, dst, '--config', CFG, '--scores', str(scores))
    res = json.loads(out.strip().splitlines()[-1])
    with open(dst, 'rb') as f:
        data = f.read()
    assert res['sha256'] == hashlib.sha256(data).hexdigest() and res['bytes'] == len(data)
    rel, full = torch.load(dst, weights_only=False), torch.load(src, weights_only=False)
    assert 'optimizer' in full and set(rel) == {'meta', 'state_dict'}
    assert rel['meta']['scores'] == {'mse': 1.5} and rel['meta']['source_iter'] == 3
    assert rel['meta']['config'] == open(CFG).read()
    for k, v in full['state_dict'].items():
        assert torch.equal(rel['state_dict'][k], v), k

    def mse(ckpt):
        text = _run('test.py', CFG, ckpt, '--work-dir', str(tmp_path / 't'))
        return re.findall(r'mse: ([0-9.e+-]+)', text)[-1]
    assert mse(dst) == mse(src)
    env = dict(os.environ, PYTHONPATH=ROOT)
    r = subprocess.run([sys.executable, osp.join(ROOT, 'tools', 'misc', 'publish_checkpoint.py'),
                        src, str(tmp_path / 'big.pth'), '--config', CFG, '--max-mb', '1e-6'],
                       capture_output=True, text=True, cwd=ROOT, env=env)
    assert r.returncode == 2 and 'above --max-mb' in r.stderr
    assert not osp.exists(tmp_path / 'big.pth')
    # --suite: the scores are the run's recorded figures for that seed, nothing typed in
    suite = tmp_path / 'synthrooms_main.json'
    seed1 = dict(seed=1, iters=3, options={'k': 1}, **{'mAP_0.25': 0.3, 'mAP_0.50': 0.1},
                 test={'mAP_0.25': 0.2, 'ann_file': 't.pkl', 'command': 'python tools/test.py x',
                       'mAP_0.25_per_class_left_out': 1.0},
                 ood_test={'mAP_0.25': 0.1})
    seed0 = dict(seed1, seed=0, **{'mAP_0.25': 0.9})
    suite.write_text(json.dumps(dict(style='v2', data_root='data/x', iters=3, methods=dict(
        toy=dict(seeds=[seed0, seed1])))))
    dst2 = str(tmp_path / 'release' / 'toy2.pth')
    _run('misc/publish_checkpoint.py', src, dst2, '--config', CFG, '--suite', str(suite),
         '--run', 'toy', '--seed', '1')
    sc = torch.load(dst2, weights_only=False)['meta']['scores']
    assert sc['run'] == 'toy' and sc['seed'] == 1 and sc['style'] == 'v2' and sc['iters'] == 3
    assert sc['val'] == {'mAP_0.25': 0.3, 'mAP_0.50': 0.1} and sc['options'] == {'k': 1}
    assert sc['test'] == {'mAP_0.25': 0.2, 'ann_file': 't.pkl', 'command': 'python tools/test.py x'}
    assert sc['ood_test'] == {'mAP_0.25': 0.1}
    tool = osp.join(ROOT, 'tools', 'misc', 'publish_checkpoint.py')
    for extra, msg in ((['--seed', '2'], 'has no seed 2'),
                       (['--seed', '1', '--scores', str(scores)], 'without --scores')):
        r = subprocess.run([sys.executable, tool, src, str(tmp_path / 'bad.pth'), '--config', CFG,
                            '--suite', str(suite), '--run', 'toy', *extra],
                           capture_output=True, text=True, cwd=ROOT, env=env)
        assert r.returncode == 2 and msg in r.stderr, r.stderr
        assert not osp.exists(tmp_path / 'bad.pth')
