"""What bfloat16 does to a trained model's training signal: one training batch, the losses and
the gradient of every parameter group against float32's, for

  fp32_input_rounded  float32, the input images multiplied by (1 + u), u uniform in +-2^-9
                      (bf16's relative rounding): how far a perturbation of that size moves the
                      losses and gradients at all, the reference the bf16 rows are read against;
  bf16                ``model.autocast='bfloat16'``: the convolution stacks in bf16, their
                      normalisation layers and everything between them in float32;
  bf16_norms_bf16     the same with the normalisation layers in bf16 too (plain autocast over
                      the stacks).

    python tools/analysis_tools/bf16_parity.py CONFIG CHECKPOINT [--data-root DIR]
        [--ann-file synthrooms_infos_val.pkl] [--scenes 2] [--out FILE.jsonl]

Each scene is one batch through the config's train pipeline (seeded). Prints a table and
appends one JSON line per scene and variant to ``--out`` (with the command, the revision and the
checkpoint's sha256). On a CPU without native bf16 kernels the bf16 rows are emulated and slow
(about a minute per batch for the tiny configs).
"""
import argparse
import copy
import json
import os.path as osp
import shlex
import sys

ROOT = osp.dirname(osp.dirname(osp.dirname(osp.abspath(__file__))))
VARIANTS = ('fp32_input_rounded', 'bf16', 'bf16_norms_bf16')


def compare(got, want, got_g, want_g):
    """Loss dicts and gradient dicts -> (relative loss differences, per-group gradient cosine
    and relative L2 norm of the difference)."""
    from mvsdet.models.precision import compare_gradients
    rel = {k: (float(got[k]) - float(v)) / max(abs(float(v)), 1e-12)
           for k, v in want.items() if k.startswith('loss')}
    return rel, compare_gradients(got_g, want_g)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument('config')
    p.add_argument('checkpoint')
    p.add_argument('--data-root', default=osp.join(ROOT, 'data/synthrooms_v2'))
    p.add_argument('--ann-file', default='synthrooms_infos_val.pkl')
    p.add_argument('--scenes', type=int, default=2)
    p.add_argument('--out', help='append one JSON line per scene and variant')
    a = p.parse_args(argv)
    for path, what in ((a.config, 'config'), (a.checkpoint, 'checkpoint'),
                       (osp.join(a.data_root, a.ann_file), 'info file')):
        if not osp.exists(path):
            raise SystemExit(f'[bf16_parity] {path}: no such {what}')
    import mvsdet  # noqa: F401
    import torch
    from mmdet3d.registry import DATASETS, MODELS
    from mmengine.config import Config
    from mmengine.dataset import pseudo_collate
    from mmengine.registry import init_default_scope
    from mmengine.runner import load_checkpoint

    from mvsdet.engine.provenance import file_sha256, git_revision
    from mvsdet.io import atomic_write_bytes
    from mvsdet.models.precision import NORMS
    init_default_scope('mmdet3d')
    cfg = Config.fromfile(a.config)
    if 'pretrained' in cfg.model.backbone:  # the checkpoint holds every weight
        cfg.model.backbone.pretrained = False

    def build(autocast):
        c = copy.deepcopy(cfg.model)
        c.autocast = autocast
        # the same initial weights for what the checkpoint does not hold (a release leaves out
        # the training-only render head)
        torch.manual_seed(0)
        m = MODELS.build(c)
        load_checkpoint(m, a.checkpoint, map_location='cpu', logger='silent')
        return m.train()

    d = copy.deepcopy(cfg.train_dataloader.dataset)
    d.update(data_root=a.data_root, ann_file=a.ann_file)
    ds = DATASETS.build(d)

    def run(m, batch):
        m.zero_grad(set_to_none=True)
        torch.manual_seed(1)
        losses = m(batch['inputs'], batch['data_samples'], mode='loss')
        sum(v for k, v in losses.items() if k.startswith('loss')).backward()
        return ({k: v.detach() for k, v in losses.items()},
                {n: q.grad.detach().float().clone() for n, q in m.named_parameters()
                 if q.grad is not None})
    ref, bf, plain = build(None), build('bfloat16'), build('bfloat16')
    for mod in plain.modules():  # undo norms_in_float32: plain autocast over the stacks
        if isinstance(mod, NORMS):
            mod._forward_pre_hooks.clear()
    meta = dict(config=a.config, checkpoint=a.checkpoint,
                checkpoint_sha256=file_sha256(a.checkpoint),
                ann_file=a.ann_file, revision=git_revision(),
                command='python tools/analysis_tools/bf16_parity.py ' + ' '.join(
                    shlex.quote(x) for x in (sys.argv[1:] if argv is None else argv)),
                threads=torch.get_num_threads())
    lines = []
    for i in range(min(a.scenes, len(ds))):
        torch.manual_seed(i)  # the pipeline's view sampling
        batch = ref.data_preprocessor(pseudo_collate([ds[i]]), True)
        want, want_g = run(ref, batch)
        g = torch.Generator().manual_seed(i)
        imgs = batch['inputs']['imgs']
        rounded = dict(batch, inputs=dict(
            batch['inputs'], imgs=imgs * (1 + 2 ** -9 * (2 * torch.rand(imgs.shape, generator=g)
                                                         - 1))))
        for name, model, b in (('fp32_input_rounded', ref, rounded), ('bf16', bf, batch),
                               ('bf16_norms_bf16', plain, batch)):
            got, got_g = run(model, b)
            rel, groups = compare(got, want, got_g, want_g)
            line = dict(meta, scene=i, variant=name, loss_rel=rel, grads=groups,
                        losses_fp32={k: float(v) for k, v in want.items()})
            lines.append(line)
            print(f'[bf16_parity] scene {i} {name:<20} max |loss rel| '
                  f'{max(abs(v) for v in rel.values()):.4f}; gradient cosine '
                  + ', '.join(f'{k} {v["cosine"]:.3f}' for k, v in groups.items()), flush=True)
    if a.out:
        old = open(a.out).read() if osp.exists(a.out) else ''
        atomic_write_bytes(a.out, (old + ''.join(json.dumps(x) + '\n' for x in lines)).encode())
        print(f'[bf16_parity] appended {len(lines)} lines to {a.out}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
