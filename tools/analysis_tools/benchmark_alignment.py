"""How well ``tools/infer.py --align auto`` recovers the detection frame, and what that costs the
boxes: val scenes written as transforms.json in randomly moved worlds.

    python tools/analysis_tools/benchmark_alignment.py [CONFIG CKPT] [--data-root data/synthrooms_v2]
        [--ann-file synthrooms_infos_val.pkl] [--scenes 10] [--max-tilt 5] [--seed 0]
        [--ref-thr 0.3] [--out results/infer_alignment_val.json]

Per scene: a rigid move (yaw uniform in [-180, 180), tilt uniform up to --max-tilt degrees about
a random horizontal axis, an offset of up to 5 m), the scene exported as a nerfstudio
transforms.json in that world, then inference with --align auto. Measured: the up axis' error
(degrees), the walls' error (degrees, modulo 90), the floor's error (m), and the boxes against
the test path's on the original scene in the same 90-degree frame: for each test-path box above
--ref-thr, the centre distance to the nearest box of its class. The last line is a JSON object.
"""
import argparse
import json
import os.path as osp
import sys
import tempfile

import numpy as np

ROOT = osp.dirname(osp.dirname(osp.dirname(osp.abspath(__file__))))


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument('config', nargs='?', default=osp.join(ROOT, 'configs/mvsdet/'
                                                         'mvsdet_tiny_synthrooms.py'))
    p.add_argument('checkpoint', nargs='?', default=osp.join(ROOT, 'checkpoints/'
                                                             'mvsdet_tiny_synthrooms.pth'))
    p.add_argument('--data-root', default=osp.join(ROOT, 'data/synthrooms_v2'))
    p.add_argument('--ann-file', default='synthrooms_infos_val.pkl')
    p.add_argument('--scenes', type=int, default=10)
    p.add_argument('--max-tilt', type=float, default=5.0)
    p.add_argument('--seed', type=int, default=0)
    p.add_argument('--ref-thr', type=float, default=0.3,
                   help="the test path's boxes compared: those above this score")
    p.add_argument('--out', help='also write the JSON here')
    a = p.parse_args(argv)
    from mvsdet.apis import inference_capture, init_detector, load_capture
    from mvsdet.apis.alignment import alignment_errors
    from mvsdet.data_tools.capture_export import (corners_in_aligned_frame,
                                                  export_transforms_json, match_boxes,
                                                  reference_boxes, rigid_move, scene_from_info)
    from mvsdet.engine.provenance import git_revision
    from mvsdet.io import atomic_write_bytes
    info = osp.join(a.data_root, a.ann_file)
    if not osp.isfile(info):
        p.error(f'{info}: no such annotation file (tools/create_data.py synthrooms)')
    model = init_detector(a.config, a.checkpoint)
    rng = np.random.default_rng(a.seed)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for i in range(a.scenes):
            scene = scene_from_info(a.data_root, info, i)
            yaw, tilt = rng.uniform(-180, 180), rng.uniform(0, a.max_tilt)
            T = rigid_move(yaw, tilt, rng.uniform(-5, 5, 3))
            cap = load_capture(export_transforms_json(scene, T, osp.join(tmp, str(i))))
            res = inference_capture(model, cap, align='auto', score_thr=0.0)
            up, wall, floor, k = alignment_errors(res['alignment'], T)
            Rk = np.eye(4)
            c, s = np.cos(np.radians(90 * k)), np.sin(np.radians(90 * k))
            Rk[:2, :2] = [[c, -s], [s, c]]
            ref = reference_boxes(model, scene, Rk)
            keep = ref[2] > a.ref_thr
            dist, _ = match_boxes((ref[0][keep], ref[1][keep], None),
                                  (corners_in_aligned_frame(res, T),
                                   np.array([b['label_index'] for b in res['boxes']])))
            row = dict(scene=scene['info']['sample_idx'], yaw=float(yaw), tilt=float(tilt),
                       up_error_deg=up, wall_error_deg=wall, floor_error_m=floor, k=k,
                       boxes=int(keep.sum()), centre_distance_m=[float(x) for x in dist],
                       floor_from=res['alignment']['floor'])
            rows.append(row)
            print(f"{row['scene']}: up {up:.2f} deg, walls {wall:.2f} deg, floor {floor:+.3f} m "
                  f"({row['floor_from']}); {row['boxes']} boxes > {a.ref_thr}, centre distance "
                  f"median "
                  f"{np.median(dist) if len(dist) else float('nan'):.3f} m, max "
                  f"{dist.max() if len(dist) else float('nan'):.3f} m", flush=True)
    d = np.concatenate([r['centre_distance_m'] for r in rows]) if rows else np.zeros(0)
    summary = dict(
        up_error_deg_mean=float(np.mean([r['up_error_deg'] for r in rows])),
        up_error_deg_max=float(np.max([r['up_error_deg'] for r in rows])),
        wall_error_deg_mean=float(np.mean([r['wall_error_deg'] for r in rows])),
        wall_error_deg_max=float(np.max([r['wall_error_deg'] for r in rows])),
        floor_error_m_mean_abs=float(np.mean([abs(r['floor_error_m']) for r in rows])),
        floor_error_m_max_abs=float(np.max([abs(r['floor_error_m']) for r in rows])),
        boxes=int(len(d)), centre_distance_m_median=float(np.median(d)) if len(d) else None,
        within_0_1_m=float((d < 0.1).mean()) if len(d) else None,
        within_0_25_m=float((d < 0.25).mean()) if len(d) else None)
    print('summary: ' + ', '.join(f'{k} {v:.3f}' if isinstance(v, float) else f'{k} {v}'
                                  for k, v in summary.items()))
    rel = lambda p: osp.relpath(p, ROOT) if osp.abspath(p).startswith(ROOT) else p  # noqa: E731
    out = dict(command=' '.join(['python', 'tools/analysis_tools/benchmark_alignment.py']
                                + (sys.argv[1:] if argv is None else list(argv))),
               git_rev=git_revision(), config=rel(a.config), checkpoint=rel(a.checkpoint),
               ann_file=a.ann_file, max_tilt_deg=a.max_tilt, seed=a.seed, summary=summary,
               scenes=rows)
    if a.out:
        atomic_write_bytes(a.out, (json.dumps(out, indent=1) + '\n').encode())
    print(json.dumps(out))
    return 0


if __name__ == '__main__':
    sys.exit(main())
