# NeRF-Det at the paper's ScanNet setting (40 source + 2 target views, 100 test views).
_base_ = ['../mvsdet/mvsdet_r50_scannet.py']
model = dict(
    depth_neck=None,
    backprojector=dict(_delete_=True, type='NeRFDetBackprojector', in_channels=256, hidden=64,
                       view_chunk=8),
    render_head=dict(_delete_=True, type='NeRFRenderHead', in_channels=256, num_rays=1024,
                     num_samples=64, near=0.2, far=5.0, hidden=64, view_chunk=8))
val_evaluator = [dict(type='MultiViewIndoorMetric', iou_thr=[0.25, 0.5])]
test_evaluator = val_evaluator
