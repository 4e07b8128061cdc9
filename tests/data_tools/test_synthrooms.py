"""SynthRooms against independent references: multi-view depth consistency read back from disk,
GT boxes seen by the depth maps, and box corners (mmdet3d's own box corners) bounding the pixels
the renderer drew for each object."""
import os.path as osp
import pickle

import cv2
import numpy as np
import pytest
import torch
from mmdet3d.structures import DepthInstance3DBoxes

from mvsdet.data_tools.synthrooms import MIN_VISIBLE_PIXELS, create_split, generate_scene


def _load(root, info_path):
    with open(info_path, 'rb') as f:
        return pickle.load(f)


def _read_frame(root, scene, v):
    depth = cv2.imread(osp.join(root, scene['depth_paths'][v]), cv2.IMREAD_UNCHANGED)
    assert depth.dtype == np.uint16
    pose = np.loadtxt(osp.join(root, scene['img_paths'][v][:-4] + '.txt'))
    return depth.astype(np.float64) / scene['depth_shift'], pose


def _backproject(depth, K, cam2world):
    """Independent numpy back-projection: pixel (u, v) with depth z -> world point."""
    h, w = depth.shape
    v, u = np.mgrid[0:h, 0:w].astype(np.float64)
    x = (u - K[0, 2]) / K[0, 0] * depth
    y = (v - K[1, 2]) / K[1, 1] * depth
    cam = np.stack([x, y, depth, np.ones_like(depth)], -1).reshape(-1, 4)
    return (cam @ cam2world.T)[:, :3]


def _world_poses(root, scene):
    A = np.array(scene['axis_align_matrix'])
    K = np.loadtxt(osp.join(root, osp.dirname(scene['img_paths'][0]), 'intrinsic.txt'))[:3, :3]
    return A, K


@pytest.mark.parametrize('which', ['tiny_split', 'tiny_split_v2'])
def test_layout_and_info_format(which, request):
    root, info_path = request.getfixturevalue(which)
    info = _load(root, info_path)
    assert info['metainfo']['classes'][0] == 'cabinet' and len(info['metainfo']['classes']) == 18
    assert len(info['data_list']) == (4 if which == 'tiny_split' else 2)
    assert info['metainfo'].get('style', 'v1') == ('v1' if which == 'tiny_split' else 'v2')
    for s in info['data_list']:
        n = 12 if which == 'tiny_split' else 20
        assert len(s['img_paths']) == n and len(s['cam2world']) == n
        img = cv2.imread(osp.join(root, s['img_paths'][0]))
        assert img.shape == (240, 320, 3)
        assert osp.basename(s['img_paths'][3]) == '00003.jpg'
        assert np.allclose(np.loadtxt(osp.join(root, s['img_paths'][3][:-4] + '.txt')),
                           s['cam2world'][3], atol=1e-6)
        for inst in s['instances']:
            assert len(inst['bbox_3d']) == 6 and min(inst['bbox_3d'][3:]) > 0
            assert 0 <= inst['bbox_label_3d'] < 18
        # the raw frame is a non-trivial rigid transform of the axis-aligned one, as in ScanNet
        assert not np.allclose(s['axis_align_matrix'], np.eye(4))


@pytest.mark.parametrize('which', ['tiny_split', 'tiny_split_v2'])
def test_same_arguments_same_bytes(tmp_path, which, request):
    root, info_path = request.getfixturevalue(which)
    style = 'v1' if which == 'tiny_split' else 'v2'
    again = create_split(str(tmp_path), 'tiny', 1, 12 if style == 'v1' else 20, seed=7,
                         boxes='aligned', workers=1, progress=False, style=style)
    a, b = _load(root, info_path)['data_list'][0], _load(str(tmp_path), again)['data_list'][0]
    assert a == b
    for rel in a['img_paths'][:3] + a['depth_paths'][:3]:
        assert open(osp.join(root, rel), 'rb').read() == open(osp.join(tmp_path, rel), 'rb').read()


def test_refuses_to_overwrite_info(tmp_path):
    create_split(str(tmp_path), 'x', 1, 2, seed=1, workers=1, progress=False)
    with pytest.raises(FileExistsError, match='--overwrite'):
        create_split(str(tmp_path), 'x', 1, 2, seed=1, workers=1, progress=False)
    create_split(str(tmp_path), 'x', 1, 2, seed=1, workers=1, progress=False, overwrite=True)


