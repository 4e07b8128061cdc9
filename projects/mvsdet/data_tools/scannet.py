"""ScanNet v2 release -> posed images + the multi-view info format.

Reads, per scene of ``--split-file``, from ``ROOT/scans/<scene>/``:
  * ``<scene>.sens``: the sensor stream (our own reader, format below), giving colour JPEGs,
    zlib-compressed uint16 depth, per-frame camera-to-world poses (some are -inf: dropped);
  * ``<scene>.txt``: ``axisAlignment = 16 numbers`` (row-major 4x4, raw -> axis-aligned);
  * ``<scene>_vh_clean_2.ply`` (mesh vertices), ``<scene>_vh_clean_2.0.010000.segs.json``
    (vertex -> segment) and ``<scene>.aggregation.json`` (segment groups = instances with raw
    category labels), from which the 18-class axis-aligned boxes are computed exactly as
    mmdet3d's ScanNet preparation does: raw category -> NYU40 id through
    ``scannetv2-labels.combined.tsv``; keep the 18 benchmark NYU40 ids; box = extent of the
    instance's axis-aligned mesh vertices.

ScanNet's depth frames (640x480) are smaller than its colour frames (1296x968) and have their
own intrinsics; both share the colour camera's pose. We write colour at ``image_size`` (default
480x640) and resample depth *into the colour camera* at that size: each output pixel looks up
the depth pixel K_depth K_colour^-1 [u, v, 1] (nearest), so depth and colour stay registered
and one intrinsic matrix (``intrinsic.txt``, scaled to the written size) serves both.

``.sens`` layout (little-endian): uint32 version (4); uint64 n + n bytes sensor name;
float32[16] colour intrinsics, colour extrinsics, depth intrinsics, depth extrinsics;
int32 colour compression (2 = JPEG), int32 depth compression (1 = zlib uint16);
uint32 colour width, height, depth width, height; float32 depth shift (1000); uint64 frame count;
then per frame: float32[16] camera-to-world, uint64 colour timestamp, uint64 depth timestamp,
uint64 colour bytes, uint64 depth bytes, the colour bytes, the depth bytes.
"""
import csv
import json
import os.path as osp
import struct
import zlib
from dataclasses import dataclass
from typing import List

import cv2
import numpy as np
import torch

from ..geometry import scale_intrinsics, transform_points
from ..classes import SCANNET_CLASSES
from ..io import (SceneDirWriter, atomic_dump_pickle, check_can_write_info, check_int_at_least,
                 encode_depth_png, encode_jpg, matrix_text, prepare_output)

# NYU40 ids of the 18 benchmark classes, in SCANNET_CLASSES order (as mmdet3d's preparation)
SCANNET_NYU40_IDS = (3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 14, 16, 24, 28, 33, 34, 36, 39)


@dataclass
class SensHeader:
    color_intrinsic: np.ndarray
    depth_intrinsic: np.ndarray
    color_size: tuple  # (h, w)
    depth_size: tuple
    depth_shift: float
    num_frames: int


@dataclass
class SensFrame:
    pose: np.ndarray  # (4, 4) camera-to-world, raw frame
    color_offset: int
    color_bytes: int
    depth_offset: int
    depth_bytes: int


def read_sens_index(path: str):
    """Header and per-frame index (poses and byte ranges) of a ``.sens`` file, without decoding."""
    frames: List[SensFrame] = []
    with open(path, 'rb') as f:
        def take(fmt):
            n = struct.calcsize(fmt)
            b = f.read(n)
            if len(b) != n:
                raise ValueError(f'{path}: truncated .sens file (field {fmt!r})')
            return struct.unpack('<' + fmt, b)
        (version,) = take('I')
        if version != 4:
            raise ValueError(f'{path}: .sens version {version}, expected 4')
        (n,) = take('Q')
        f.read(n)  # sensor name
        mats = [np.array(take('16f'), dtype=np.float64).reshape(4, 4) for _ in range(4)]
        color_comp, depth_comp = take('ii')
        if color_comp != 2 or depth_comp != 1:
            raise ValueError(f'{path}: compression (colour {color_comp}, depth {depth_comp}); '
                             'expected JPEG (2) and zlib uint16 (1)')
        cw, ch, dw, dh = take('IIII')
        (shift,) = take('f')
        (num,) = take('Q')
        header = SensHeader(mats[0], mats[2], (ch, cw), (dh, dw), float(shift), int(num))
        for _ in range(num):
            pose = np.array(take('16f'), dtype=np.float64).reshape(4, 4)
            take('QQ')  # timestamps
            cb, db = take('QQ')
            co = f.tell()
            f.seek(cb + db, 1)
            frames.append(SensFrame(pose, co, cb, co + cb, db))
        if f.tell() > osp.getsize(path):
            raise ValueError(f'{path}: truncated .sens file (frame data)')
    return header, frames


