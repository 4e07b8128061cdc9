"""Evaluate a checkpoint with mmengine's Runner (the same flags as mmdet3d's tools/test.py).

    python tools/test.py CONFIG CKPT [--work-dir DIR] [--allow-partial] [--cfg-options k=v ...]
                         [--launcher ...]

A checkpoint that does not fit the config's model (missing, unexpected or reshaped weights; the
training-only render head aside) is refused unless ``--allow-partial`` is given.
"""
import argparse
import os
import os.path as osp

from mmengine.config import Config, DictAction
from mmengine.runner import Runner

import mvsdet  # noqa: F401
from mvsdet.engine.checkpoints import check_checkpoint_fits, read_checkpoint


def parse_args(argv=None):
    p = argparse.ArgumentParser(description='Test a 3D detector')
    p.add_argument('config')
    p.add_argument('checkpoint')
    p.add_argument('--work-dir')
    p.add_argument('--allow-partial', action='store_true',
                   help='load a checkpoint that fits the model only in part (mmengine\'s '
                        'strict=False: the rest stays randomly initialised)')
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
    cfg.work_dir = a.work_dir or cfg.get('work_dir') or osp.join(
        './work_dirs', osp.splitext(osp.basename(a.config))[0])
    ckpt = read_checkpoint(a.checkpoint, 'checkpoint')
    cfg.load_from = a.checkpoint
    runner = Runner.from_cfg(cfg)
    if not a.allow_partial:
        check_checkpoint_fits(runner.model, ckpt, a.checkpoint, 'checkpoint', '--allow-partial')
    del ckpt
    return runner.test()


if __name__ == '__main__':
    from mvsdet.engine.cli import run_main
    run_main(main, 'test.py')
