"""Dataset preparation: SynthRooms generation and the ScanNet / ARKitScenes converters.

  python tools/create_data.py synthrooms --out-dir DIR --split NAME --num-scenes N
         --views-per-scene V --seed S [--boxes aligned|oriented] [--image-size 240x320]
         [--style v1|v2|ood] [--style-items materials,light,...]
  python tools/create_data.py scannet --root DIR --out-dir OUT --split NAME --split-file FILE
         [--frames-per-scene 300]
  python tools/create_data.py arkitscenes --root DIR --out-dir OUT --split train|val
         [--frames-per-scene N]
  python tools/create_data.py scannet-mmdet3d --root DATA/scannet --out-dir OUT [--info PKL]
         [--split NAME]      # ScanNet as mmdet3d / NeRF-Det prepared it, images left in place
"""
import argparse
import sys
import time


def _items(s):
    from mvsdet.data_tools.synthrooms_v2 import ITEMS
    items = tuple(x for x in s.split(',') if x)
    bad = [x for x in items if x not in ITEMS]
    if bad or not items:
        raise argparse.ArgumentTypeError(f'unknown items {bad} (expected comma-separated names of '
                                         f'{", ".join(ITEMS)})')
    return items


def _size(s):
    try:
        h, w = (int(x) for x in s.lower().split('x'))
        assert h > 0 and w > 0
        return h, w
    except Exception:  # noqa: BLE001
        raise argparse.ArgumentTypeError(f'--image-size expects HxW, e.g. 240x320, got {s!r}')


def _int_at_least(lo):
    def parse(s):
        try:
            v = int(s)
        except ValueError:
            v = None
        if v is None or v < lo:
            raise argparse.ArgumentTypeError(f'expected an integer >= {lo}, got {s!r}')
        return v
    parse.__name__ = f'integer >= {lo}'
    return parse


positive_int, non_negative_int = _int_at_least(1), _int_at_least(0)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    sub = p.add_subparsers(dest='dataset', required=True)
    s = sub.add_parser('synthrooms', help='generate the embedded SynthRooms benchmark')
    s.add_argument('--out-dir', required=True)
    s.add_argument('--split', required=True)
    s.add_argument('--num-scenes', type=positive_int, required=True)
    s.add_argument('--views-per-scene', type=positive_int, required=True)
    s.add_argument('--seed', type=non_negative_int, required=True)
    s.add_argument('--boxes', choices=['aligned', 'oriented'], default='aligned')
    s.add_argument('--image-size', type=_size, default=(240, 320))
    s.add_argument('--workers', type=positive_int, default=2)
    s.add_argument('--style', choices=['v1', 'v2', 'ood'], default='v2',
                   help='v2 (the benchmark): varied rooms (materials, shadowed light, sensor '
                        'effects, clutter, templates, room shapes, camera paths); ood: v2 drawn '
                        'from texture families, lights, clutter and templates v2 never uses; '
                        'v1: simpler rooms (fixed lights without shadows, no sensor effects, '
                        'no clutter, box rooms, one camera loop)')
    s.add_argument('--style-items', type=_items, default=None,
                   help='v2/ood only: keep only these comma-separated additions (of materials, '
                        'light, sensor, clutter, shapes, rooms, cameras), the others as in v1')
    s.add_argument('--overwrite', action='store_true')
    for name in ('scannet', 'arkitscenes'):
        c = sub.add_parser(name, help=f'convert the {name} release layout')
        c.add_argument('--root', required=True)
        c.add_argument('--out-dir', required=True)
        c.add_argument('--split', required=True)
        if name == 'scannet':
            c.add_argument('--split-file', required=True)
            c.add_argument('--frames-per-scene', type=positive_int, default=300)
            c.add_argument('--label-map', default=None,
                           help='scannetv2-labels.combined.tsv (default: ROOT/...)')
            c.add_argument('--image-size', type=_size, default=(480, 640),
                           help='written colour/depth size (default 480x640)')
        else:
            c.add_argument('--frames-per-scene', type=positive_int, default=None)
        c.add_argument('--overwrite', action='store_true')
    m = sub.add_parser('scannet-mmdet3d', help="import mmdet3d's (or NeRF-Det's) ScanNet "
                       'preparation: posed_images/ and its info pkl, without copying images')
    m.add_argument('--root', required=True, help='the data root holding posed_images/ and the '
                   'infos (mmdet3d: data/scannet)')
    m.add_argument('--out-dir', required=True)
    m.add_argument('--info', help='one info pkl (default: every scannet_infos_<split>.pkl in '
                   '--root)')
    m.add_argument('--split', help='the split name to write (default: from the --info name)')
    m.add_argument('--overwrite', action='store_true')
    a = p.parse_args(argv)
    t0 = time.time()
    try:
        out = _run(a)
    except (OSError, ValueError, KeyError) as e:
        print(f'create_data.py: error: {e}', file=sys.stderr)
        return 2
    for path in out if isinstance(out, list) else [out]:
        print(f'wrote {path}')
    print(f'done in {time.time() - t0:.1f}s')
    return 0


def _run(a):
    if a.dataset == 'synthrooms':
        from mvsdet.data_tools.synthrooms import create_split
        if a.style_items is not None and a.style == 'v1':
            raise ValueError('--style-items needs --style v2 or ood')
        out = create_split(a.out_dir, a.split, a.num_scenes, a.views_per_scene, a.seed, a.boxes,
                           a.image_size, a.workers, a.overwrite, style=a.style, items=a.style_items)
    elif a.dataset == 'scannet':
        from mvsdet.data_tools.scannet import convert_scannet
        out = convert_scannet(a.root, a.out_dir, a.split, a.split_file, a.frames_per_scene,
                              a.overwrite, a.label_map, a.image_size)
    elif a.dataset == 'arkitscenes':
        from mvsdet.data_tools.arkitscenes import convert_arkitscenes
        out = convert_arkitscenes(a.root, a.out_dir, a.split, a.frames_per_scene, a.overwrite)
    else:
        from mvsdet.data_tools.scannet_mmdet3d import import_scannet_mmdet3d
        out = import_scannet_mmdet3d(a.root, a.out_dir, a.info, a.split, a.overwrite)
    return out


if __name__ == '__main__':
    sys.exit(main())