def decode_sens_frame(path: str, header: SensHeader, frame: SensFrame):
    """-> colour (h, w, 3) uint8 RGB, depth (dh, dw) float32 metres."""
    with open(path, 'rb') as f:
        f.seek(frame.color_offset)
        cbytes = f.read(frame.color_bytes)
        f.seek(frame.depth_offset)
        dbytes = f.read(frame.depth_bytes)
    color = cv2.imdecode(np.frombuffer(cbytes, np.uint8), cv2.IMREAD_COLOR)
    if color is None:
        raise ValueError(f'{path}: colour frame at byte {frame.color_offset} is not a JPEG')
    depth = np.frombuffer(zlib.decompress(dbytes), np.uint16).reshape(header.depth_size)
    return color[..., ::-1], depth.astype(np.float32) / header.depth_shift


def valid_pose(T: np.ndarray) -> bool:
    return bool(np.isfinite(T).all())


def subsample_evenly(indices: List[int], n: int) -> List[int]:
    """``n`` items evenly spread over ``indices`` in order; all of them when there are fewer."""
    if n is None or len(indices) <= n:
        return list(indices)
    pick = np.floor(np.arange(n) * len(indices) / n).astype(int)
    return [indices[i] for i in pick]


def read_axis_align(path: str) -> np.ndarray:
    with open(path) as f:
        for line in f:
            if line.startswith('axisAlignment'):
                vals = [float(x) for x in line.split('=')[1].split()]
                if len(vals) != 16:
                    raise ValueError(f'{path}: axisAlignment has {len(vals)} numbers, expected 16')
                return np.array(vals).reshape(4, 4)
    # ScanNet's test scenes have no alignment: mmdet3d uses the identity then
    return np.eye(4)


def read_label_map(path: str) -> dict:
    """raw_category -> NYU40 id, from ``scannetv2-labels.combined.tsv``."""
    out = {}
    with open(path, newline='') as f:
        for row in csv.DictReader(f, delimiter='\t'):
            if row.get('nyu40id', '').strip().isdigit():
                out[row['raw_category']] = int(row['nyu40id'])
    if not out:
        raise ValueError(f'{path}: no raw_category / nyu40id rows')
    return out


def scene_boxes(scan_dir: str, scene: str, align: np.ndarray, label_map: dict):
    """Axis-aligned 18-class boxes of one scene. -> boxes (n, 6) [cx, cy, cz, dx, dy, dz], labels."""
    from plyfile import PlyData
    ply = PlyData.read(osp.join(scan_dir, f'{scene}_vh_clean_2.ply'))
    v = ply['vertex']
    pts = np.stack([v['x'], v['y'], v['z']], 1).astype(np.float64)
    pts = transform_points(pts, align)
    with open(osp.join(scan_dir, f'{scene}_vh_clean_2.0.010000.segs.json')) as f:
        seg = np.asarray(json.load(f)['segIndices'])
    if len(seg) != len(pts):
        raise ValueError(f'{scene}: {len(seg)} segment indices for {len(pts)} mesh vertices')
    agg = osp.join(scan_dir, f'{scene}.aggregation.json')
    with open(agg) as f:
        try:
            groups = json.load(f)['segGroups']
        except (json.JSONDecodeError, KeyError, TypeError) as e:
            raise ValueError(f'{agg}: expected a JSON object with a "segGroups" list '
                             f'({type(e).__name__}: {e})') from None
    for i, g in enumerate(groups if isinstance(groups, list) else [None]):
        if not (isinstance(g, dict) and 'label' in g and isinstance(g.get('segments'), list)):
            raise ValueError(f'{agg}: segGroups[{i}] must be an object with "label" and a '
                             f'"segments" list')
    boxes, labels = [], []
    for g in groups:
        nyu = label_map.get(g['label'])
        if nyu not in SCANNET_NYU40_IDS:
            continue  # not one of the 18 benchmark classes
        mask = np.isin(seg, g['segments'])
        if not mask.any():
            continue
        p = pts[mask]
        lo, hi = p.min(0), p.max(0)
        boxes.append(np.concatenate([(lo + hi) / 2, hi - lo]))
        labels.append(SCANNET_NYU40_IDS.index(nyu))
    return np.array(boxes, dtype=np.float64).reshape(-1, 6), np.array(labels, dtype=np.int64)


def _depth_in_colour_camera(depth, K_color, K_depth, out_hw):
    """Resample a depth frame into the colour camera at size out_hw (nearest)."""
    H, W = out_hw
    v, u = np.mgrid[0:H, 0:W].astype(np.float64)
    q = np.stack([u.ravel(), v.ravel(), np.ones(H * W)])
    src = K_depth[:3, :3] @ np.linalg.solve(K_color, q)
    su, sv = np.round(src[0] / src[2]).astype(int), np.round(src[1] / src[2]).astype(int)
    ok = (su >= 0) & (su < depth.shape[1]) & (sv >= 0) & (sv < depth.shape[0])
    out = np.zeros(H * W, np.float32)
    out[ok] = depth[sv[ok], su[ok]]
    return out.reshape(H, W)


