"""tools/visualize.py's side-by-side picture: one captioned row per model, every model predicting
the same scene; the count of drawn boxes is what lies above the threshold."""
import os.path as osp
import sys

import cv2
import torch

ROOT = osp.dirname(osp.dirname(osp.dirname(osp.abspath(__file__))))


def test_compare_scene_rows_and_counts(tiny_split, tmp_path):
    sys.path.insert(0, osp.join(ROOT, 'tools'))
    from visualize import build, compare_scene, predict_scene
    root, _ = tiny_split
    opts = {'test_dataloader.dataset.data_root': root,
            'test_dataloader.dataset.ann_file': 'synthrooms_infos_tiny.pkl',
            'model.backbone.pretrained': False}
    models = {}
    for name, cfg in (('MVSDet-tiny', 'configs/mvsdet/mvsdet_tiny_synthrooms.py'),
                      ('ImVoxelNet-tiny', 'configs/imvoxelnet/imvoxelnet_tiny_synthrooms.py')):
        from mmdet3d.registry import MODELS
        from mmengine.config import Config
        c = Config.fromfile(osp.join(ROOT, cfg))
        c.merge_from_dict(opts)
        torch.manual_seed(0)
        ckpt = tmp_path / f'{name}.pth'
        torch.save(dict(state_dict=MODELS.build(c.model).state_dict()), ckpt)
        models[name] = build(osp.join(ROOT, cfg), str(ckpt), opts)
    scene = models['MVSDet-tiny'][1].get_data_info(0)['scene_id']
    # a threshold between the scores of an untrained model's boxes: some drawn, not all
    _, sample, _ = predict_scene(*models['MVSDet-tiny'], scene, 0.0)
    scores = sample.pred_instances_3d.scores_3d
    assert len(scores) > 1
    thr = float(scores.median())
    path = str(tmp_path / 'out' / 'compare.png')
    counts = compare_scene(models, scene, path, score_thr=thr, n_views=2)
    assert set(counts) == set(models)
    assert counts['MVSDet-tiny'] == int((scores > thr).sum())
    img = cv2.imread(path)
    H, W = models['MVSDet-tiny'][1][0]['inputs']['imgs'].shape[-2:]
    assert img.shape == (18 + 4 + 2 * (18 + H), 2 * W, 3)
