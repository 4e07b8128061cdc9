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
    assert out['gmac_per_iter'] > 0
    assert out['gmac_per_s'] == pytest.approx(out['gmac_per_iter'] / out['total_s'])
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


def test_variants_run_side_by_side_and_are_recorded(tiny_split, tmp_path, capsys):
    """Two settings of one config in one process: each has its own figures and options, the
    speedup is the first's time over each one's, and --record merges the before / after keys
    into the file beside what it held."""
    import json
    root, _ = tiny_split
    rec = tmp_path / 'profile.json'
    rec.write_text(json.dumps({'other_s_per_iter_before': 1.0}))
    threads = torch.get_num_threads()
    try:
        assert _tool().main(['--data-root', root, '--batches', '1', '--repeats', '1',
                             '--threads', '1', '--work-dir', str(tmp_path),
                             '--cfg-options',
                             'train_dataloader.dataset.ann_file=synthrooms_infos_tiny.pkl',
                             '--variant', 'with_render',
                             '--variant', 'no_render', 'model.render_head=None',
                             '--record', str(rec), '--name', 'tiny']) == 0
    finally:
        torch.set_num_threads(threads)
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-2])
    v = out['variants']
    assert list(v) == ['with_render', 'no_render']
    assert v['with_render']['options'] == {} and v['no_render']['options'] == {
        'model.render_head': None}
    assert all(x['total_s'] > 0 and x['forward_modules_s']['backbone'] > 0 for x in v.values())
    assert out['speedup']['with_render'] == 1.0
    assert out['speedup']['no_render'] == pytest.approx(
        v['with_render']['total_s'] / v['no_render']['total_s'])
    assert out['command'].startswith('python tools/analysis_tools/profile_train_iter.py')
    got = json.loads(rec.read_text())
    assert got['other_s_per_iter_before'] == 1.0
    assert got['tiny_s_per_iter_before'] == v['with_render']['total_s']
    assert got['tiny_s_per_iter_after'] == v['no_render']['total_s']
    assert got['tiny_speedup'] == pytest.approx(out['speedup']['no_render'])
    assert got['tiny']['variants'] == v


def test_record_needs_two_variants(tmp_path):
    with pytest.raises(SystemExit, match='exactly two --variant'):
        _tool().main(['--data-root', str(tmp_path), '--record', str(tmp_path / 'x.json'),
                      '--name', 'x', '--variant', 'a'])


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
    fp32 = [c[0] for c in _tool().ceiling_cases(**small) if c[0].endswith('_fp32')]
    assert [k for k in got if k.endswith('_fp32')] == fp32
    assert sum(k.endswith('_bf16') for k in got) == 3
    for v in got.values():
        assert v['s'] > 0 and abs(v['gmac_per_s'] - v['macs'] / v['s'] / 1e9) < 1e-9


def test_profile_rejects_negative_ops(tmp_path):
    with pytest.raises(SystemExit, match='--ops >= 0'):
        _tool().main(['--data-root', str(tmp_path), '--ops', '-1'])


def test_profile_names_a_missing_split(tmp_path):
    with pytest.raises(SystemExit, match='no train split there'):
        _tool().main(['--data-root', str(tmp_path)])
