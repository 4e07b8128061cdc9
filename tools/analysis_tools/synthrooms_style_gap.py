"""How far each SynthRooms v2 addition, alone, moves the released checkpoints' figures.

For each row, a split of the same seed is generated with one style (v1; v2 with a single addition
on; all of v2; ood) and the released checkpoints are scored on it with ``tools/test.py``. The
change from the v1 row is how much that addition changes what the model sees; depth figures say
whether it is in the depth or after it. Each row records the sha256 of the checkpoint it scored.

    python tools/analysis_tools/synthrooms_style_gap.py [--releases mvsdet imvoxelnet nerfdet]
        [--num-scenes 20] [--views-per-scene 50] [--seed 12] [--data-root data/synthrooms_gap]
        [--sealed-root data/synthrooms_v2] [--out results/synthrooms_style_gap.json]

With ``--sealed-root``, the rows ``v2_test`` and ``ood_test`` score the releases on the sealed
test splits of the v2 suite found there (generated as ``docs/data.md`` says, never here): the
bridge from a release's v1 figures to the v2 suite's test figures.

Rows already in ``--out`` with the same options are kept (the run resumes); splits already on
disk are reused. It times nothing (generation speed: ``benchmark_generation.py``).
"""
import argparse
import json
import os.path as osp
import sys

ROOT = osp.dirname(osp.dirname(osp.dirname(osp.abspath(__file__))))

RELEASES = {
    'mvsdet': ('configs/mvsdet/mvsdet_tiny_synthrooms.py', 'checkpoints/mvsdet_tiny_synthrooms.pth'),
    'imvoxelnet': ('configs/imvoxelnet/imvoxelnet_tiny_synthrooms.py',
                   'checkpoints/imvoxelnet_tiny_synthrooms.pth'),
    'nerfdet': ('configs/nerfdet/nerfdet_tiny_synthrooms.py', 'checkpoints/nerfdet_tiny_synthrooms.pth'),
}


def _benchmark():
    """benchmark.py beside this script, as a module (its test scoring is shared)."""
    from mvsdet.engine.cli import load_script
    return load_script(osp.join(ROOT, 'tools', 'analysis_tools', 'benchmark.py'))


def rows():
    """(row name, style, items or None). ``v2_none`` is v2's generator with every addition off:
    v1's distributions drawn from v2's streams, the paired reference of the single-item rows
    (each aspect has its own stream, so an item changes only its aspect); against v1 it measures
    how much a fresh draw of 20 rooms moves the figures."""
    from mvsdet.data_tools.synthrooms_v2 import ITEMS
    return ([('v1', 'v1', None), ('v2_none', 'v2', ())]
            + [(f'v2_only_{i}', 'v2', (i,)) for i in ITEMS]
            + [('v2', 'v2', None), ('ood', 'ood', None)])


# the v2 suite's sealed test splits: row -> (style, split name in --sealed-root)
SEALED = {'v2_test': ('v2', 'test'), 'ood_test': ('ood', 'ood_test')}


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument('--releases', nargs='+', choices=sorted(RELEASES), default=['mvsdet'])
    p.add_argument('--num-scenes', type=int, default=20)
    p.add_argument('--views-per-scene', type=int, default=50)
    p.add_argument('--seed', type=int, default=12)
    p.add_argument('--data-root', default=osp.join(ROOT, 'data', 'synthrooms_gap'))
    p.add_argument('--out', default=osp.join(ROOT, 'results', 'synthrooms_style_gap.json'))
    p.add_argument('--sealed-root', help='also score the sealed test splits of this data root '
                   f'(rows {", ".join(SEALED)}; their info files must exist)')
    p.add_argument('--rows', nargs='+', help='only these rows (default: all)')
    p.add_argument('--origin', choices=['cameras', 'views'], default=None,
                   help="the test pipeline's VolumeOrigin centre (default: the release config's "
                        'own); such rows are keyed <release>@<origin>/<row>')
    p.add_argument('--table-only', action='store_true',
                   help='run nothing: write the Markdown of --out from its JSON')
    a = p.parse_args(argv)
    from mvsdet.io import atomic_write_bytes
    if a.table_only:
        with open(a.out) as f:
            atomic_write_bytes(a.out[:-5] + '.md', table(json.load(f)).encode())
        return 0
    bench = _benchmark()
    score_test = bench.score_test
    from mvsdet.data_tools.synthrooms import create_split
    from mvsdet.engine.provenance import file_sha256, git_revision

    out = {}
    if osp.exists(a.out):
        with open(a.out) as f:
            out = json.load(f)
    out.setdefault('rows', {})
    command = 'python ' + ' '.join([osp.relpath(osp.abspath(sys.argv[0]), ROOT)] + sys.argv[1:])
    # every invocation that added rows (each row also keeps its own tools/test.py command)
    out['commands'] = list(dict.fromkeys(out.get('commands', []) + [command]))
    out.pop('command', None)
    out.update(note='released checkpoints (the sha256 in each row) scored with tools/test.py on '
                    'splits of one seed, one style each; v2_only_<item> turns on that v2 '
                    'addition alone, the others as in v1; v2_test and ood_test are the sealed '
                    'test splits of the v2 suite')
    todo = rows() + ([(n, st, None) for n, (st, _) in SEALED.items()] if a.sealed_root else [])
    known = [r[0] for r in todo]
    if a.rows and set(a.rows) - set(known):
        p.error(f'--rows {sorted(set(a.rows) - set(known))}: expected rows among {known} '
                '(the sealed ones need --sealed-root)')
    todo = [r for r in todo if not a.rows or r[0] in a.rows]
    missing = [RELEASES[rel][1] for rel in a.releases
               if not osp.isfile(osp.join(ROOT, RELEASES[rel][1]))]
    if missing:
        raise SystemExit(f'[style-gap] --releases: no checkpoint file {", ".join(missing)}')
    shas = {rel: file_sha256(osp.join(ROOT, RELEASES[rel][1])) for rel in a.releases}
    for name, style, items in todo:
        split = SEALED[name][1] if name in SEALED else f'gap_{name}'
        ann_file = f'synthrooms_infos_{split}.pkl'
        if name in SEALED:  # a sealed split: read, never generated, its bytes named by hash
            # relative to the repository, where tools/test.py runs (and the record is portable)
            data_root = osp.relpath(osp.abspath(a.sealed_root), ROOT)
            info = osp.join(ROOT, data_root, ann_file)
            if not osp.isfile(info):
                raise SystemExit(f'[style-gap] --sealed-root {a.sealed_root}: no {ann_file}: '
                                 'expected the sealed test splits that docs/data.md generates')
            options = dict(style=style, data_root=data_root, ann_file=ann_file,
                           ann_sha256=file_sha256(info))
        else:
            data_root = a.data_root
            options = dict(style=style, style_items=None if items is None else list(items),
                           seed=a.seed, num_scenes=a.num_scenes,
                           views_per_scene=a.views_per_scene, ann_file=ann_file)
            if not osp.exists(osp.join(data_root, ann_file)):
                create_split(data_root, split, a.num_scenes, a.views_per_scene, a.seed,
                             style=style, items=items)
        for rel in a.releases:
            config, ckpt = RELEASES[rel]
            tag = rel if a.origin is None else f'{rel}@{a.origin}'
            key = f'{tag}/{name}'
            test_options = {k: v for k, v in bench.volume_center_options(config, a.origin).items()
                            if k.startswith('test_dataloader.')}
            # a row is kept while its split, test options and checkpoint are the same
            row_options = dict(options, **test_options, checkpoint_sha256=shas[rel])
            if out['rows'].get(key, {}).get('options') == row_options:
                continue
            m = score_test(config, test_options, data_root, osp.join(ROOT, ckpt),
                           options['ann_file'], osp.join(a.data_root, 'work', key.replace('/', '_')),
                           per_class=True)
            out['rows'][key] = dict(release=tag, row=name, options=row_options,
                                    checkpoint=ckpt, config=config, **m)
            out['git_rev'] = git_revision()
            atomic_write_bytes(a.out, (json.dumps(out, indent=1) + '\n').encode())
            print(f'[style-gap] {key}: mAP@0.25 {m.get("mAP_0.25")}, mAP@0.5 {m.get("mAP_0.50")}, '
                  f'depth RMSE {m.get("depth_rmse")} (scene constant {m.get("depth_rmse_scene_constant")})',
                  flush=True)
    atomic_write_bytes(a.out[:-5] + '.md', table(out).encode())
    return 0


