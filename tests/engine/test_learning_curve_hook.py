"""LearningCurveHook across a stop and a resume: the curve of a run killed during a validation
and resumed is the curve of the run that was never stopped (same iterations, same values), and
the resumed run still ends with the uninterrupted run's weights.

CheckpointHook writes a validation iteration's checkpoint before that validation runs, so a run
killed during it resumes at exactly that iteration; the train loop only validates after the
iterations it runs itself, so without the hook's catch-up that point would be lost.
"""
import itertools
import json

import pytest
import torch
from mmengine.evaluator import Evaluator
from mmengine.hooks import Hook
from mmengine.runner import Runner

from mvsdet.engine.learning_curve_hook import LearningCurveHook
from tests.engine.toy import ToyMSE, ToyRegressionDataset, ToyRegressor


class _Killed(Exception):
    pass


class _KillDuringValidation(Hook):
    """Simulates a job killed while it validates iteration ``at`` (its checkpoint is written)."""

    def __init__(self, at):
        self.at = at

    def before_val_epoch(self, runner):
        if runner.iter == self.at:
            raise _Killed


_names = itertools.count()  # one mmengine logger / visualizer per Runner


def _runner(work_dir, kill_at=None, resume=False):
    torch.manual_seed(0)  # the model is built before the Runner seeds anything
    hooks = [LearningCurveHook()] + ([_KillDuringValidation(kill_at)] if kill_at else [])
    loader = dict(batch_size=8, num_workers=0, collate_fn=dict(type='default_collate'))
    return Runner(
        model=ToyRegressor(), work_dir=str(work_dir), experiment_name=f'toy{next(_names)}',
        custom_hooks=hooks,
        train_dataloader=dict(dataset=ToyRegressionDataset(), **loader,
                              sampler=dict(type='DefaultSampler', shuffle=True, seed=0)),
        val_dataloader=dict(dataset=ToyRegressionDataset(n=16), **loader,
                            sampler=dict(type='DefaultSampler', shuffle=False)),
        val_evaluator=Evaluator(ToyMSE()), val_cfg=dict(),
        optim_wrapper=dict(optimizer=dict(type='AdamW', lr=1e-2, weight_decay=1e-4)),
        train_cfg=dict(by_epoch=False, max_iters=6, val_interval=2),
        default_hooks=dict(checkpoint=dict(type='CheckpointHook', interval=2, by_epoch=False),
                           logger=dict(type='LoggerHook', interval=1)),
        randomness=dict(seed=0, deterministic=True), resume=resume)


def _curve(work_dir):
    with open(work_dir / 'learning_curve.json') as f:
        return json.load(f)


@pytest.mark.parametrize('kill_at', [4, 6])  # mid-run, and the last iteration
def test_run_killed_during_validation_resumes_with_the_full_curve(tmp_path, kill_at):
    ref = _runner(tmp_path / 'ref')
    ref.train()
    want = _curve(tmp_path / 'ref')
    assert [p['iter'] for p in want] == [2, 4, 6]

    first = _runner(tmp_path / 'run', kill_at=kill_at)
    with pytest.raises(_Killed):
        first.train()
    assert (tmp_path / 'run' / f'iter_{kill_at}.pth').exists()
    assert [p['iter'] for p in _curve(tmp_path / 'run')] == list(range(2, kill_at, 2))

    resumed = _runner(tmp_path / 'run', resume=True)
    resumed.train()
    got = _curve(tmp_path / 'run')
    assert [p['iter'] for p in got] == [p['iter'] for p in want]
    for g, w in zip(got, want):  # the same weights scored on the same data
        assert g['mse'] == pytest.approx(w['mse'], rel=1e-6)
    for k, v in ref.model.state_dict().items():
        torch.testing.assert_close(resumed.model.state_dict()[k], v, rtol=0, atol=0)
