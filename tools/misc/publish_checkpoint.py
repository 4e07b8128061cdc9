"""Turn a training checkpoint into a released one: weights and meta only, sha256 printed.

    python tools/misc/publish_checkpoint.py SRC DST --config CONFIG [--scores JSON] [--max-mb 15]
                                       [--keep-training-only]
    python tools/misc/publish_checkpoint.py SRC DST --config CONFIG --suite SUITE_JSON --run NAME
                                       --seed S

The release keeps the model weights (the training-only render head left out unless
``--keep-training-only``) and mmengine's meta, to which it adds the config's text, the git commit
this tool runs at, the source checkpoint's iteration and the figures the checkpoint scored: the
JSON object of ``--scores``, or, with ``--suite``, the figures that ``benchmark.py`` recorded for
that run and seed on val and on every test split it was scored on (read from the file, nothing
typed in). It has no optimizer state: ``tools/test.py`` loads it as it is,
training cannot resume from it. Written atomically; refused when larger than ``--max-mb``
(1 MB = 10^6 bytes). The last line of the output is a JSON object: path, bytes, sha256.
"""
import argparse
import hashlib
import io
import json
import os.path as osp
import sys

import torch

ROOT = osp.dirname(osp.dirname(osp.dirname(osp.abspath(__file__))))


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument('src')
    p.add_argument('dst')
    p.add_argument('--config', required=True, help='the config the checkpoint was trained with')
    p.add_argument('--scores', help='a JSON object of the figures it scored (file path)')
    p.add_argument('--suite', help="a benchmark suite's JSON: the scores are its --run and "
                   "--seed's recorded figures")
    p.add_argument('--run', help='with --suite: the run (row) name')
    p.add_argument('--seed', type=int, help='with --suite: the seed')
    p.add_argument('--max-mb', type=float, default=15.0)
    p.add_argument('--keep-training-only', action='store_true',
                   help='keep the training-only modules (the render head)')
    a = p.parse_args(argv)
    from mvsdet.io import atomic_write_bytes
    from mvsdet.engine.checkpoints import read_checkpoint, release_checkpoint
    if not osp.isfile(a.config):
        p.error(f'--config {a.config}: no such file')
    with open(a.config) as f:
        config_text = f.read()
    scores = None
    if a.suite or a.run is not None or a.seed is not None:
        if a.scores or not (a.suite and a.run is not None and a.seed is not None):
            p.error('--suite, --run and --seed go together, without --scores')
        try:
            scores = scores_from_suite(a.suite, a.run, a.seed)
        except ValueError as e:
            p.error(str(e))
    if a.scores:
        try:
            with open(a.scores) as f:
                scores = json.load(f)
        except (OSError, ValueError) as e:
            p.error(f'--scores {a.scores}: not a readable JSON file ({e})')
        if not isinstance(scores, dict):
            p.error(f'--scores {a.scores}: expected a JSON object, got {type(scores).__name__}')
    ckpt = read_checkpoint(a.src, 'src')
    from mvsdet.engine.provenance import git_revision
    meta = dict(config=config_text, config_path=osp.relpath(osp.abspath(a.config), ROOT),
                commit=git_revision(), source_iter=(ckpt.get('meta') or {}).get('iter'))
    if scores is not None:
        meta['scores'] = scores
    out = release_checkpoint(ckpt, drop_training_only=not a.keep_training_only, **meta)
    buf = io.BytesIO()
    torch.save(out, buf)
    data = buf.getvalue()
    if len(data) > a.max_mb * 1e6:
        p.error(f'{a.dst}: the release would be {len(data) / 1e6:.2f} MB, above --max-mb '
                f'{a.max_mb:g}')
    atomic_write_bytes(a.dst, data)
    res = dict(path=a.dst, bytes=len(data), sha256=hashlib.sha256(data).hexdigest(),
               tensors=len(out['state_dict']), source_iter=meta['source_iter'])
    print(json.dumps(res))
    return 0


# the figures a release carries, of each split
SCORE_KEYS = ('mAP_0.25', 'mAP_0.50', 'depth_rmse', 'depth_absrel', 'depth_rmse_scene_constant',
              'depth_rmse_best_constant')


def scores_from_suite(path: str, run: str, seed: int) -> dict:
    """A seed's figures as ``benchmark.py`` recorded them in the suite JSON ``path``:
    ``{'suite', 'run', 'seed', 'iters', 'options', 'style', 'data_root', 'val': {...},
    <test split>: {..., 'ann_file', 'command'}}``; a ValueError naming the file and the field
    when the run, the seed or its val figures are missing."""
    try:
        with open(path) as f:
            suite = json.load(f)
    except (OSError, ValueError) as e:
        raise ValueError(f'--suite {path}: not a readable JSON file ({e})') from None
    runs = suite.get('methods') if isinstance(suite, dict) else None
    if not isinstance(runs, dict) or run not in runs:
        raise ValueError(f'--suite {path}: no run {run!r} in "methods" (expected one of '
                         f'{sorted(runs or {})})')
    r = runs[run]
    per_seed = {x.get('seed'): x for x in r.get('seeds', [r])}
    if seed not in per_seed:
        raise ValueError(f'--suite {path}: run {run!r} has no seed {seed} (recorded: '
                         f'{sorted(k for k in per_seed if k is not None)})')
    x = per_seed[seed]
    if x.get('mAP_0.25') is None:
        raise ValueError(f'--suite {path}: run {run!r} seed {seed} has no val "mAP_0.25"')
    out = dict(suite=osp.relpath(osp.abspath(path), ROOT), run=run, seed=seed,
               iters=x.get('iters', suite.get('iters')), options=x.get('options', r.get('options')),
               style=suite.get('style', 'v1'), data_root=suite.get('data_root'),
               val={k: x[k] for k in SCORE_KEYS if x.get(k) is not None})
    for split in ('test', 'ood_test'):
        if isinstance(x.get(split), dict):
            t = x[split]
            out[split] = {k: t[k] for k in SCORE_KEYS + ('ann_file', 'command')
                          if t.get(k) is not None}
    return out


if __name__ == '__main__':
    sys.exit(main())
