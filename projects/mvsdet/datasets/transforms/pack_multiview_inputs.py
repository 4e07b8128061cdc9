import numpy as np
import torch
from mmcv.transforms import BaseTransform
from mmdet3d.registry import TRANSFORMS
from mmdet3d.structures import Det3DDataSample
from mmengine.structures import InstanceData


def _stack_imgs(imgs):
    """list of (H, W, 3) uint8 -> (N, 3, H, W) uint8 tensor."""
    if not imgs:
        return torch.zeros(0, 3, 1, 1, dtype=torch.uint8)
    return torch.from_numpy(np.ascontiguousarray(np.stack(imgs).transpose(0, 3, 1, 2)))


@TRANSFORMS.register_module()
class PackMultiViewInputs(BaseTransform):
    """Pack a scene into ``inputs`` (tensors) and a ``Det3DDataSample``.

    inputs: ``imgs`` (N, 3, H, W) uint8, ``cam2img`` (N, 3, 3), ``cam2world`` (N, 4, 4);
    optionally ``depths`` (N, H, W) and ``target_imgs`` (T, 3, h, w) with ``target_cam2img`` /
    ``target_cam2world``. The data sample holds ``gt_instances_3d`` (bboxes_3d, labels_3d), the
    metainfo keys below and, in test mode, ``eval_ann_info`` for IndoorMetric.
    """

    META_KEYS = ('scene_id', 'sample_idx', 'origin', 'img_shape', 'pad_shape', 'valid_shape',
                 'box_type_3d', 'box_mode_3d', 'view_idx', 'target_idx', 'ori_shape')

    def transform(self, results: dict) -> dict:
        inputs = dict(imgs=_stack_imgs(results['img']),
                      cam2img=torch.as_tensor(results['cam2img'], dtype=torch.float32),
                      cam2world=torch.as_tensor(results['cam2world'], dtype=torch.float32))
        if 'depth' in results:
            inputs['depths'] = torch.from_numpy(np.stack(results['depth']).astype(np.float32))
        if len(results.get('target_img', [])):
            inputs['target_imgs'] = _stack_imgs(results['target_img'])
            inputs['target_cam2img'] = torch.as_tensor(results['target_cam2img'])
            inputs['target_cam2world'] = torch.as_tensor(results['target_cam2world'])
        sample = Det3DDataSample()
        sample.set_metainfo({k: results[k] for k in self.META_KEYS if k in results})
        gt = InstanceData()
        ann = results.get('ann_info') or results.get('eval_ann_info')
        if ann is not None:
            gt.bboxes_3d = ann['gt_bboxes_3d']
            gt.labels_3d = torch.as_tensor(ann['gt_labels_3d'], dtype=torch.long)
        sample.gt_instances_3d = gt
        sample.eval_ann_info = results.get('eval_ann_info')
        return dict(inputs=inputs, data_samples=sample)
