"""MultiViewGlobalRotation and MultiViewHorizontalFlip on generated scenes: the cameras, the
images, the depth maps and the GT boxes move together. References: mmdet3d's box corners and
the geometry module's projection, before and after, against the closed-form map of the world."""
import copy
import os.path as osp

import numpy as np
import pytest
import torch
from mmdet3d.registry import DATASETS, TRANSFORMS
from mmengine.config import Config

from mvsdet import geometry

ROOT = osp.dirname(osp.dirname(osp.dirname(osp.dirname(osp.abspath(__file__)))))


def _scene(split):
    """One training scene as loaded (4 source views, 1 target, depth), before any resize."""
    root, _ = split
    cfg = Config.fromfile(osp.join(ROOT, 'configs/_base_/datasets/synthrooms.py'))
    d = copy.deepcopy(cfg.train_dataloader['dataset'])
    with_yaw = 'oriented' in root
    d.update(data_root=root, ann_file='synthrooms_infos_tiny.pkl', with_yaw=with_yaw,
             taxonomy='arkitscenes' if with_yaw else 'scannet', pipeline=[])
    results = copy.deepcopy(DATASETS.build(d).get_data_info(0))
    for t in (dict(type='MultiViewSampleViews', num_views=4, num_target_views=1, mode='even'),
              dict(type='LoadMultiViewImages', load_depth=True)):
        results = TRANSFORMS.build(t)(results)
    return results


def _world_map(A, pivot):
    return lambda x: (x - pivot) @ A.T + pivot


def _pivot(results):
    """The cameras' mean centre in x, y (z = 0): the fixed point the transforms document."""
    return np.r_[results['cam2world'][:, :2, 3].astype(np.float64).mean(0), 0]


def _corners(results):
    return results['ann_info']['gt_bboxes_3d'].corners.double().reshape(-1, 3)


def _check_moved_together(before, after, A, pivot, flipped):
    world = _world_map(torch.as_tensor(A), torch.as_tensor(pivot))
    # every camera is still a rigid transform
    for T in (after['cam2world'], after['target_cam2world']):
        R = torch.as_tensor(T[:, :3, :3]).double()
        torch.testing.assert_close(R @ R.transpose(1, 2), torch.eye(3).expand_as(R).double(),
                                   atol=1e-5, rtol=0)
        assert torch.allclose(torch.linalg.det(R), torch.ones(len(R)).double(), atol=1e-5)
    # the boxes: mmdet3d's corners after = the world map of the corners before (as sets)
    got, want = _corners(after), world(_corners(before))
    key = lambda c: c[np.lexsort(np.round(c.numpy(), 4).T[::-1])]  # noqa: E731
    torch.testing.assert_close(key(got), key(want), atol=1e-4, rtol=0)
    # each source view sees each box corner where it saw it (mirrored when flipped)
    W = before['img'][0].shape[1]
    for pre in ('', 'target_'):
        P0 = geometry.projection_matrices(torch.as_tensor(before[pre + 'cam2img']).double(),
                                          torch.as_tensor(before[pre + 'cam2world']).double())
        P1 = geometry.projection_matrices(torch.as_tensor(after[pre + 'cam2img']).double(),
                                          torch.as_tensor(after[pre + 'cam2world']).double())
        # the mapped corners, one by one (the boxes' own corner order is not kept)
        uv0, z0 = geometry.project_points(_corners(before), P0)
        uv1, z1 = geometry.project_points(world(_corners(before)), P1)
        if flipped:
            uv0 = torch.stack([W - 1 - uv0[..., 0], uv0[..., 1]], -1)
        torch.testing.assert_close(z1, z0, atol=1e-4, rtol=0)
        front = z0 > 0.1  # behind a camera uv comes from a clamped depth (no pixel)
        assert front.float().mean() > 0.2
        # float32 poses: uv to float32 resolution (corners near a camera reach 1e3-1e4 px)
        torch.testing.assert_close(uv1[front], uv0[front], atol=1e-3, rtol=1e-5)
    # the depth maps and images: a pixel's back-projected point is the world map of the old one
    d0 = torch.as_tensor(np.stack(before['depth'])).double()
    d1 = torch.as_tensor(np.stack(after['depth'])).double()
    X0 = geometry.depth_to_points(d0, torch.as_tensor(before['cam2img']).double(),
                                  torch.as_tensor(before['cam2world']).double())
    X1 = geometry.depth_to_points(d1, torch.as_tensor(after['cam2img']).double(),
                                  torch.as_tensor(after['cam2world']).double())
    if flipped:
        X0, d0 = X0.flip(2), d0.flip(2)
        assert all(np.array_equal(a[:, ::-1], b) for a, b in zip(before['img'], after['img']))
    else:
        assert all(np.array_equal(a, b) for a, b in zip(before['img'], after['img']))
    ok = d0 > 0
    torch.testing.assert_close(X1[ok], world(X0[ok]), atol=1e-4, rtol=0)