def convert_scene(root: str, out_dir: str, scene: str, label_map: dict, frames_per_scene,
                  image_size=(480, 640)) -> dict:
    scan_dir = osp.join(root, 'scans', scene)
    sens = osp.join(scan_dir, f'{scene}.sens')
    if not osp.isfile(sens):
        raise FileNotFoundError(f'scene {scene}: {sens} does not exist')
    header, frames = read_sens_index(sens)
    align = read_axis_align(osp.join(scan_dir, f'{scene}.txt'))
    keep = subsample_evenly([i for i, fr in enumerate(frames) if valid_pose(fr.pose)],
                            frames_per_scene)
    if not keep:
        raise ValueError(f'scene {scene}: no frame of {sens} has a valid pose')
    H, W = image_size
    ch, cw = header.color_size
    K_color = scale_intrinsics(torch.as_tensor(header.color_intrinsic[:3, :3]), W / cw,
                               H / ch).numpy()
    K4 = np.eye(4)
    K4[:3, :3] = K_color
    boxes, labels = scene_boxes(scan_dir, scene, align, label_map)
    rel = osp.join('posed_images', scene)
    names = []
    with SceneDirWriter(out_dir, scene) as w:
        w.write('intrinsic.txt', matrix_text(K4))
        for i in keep:
            color, depth = decode_sens_frame(sens, header, frames[i])
            color = cv2.resize(color, (W, H), interpolation=cv2.INTER_AREA)
            depth = _depth_in_colour_camera(depth, K_color, header.depth_intrinsic, (H, W))
            w.write(f'{i:05d}.jpg', encode_jpg(color))
            w.write(f'{i:05d}.png', encode_depth_png(depth))
            w.write(f'{i:05d}.txt', matrix_text(frames[i].pose))
            names.append(f'{i:05d}')
    return dict(
        sample_idx=scene,
        img_paths=[osp.join(rel, n + '.jpg') for n in names],
        depth_paths=[osp.join(rel, n + '.png') for n in names],
        cam2img=[K4.tolist()] * len(names),
        cam2world=[frames[i].pose.tolist() for i in keep],
        axis_align_matrix=align.tolist(),
        image_shape=[H, W],
        depth_shift=1000.0,
        instances=[dict(bbox_3d=b.tolist(), bbox_label_3d=int(l)) for b, l in zip(boxes, labels)],
    )


def convert_scannet(root: str, out_dir: str, split: str, split_file: str, frames_per_scene=300,
                    overwrite: bool = False, label_map_file: str = None,
                    image_size=(480, 640)) -> str:
    if frames_per_scene is not None:
        check_int_at_least('--frames-per-scene', frames_per_scene, 1)
    info_path = osp.join(out_dir, f'scannet_infos_{split}.pkl')
    check_can_write_info(info_path, overwrite)
    if not osp.isfile(split_file):
        raise FileNotFoundError(f'--split-file {split_file} does not exist')
    scenes, first_line = [], {}
    with open(split_file) as f:
        for n, line in enumerate(f, 1):
            sc = line.strip()
            if not sc:
                continue
            if sc in first_line:
                raise ValueError(f'{split_file}:{n}: scene {sc} is listed again (first on line '
                                 f'{first_line[sc]}); a split lists each scene once')
            first_line[sc] = n
            scenes.append(sc)
    if not scenes:
        raise ValueError(f'{split_file}: lists no scene; expected one scene id (e.g. '
                         'scene0000_00) per line')
    # a long conversion must not fail at its 500th scene for a file that was missing all along
    missing = [sc for sc in scenes if not osp.isfile(osp.join(root, 'scans', sc, f'{sc}.sens'))]
    if missing:
        raise FileNotFoundError(f'{len(missing)} of {len(scenes)} scenes in {split_file} have no '
                                f'{osp.join(root, "scans", "<scene>", "<scene>.sens")}: '
                                + ', '.join(missing[:5]) + (' ...' if len(missing) > 5 else ''))
    label_map_file = label_map_file or osp.join(root, 'scannetv2-labels.combined.tsv')
    if not osp.isfile(label_map_file):
        raise FileNotFoundError(f'label map {label_map_file} does not exist (ScanNet ships it '
                                'as scannetv2-labels.combined.tsv at the release root)')
    label_map = read_label_map(label_map_file)
    prepare_output(info_path, overwrite)
    infos = [convert_scene(root, out_dir, s, label_map, frames_per_scene, image_size)
             for s in scenes]
    metainfo = dict(dataset='scannet', info_version='1.1', classes=list(SCANNET_CLASSES),
                    categories={c: i for i, c in enumerate(SCANNET_CLASSES)}, box_type_3d='depth',
                    with_yaw=False)
    atomic_dump_pickle(dict(metainfo=metainfo, data_list=infos), info_path)
    return info_path
