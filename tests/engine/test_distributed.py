"""tools/dist_train.sh: 2 CPU ranks (gloo) of mmengine's DDP Runner on the tiny config.

* Ranks fed different scenes end with bit-identical parameters (gradients are all-reduced).
* Losses and parameters equal those of one process with the same total batch (2 scenes per step).
  The head normalises by the positive count averaged over ranks (mmdet's reduce_mean), which is
  exactly the single-process batch-2 normalisation; the 3D neck's BatchNorm, however, sees one
  scene per rank but both in one process, so for this comparison both ranks get the same scene
  (then the batch statistics agree too). The two compute the same gradients in another
  summation order, so parameters are compared by how far each tensor's update differs, relative to
  the update itself (float noise: < 1 %), not element by element against its value.
* Both checks fail on a broken all-reduce (gradients kept local; summed instead of averaged).
"""
import os
import os.path as osp
import pickle
import socket
import subprocess
import sys

import pytest
import torch

ROOT = osp.dirname(osp.dirname(osp.dirname(osp.abspath(__file__))))
TINY = osp.join(ROOT, 'configs/mvsdet/mvsdet_tiny_synthrooms.py')


def _free_port():
    with socket.socket() as s:
        s.bind(('127.0.0.1', 0))
        return s.getsockname()[1]


def _config(tmp_path, root, ann_file='synthrooms_infos_tiny.pkl', name='tiny_dist.py',
            fault=None):
    # deterministic data (no random views / origin shift, no shuffling) so that the single
    # process sees exactly the scenes the two ranks see: rank r takes scenes r, r + 2, ...
    text = f"""
_base_ = [{TINY!r}]
custom_imports = dict(imports=['mvsdet', 'tests.engine.rank_record_hook'],
                      allow_failed_imports=False)
custom_hooks = [dict(type='RankRecordHook', fault={fault!r})]
train_pipeline = [
    dict(type='MultiViewSampleViews', num_views=6, num_target_views=2, mode='even'),
    dict(type='LoadMultiViewImages', load_depth=True),
    dict(type='MultiViewResizePad', img_scale=(120, 160), target_scale=(60, 80)),
    dict(type='VolumeOrigin', z_center=1.6),
    dict(type='PackMultiViewInputs'),
]
train_dataloader = dict(sampler=dict(shuffle=False), dataset=dict(
    data_root={root!r}, ann_file={ann_file!r}, pipeline=train_pipeline))
train_cfg = dict(_delete_=True, type='IterBasedTrainLoop', max_iters=2, val_interval=1000)
val_cfg = None
val_dataloader = None
val_evaluator = None
test_cfg = None
test_dataloader = None
test_evaluator = None
param_scheduler = []
# SGD, not the config's AdamW: Adam divides by the gradient's own magnitude, so float-level noise
# in near-zero gradients becomes full-size steps and parameters could not be compared
optim_wrapper = dict(optimizer=dict(_delete_=True, type='SGD', lr=0.01, momentum=0.9))
default_hooks = dict(checkpoint=dict(interval=1000, by_epoch=False, save_best=None),
                     logger=dict(interval=1))
log_processor = dict(by_epoch=False)
"""
    path = tmp_path / name
    path.write_text(text)
    return str(path)


def _env():
    env = dict(os.environ, PYTHONPATH=ROOT + os.pathsep + os.environ.get('PYTHONPATH', ''),
               OMP_NUM_THREADS='1', PORT=str(_free_port()), PYTHON=sys.executable)
    return env


def _run(cmd, env):
    p = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=900)
    assert p.returncode == 0, p.stdout[-3000:] + p.stderr[-3000:]


def _dist(cfg, work_dir, env):
    _run(['bash', osp.join(ROOT, 'tools/dist_train.sh'), cfg, '2', '--work-dir', str(work_dir)],
         env)
    return [torch.load(work_dir / f'rank{r}.pt', weights_only=False) for r in (0, 1)]


def _assert_ranks_in_sync(r0, r1):
    """Ranks fed different scenes start and end with bit-identical parameters, having moved."""
    for k in r0['init']:
        assert torch.equal(r0['init'][k], r1['init'][k]), k
    assert any(not torch.equal(r0['init'][k], r0['params'][k]) for k in r0['init'])
    for k in r0['params']:
        assert torch.equal(r0['params'][k], r1['params'][k]), k


