"""Train a detector with mmengine's Runner (the same flags as mmdet3d's tools/train.py).

    python tools/train.py CONFIG [--work-dir DIR] [--resume [CKPT]] [--amp]
                          [--allow-scratch-backbone] [--cfg-options k=v ...]
                          [--launcher none|pytorch|slurm|mpi]

Several processes: ``tools/dist_train.sh CONFIG NGPUS [args]`` (torchrun + mmengine's DDP).
"""
import argparse
import os
import os.path as osp

from mmengine.config import Config, DictAction
from mmengine.runner import Runner

import mvsdet  # noqa: F401  (registers the plugin and applies the stack fixes)
from mvsdet.engine import compat
from mvsdet.engine.checkpoints import check_checkpoint_fits, read_checkpoint


def parse_args(argv=None):
    p = argparse.ArgumentParser(description='Train a 3D detector')
    p.add_argument('config')
    p.add_argument('--work-dir', help='where logs and checkpoints go')
    p.add_argument('--amp', action='store_true', help='automatic mixed precision (GPU)')
    p.add_argument('--auto-scale-lr', action='store_true')
    p.add_argument('--resume', nargs='?', type=str, const='auto',
                   help='resume from CKPT, or from the latest checkpoint of the work dir')
    p.add_argument('--allow-scratch-backbone', action='store_true',
                   help='train the backbone from scratch when its pretrained weights cannot be '
                        'loaded (otherwise training stops with an error)')
    p.add_argument('--cfg-options', nargs='+', action=DictAction)
    p.add_argument('--launcher', choices=['none', 'pytorch', 'slurm', 'mpi'], default='none')
    p.add_argument('--local_rank', '--local-rank', type=int, default=0)
    a = p.parse_args(argv)
    os.environ.setdefault('LOCAL_RANK', str(a.local_rank))
    return a


def main(argv=None):
    a = parse_args(argv)
    cfg = Config.fromfile(a.config)
    cfg.launcher = a.launcher
    if a.cfg_options:
        cfg.merge_from_dict(a.cfg_options)
    if a.work_dir:
        cfg.work_dir = a.work_dir
    elif cfg.get('work_dir') is None:
        cfg.work_dir = osp.join('./work_dirs', osp.splitext(osp.basename(a.config))[0])
    if a.allow_scratch_backbone:
        cfg.model.allow_scratch_backbone = True
    if a.amp:
        cfg.optim_wrapper.type = 'AmpOptimWrapper'
        cfg.optim_wrapper.setdefault('loss_scale', 'dynamic')
    if a.auto_scale_lr:
        cfg.setdefault('auto_scale_lr', {})['enable'] = True
    if a.resume == 'auto':
        cfg.resume, cfg.load_from = True, None
    elif a.resume is not None:
        cfg.resume, cfg.load_from = True, a.resume
    # torchrun on a machine without CUDA: CPU processes over gloo (tests, debugging)
    compat.distributed_cfg_for_device(cfg)
    resume_from = a.resume
    if a.resume == 'auto':
        from mmengine.runner import find_latest_checkpoint
        resume_from = find_latest_checkpoint(cfg.work_dir) if osp.isdir(cfg.work_dir) else None
    ckpt = read_checkpoint(resume_from, '--resume') if resume_from else None
    runner = Runner.from_cfg(cfg)
    if ckpt is not None:
        # resuming into another model would continue from partly random weights
        check_checkpoint_fits(runner.model, ckpt, resume_from, '--resume')
        del ckpt
    runner.train()


if __name__ == '__main__':
    from mvsdet.engine.cli import run_main
    run_main(main, 'train.py')
