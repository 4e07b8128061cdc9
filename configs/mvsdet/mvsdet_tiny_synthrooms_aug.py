# MVSDet-tiny with the multi-view training augmentations (docs/data.md, "Augmentation"): per-view
# photometric jitter, the scene's mirror image, quarter turns about gravity. Everything else is
# mvsdet_tiny_synthrooms.py; each augmentation has prob=0 to turn it off on its own.
_base_ = ['./mvsdet_tiny_synthrooms.py']
img_scale = (120, 160)
train_pipeline = [
    dict(type='MultiViewSampleViews', num_views=12, num_target_views=2, mode='random'),
    dict(type='LoadMultiViewImages', load_depth=True),
    dict(type='MultiViewPhotometricJitter', prob=1.0),
    dict(type='MultiViewHorizontalFlip', prob=0.5),
    dict(type='MultiViewGlobalRotation', mode='quarter', prob=1.0),
    dict(type='MultiViewResizePad', img_scale=img_scale, target_scale=(60, 80)),
    dict(type='VolumeOrigin', z_center=1.6, random_shift=(0.3, 0.3, 0.0), center='views'),
    dict(type='PackMultiViewInputs'),
]
train_dataloader = dict(dataset=dict(pipeline=train_pipeline))
