"""Test helper (imported by the distributed test's config through ``custom_imports``): every rank
writes what it saw and where it ended to ``<work_dir>/rank<r>.pt``. ``fault`` breaks DDP's
gradient all-reduce on purpose, so that the test can show its checks catch a real fault:
'local' keeps each rank's own gradient, 'sum' all-reduces without averaging."""
import os.path as osp

import torch
import torch.distributed as dist
from mmengine.dist import get_rank
from mmengine.hooks import Hook
from mmengine.model import is_model_wrapper
from mmengine.registry import HOOKS


def _local(state, bucket):
    fut = torch.futures.Future()
    fut.set_result(bucket.buffer())
    return fut


def _sum(state, bucket):
    return dist.all_reduce(bucket.buffer(), async_op=True).get_future().then(
        lambda f: f.value()[0])


@HOOKS.register_module(force=True)
class RankRecordHook(Hook):
    """Per iteration: the rank-local losses and scene ids; after training: the parameters."""

    def __init__(self, fault=None):
        if fault not in (None, 'local', 'sum'):
            raise ValueError(f"RankRecordHook: fault must be None, 'local' or 'sum', got {fault!r}")
        self.fault = fault

    def before_train(self, runner):
        self.losses, self.scenes = [], []
        self.init = self._params(runner)
        if self.fault:
            runner.model.register_comm_hook(None, _local if self.fault == 'local' else _sum)

    @staticmethod
    def _params(runner):
        model = runner.model.module if is_model_wrapper(runner.model) else runner.model
        return {k: v.detach().clone() for k, v in model.named_parameters()}

    def after_train_iter(self, runner, batch_idx, data_batch=None, outputs=None):
        self.losses.append({k: float(v.detach()) for k, v in outputs.items() if k.startswith('loss')})
        self.scenes.append([s.metainfo['scene_id'] for s in data_batch['data_samples']])

    def after_train(self, runner):
        torch.save(dict(losses=self.losses, scenes=self.scenes, wrapped=type(runner.model).__name__,
                        init=self.init, params=self._params(runner)),
                   osp.join(runner.work_dir, f'rank{get_rank()}.pt'))
