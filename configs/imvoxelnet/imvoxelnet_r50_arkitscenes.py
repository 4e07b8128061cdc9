# ImVoxelNet (multi-view) at the paper's ARKitScenes setting.
_base_ = ['../mvsdet/mvsdet_r50_arkitscenes.py']
model = dict(depth_neck=None, render_head=None,
             backprojector=dict(_delete_=True, type='NaiveBackprojector', view_chunk=8))
val_evaluator = [dict(type='MultiViewIndoorMetric', iou_thr=[0.25, 0.5])]
test_evaluator = val_evaluator
train_pipeline = [  # no held-out target views: nothing renders them
    dict(type='MultiViewSampleViews', num_views=40, num_target_views=0, mode='random'),
    dict(type='LoadMultiViewImages', load_depth=True),
    dict(type='MultiViewResizePad', img_scale=(240, 320)),
    dict(type='VolumeOrigin', z_center=1.6, random_shift=(0.3, 0.3, 0.0)),
    dict(type='PackMultiViewInputs'),
]
train_dataloader = dict(dataset=dict(pipeline=train_pipeline))
