"""What carries over from the in-distribution test split to the out-of-distribution one, per
method and per stage.

    python tools/analysis_tools/synthrooms_transfer.py [--suite results/synthrooms_main.json]
        [--methods mvsdet imvoxelnet nerfdet] [--bound gt_depth] [--work-dir work_dirs/main_v2]
        [--data-root data/synthrooms_v2] [--scenes 10] [--out results/synthrooms_transfer.json]
        [--table-only]

Every figure is computed on the two test splits that ``benchmark.py --score-test`` scored (the
``test`` and ``ood_test`` of each run in --suite); nothing is trained here.
  detection  mAP@0.25 / 0.5 and AP@0.25 per class: the per-seed figures of --suite, averaged over
             the seeds (a class is averaged over the seeds that report it);
  depth      depth RMSE and the split's per-scene-constant RMSE, from --suite;
  lifting    ``diagnose_lifting``'s pooled surface AUCs on the first --scenes scenes of each split,
             through the median seed's final checkpoint (the seed whose val mAP@0.25 is the
             median, as the releases are chosen), found in --work-dir, with the run's options;
  bound      the --bound row, the detector placed at the GT depth: what it loses out of
             distribution is lost with perfect depth, in the features and the head.
Rows already in --out with the same checkpoint and options keep their lifting figures (the run
resumes); ``--table-only`` writes the Markdown of --out from its JSON.
"""
import argparse
import json
import os.path as osp
import statistics
import sys

ROOT = osp.dirname(osp.dirname(osp.dirname(osp.abspath(__file__))))
SPLITS = ('test', 'ood_test')
DETECTION = ('mAP_0.25', 'mAP_0.50', 'depth_rmse', 'depth_rmse_scene_constant')


def _load_sibling(name):
    """A script beside this one, as a module."""
    from mvsdet.engine.cli import load_script
    return load_script(osp.join(ROOT, 'tools', 'analysis_tools', f'{name}.py'))


def _mean(values):
    values = [v for v in values if v is not None]
    return statistics.fmean(values) if values else None


def split_figures(run, suite_path, name):
    """A run of the suite JSON -> ``{split: {metric or <class>_AP_0.25: mean over seeds}}`` for
    both SPLITS; an error naming the file, the run and the field if a split or the per-class
    figures are missing."""
    seeds = run.get('seeds', [run])
    out = {}
    for split in SPLITS:
        missing = [x.get('seed') for x in seeds if split not in x]
        if missing:
            raise SystemExit(f'[transfer] {suite_path}: run {name!r} seed {missing} has no '
                             f'"{split}" figures: expected benchmark.py --score-test '
                             f'{"--score-as ood_test " if split == "ood_test" else ""}first')
        per_seed = [x[split] for x in seeds]
        classes = sorted({k for f in per_seed for k in f if k.endswith('_AP_0.25')
                          and not k.startswith('mAP')})
        if not classes:
            raise SystemExit(f'[transfer] {suite_path}: run {name!r} "{split}" has no per-class '
                             'figures ("<class>_AP_0.25"): score it with the --score-test of '
                             'this revision, which records them')
        out[split] = {k: _mean(f.get(k) for f in per_seed) for k in (*DETECTION, *classes)}
        out[split]['ann_file'] = per_seed[0]['ann_file']
    return out


