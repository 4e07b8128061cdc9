"""The stack fixes: checkpoint resume under torch >= 2.6, CPU focal loss with label -1."""
import copy
import pickle

import numpy as np
import torch
from mmengine.hooks import Hook
from mmengine.model import BaseModel
import pytest
from mmengine.runner import Runner
from torch.utils.data import Dataset


class _Regression(Dataset):
    def __init__(self):
        g = torch.Generator().manual_seed(1)
        self.x = torch.randn(64, 4, generator=g)
        self.y = self.x @ torch.tensor([1., -2., 3., .5]) + 0.1

    def __len__(self):
        return len(self.x)

    def __getitem__(self, i):
        return dict(inputs=self.x[i], target=self.y[i])


class _Toy(BaseModel):
    def __init__(self):
        super().__init__()
        self.lin = torch.nn.Linear(4, 8)
        self.out = torch.nn.Linear(8, 1)

    def forward(self, inputs, target=None, mode='tensor'):
        pred = self.out(torch.relu(self.lin(inputs))).squeeze(-1)
        if mode == 'loss':
            return dict(loss=((pred - target) ** 2).mean())
        return pred


class _Crash(Exception):
    pass


class _CrashAfter(Hook):
    """Simulates a killed job: raises once ``stop_at`` iterations (and their checkpoint) are done."""
    priority = 'LOWEST'  # after CheckpointHook (VERY_LOW) has written the checkpoint

    def __init__(self, stop_at):
        self.stop_at = stop_at

    def after_train_iter(self, runner, batch_idx, data_batch=None, outputs=None):
        if runner.iter + 1 == self.stop_at:
            raise _Crash


def _runner(work_dir, max_iters=4, resume_from=None, crash_at=None):
    torch.manual_seed(0)  # the model is built before the Runner seeds anything
    return Runner(
        custom_hooks=[_CrashAfter(crash_at)] if crash_at else None,
        model=_Toy(), work_dir=str(work_dir), experiment_name='toy',
        train_dataloader=dict(dataset=_Regression(), batch_size=8, num_workers=0,
                              sampler=dict(type='DefaultSampler', shuffle=True, seed=0),
                              collate_fn=dict(type='default_collate')),
        optim_wrapper=dict(optimizer=dict(type='AdamW', lr=1e-2, weight_decay=1e-4)),
        param_scheduler=dict(type='MultiStepLR', by_epoch=False, milestones=[3], gamma=0.1),
        train_cfg=dict(by_epoch=False, max_iters=max_iters),
        default_hooks=dict(checkpoint=dict(type='CheckpointHook', interval=2, by_epoch=False),
                           logger=dict(type='LoggerHook', interval=1)),
        randomness=dict(seed=0, deterministic=True),
        load_from=resume_from, resume=resume_from is not None)


def _state(runner):
    model = {k: v.clone() for k, v in runner.model.state_dict().items()}
    optim = copy.deepcopy(runner.optim_wrapper.state_dict())
    return model, optim


def _assert_same(a, b):
    if isinstance(a, dict):
        assert a.keys() == b.keys()
        for k in a:
            _assert_same(a[k], b[k])
    elif isinstance(a, (list, tuple)):
        assert len(a) == len(b)
        for x, y in zip(a, b):
            _assert_same(x, y)
    elif isinstance(a, torch.Tensor):
        torch.testing.assert_close(a, b, rtol=0, atol=0)
    else:
        assert a == b


def test_resume_continues_from_same_iteration(tmp_path):
    # Reference: 4 iterations without interruption.
    ref = _runner(tmp_path / 'ref')
    ref.train()
    ref_model, ref_optim = _state(ref)

    # The same job killed after 2 iterations; the Runner has written iter_2.pth.
    first = _runner(tmp_path / 'a', crash_at=2)
    with pytest.raises(_Crash):
        first.train()
    saved_model, saved_optim = _state(first)
    ckpt = tmp_path / 'a' / 'iter_2.pth'
    assert ckpt.exists()
    # the trap being fixed: torch's own default refuses mmengine's checkpoints
    with pytest.raises(pickle.UnpicklingError):
        torch.load(ckpt)

    # Resume under torch >= 2.6 (weights_only default) through mmengine's own loading path.
    resumed = _runner(tmp_path / 'b', resume_from=str(ckpt))
    resumed._train_loop = resumed.build_train_loop(resumed._train_loop)
    resumed.optim_wrapper = resumed.build_optim_wrapper(resumed.optim_wrapper)
    resumed.scale_lr(resumed.optim_wrapper)
    resumed.param_schedulers = resumed.build_param_scheduler(resumed.param_schedulers)
    resumed.load_or_resume()
    assert resumed.iter == 2
    model_now, optim_now = _state(resumed)
    _assert_same(model_now, saved_model)
    _assert_same(optim_now, saved_optim)
    assert resumed.param_schedulers[0].last_step == first.param_schedulers[0].last_step

    resumed.train()
    assert resumed.iter == 4
    final_model, final_optim = _state(resumed)
    # Same data order, same state: continuing gives exactly the uninterrupted run.
    _assert_same(final_model, ref_model)
    _assert_same(final_optim, ref_optim)


def test_cpu_focal_loss_accepts_background_minus_one():
    from mmdet.models.losses import FocalLoss
    from mmdet.models.losses.focal_loss import py_sigmoid_focal_loss
    pred = torch.randn(6, 3, requires_grad=True)
    labels = torch.tensor([0, -1, 2, 3, -1, 1])  # -1 and 3 (= C) are both background
    loss = FocalLoss(use_sigmoid=True, gamma=2.0, alpha=0.25, loss_weight=1.0)(pred, labels)
    # independent reference: explicit one-hot with an all-zero row for background
    onehot = torch.zeros(6, 3)
    for i, l in enumerate(labels.tolist()):
        if 0 <= l < 3:
            onehot[i, l] = 1
    ref = py_sigmoid_focal_loss(pred, onehot, gamma=2.0, alpha=0.25, reduction='mean')
    torch.testing.assert_close(loss, ref)
    loss.backward()
    assert torch.isfinite(pred.grad).all()


def test_numpy_pin_respected():
    major, minor = (int(x) for x in np.__version__.split('.')[:2])
    assert (major, minor) < (2, 0)