@pytest.mark.parametrize('seed', [0, 1, 3, 5])  # turns of 0, 90, 180 and 270 degrees
def test_quarter_turns_move_everything_together(tiny_split, seed):
    before = _scene(tiny_split)
    np.random.seed(seed)
    after = TRANSFORMS.build(dict(type='MultiViewGlobalRotation'))(copy.deepcopy(before))
    angle = after['rotation_angle']
    assert np.isclose(angle, {0: 0, 1: 1, 3: 2, 5: 3}[seed] * np.pi / 2)
    c, s = np.rint(np.cos(angle)), np.rint(np.sin(angle))
    A = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])
    pivot = _pivot(before)
    _check_moved_together(before, after, A, pivot, flipped=False)
    assert not after['ann_info']['gt_bboxes_3d'].with_yaw


def test_any_angle_moves_oriented_boxes_and_refuses_aligned_ones(tiny_split,
                                                                tiny_split_oriented):
    before = _scene(tiny_split_oriented)
    np.random.seed(5)
    after = TRANSFORMS.build(dict(type='MultiViewGlobalRotation', mode='any'))(
        copy.deepcopy(before))
    a = after['rotation_angle']
    A = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1.0]])
    pivot = _pivot(before)
    _check_moved_together(before, after, A, pivot, flipped=False)
    with pytest.raises(ValueError, match="mode='any'\\) needs boxes with yaw"):
        TRANSFORMS.build(dict(type='MultiViewGlobalRotation', mode='any'))(_scene(tiny_split))
    with pytest.raises(ValueError, match="mode must be 'quarter' or 'any'"):
        TRANSFORMS.build(dict(type='MultiViewGlobalRotation', mode='half'))
    kept = TRANSFORMS.build(dict(type='MultiViewGlobalRotation', mode='any', prob=0.0))(
        copy.deepcopy(before))
    assert kept['rotation_angle'] == 0 and np.array_equal(kept['cam2world'], before['cam2world'])


@pytest.mark.parametrize('oriented', [False, True])
def test_flip_mirrors_images_cameras_and_boxes(tiny_split, tiny_split_oriented, oriented):
    before = _scene(tiny_split_oriented if oriented else tiny_split)
    after = TRANSFORMS.build(dict(type='MultiViewHorizontalFlip', prob=1.0))(
        copy.deepcopy(before))
    assert after['flip'] is True
    pivot = _pivot(before)
    _check_moved_together(before, after, np.diag([1.0, -1.0, 1.0]), pivot, flipped=True)
    kept = TRANSFORMS.build(dict(type='MultiViewHorizontalFlip', prob=0.0))(copy.deepcopy(before))
    assert kept['flip'] is False and np.array_equal(kept['cam2world'], before['cam2world'])


def test_flip_after_the_resize_is_refused(tiny_split):
    r = _scene(tiny_split)
    r = TRANSFORMS.build(dict(type='MultiViewResizePad', img_scale=(120, 160)))(r)
    with pytest.raises(ValueError, match='before MultiViewResizePad'):
        TRANSFORMS.build(dict(type='MultiViewHorizontalFlip', prob=1.0))(r)


def test_the_augmented_train_pipeline_packs_a_consistent_scene(tiny_split):
    """The three augmentations in a train pipeline, in their places (photometric and flip on the
    images as loaded, the rotation before VolumeOrigin): the packed scene keeps its boxes, and
    the volume still follows the (moved) cameras."""
    root, _ = tiny_split
    cfg = Config.fromfile(osp.join(ROOT, 'configs/_base_/datasets/synthrooms.py'))
    d = copy.deepcopy(cfg.train_dataloader['dataset'])
    d.update(data_root=root, ann_file='synthrooms_infos_tiny.pkl', pipeline=[
        dict(type='MultiViewSampleViews', num_views=6, num_target_views=1, mode='random'),
        dict(type='LoadMultiViewImages', load_depth=True),
        dict(type='MultiViewPhotometricJitter'),
        dict(type='MultiViewHorizontalFlip', prob=1.0),
        dict(type='MultiViewGlobalRotation'),
        dict(type='MultiViewResizePad', img_scale=(120, 160), target_scale=(60, 80)),
        dict(type='VolumeOrigin', z_center=1.6),
        dict(type='PackMultiViewInputs')])
    ds = DATASETS.build(d)
    np.random.seed(1)
    item = ds[0]
    x, s = item['inputs'], item['data_samples']
    assert x['imgs'].shape == (6, 3, 120, 160) and x['target_imgs'].shape == (1, 3, 60, 80)
    n = len(ds.get_data_info(0)['ann_info']['gt_labels_3d'])
    assert len(s.gt_instances_3d.bboxes_3d) == n > 0
    centre = x['cam2world'][:, :2, 3].double().mean(0).numpy()
    np.testing.assert_allclose(s.metainfo['origin'][:2], centre, atol=1e-4)
