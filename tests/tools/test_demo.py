"""tools/demo.py (`make demo`) end to end on a tiny split: generation, the releases, a short run."""
import os.path as osp
import re
import subprocess
import sys

ROOT = osp.dirname(osp.dirname(osp.dirname(osp.abspath(__file__))))


def _demo(out, *args):
    r = subprocess.run([sys.executable, osp.join(ROOT, 'tools', 'demo.py'), '--out', str(out),
                        '--train-scenes', '2', '--val-scenes', '1', '--views', '14', *args],
                       capture_output=True, text=True, cwd=ROOT)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    return r.stdout


def _table_row(text, title):
    """The first Markdown data row after the line starting with ``title`` -> its numbers."""
    after = text[text.index(title):]
    row = [ln for ln in after.splitlines() if ln.startswith('  | ') and '---' not in ln][1]
    return [float(x) for x in re.findall(r'[0-9]+\.[0-9]+', row)]


def test_demo_generates_scores_the_releases_and_trains(tmp_path):
    out = _demo(tmp_path, '--epochs', '1')
    assert 'generating SynthRooms v2 train: 2 scenes x 14 views (seed 1)' in out
    assert 'scenes: 2 train / 1 val, 14 frames each' in out
    # the released MVSDet-tiny, scored now: mAPs in [0, 1], depth against its per-scene constant
    m25, m50, rmse, const = _table_row(out, '[demo] released MVSDet-tiny')
    assert 0 <= m50 <= m25 <= 1 and rmse > 0 and const > 0
    assert 'the releases side by side on val_0000' in out
    assert 'trained 2 iterations (1 epochs x 2 scenes' in out
    m25, m50, rmse, const, absrel, _ = _table_row(out, '[demo] MVSDet-tiny on SynthRooms val')
    assert 0 <= m50 <= m25 <= 1 and rmse > 0 and absrel > 0
    for png in ('gt_boxes_views.png', 'gt_boxes_bev.png', 'val_0000_compare.png'):
        assert open(tmp_path / png, 'rb').read(8) == b'\x89PNG\r\n\x1a\n', png
    # a second call reuses the generated splits of its style
    again = _demo(tmp_path, '--skip-train')
    assert 'synthrooms_v2/synthrooms_infos_train.pkl exists, reusing it' in again
    assert ' iterations (' not in again and '--skip-train: no training run' in again
