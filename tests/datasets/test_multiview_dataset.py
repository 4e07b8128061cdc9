"""The multi-view dataset, its transforms and the data preprocessor, on a generated tiny split."""
import copy
import os.path as osp
import pickle

import numpy as np
import pytest
import torch
from mmdet3d.registry import DATASETS, METRICS, MODELS
from mmengine.config import Config

from mvsdet.datasets.transforms import MultiViewSampleViews

ROOT = osp.dirname(osp.dirname(osp.dirname(osp.abspath(__file__))))


def _cfg(root, test_mode, **over):
    cfg = Config.fromfile(osp.join(ROOT, 'configs/_base_/datasets/synthrooms.py'))
    d = copy.deepcopy((cfg.val_dataloader if test_mode else cfg.train_dataloader)['dataset'])
    d.update(dict(dict(data_root=root, ann_file='synthrooms_infos_tiny.pkl'), **over))
    return d


def _rewrite(root, tmp_path, edit):
    """A copy of the tiny info file with one field edited; images are shared via data_root."""
    with open(osp.join(root, 'synthrooms_infos_tiny.pkl'), 'rb') as f:
        info = pickle.load(f)
    edit(info['data_list'][0])
    path = tmp_path / 'edited.pkl'
    with open(path, 'wb') as f:
        pickle.dump(info, f)
    return str(path)


def test_train_sample_shapes_and_frames(tiny_split):
    root, info_path = tiny_split
    ds = DATASETS.build(_cfg(root, False))
    assert len(ds) == 4 and ds.metainfo['classes'][2] == 'chair'
    item = ds[0]
    x, s = item['inputs'], item['data_samples']
    assert x['imgs'].shape == (12, 3, 240, 320) and x['imgs'].dtype == torch.uint8
    assert x['cam2img'].shape == (12, 3, 3) and x['cam2world'].shape == (12, 4, 4)
    assert x['depths'].shape == (12, 240, 320)
    assert len(s.gt_instances_3d.labels_3d) == len(s.gt_instances_3d.bboxes_3d) > 0
    # poses come out in the axis-aligned frame: axis_align @ the file's camera-to-world
    with open(info_path, 'rb') as f:
        raw = pickle.load(f)['data_list']
    scene = next(r for r in raw if r['sample_idx'] == s.metainfo['scene_id'])
    idx = s.metainfo['view_idx']
    expect = np.array(scene['axis_align_matrix']) @ np.array(scene['cam2world'])[idx]
    np.testing.assert_allclose(x['cam2world'].numpy(), expect, atol=1e-5)
    # the volume origin is what the cameras look at (the config's center='views': 2 m along
    # each optical axis); training shifts it within the configured range
    centre = (expect[:, :2, 3] + 2.0 * expect[:, :2, 2]).mean(0)
    assert np.all(np.abs(s.metainfo['origin'][:2] - centre) <= 0.3 + 1e-5)


def test_resize_keeps_projection_consistent(tiny_split):
    """A world point projects to the same place, in relative image coordinates, before and after a
    resize to half size (pixel-centre convention)."""
    root, _ = tiny_split
    cfg = _cfg(root, True)
    full = DATASETS.build(cfg)[1]['inputs']
    cfg['pipeline'][2] = dict(type='MultiViewResizePad', img_scale=(120, 160))
    half = DATASETS.build(cfg)[1]['inputs']
    assert half['imgs'].shape[-2:] == (120, 160) and half['depths'].shape[-2:] == (120, 160)
    p = torch.tensor([0.3, -0.2, 1.0, 1.0])
    w2c = torch.linalg.inv(full['cam2world'][0].double())
    c = (w2c @ p.double())[:3]
    uv_full = (full['cam2img'][0].double() @ c)[:2] / c[2]
    uv_half = (half['cam2img'][0].double() @ c)[:2] / c[2]
    torch.testing.assert_close(uv_half, (uv_full + 0.5) / 2 - 0.5)
    # nearest-neighbour depth resize: values are a subset of the full-size ones
    assert set(half['depths'][0].unique().tolist()) <= set(full['depths'][0].unique().tolist())