@pytest.mark.parametrize('which', ['tiny_split', 'tiny_split_v2', 'tiny_split_ood'])
def test_depth_reprojects_consistently_into_neighbours(which, request):
    root, info_path = request.getfixturevalue(which)
    info = _load(root, info_path)
    for s in info['data_list'][:2]:
        A, K = _world_poses(root, s)
        for i in range(0, 11, 2):
            j = i + 1
            di, Pi = _read_frame(root, s, i)
            dj, Pj = _read_frame(root, s, j)
            pts = _backproject(di, K, A @ Pi)  # through the axis-aligned frame on purpose
            cam = (np.c_[pts, np.ones(len(pts))] @ np.linalg.inv(A @ Pj).T)[:, :3]
            z = cam[:, 2]
            u = np.round(cam[:, 0] / z * K[0, 0] + K[0, 2]).astype(int)
            v = np.round(cam[:, 1] / z * K[1, 1] + K[1, 2]).astype(int)
            inside = (z > 0.1) & (u >= 1) & (u < 319) & (v >= 1) & (v < 239)
            assert inside.mean() > 0.3, 'neighbouring frames should overlap'
            dmin = -cv2.dilate(-dj.astype(np.float32), np.ones((3, 3), np.uint8))  # 3x3 min
            dmax = cv2.dilate(dj.astype(np.float32), np.ones((3, 3), np.uint8))
            zi, ui, vi = z[inside], u[inside], v[inside]
            seen = dj[vi, ui]
            # a point in front of what view j saw would have been seen by j: never
            in_front = zi < dmin[vi, ui] - 0.02
            assert in_front.mean() < 0.003, in_front.mean()
            # where j sees a smooth surface and the point is not occluded, depths agree
            # (nearest-pixel lookup on slanted surfaces costs a few mm; edges are excluded)
            smooth = (dmax[vi, ui] - dmin[vi, ui]) < 0.05
            visible = smooth & (zi < seen + 0.05)
            err = np.abs(zi[visible] - seen[visible])
            assert visible.sum() > 1000, 'too little overlap for a meaningful check'
            assert np.median(err) < 0.005 and np.percentile(err, 95) < 0.02, \
                np.percentile(err, [50, 95])


def _points_in_box(pts, box):
    """Independent reference: points (P, 3) inside an oriented box [x, y, z, dx, dy, dz, yaw]."""
    c, d, yaw = box[:3], box[3:6], box[6] if len(box) > 6 else 0.0
    rel = pts - c
    ca, sa = np.cos(yaw), np.sin(yaw)
    lx = ca * rel[:, 0] + sa * rel[:, 1]
    ly = -sa * rel[:, 0] + ca * rel[:, 1]
    return (np.abs(lx) <= d[0] / 2 + 0.01) & (np.abs(ly) <= d[1] / 2 + 0.01) & \
        (np.abs(rel[:, 2]) <= d[2] / 2 + 0.01)


@pytest.mark.parametrize('which', ['tiny_split', 'tiny_split_oriented', 'tiny_split_v2',
                                   'tiny_split_ood'])
def test_every_gt_box_is_seen_by_some_depth_map(which, request):
    root, info_path = request.getfixturevalue(which)
    info = _load(root, info_path)
    total = 0
    for s in info['data_list']:
        A, K = _world_poses(root, s)
        clouds = []
        for v in range(len(s['img_paths'])):
            d, P = _read_frame(root, s, v)
            clouds.append(_backproject(d[::2, ::2], _half(K), A @ P))
        for inst in s['instances']:
            box = np.array(inst['bbox_3d'])
            best = max(_points_in_box(c, box).sum() for c in clouds)
            assert best >= MIN_VISIBLE_PIXELS / 4 * 0.5, (s['sample_idx'], inst)
            total += 1
    assert total > 0


def _half(K):
    K = K.copy()
    K[:2] /= 2  # pixel u' of a [::2] subsampling is pixel u = 2 u' of the full image
    return K


@pytest.mark.parametrize('style', ['v1', 'v2', 'ood'])
@pytest.mark.parametrize('boxes', ['aligned', 'oriented'])
def test_box_corners_bound_the_drawn_object(boxes, style):
    g = generate_scene(seed=3, index=1, n_views=8, boxes=boxes, image_size=(120, 160), style=style)
    K = g['K']
    cam2world = g['scene'].world_from_room @ g['cam2room']
    dim = 6 if boxes == 'aligned' else 7
    assert g['boxes'].shape[1] == dim
    corners = DepthInstance3DBoxes(torch.as_tensor(g['boxes']), box_dim=dim, with_yaw=dim == 7,
                                   origin=(0.5, 0.5, 0.5)).corners.numpy()  # (n, 8, 3)
    checked = 0
    for v in range(8):
        w2c = np.linalg.inv(cam2world[v])
        for b, k in enumerate(g['keep']):
            mask = g['inst'][v] == k
            if mask.sum() < 10:
                continue
            cam = corners[b] @ w2c[:3, :3].T + w2c[:3, 3]
            if (cam[:, 2] <= 0.05).any():
                continue
            u = cam[:, 0] / cam[:, 2] * K[0, 0] + K[0, 2]
            vv = cam[:, 1] / cam[:, 2] * K[1, 1] + K[1, 2]
            rows, cols = np.nonzero(mask)
            assert cols.min() >= u.min() - 1 and cols.max() <= u.max() + 1
            assert rows.min() >= vv.min() - 1 and rows.max() <= vv.max() + 1
            checked += 1
    assert checked >= 5
