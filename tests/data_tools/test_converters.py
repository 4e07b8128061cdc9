"""ScanNet and ARKitScenes converters on fixtures written in the exact release layouts."""
import os.path as osp
import pickle

import cv2
import numpy as np
import pytest
import torch
from mmdet3d.structures import DepthInstance3DBoxes

from mvsdet.data_tools.arkitscenes import convert_arkitscenes
from mvsdet.data_tools.scannet import convert_scannet, read_sens_index

from .fixtures import make_arkitscenes, make_scannet


def _load(p):
    with open(p, 'rb') as f:
        return pickle.load(f)


def test_sens_reader_reads_what_was_written(tmp_path):
    fx = make_scannet(str(tmp_path))
    header, frames = read_sens_index(str(tmp_path / 'scans/scene0000_00/scene0000_00.sens'))
    assert header.color_size == (96, 128) and header.depth_size == (48, 64)
    assert len(frames) == 7
    np.testing.assert_allclose(frames[1].pose, fx['poses'][1], atol=1e-6)
    assert np.isinf(frames[2].pose).all()


def test_scannet_round_trip(tmp_path):
    root, out = tmp_path / 'scannet', tmp_path / 'out'
    fx = make_scannet(str(root))
    split = tmp_path / 'split.txt'
    split.write_text('scene0000_00\n')
    info_path = convert_scannet(str(root), str(out), 'val', str(split), frames_per_scene=3,
                                image_size=(48, 64))
    info = _load(info_path)
    assert info['metainfo']['classes'][4] == 'table'
    s = info['data_list'][0]
    valid = [i for i in range(7) if i not in fx['bad']]  # -inf poses dropped
    keep = [valid[0], valid[1], valid[3]]  # 3 of the 5 valid frames, evenly, in time order
    assert [osp.basename(p) for p in s['img_paths']] == [f'{i:05d}.jpg' for i in keep]
    for k, i in enumerate(keep):
        np.testing.assert_allclose(s['cam2world'][k], fx['poses'][i], atol=1e-6)
        np.testing.assert_allclose(np.loadtxt(osp.join(out, s['img_paths'][k][:-4] + '.txt')),
                                   fx['poses'][i], atol=1e-6)
    np.testing.assert_allclose(s['axis_align_matrix'], fx['align'], atol=1e-8)
    # intrinsics scaled from 128x96 to 64x48 (pixel-centre convention)
    K = np.array(s['cam2img'][0])
    np.testing.assert_allclose(K[:2, :3], [[55.0, 0, 31.5], [0, 55.0, 23.5]], atol=1e-6)
    # boxes: extents of each benchmark instance in the axis-aligned frame; the wall is dropped
    labels = [inst['bbox_label_3d'] for inst in s['instances']]
    assert sorted(labels) == [2, 4]  # chair, table
    for inst in s['instances']:
        name = {2: 'chair', 4: 'kitchen table'}[inst['bbox_label_3d']]
        np.testing.assert_allclose(inst['bbox_3d'], fx['boxes'][name], atol=1e-4)
    # depth resampled into the colour camera: pixel (u, v) reads depth pixel K_d K_c^-1 (u, v)
    d = cv2.imread(osp.join(out, s['depth_paths'][0]), cv2.IMREAD_UNCHANGED) / 1000.0
    Kc, Kd = K[:3, :3], fx['depth_K'][:3, :3]
    for (u, v) in [(10, 5), (40, 30), (60, 44)]:
        q = Kd @ np.linalg.solve(Kc, [u, v, 1.0])
        ud, vd = int(round(q[0] / q[2])), int(round(q[1] / q[2]))
        assert d[v, u] == pytest.approx(fx['depths'][keep[0]][vd, ud], abs=1e-3)
    # the info file is not overwritten without --overwrite
    with pytest.raises(FileExistsError):
        convert_scannet(str(root), str(out), 'val', str(split), 3, image_size=(48, 64))


def test_scannet_keeps_all_frames_when_fewer_than_requested(tmp_path):
    root, out = tmp_path / 'scannet', tmp_path / 'out'
    make_scannet(str(root))
    split = tmp_path / 'split.txt'
    split.write_text('scene0000_00\n')
    s = _load(convert_scannet(str(root), str(out), 'x', str(split), 300,
                              image_size=(48, 64)))['data_list'][0]
    assert len(s['img_paths']) == 5


def test_arkitscenes_round_trip(tmp_path):
    root, out = tmp_path / '3dod', tmp_path / 'out'
    fx = make_arkitscenes(str(root))
    info = _load(convert_arkitscenes(str(root), str(out), 'train'))
    assert info['metainfo']['classes'][15] == 'tv_monitor'
    s = info['data_list'][0]
    kept = [i for i in range(6) if i not in fx['dropped']]
    assert len(s['img_paths']) == len(kept)
    for k, i in enumerate(kept):
        np.testing.assert_allclose(s['cam2world'][k], fx['poses'][i], atol=1e-9)
        np.testing.assert_allclose(np.array(s['cam2img'][k])[:3, :3], fx['Ks'][i], atol=1e-9)
        d = cv2.imread(osp.join(out, s['depth_paths'][k]), cv2.IMREAD_UNCHANGED)
        assert d.dtype == np.uint16 and d.shape == (48, 64)
    np.testing.assert_allclose(s['axis_align_matrix'], np.eye(4))
    # boxes: 'plant' is not an ARKitScenes class; corners agree with the release's own
    # convention (corners = R^T diag(L / 2) signs + centroid)
    assert [i['bbox_label_3d'] for i in s['instances']] == [0, 15]
    boxes = torch.tensor([i['bbox_3d'] for i in s['instances']])
    ours = DepthInstance3DBoxes(boxes, box_dim=7, origin=(0.5, 0.5, 0.5)).corners.numpy()
    for b, d in enumerate(fx['ann']['data'][:2]):
        o = d['segments']['obbAligned']
        R = np.array(o['normalizedAxes']).reshape(3, 3)
        signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)])
        ref = (signs * np.array(o['axesLengths']) / 2) @ R + np.array(o['centroid'])
        dist = np.linalg.norm(ours[b][:, None] - ref[None], axis=-1)
        assert dist.min(1).max() < 1e-5  # the same 8 corners


def test_arkitscenes_rejects_bad_split(tmp_path):
    with pytest.raises(ValueError, match='--split'):
        convert_arkitscenes(str(tmp_path), str(tmp_path / 'o'), 'test')
    with pytest.raises(FileNotFoundError, match='Validation'):
        convert_arkitscenes(str(tmp_path), str(tmp_path / 'o'), 'val')
