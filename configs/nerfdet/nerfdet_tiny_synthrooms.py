# NeRF-Det baseline (written from the NeRF-Det paper) on the tiny setting: the same detector as
# MVSDet-tiny, with NeRF-Det's lifting (multi-view mean/variance -> density -> opacity-scaled
# voxel features) and its NeRF branch (volume rendering of the 2 held-out views, training only).
_base_ = ['../mvsdet/mvsdet_tiny_synthrooms.py']
feat = 32
model = dict(
    depth_neck=None,
    warp_loss=None,  # MVSDet-tiny's warp loss needs its depth neck
    backprojector=dict(_delete_=True, type='NeRFDetBackprojector', in_channels=feat, hidden=32,
                       view_chunk=12),
    render_head=dict(_delete_=True, type='NeRFRenderHead', in_channels=feat, num_rays=1024,
                     num_samples=32, near=0.2, far=5.0, hidden=32, view_chunk=12))
val_evaluator = [dict(type='MultiViewIndoorMetric', iou_thr=[0.25, 0.5])]
test_evaluator = val_evaluator
