custom_imports = dict(imports=['mvsdet', 'tests.engine.toy'], allow_failed_imports=False)
default_scope = 'mmdet3d'
model = dict(type='ToyRegressor')
_loader = dict(dataset=dict(type='ToyRegressionDataset'), batch_size=8, num_workers=0,
               sampler=dict(type='DefaultSampler', shuffle=True), collate_fn=dict(type='default_collate'))
train_dataloader = _loader
test_dataloader = dict(_loader, sampler=dict(type='DefaultSampler', shuffle=False))
test_evaluator = dict(type='ToyMSE')
test_cfg = dict(type='TestLoop')
train_cfg = dict(by_epoch=False, max_iters=6)
optim_wrapper = dict(optimizer=dict(type='SGD', lr=0.05))
default_hooks = dict(checkpoint=dict(type='CheckpointHook', interval=3, by_epoch=False),
                     logger=dict(type='LoggerHook', interval=1))
randomness = dict(seed=0)
