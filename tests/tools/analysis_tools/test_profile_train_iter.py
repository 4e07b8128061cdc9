"""tools/analysis_tools/profile_train_iter.py: the phases and the per-module forward times of a training
iteration, its costliest operators, and a missing split named (in this process: the tool's work
is the model's)."""

import pytest
import torch

from .. import load_tool


def _tool():
    profile_train_iter = load_tool('analysis_tools/profile_train_iter.py')
    return profile_train_iter


def test_profile_reports_phases_and_modules(tiny_split, tmp_path, capsys):
    import json
    root, _ = tiny_split
    threads = torch.get_num_threads()
    try:
        assert _tool().main(['--data-root', root, '--batches', '1', '--repeats', '1',
                             '--threads', '1', '--ops', '6', '--work-dir', str(tmp_path),
                             '--cfg-options',
                             'train_dataloader.dataset.ann_file=synthrooms_infos_tiny.pkl']) == 0
    finally:
        torch.set_num_threads(threads)
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert out['iters'] == 1 and out['threads'] == 1 and out['total_s'] > 0
    assert abs(out['total_s'] - out['forward_s'] - out['backward_s'] - out['step_s']) < 1e-9
    mods = out['forward_modules_s']
    for name in ('backbone', 'depth_neck', 'backprojector', 'neck_3d', 'bbox_head'):
        assert mods[name] > 0, name
    assert abs(sum(mods.values()) - out['forward_s']) < 1e-9
    # the operator table: the 6 costliest by self time, costliest first; a training step of
    # this model spends most in convolutions, so they lead the table; self times are disjoint
    # parts of the step's wall time on its one thread
    ops = out['ops']
    assert len(ops) == 6 and all(o['self_s'] > 0 and o['calls'] >= 1 for o in ops)
    assert [o['self_s'] for o in ops] == sorted((o['self_s'] for o in ops), reverse=True)
    assert any('convolution' in o['op'] for o in ops[:3]), [o['op'] for o in ops]
    assert sum(o['self_s'] for o in ops) <= out['total_s']
    assert any(o['input_shapes'] for o in ops)


def test_ceiling_counts_macs_as_torch_does():
    """Each ceiling case's multiply-accumulates against torch's own FLOP counter (2 FLOPs per
    multiply-accumulate; backward included), and the measured rates are finite and positive."""
    from torch.utils.flop_counter import FlopCounterMode
    small = dict(n=256, grid=(10, 10, 4))  # bf16 is emulated (slow) on CPUs without its kernels
    for name, run, macs in _tool().ceiling_cases(**small):
        with FlopCounterMode(display=False) as counter:
            run()
        assert counter.get_total_flops() == 2 * macs, name
    threads = torch.get_num_threads()
    try:
        torch.set_num_threads(1)
        got = _tool().ceiling(repeats=1, **small)
    finally:
        torch.set_num_threads(threads)
    from mvsdet.models.precision import bf16_native
    assert got.pop('bf16_native') is bf16_native()
    assert [k for k in got] == [c[0] for c in _tool().ceiling_cases(**small)]
    assert sum(k.endswith('_bf16') for k in got) == sum(k.endswith('_fp32') for k in got) == 3
    for v in got.values():
        assert v['s'] > 0 and abs(v['gmac_per_s'] - v['macs'] / v['s'] / 1e9) < 1e-9


def test_profile_rejects_negative_ops(tmp_path):
    with pytest.raises(SystemExit, match='--ops >= 0'):
        _tool().main(['--data-root', str(tmp_path), '--ops', '-1'])


def test_profile_names_a_missing_split(tmp_path):
    with pytest.raises(SystemExit, match='no train split there'):
        _tool().main(['--data-root', str(tmp_path)])
