"""SynthRooms generation time per style, the styles in one run (so their ratio is comparable).

    python tools/analysis_tools/benchmark_generation.py [--num-scenes 10] [--views-per-scene 50]
        [--workers 2] [--styles v1 v2 ood] [--out results/synthrooms_generation_cpu.json]

Each style generates the same scene indices of seed 900 into a temporary folder (removed after);
the seconds per scene times a split's scene count is that split's generation time.
"""
import argparse
import json
import os
import os.path as osp
import shutil
import sys
import tempfile
import time

ROOT = osp.dirname(osp.dirname(osp.dirname(osp.abspath(__file__))))


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument('--num-scenes', type=int, default=10)
    p.add_argument('--views-per-scene', type=int, default=50)
    p.add_argument('--workers', type=int, default=2)
    p.add_argument('--styles', nargs='+', choices=['v1', 'v2', 'ood'], default=['v1', 'v2', 'ood'])
    p.add_argument('--out', default=osp.join(ROOT, 'results', 'synthrooms_generation_cpu.json'))
    a = p.parse_args(argv)
    from mvsdet.data_tools.synthrooms import create_split
    from mvsdet.engine.provenance import git_revision
    from mvsdet.io import atomic_write_bytes
    rows = {}
    tmp = tempfile.mkdtemp(prefix='mvsdet-gen-')
    try:
        for style in a.styles:
            t0 = time.time()
            create_split(osp.join(tmp, style), 'x', a.num_scenes, a.views_per_scene, 900,
                         workers=a.workers, progress=False, style=style)
            s = time.time() - t0
            rows[style] = dict(seconds=round(s, 1), s_per_scene=round(s / a.num_scenes, 2),
                               ratio_to_v1=None)
            print(f'[generation] {style}: {s:.1f} s for {a.num_scenes} scenes x '
                  f'{a.views_per_scene} views ({s / a.num_scenes:.2f} s per scene, '
                  f'{a.workers} workers)', flush=True)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    if 'v1' in rows:
        for r in rows.values():
            r['ratio_to_v1'] = round(r['seconds'] / rows['v1']['seconds'], 2)
    out = dict(command='python ' + ' '.join([osp.relpath(osp.abspath(sys.argv[0]), ROOT)] + sys.argv[1:]),
               git_rev=git_revision(), cpu_count=os.cpu_count(), num_scenes=a.num_scenes,
               views_per_scene=a.views_per_scene, workers=a.workers, image_size=[240, 320],
               seed=900, styles=rows)
    atomic_write_bytes(a.out, (json.dumps(out, indent=1) + '\n').encode())
    return 0


if __name__ == '__main__':
    sys.exit(main())
