"""The converged results as Markdown tables: test means +- std over seeds, val means in brackets.

    python tools/analysis_tools/results_table.py [--table main|ps_sw|planes]
                                                 [--main results/synthrooms_main.json]
                                                 [--ablations FILE]

``main``: every row of the main suite's JSON that has test figures, in the suite's order, then the
GT-depth placement bound (``gt_depth`` of the ablation suite). --ablations defaults to the
``synthrooms_ablations.json`` beside --main, and a suite trained on other data (another
``data_root``) is refused: a bound from another benchmark would read as this one's. ``ps_sw``: the
paper's PS / SW table; ``planes``: its table of plane counts with and without the Gaussian branch
(rows that are the same configuration as a main-suite row are read from it). Depth columns give the
RMSE and its ratio to the per-scene constant depth of the same split (the main file's
``references``, or the row's own ``depth_rmse_scene_constant`` where it reported one). Where a row
was also scored on the out-of-distribution test split (``ood_test``), the table gains its mAP, its
mAP@0.25 over test's and its depth ratio. Every figure is read from the files; nothing is typed in.
"""
import argparse
import json
import os.path as osp
import sys

ROOT = osp.dirname(osp.dirname(osp.dirname(osp.abspath(__file__))))
# the main table's order: the method, its variants, the baselines, the bound
LABELS = {
    'mvsdet': '**MVSDet-tiny**, as configured',
    'mvsdet_paper': 'MVSDet-tiny, the paper\'s recipe',
    'mvsdet_aug': 'MVSDet-tiny with the training augmentations',
    'mvsdet_no_warp': 'MVSDet-tiny without the warp loss',
    'mvsdet_warp3': 'MVSDet-tiny, warp loss at weight 3',
    'mvsdet_no_render': 'MVSDet-tiny without the render branch',
    'mvsdet_no_warp_no_render': 'MVSDet-tiny without warp loss and render branch',
    'nerfdet': 'NeRF-Det-tiny',
    'imvoxelnet': 'ImVoxelNet-tiny',
    'gt_depth': 'GT-depth placement bound (diagnostic)',
}


def _scene_constant(suite: dict, row: dict, split: str):
    """The per-scene constant RMSE of ``split`` ('test' or 'val') for ``row``."""
    own = (row['test'] if split == 'test' else row).get('depth_rmse_scene_constant')
    if own is not None:
        return own
    return (suite.get('references') or {}).get(split, {}).get('depth_rmse_scene_constant')


def _cell(test, val, key, fmt, sd=True):
    t, v = test.get(key), val.get(key)
    if t is None:
        return '-'
    s = fmt.format(t)
    if sd and test.get(key + '_std') is not None:
        s += ' ± ' + fmt.format(test[key + '_std'])
    return s + (f' ({fmt.format(v)})' if v is not None else '')


# the ablation tables: (row label, the file that holds the run, its row there)
ABLATION_TABLES = {
    'ps_sw': [('ps0_sw0: the expected depth as the one proposal, weight 1', 'ablations', 'ps0_sw0'),
              ('ps1_sw0: top-3 proposals, every accepted view weighs 1', 'ablations', 'ps1_sw0'),
              ('ps0_sw1: the expected depth, weighted by the max probability', 'ablations',
               'ps0_sw1'),
              ('ps1_sw1: PS + SW', 'main', 'mvsdet_no_warp_no_render')],
    'planes': [('M = 12, no Gaussian branch', 'main', 'mvsdet_no_warp_no_render'),
               ('M = 12, Gaussian branch', 'main', 'mvsdet_no_warp'),
               ('M = 16, no Gaussian branch', 'ablations', 'M16_gs0'),
               ('M = 16, Gaussian branch', 'ablations', 'M16_gs1')],
}


def rows(main: dict, bound: dict = None, items=None):
    """-> list of (name, label, seeds, cells) for the rows with test figures; ``items``: a list of
    (name, row, label) instead of the main suite's rows and the bound."""
    out = []
    if items is None:
        order = [n for n in LABELS if n in main['methods']] + \
            [n for n in main['methods'] if n not in LABELS]
        items = [(n, main['methods'][n], LABELS.get(n, n)) for n in order]
        if bound and 'gt_depth' in bound['methods']:
            items.append(('gt_depth', bound['methods']['gt_depth'], LABELS['gt_depth']))
    suite = main
    for name, r, label in items:
        if 'test' not in r or 'same_run_as' in r:
            continue
        seeds = [s['seed'] for s in r.get('seeds', [r])]
        sd = len(seeds) > 1  # one seed has no spread (the suite records a std of 0 for it)
        cells = [_cell(r['test'], r, 'mAP_0.25', '{:.3f}', sd),
                 _cell(r['test'], r, 'mAP_0.50', '{:.3f}', sd)]
        if (r.get('options') or {}).get('model.proposals_from_gt_depth'):
            # it places features at the GT depth: the neck's own depth is not what it uses
            cells += ['-', '-']
        else:
            ratio = {}
            for split, x in (('test', r['test']), ('val', r)):
                c = _scene_constant(suite, r, split)
                if x.get('depth_rmse') is not None and c:
                    ratio[split] = x['depth_rmse'] / c
            cells += [_cell(r['test'], r, 'depth_rmse', '{:.3f}', sd=False),
                      _cell({'r': ratio.get('test')}, {'r': ratio.get('val')}, 'r', '{:.2f}',
                            sd=False)]
        out.append((name, label, seeds, cells + _ood_cells(r, sd)))
    return out