def test_resize_pads_non_matching_aspect(tiny_split):
    root, _ = tiny_split
    cfg = _cfg(root, True)
    cfg['pipeline'][2] = dict(type='MultiViewResizePad', img_scale=(160, 160))
    item = DATASETS.build(cfg)[0]
    x = item['inputs']
    assert x['imgs'].shape[-2:] == (160, 160)
    assert item['data_samples'].metainfo['valid_shape'] == (120, 160)
    assert x['imgs'][:, :, 120:].abs().sum() == 0 and x['imgs'][:, :, :120].float().mean() > 10


def test_test_mode_is_deterministic_and_carries_eval_annotations(tiny_split):
    root, _ = tiny_split
    ds = DATASETS.build(_cfg(root, True))
    a, b = ds[2], ds[2]
    assert torch.equal(a['inputs']['imgs'], b['inputs']['imgs'])
    assert a['data_samples'].eval_ann_info['gt_bboxes_3d'].tensor.shape[1] == 7  # 6 + zero yaw


def test_view_sampling_rules():
    res = dict(img_paths=[str(i) for i in range(20)], scene_id='s')
    out = MultiViewSampleViews(8, 2, 'random').transform(dict(res))
    assert len(set(out['view_idx'])) == 8 and len(out['target_idx']) == 2
    assert not set(out['view_idx']) & set(out['target_idx'])
    ev = MultiViewSampleViews(5, 2, 'even').transform(dict(res))
    np.testing.assert_array_equal(ev['view_idx'], [0, 5, 10, 14, 19])
    assert not set(ev['view_idx']) & set(ev['target_idx'])
    fixed = MultiViewSampleViews(8, 2, 'random', seed=3)
    np.testing.assert_array_equal(fixed.transform(dict(res))['view_idx'],
                                  fixed.transform(dict(res))['view_idx'])
    few = dict(img_paths=['a', 'b', 'c', 'd'], scene_id='short')
    with pytest.warns(UserWarning, match='short.*replacement'):
        out = MultiViewSampleViews(6, 1, 'random').transform(dict(few))
    assert len(out['view_idx']) == 6 and out['target_idx'][0] not in out['view_idx']
    with pytest.warns(UserWarning, match='replacement'):
        out = MultiViewSampleViews(6, 1, 'even').transform(dict(few))
    assert len(out['view_idx']) == 6 and out['target_idx'][0] not in out['view_idx']
    with pytest.raises(ValueError, match='short.*target'):
        MultiViewSampleViews(2, 4).transform(dict(few))


@pytest.mark.parametrize('edit, error, match', [
    (lambda s: s['cam2world'][3][0].__setitem__(0, float('nan')), ValueError,
     'tiny_0000.*cam2world of frame 3'),
    (lambda s: s['cam2world'].__setitem__(2, (np.diag([2., 1, 1, 1])).tolist()), ValueError,
     'cam2world of frame 2'),
    (lambda s: s['cam2img'][0][0].__setitem__(0, -5.0), ValueError, 'cam2img of frame 0'),
    (lambda s: s['instances'][0]['bbox_3d'].__setitem__(4, 0.0), ValueError,
     r'instances\[0\].bbox_3d'),
    (lambda s: s['instances'][0].__setitem__('bbox_label_3d', 42), ValueError,
     r'instances\[0\].bbox_label_3d'),
    (lambda s: s.pop('axis_align_matrix'), KeyError, 'axis_align_matrix'),
])
def test_bad_info_fields_name_scene_and_field(tiny_split, tmp_path, edit, error, match):
    root, _ = tiny_split
    path = _rewrite(root, tmp_path, edit)
    with pytest.raises(error, match=match):
        DATASETS.build(_cfg(root, False, ann_file=path))


