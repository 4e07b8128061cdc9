"""Test helper (imported by the distributed test's config through ``custom_imports``): every rank
writes what it saw and where it ended to ``<work_dir>/rank<r>.pt``."""
import os.path as osp

import torch
from mmengine.dist import get_rank
from mmengine.hooks import Hook
from mmengine.model import is_model_wrapper
from mmengine.registry import HOOKS


@HOOKS.register_module(force=True)
class RankRecordHook(Hook):
    """Per iteration: the rank-local losses and scene ids; after training: the parameters."""

    def before_train(self, runner):
        self.losses, self.scenes = [], []
        self.init = self._params(runner)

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
