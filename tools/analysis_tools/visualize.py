"""Pictures of one scene: predicted (class, score) and GT (class) boxes projected on views, a
bird's-eye view with both, and GT | predicted depth | absolute error with colour bars.

    python tools/analysis_tools/visualize.py CONFIG CKPT --scene ID --out DIR [--score-thr 0.1]
                                             [--views 4] [--cfg-options k=v ...]
"""
import argparse
import sys

from mmengine.config import DictAction


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument('config')
    p.add_argument('checkpoint')
    p.add_argument('--scene', required=True)
    p.add_argument('--out', required=True)
    p.add_argument('--score-thr', type=float, default=0.1,
                   help='boxes drawn above this score (default: %(default)s)')
    p.add_argument('--views', type=int, default=4)
    p.add_argument('--cfg-options', nargs='+', action=DictAction)
    a = p.parse_args(argv)
    from mvsdet.apis import build_test_dataset, init_detector
    from mvsdet.visualization import visualize_scene
    model = init_detector(a.config, a.checkpoint, cfg_options=a.cfg_options)
    ds = build_test_dataset(model.cfg)
    for path in visualize_scene(model, ds, a.scene, a.out, a.score_thr, a.views):
        print(path)
    return 0


if __name__ == '__main__':
    sys.exit(main())