def median_seed(run):
    """The seed whose val mAP@0.25 is the median of the run's seeds (the lower middle one of an
    even count, as the releases are chosen); a single-seed run's own."""
    seeds = sorted(run.get('seeds', [run]), key=lambda x: (x.get('mAP_0.25') or 0, x['seed']))
    return seeds[(len(seeds) - 1) // 2]['seed']


def transfer(figures):
    """``split_figures`` -> per metric and class ``(test, ood_test, ood / test)``; the ratio is
    None where test is 0 or either is missing."""
    out = {}
    for k in figures['test']:
        if k == 'ann_file':
            continue
        t, o = figures['test'].get(k), figures['ood_test'].get(k)
        out[k] = (t, o, o / t if t and o is not None else None)
    return out


def table(out) -> str:
    f = lambda v, p=3: '-' if v is None else f'{v:.{p}f}'  # noqa: E731
    per_class = {n: transfer(r['figures']) for n, r in out['rows'].items()}
    lines = ['# What transfers to the out-of-distribution test split', '',
             *[f'`{c}`' for c in out['commands']], '', f'at `{out.get("git_rev")}`, from '
             f'`{out["suite"]}` (trained at `{out.get("suite_git_rev")}`)', '',
             '| row | split | mAP@0.25 | mAP@0.5 | depth RMSE (m) | / per-scene constant | '
             'surface AUC vs free | vs behind |', '|' + ' --- |' * 8]
    for name, r in out['rows'].items():
        for split in SPLITS:
            x = r['figures'][split]
            rel = (x['depth_rmse'] / x['depth_rmse_scene_constant']
                   if x.get('depth_rmse') is not None and x.get('depth_rmse_scene_constant')
                   else None)
            lift = r.get('lifting', {}).get(split, {})
            lines.append(f'| {name} | {split} | {f(x["mAP_0.25"])} | {f(x["mAP_0.50"])} | '
                         f'{f(x.get("depth_rmse"))} | {f(rel, 2)} | '
                         f'{f(lift.get("auc_surface_vs_free"))} | '
                         f'{f(lift.get("auc_surface_vs_behind"))} |')
        t = per_class[name]
        lines.append(f'| {name} | ood / test | {f(t["mAP_0.25"][2], 2)} | '
                     f'{f(t["mAP_0.50"][2], 2)} | {f(t["depth_rmse"][2], 2)} | | | |')
    lines += ['', 'Lifting: the median seed\'s final checkpoint (seed in brackets) on the first '
              f'{out["scenes"]} scenes of each split.', '']
    for name, r in out['rows'].items():
        if 'lifting' in r:
            lines.append(f'- {name} (seed {r["lifting"]["seed"]}): `{r["lifting"]["checkpoint"]}`, '
                         f'sha256 `{r["lifting"]["checkpoint_sha256"][:16]}`')
    classes = sorted({k for t in per_class.values() for k in t if k.endswith('_AP_0.25')
                      and not k.startswith('mAP')})

    def drop(k):  # mean over rows of ood - test, the classes that lose most first
        return _mean(t[k][1] - t[k][0] for t in per_class.values()
                     if k in t and None not in t[k][:2]) or 0.0
    names = list(per_class)
    lines += ['', '## AP@0.25 per class, test -> ood test', '',
              '| class | ' + ' | '.join(names) + ' | mean change |',
              '| --- |' + ' --- |' * (len(names) + 1)]
    for k in sorted(classes, key=drop):
        cells = [f'{f(per_class[n][k][0])} -> {f(per_class[n][k][1])}' if k in per_class[n]
                 else '-' for n in names]
        lines.append(f'| {k[:-len("_AP_0.25")]} | ' + ' | '.join(cells) + f' | {drop(k):+.3f} |')
    return '\n'.join(lines) + '\n'


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument('--suite', default=osp.join(ROOT, 'results', 'synthrooms_main.json'))
    p.add_argument('--methods', nargs='+', default=['mvsdet', 'imvoxelnet', 'nerfdet'])
    p.add_argument('--bound', nargs='*', default=['gt_depth'],
                   help='rows of --suite, or of the ablations suite JSON beside it, placed at the '
                        'GT depth: detection figures only (no lifting to measure)')
    p.add_argument('--work-dir', default=osp.join(ROOT, 'work_dirs', 'main_v2'),
                   help='where the suite trained: <method>/seed<s>/iter_<iters>.pth')
    p.add_argument('--data-root', default=osp.join(ROOT, 'data', 'synthrooms_v2'))
    p.add_argument('--scenes', type=int, default=10)
    p.add_argument('--out', default=osp.join(ROOT, 'results', 'synthrooms_transfer.json'))
    p.add_argument('--table-only', action='store_true',
                   help='run nothing: write the Markdown of --out from its JSON')
    a = p.parse_args(argv)
    from mvsdet.engine.provenance import file_sha256, git_revision
    from mvsdet.io import atomic_write_bytes
    if a.table_only:
        with open(a.out) as f:
            atomic_write_bytes(a.out[:-5] + '.md', table(json.load(f)).encode())
        return 0
    if a.scenes < 1:
        p.error(f'--scenes must be >= 1, got {a.scenes}')
    if not osp.isfile(a.suite):
        raise SystemExit(f'[transfer] --suite {a.suite}: no such file: expected the main '
                         'suite JSON of benchmark.py, scored on test and ood_test')
    with open(a.suite) as f:
        suite = json.load(f)
    runs = dict(suite.get('methods', {}))
    ablations = osp.join(osp.dirname(a.suite), 'synthrooms_ablations.json')
    if a.bound and osp.isfile(ablations):
        with open(ablations) as f:
            runs.update({k: v for k, v in json.load(f).get('methods', {}).items()
                         if k in a.bound and k not in runs})
    absent = [n for n in a.methods if n not in runs]
    if absent:
        raise SystemExit(f'[transfer] {a.suite}: no run {absent} in "methods" '
                         f'(it has {sorted(runs)})')
    bench = _load_sibling('benchmark')
    lifting = _load_sibling('diagnose_lifting')

    out = {}
    if osp.exists(a.out):
        with open(a.out) as f:
            out = json.load(f)
    command = 'python ' + ' '.join([osp.relpath(osp.abspath(sys.argv[0]), ROOT)]
                                   + (sys.argv[1:] if argv is None else list(argv)))
    out['commands'] = list(dict.fromkeys(out.get('commands', []) + [command]))
    old_rows = out.get('rows', {})
    out.update(suite=osp.relpath(osp.abspath(a.suite), ROOT), suite_git_rev=suite.get('git_rev'),
               scenes=a.scenes, rows={})
    for name in [*a.methods, *[b for b in a.bound if b in runs and b not in a.methods]]:
        run = runs[name]
        row = dict(figures=split_figures(run, a.suite, name))
        if name in a.methods:
            seed = median_seed(run)
            x = next(s for s in run.get('seeds', [run]) if s['seed'] == seed)
            ckpt = bench._final_checkpoint(a.work_dir, name, seed, suite['iters'])
            sha = file_sha256(ckpt)
            old = old_rows.get(name, {}).get('lifting', {})
            if (old.get('checkpoint_sha256') == sha and old.get('options') == x['options']
                    and old.get('scenes') == a.scenes):
                row['lifting'] = old
            else:
                row['lifting'] = dict(seed=seed, checkpoint=osp.relpath(ckpt, ROOT),
                                      checkpoint_sha256=sha, options=x['options'],
                                      scenes=a.scenes)
                for split in SPLITS:
                    ann = row['figures'][split]['ann_file']
                    pooled, _ = lifting.measure(osp.join(ROOT, x['config']), ckpt, a.data_root,
                                                ann, a.scenes, cfg_options=x['options'] or None,
                                                log=lambda line: None)
                    row['lifting'][split] = pooled
                    print(f'[transfer] {name} {split}: {lifting._line(pooled)}', flush=True)
        out['rows'][name] = row
        out['git_rev'] = git_revision()
        atomic_write_bytes(a.out, (json.dumps(out, indent=1) + '\n').encode())
    atomic_write_bytes(a.out[:-5] + '.md', table(out).encode())
    print(table(out))
    return 0


if __name__ == '__main__':
    sys.exit(main())
