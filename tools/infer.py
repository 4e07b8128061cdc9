"""Detect objects in your own posed capture: no info file, no labels.

    python tools/infer.py CONFIG CHECKPOINT INPUT --out-dir DIR [--score-thr 0.1] [--views N]
                          [--align auto|none|FILE] [--scale S] [--device cpu|cuda]

INPUT is a posed-images folder (<frame>.jpg, <frame>.txt camera-to-world, intrinsic.txt or
<frame>_intrinsic.txt), a nerfstudio / instant-ngp transforms.json (or its folder), or an
ARKitScenes video folder (lowres_wide/, lowres_wide_intrinsics/, lowres_wide.traj). The poses must
be metric (--scale converts them). --align auto estimates the gravity-aligned, wall-aligned
detection frame from the images' straight edges, the cameras and MVSNeck's predicted depth
(docs/infer.md); none trusts the
input frame; FILE reads a 4x4 world -> detection-frame matrix. Writes boxes.json, boxes.ply
(wireframes in the input's world frame), views.png, bev.png and depth.png into DIR.
"""
import argparse


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument('config')
    p.add_argument('checkpoint')
    p.add_argument('input',
                   help='a posed-images folder, a transforms.json or an ARKitScenes video folder')
    p.add_argument('--out-dir', required=True)
    p.add_argument('--score-thr', type=float, default=0.1,
                   help='boxes above this score are written, after the NMS (default: %(default)s)')
    p.add_argument('--views', type=int, default=None,
                   help="frames used, evenly over the capture (default: the config's test count)")
    p.add_argument('--align', default='auto', help='auto, none, or a file with a 4x4 matrix')
    p.add_argument('--scale', type=float, default=None, help='metres per pose unit')
    p.add_argument('--device', default='cpu', choices=['cpu', 'cuda'])
    return p.parse_args(argv)


def main(argv=None):
    a = parse_args(argv)
    import numpy as np

    from mvsdet.apis import (inference_capture, init_detector, load_capture,
                             write_capture_outputs)
    align = a.align
    if align not in ('auto', 'none'):
        try:
            align = np.loadtxt(align, dtype=np.float64, ndmin=2)
        except (OSError, ValueError) as e:
            raise ValueError(f'--align {a.align}: not auto, none or a readable 4x4 matrix file '
                             f'({e})') from None
        if align.shape != (4, 4):
            raise ValueError(f'--align {a.align}: expected a 4x4 matrix, got {align.shape}')
    capture = load_capture(a.input)
    print(f'[infer] {capture.source}: {len(capture)} frames ({capture.kind})', flush=True)
    model = init_detector(a.config, a.checkpoint, a.device)

    def progress(done, total):
        print(f'\r[infer] loading views: {done}/{total}', end='' if done < total else '\n',
              flush=True)
    result = inference_capture(model, capture, views=a.views, align=align, scale=a.scale,
                               score_thr=a.score_thr, progress=progress)
    if result['alignment'] is not None:
        e = result['alignment']
        print(f"[infer] alignment: up {np.round(e['up'], 4).tolist()} ({e['vertical_edges']} "
              f"vertical edges), walls at {e['yaw_deg']:.1f} deg to the input's x axis "
              f"({e['horizontal_edges']} edges, agreement {e['wall_agreement']:.2f}), floor from "
              f"the {e['floor']}", flush=True)
    extra = dict(capture=capture.source, capture_kind=capture.kind, frames=result['frame_ids'],
                 config=a.config, checkpoint=a.checkpoint, score_thr=a.score_thr, scale=a.scale,
                 align_mode=a.align if a.align in ('auto', 'none') else 'file')
    for path in write_capture_outputs(result, a.out_dir, extra):
        print(f'[infer] wrote {path}')
    print(f'[infer] {len(result["boxes"])} boxes above {a.score_thr}')
    return 0


if __name__ == '__main__':
    from mvsdet.engine.cli import run_main
    run_main(main, 'infer.py')