def table(out) -> str:
    lines = ['# SynthRooms style gap', '', *[f'`{c}`' for c in out['commands']], '',
             f'at `{out.get("git_rev")}`', '',
             out['note'] + '.', '',
             '| release | row | mAP@0.25 | mAP@0.5 | depth RMSE (m) | scene-constant RMSE (m) '
             '| @0.25 / v1 | @0.25 / v2_none |',
             '| --- | --- | --- | --- | --- | --- | --- | --- |']
    order = {name: i for i, name in enumerate([r[0] for r in rows()] + list(SEALED))}
    releases = list(dict.fromkeys(r['release'] for r in out['rows'].values()))
    ranked = sorted(out['rows'].values(), key=lambda r: (releases.index(r['release']),
                                                         order.get(r['row'], len(order))))
    for r in ranked:
        def ratio(ref):
            base = out['rows'].get(f'{r["release"]}/{ref}', {}).get('mAP_0.25')
            return f'{r["mAP_0.25"] / base:.2f}' if base and r.get('mAP_0.25') is not None else ''
        f = lambda k: '' if r.get(k) is None else f'{r[k]:.3f}'  # noqa: E731
        lines.append(f'| {r["release"]} | {r["row"]} | {f("mAP_0.25")} | {f("mAP_0.50")} | '
                     f'{f("depth_rmse")} | {f("depth_rmse_scene_constant")} | {ratio("v1")} | '
                     f'{ratio("v2_none")} |')
    lines += per_class_table(out)
    return '\n'.join(lines) + '\n'


def per_class_table(out, rows=('v1', 'v2', 'ood')):
    """Per-class AP@0.25 of each release on the v1, v2 and ood rows, the classes that lose most
    on ood first."""
    lines = []
    for rel in dict.fromkeys(r['release'] for r in out['rows'].values()):
        got = {n: out['rows'].get(f'{rel}/{n}') for n in rows}
        if any(v is None for v in got.values()):
            continue
        classes = [k[:-len('_AP_0.25')] for k in got['v1'] if k.endswith('_AP_0.25')]
        if not classes:
            continue
        ap = {c: [got[n].get(f'{c}_AP_0.25') for n in rows] for c in classes}
        order = sorted(classes, key=lambda c: (ap[c][2] or 0) - (ap[c][0] or 0))
        lines += ['', f'## {rel}: AP@0.25 per class', '',
                  '| class | ' + ' | '.join(rows) + ' | ood - v1 |',
                  '| --- |' + ' --- |' * (len(rows) + 1)]
        for c in order:
            vals = ['' if v is None else f'{v:.3f}' for v in ap[c]]
            d = '' if None in (ap[c][0], ap[c][2]) else f'{ap[c][2] - ap[c][0]:+.3f}'
            lines.append(f'| {c} | ' + ' | '.join(vals) + f' | {d} |')
    return lines


if __name__ == '__main__':
    sys.exit(main())
