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