def test_wrong_taxonomy_and_missing_files(tiny_split, tmp_path):
    root, _ = tiny_split
    with pytest.raises(ValueError, match='taxonomy'):
        DATASETS.build(_cfg(root, False, taxonomy='arkitscenes'))
    with pytest.raises(FileNotFoundError, match='ann_file'):
        DATASETS.build(_cfg(root, False, ann_file='nope.pkl'))
    path = _rewrite(root, tmp_path, lambda s: s['img_paths'].__setitem__(
        slice(None), ['posed_images/missing/%05d.jpg' % i for i in range(len(s['img_paths']))]))
    ds = DATASETS.build(_cfg(root, True, ann_file=path))
    with pytest.raises(FileNotFoundError, match='tiny_0000.*img_paths.*missing'):
        ds[0]
    bad = tmp_path / 'corrupt.jpg'
    bad.write_bytes(b'not a jpeg')
    path = _rewrite(root, tmp_path, lambda s: s['img_paths'].__setitem__(
        slice(None), [str(bad)] * len(s['img_paths'])))
    with pytest.raises(ValueError, match='could not be decoded'):
        DATASETS.build(_cfg(root, True, ann_file=path))[0]


def test_scene_without_boxes_is_kept_in_test_mode(tiny_split, tmp_path):
    root, _ = tiny_split
    path = _rewrite(root, tmp_path, lambda s: s.__setitem__('instances', []))
    ds = DATASETS.build(_cfg(root, True, ann_file=path))
    gt = ds[0]['data_samples'].eval_ann_info
    assert len(gt['gt_labels_3d']) == 0 and gt['gt_bboxes_3d'].tensor.shape == (0, 7)
    train = DATASETS.build(_cfg(root, False, ann_file=path))
    assert len(train) == 4  # filtered at sampling time by Det3DDataset (returns another scene)
    assert len(train[0]['data_samples'].gt_instances_3d.labels_3d) > 0


def test_preprocessor_normalises_and_stacks(tiny_split):
    root, _ = tiny_split
    ds = DATASETS.build(_cfg(root, True))
    pre = MODELS.build(dict(type='MultiViewDataPreprocessor'))
    batch = pre(dict(inputs=[ds[0]['inputs'], ds[1]['inputs']],
                     data_samples=[ds[0]['data_samples'], ds[1]['data_samples']]))
    x = batch['inputs']
    assert x['imgs'].shape == (2, 12, 3, 240, 320) and x['cam2world'].shape == (2, 12, 4, 4)
    raw = ds[1]['inputs']['imgs'][3, 1].float()
    torch.testing.assert_close(x['imgs'][1, 3, 1], (raw - 116.28) / 57.12)
    bad = dict(ds[0]['inputs'])
    bad['cam2world'] = bad['cam2world'][:5]
    with pytest.raises(ValueError, match='12 images but 12 intrinsics and 5 poses'):
        pre(dict(inputs=[bad], data_samples=[ds[0]['data_samples']]))


def test_indoor_metric_scores_gt_as_perfect(tiny_split):
    """The packed eval annotations are what mmdet3d's IndoorMetric reads: GT as predictions -> 1."""
    from mmengine.structures import InstanceData
    root, _ = tiny_split
    ds = DATASETS.build(_cfg(root, True))
    metric = METRICS.build(dict(type='IndoorMetric', iou_thr=[0.25, 0.5]))
    metric.dataset_meta = ds.metainfo
    for i in range(len(ds)):
        s = ds[i]['data_samples']
        gt = s.eval_ann_info
        s.pred_instances_3d = InstanceData(bboxes_3d=gt['gt_bboxes_3d'],
                                           labels_3d=torch.as_tensor(gt['gt_labels_3d']),
                                           scores_3d=torch.ones(len(gt['gt_labels_3d'])))
        metric.process({}, [s.to_dict()])
    res = metric.evaluate(len(ds))
    assert res['mAP_0.25'] == pytest.approx(1.0) and res['mAP_0.50'] == pytest.approx(1.0)