def _assert_matches_one_process(d, one):
    """Rank d's losses and parameter updates equal the single process's, up to summation order:
    over all parameters together |update_d - update_1| <= 1 % of |update_1| (a halved or doubled
    gradient is off by 50-100 %), and per tensor <= 2 % of its own update plus 1e-5 of the whole."""
    for k in d['init']:  # both started from the same seeded weights
        assert torch.equal(d['init'][k], one['init'][k]), k
    for i in range(2):  # iteration 2 sees the first update
        assert d['losses'][i].keys() == one['losses'][i].keys()
        for k, v in one['losses'][i].items():
            assert d['losses'][i][k] == pytest.approx(v, rel=1e-4 if i == 0 else 1e-3,
                                                      abs=1e-6), (i, k)
    upd = {k: (one['params'][k] - one['init'][k]).double() for k in one['params']}
    err = {k: (d['params'][k] - one['params'][k]).double() for k in one['params']}
    tot = sum(float(u.square().sum()) for u in upd.values()) ** 0.5
    diff = sum(float(e.square().sum()) for e in err.values()) ** 0.5
    assert tot > 0 and diff <= 0.01 * tot, (diff, tot)
    # the floor, 1e-5 of the whole update, covers tensors that barely move (a bias before a
    # BatchNorm: exact gradient 0, rounding noise only), where 2 % of their own update is below
    # float resolution
    for k in upd:
        assert err[k].norm() <= 0.02 * upd[k].norm() + 1e-5 * tot, (
            k, float(err[k].norm()), float(upd[k].norm()), tot)


def _pairs_split(tmp_path, root):
    """The info file with each of the first two scenes twice: rank r of 2 takes a then b."""
    with open(osp.join(root, 'synthrooms_infos_tiny.pkl'), 'rb') as f:
        info = pickle.load(f)
    a, b = info['data_list'][:2]
    info['data_list'] = [a, a, b, b]
    dup = tmp_path / 'infos_pairs.pkl'
    with open(dup, 'wb') as f:
        pickle.dump(info, f)
    return str(dup)


def test_two_cpu_ranks_stay_identical_and_match_one_process(tiny_split, tmp_path):
    root, _ = tiny_split
    env = _env()
    # 1. different scenes per rank (rank r takes scenes r, r + 2): parameters stay identical
    r0, r1 = _dist(_config(tmp_path, root), tmp_path / 'dist', env)
    assert r0['wrapped'] == r1['wrapped'] == 'MMDistributedDataParallel'
    assert r0['scenes'] == [['tiny_0000'], ['tiny_0002']]
    assert r1['scenes'] == [['tiny_0001'], ['tiny_0003']]
    assert r0['losses'][0]['loss_render'] != r1['losses'][0]['loss_render']  # different data
    _assert_ranks_in_sync(r0, r1)

    # 2. the same total batch: 2 ranks x 1 scene vs 1 process x 2 scenes, scene a then scene b
    dup = _pairs_split(tmp_path, root)
    cfg = _config(tmp_path, root, dup, 'tiny_pairs.py')
    d0, d1 = _dist(cfg, tmp_path / 'dist_pairs', env)
    _run([sys.executable, osp.join(ROOT, 'tools/train.py'), cfg, '--work-dir',
          str(tmp_path / 'single'), '--cfg-options', 'train_dataloader.batch_size=2'], env)
    one = torch.load(tmp_path / 'single' / 'rank0.pt', weights_only=False)
    assert one['wrapped'] != 'MMDistributedDataParallel'
    assert one['scenes'] == [['tiny_0000'] * 2, ['tiny_0001'] * 2]
    assert d0['scenes'] == d1['scenes'] == [['tiny_0000'], ['tiny_0001']]
    _assert_matches_one_process(d0, one)
    _assert_matches_one_process(d1, one)

    # 3. the checks catch a broken all-reduce: gradients kept per rank break the ranks' sync,
    # summed instead of averaged they break the match with one process
    f0, f1 = _dist(_config(tmp_path, root, name='tiny_local.py', fault='local'),
                   tmp_path / 'dist_local', env)
    with pytest.raises(AssertionError):
        _assert_ranks_in_sync(f0, f1)
    s0, _ = _dist(_config(tmp_path, root, dup, 'tiny_sum.py', fault='sum'),
                  tmp_path / 'dist_sum', env)
    with pytest.raises(AssertionError):
        _assert_matches_one_process(s0, one)