def _ood_cells(r, sd=True):
    """The out-of-distribution test split's cells: mAP@0.25 and @0.5 (means, +- std with
    ``sd``), the ratio of its mAP@0.25 to test's, and its depth RMSE over its own per-scene
    constant; [] for a row never scored there."""
    if 'ood_test' not in r:
        return []
    o, t = r['ood_test'], r['test']
    ratio = (o['mAP_0.25'] / t['mAP_0.25']
             if o.get('mAP_0.25') is not None and t.get('mAP_0.25') else None)
    depth = None
    if (not (r.get('options') or {}).get('model.proposals_from_gt_depth')
            and o.get('depth_rmse') is not None and o.get('depth_rmse_scene_constant')):
        depth = o['depth_rmse'] / o['depth_rmse_scene_constant']
    return [_cell(o, {}, 'mAP_0.25', '{:.3f}', sd), _cell(o, {}, 'mAP_0.50', '{:.3f}', sd),
            _cell({'r': ratio}, {}, 'r', '{:.2f}', sd=False),
            _cell({'r': depth}, {}, 'r', '{:.2f}', sd=False)]


def _data_root(suite: dict):
    """The suite's data_root as one spelling: relative ones are relative to the repository."""
    d = suite.get('data_root')
    return None if d is None else osp.normpath(osp.join(ROOT, d))


def table(main: dict, bound: dict = None, which: str = 'main') -> str:
    if bound is not None and _data_root(bound) != _data_root(main):
        raise ValueError(f"the ablation suite's data_root {bound.get('data_root')!r} is not the "
                         f"main suite's {main.get('data_root')!r}: one table holds one benchmark")
    items = None
    if which != 'main':
        files = dict(main=main, ablations=bound)
        items = [(name, files[f]['methods'][name], label) for label, f, name in
                 ABLATION_TABLES[which] if name in files[f]['methods']]
    got = rows(main, bound, items)
    ood = any(len(cells) > 4 for _, _, _, cells in got)
    head = ['row', 'name', 'seeds', 'mAP@0.25', 'mAP@0.5', 'depth RMSE (m)',
            'RMSE / per-scene constant']
    if ood:
        head += ['ood mAP@0.25', 'ood mAP@0.5', 'ood / test @0.25', 'ood RMSE / per-scene constant']
    lines = ['| ' + ' | '.join(head) + ' |', '|' + ' --- |' * len(head)]
    for name, label, seeds, cells in got:
        cells = cells + ['-'] * (len(head) - 3 - len(cells))
        lines.append(f'| {label} | `{name}` | {len(seeds)} | ' + ' | '.join(cells) + ' |')
    refs = main.get('references') or {}
    note = ', '.join(f"{s} {refs[s]['depth_rmse_scene_constant']:.3f} m"
                     for s in ('test', 'val') if s in refs)
    if note:
        lines.append('')
        lines.append(f'Per-scene constant depth RMSE: {note}.')
    return '\n'.join(lines)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument('--table', choices=['main', *ABLATION_TABLES], default='main')
    p.add_argument('--main', default=osp.join(ROOT, 'results/synthrooms_main.json'))
    p.add_argument('--ablations', default=None,
                   help='the ablation suite (default: synthrooms_ablations.json beside --main)')
    a = p.parse_args(argv)
    if a.ablations is None:
        a.ablations = osp.join(osp.dirname(osp.abspath(a.main)), 'synthrooms_ablations.json')
    with open(a.main) as f:
        main_suite = json.load(f)
    ablations = None
    if osp.isfile(a.ablations):
        with open(a.ablations) as f:
            ablations = json.load(f)
    elif a.table != 'main':
        p.error(f'--table {a.table} needs the ablation suite: no file {a.ablations}')
    try:
        print(table(main_suite, ablations, a.table))
    except ValueError as e:
        p.error(f'{a.ablations}: {e}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
