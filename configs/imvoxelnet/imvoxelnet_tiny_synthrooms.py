# ImVoxelNet (multi-view) baseline: the same detector as MVSDet-tiny, with the naive lifting (every
# voxel averages all views it projects into), no depth neck, no render branch and no warp loss.
_base_ = ['../mvsdet/mvsdet_tiny_synthrooms.py']
model = dict(depth_neck=None, render_head=None, warp_loss=None,
             backprojector=dict(_delete_=True, type='NaiveBackprojector', view_chunk=12))
train_pipeline = [
    dict(type='MultiViewSampleViews', num_views=12, num_target_views=0, mode='random'),
    dict(type='LoadMultiViewImages', load_depth=True),
    dict(type='MultiViewResizePad', img_scale=(120, 160)),
    dict(type='VolumeOrigin', z_center=1.6, random_shift=(0.3, 0.3, 0.0), center='views'),
    dict(type='PackMultiViewInputs'),
]
train_dataloader = dict(dataset=dict(pipeline=train_pipeline))
val_evaluator = [dict(type='MultiViewIndoorMetric', iou_thr=[0.25, 0.5])]
test_evaluator = val_evaluator
