"""Evaluate a checkpoint with mmengine's Runner (the same flags as mmdet3d's tools/test.py).

    python tools/test.py CONFIG CKPT [--work-dir DIR] [--cfg-options k=v ...] [--launcher ...]
"""
import argparse
import os
import os.path as osp

from mmengine.config import Config, DictAction
from mmengine.runner import Runner

import mvsdet  # noqa: F401


def parse_args(argv=None):
    p = argparse.ArgumentParser(description='Test a 3D detector')
    p.add_argument('config')
    p.add_argument('checkpoint')
    p.add_argument('--work-dir')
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
    cfg.load_from = a.checkpoint
    runner = Runner.from_cfg(cfg)
    return runner.test()


if __name__ == '__main__':
    main()
