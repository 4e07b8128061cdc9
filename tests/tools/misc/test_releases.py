"""The released checkpoints in checkpoints/ against the README's table of them and the suite
file they were published from: the sha256, the run and seed, and every score cell."""
import hashlib
import json
import os
import os.path as osp
import re

import pytest
import torch

ROOT = osp.dirname(osp.dirname(osp.dirname(osp.dirname(osp.abspath(__file__)))))


def _readme_releases():
    """The rows of the README's "Released checkpoints" table -> dicts of its columns."""
    with open(osp.join(ROOT, 'README.md')) as f:
        text = f.read()
    section = text[text.index('## Released checkpoints'):]
    section = section[:section.index('\n## ', 1)]
    rows = [ln for ln in section.splitlines() if ln.startswith('| `')]
    header = next(ln for ln in section.splitlines() if ln.startswith('| file |'))
    keys = [c.strip() for c in header.strip('|').split('|')]
    return [dict(zip(keys, (c.strip() for c in ln.strip('|').split('|')))) for ln in rows]


RELEASES = _readme_releases()


def test_every_checkpoint_file_has_a_readme_row():
    listed = {r['file'].strip('`') for r in RELEASES}
    present = {f for f in os.listdir(osp.join(ROOT, 'checkpoints'))
               if f.endswith('.pth')}
    assert RELEASES and listed == present


def _cell(figures):
    """A split's figures as the README writes them: mAP@0.25 / mAP@0.5 / depth RMSE."""
    depth = figures.get('depth_rmse')
    return ' / '.join([f"{figures['mAP_0.25']:.3f}", f"{figures['mAP_0.50']:.3f}",
                       '-' if depth is None else f'{depth:.3f}'])


@pytest.mark.parametrize('row', RELEASES, ids=[r['file'].strip('`') for r in RELEASES])
def test_release_matches_its_readme_row_and_the_suite(row):
    path = osp.join(ROOT, 'checkpoints', row['file'].strip('`'))
    with open(path, 'rb') as f:
        assert hashlib.sha256(f.read()).hexdigest() == row['sha256'].strip('`')
    meta = torch.load(path, map_location='cpu', weights_only=False)['meta']
    scores = meta['scores']
    run, seed = re.fullmatch(r'`(\w+)`, seed (\d+)', row['the run']).groups()
    assert (scores['run'], scores['seed']) == (run, int(seed))
    assert meta['config_path'] == 'configs/' + row['config'].strip('`')
    # the scores the release carries are the ones the suite recorded for that run and seed
    with open(osp.join(ROOT, scores['suite'])) as f:
        recorded = json.load(f)['methods'][run]
    rec = next(s for s in recorded.get('seeds', [recorded]) if s['seed'] == int(seed))
    assert scores['options'] == rec['options']
    for split, col in (('val', 'val'), ('test', 'test'), ('ood_test', 'ood test')):
        want = rec if split == 'val' else rec[split]
        for k in ('mAP_0.25', 'mAP_0.50', 'depth_rmse'):
            assert scores[split].get(k) == want.get(k), (split, k)
        assert row[col] == _cell(scores[split]), (row['file'], col)
