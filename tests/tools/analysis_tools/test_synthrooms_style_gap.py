"""tools/analysis_tools/synthrooms_style_gap.py: one row per v2 addition alone, and tables whose
ratios and per-class differences are the JSON's own figures."""
from .. import load_tool


def test_rows_turn_on_each_addition_alone():
    gap = load_tool('analysis_tools/synthrooms_style_gap.py')
    from mvsdet.data_tools.synthrooms_v2 import ITEMS
    rows = gap.rows()
    assert rows[:2] == [('v1', 'v1', None), ('v2_none', 'v2', ())]
    assert rows[-2:] == [('v2', 'v2', None), ('ood', 'ood', None)]
    assert [r[2] for r in rows[2:-2]] == [(i,) for i in ITEMS]


def test_tables_read_their_figures_from_the_rows():
    gap = load_tool('analysis_tools/synthrooms_style_gap.py')
    row = lambda name, m, chair: dict(release='mvsdet', row=name, **{  # noqa: E731
        'mAP_0.25': m, 'mAP_0.50': m / 2, 'depth_rmse': 0.5, 'depth_rmse_scene_constant': 0.8,
        'chair_AP_0.25': chair, 'door_AP_0.25': 0.5})
    out = dict(commands=['python x'], git_rev='abc', note='n', rows={
        'mvsdet/v1': row('v1', 0.6, 0.9), 'mvsdet/v2_none': row('v2_none', 0.5, 0.9),
        'mvsdet/v2': row('v2', 0.45, 0.6),
        'mvsdet/ood': row('ood', 0.3, 0.2)})
    md = gap.table(out)
    assert '| mvsdet | ood | 0.300 | 0.150 | 0.500 | 0.800 | 0.50 | 0.60 |' in md
    assert '| mvsdet | v2 | 0.450 | 0.225 | 0.500 | 0.800 | 0.75 | 0.90 |' in md
    per_class = md[md.index('AP@0.25 per class'):]
    # chair loses most, so it comes first; the difference is ood - v1
    assert per_class.index('| chair |') < per_class.index('| door |')
    assert '| chair | 0.900 | 0.600 | 0.200 | -0.700 |' in md


def test_sealed_rows_score_the_suites_test_splits_without_generating(tmp_path, monkeypatch):
    import json
    import pickle
    import types

    import pytest
    gap = load_tool('analysis_tools/synthrooms_style_gap.py')
    sealed = tmp_path / 'v2'
    sealed.mkdir()
    out = str(tmp_path / 'gap.json')
    argv = ['--sealed-root', str(sealed), '--rows', 'v2_test', 'ood_test', '--out', out,
            '--data-root', str(tmp_path / 'gap')]
    with pytest.raises(SystemExit, match='no synthrooms_infos_test.pkl'):
        gap.main(argv)
    with pytest.raises(SystemExit):  # a sealed row without --sealed-root is refused
        gap.main(['--rows', 'ood_test', '--out', out])
    for name in ('synthrooms_infos_test.pkl', 'synthrooms_infos_ood_test.pkl'):
        (sealed / name).write_bytes(pickle.dumps({'name': name}))
    calls = []

    def score_test(config, options, data_root, ckpt, ann_file, work_dir, per_class=False):
        calls.append((data_root, ann_file, per_class))
        return {'mAP_0.25': 0.25 if 'ood' in ann_file else 0.5, 'mAP_0.50': 0.1}
    bench = types.SimpleNamespace(score_test=score_test,
                                  volume_center_options=lambda config, origin: {})
    monkeypatch.setattr(gap, '_benchmark', lambda: bench)
    ckpt = tmp_path / 'release.pth'  # stands for the released file: only its bytes are read
    ckpt.write_bytes(b'release 1')
    monkeypatch.setitem(gap.RELEASES, 'mvsdet', (gap.RELEASES['mvsdet'][0], str(ckpt)))
    import mvsdet.data_tools.synthrooms as synthrooms
    monkeypatch.setattr(synthrooms, 'create_split', lambda *a, **k: pytest.fail('generated'))
    assert gap.main(argv) == 0
    import os.path as osp
    rel = osp.relpath(str(sealed), gap.ROOT)  # where tools/test.py runs
    assert calls == [(rel, 'synthrooms_infos_test.pkl', True),
                     (rel, 'synthrooms_infos_ood_test.pkl', True)]
    rows = json.load(open(out))['rows']
    from mvsdet.engine.provenance import file_sha256
    assert rows['mvsdet/ood_test']['options']['ann_sha256'] == file_sha256(
        str(sealed / 'synthrooms_infos_ood_test.pkl'))
    assert rows['mvsdet/ood_test']['options']['checkpoint_sha256'] == file_sha256(str(ckpt))
    assert rows['mvsdet/v2_test']['mAP_0.25'] == 0.5
    assert gap.main(argv) == 0 and len(calls) == 2  # same options: kept, not scored again
    ckpt.write_bytes(b'release 2')  # a new release: both rows scored again
    assert gap.main(argv) == 0 and len(calls) == 4
    (sealed / 'synthrooms_infos_test.pkl').write_bytes(b'regenerated')
    assert gap.main(argv) == 0 and calls[-1][1] == 'synthrooms_infos_test.pkl'
