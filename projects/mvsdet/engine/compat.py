"""Fixes for known incompatibilities of the pinned stack, applied once when ``mvsdet`` is imported.

Each fix is made where the fault lives, so every caller (Runner, tools, user code) benefits:

* mmengine 0.10.7 loads checkpoints with ``torch.load`` and torch >= 2.6 defaults to
  ``weights_only=True``, which rejects the numpy arrays and mmengine objects that mmengine itself
  saves (meta, message hub). We re-register mmengine's local-file checkpoint scheme with a loader
  that passes ``weights_only=False`` (a checkpoint written by this stack is trusted like the
  configs that name it).
* mmdet 3.3.0's ``FocalLoss`` falls back on CPU to a one-hot path that crashes on the background
  label -1 (the CUDA kernel treats any label outside ``[0, C)`` as background). We map negative
  labels to the background index ``C`` on that path only, which is exactly the CUDA semantics.
* mmengine 0.10.7's PyTorch launcher calls ``torch.cuda.set_device`` unconditionally and its Runner
  wraps the model in DDP with ``device_ids=[LOCAL_RANK]``: both fail on a machine without CUDA.
  Without CUDA we initialise the process group with gloo (nccl needs GPUs) and
  :func:`distributed_cfg_for_device` gives the Runner a DDP wrapper without device ids.
* mmdet3d's IndoorMetric fails on numpy >= 2.4; we refuse to run there with a clear message
  (requirements pin numpy < 2 because nuscenes-devkit needs it anyway).
"""
import functools
import os.path as osp

import numpy as np
import torch

_APPLIED = False


def _check_numpy():
    major, minor = (int(x) for x in np.__version__.split('.')[:2])
    if (major, minor) >= (2, 4):
        raise ImportError(
            f'mvsdet: numpy {np.__version__} is installed, but mmdet3d 1.4.0 IndoorMetric fails on '
            'numpy >= 2.4 (and nuscenes-devkit needs numpy < 2). Install numpy>=1.24,<2 '
            '(`make setup` does).')


def _patch_checkpoint_loading():
    from mmengine.runner.checkpoint import CheckpointLoader

    def load_from_local_trusted(filename, map_location):
        filename = osp.expanduser(filename)
        if not osp.isfile(filename):
            raise FileNotFoundError(f'checkpoint file {filename} does not exist')
        return torch.load(filename, map_location=map_location, weights_only=False)

    # '' is mmengine's catch-all scheme for local paths.
    CheckpointLoader.register_scheme(prefixes='', force=True)(load_from_local_trusted)


def _patch_cpu_focal_loss():
    from mmdet.models.losses.focal_loss import FocalLoss

    original = FocalLoss.forward
    if getattr(original, '_mvsdet_patched', False):
        return

    @functools.wraps(original)
    def forward(self, pred, target, *args, **kwargs):
        on_cpu_path = not (torch.cuda.is_available() and pred.is_cuda)
        if (on_cpu_path and self.use_sigmoid and pred.dim() == 2 and target.dim() == 1
                and not target.is_floating_point()):
            target = torch.where(target < 0, torch.full_like(target, pred.size(1)), target)
        return original(self, pred, target, *args, **kwargs)

    forward._mvsdet_patched = True
    FocalLoss.forward = forward


def _patch_cpu_distributed_init():
    from mmengine.dist import utils as dist_utils

    original = dist_utils._init_dist_pytorch
    if getattr(original, '_mvsdet_patched', False):
        return

    @functools.wraps(original)
    def init_dist_pytorch(backend, init_backend='torch', **kwargs):
        if torch.cuda.is_available():
            return original(backend, init_backend=init_backend, **kwargs)
        import torch.distributed as torch_dist
        if backend == 'nccl':
            backend = 'gloo'  # nccl has no CPU transport
        torch_dist.init_process_group(backend=backend, **kwargs)

    init_dist_pytorch._mvsdet_patched = True
    dist_utils._init_dist_pytorch = init_dist_pytorch


def distributed_cfg_for_device(cfg) -> None:
    """On a machine without CUDA, make a launched (distributed) config run on CPU processes:
    gloo backend, and a DDP wrapper without device ids (keeps a user's model_wrapper_cfg)."""
    if torch.cuda.is_available() or cfg.get('launcher', 'none') == 'none':
        return
    cfg.setdefault('env_cfg', {}).setdefault('dist_cfg', {})['backend'] = 'gloo'
    wrapper = cfg.get('model_wrapper_cfg') or dict(
        type='MMDistributedDataParallel', broadcast_buffers=False,
        find_unused_parameters=cfg.get('find_unused_parameters', False))
    wrapper['device_ids'] = None
    cfg.model_wrapper_cfg = wrapper


def apply():
    """Apply every fix once (idempotent)."""
    global _APPLIED
    if _APPLIED:
        return
    _check_numpy()
    _patch_checkpoint_loading()
    _patch_cpu_focal_loss()
    _patch_cpu_distributed_init()
    _APPLIED = True
