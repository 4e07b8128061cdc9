"""Mixed precision. Under an enclosing torch.autocast (an AMP optimizer wrapper's) the camera math
stays float32 and the whole tiny model trains with finite values close to the float32 run; CPU
autocast (bf16) stands in for the GPU's fp16/bf16 here: the same autocast rules route the same
ops. With ``MVSDet(autocast='bfloat16')`` only the convolution stacks run in bf16, and losses
and gradients on trained weights agree with float32's."""

import pytest
import torch
from mvsdet import geometry
from mvsdet.models.precision import compare_gradients
from tests.conftest import ROOT
from tests.models.test_mvsdet import _batch, _loss_and_grads

# A coarser voxel grid (20 x 20 x 8 of twice the size: the same room) for the tests of what runs
# in which dtype: on a CPU without native bf16 kernels the emulated 3D convolutions of the full
# grid take most of a minute, and which dtype each stage runs in does not depend on the grid
COARSE = {'model.n_voxels': [20, 20, 8], 'model.voxel_size': [0.32, 0.32, 0.4]}

# bf16 against float32 on trained weights (test_bf16_losses_and_gradients_agree_on_the_release)
LOSS_RTOL = 0.06
BACKBONE_COS = 0.8
GRAD_COS = 0.8


def test_projection_is_float32_under_autocast():
    torch.manual_seed(0)
    K = torch.tensor([[140., 0, 79.5], [0, 140., 59.5], [0, 0, 1]]).expand(3, 3, 3)
    c2w = geometry.look_at(torch.randn(3, 3), torch.zeros(3, 3))
    pts = torch.randn(500, 3) * 2
    ref = geometry.project_points(pts, geometry.projection_matrices(K, c2w))
    with torch.autocast('cpu', dtype=torch.bfloat16):
        got = geometry.project_points(pts, geometry.projection_matrices(K, c2w))
        plain = (K @ c2w[:, :3, :3]).dtype  # what autocast does to unprotected math
    assert plain == torch.bfloat16
    for a, b in zip(got, ref):
        assert a.dtype == torch.float32
        torch.testing.assert_close(a, b, rtol=0, atol=0)


def test_tiny_model_trains_under_autocast(tiny_split, tiny_model):
    root, _ = tiny_split
    model = tiny_model(options=COARSE)
    batch = _batch(root, model, test_mode=False)
    x, s = batch['inputs'], batch['data_samples']

    def run(amp):
        model.zero_grad(set_to_none=True)
        torch.manual_seed(1)
        with torch.autocast('cpu', dtype=torch.bfloat16, enabled=amp):
            losses = model(x, s, mode='loss')
        total = sum(v for k, v in losses.items() if k.startswith('loss'))
        total.backward()
        grads = {n: p.grad.clone() for n, p in model.named_parameters() if p.grad is not None}
        return losses, total.item(), grads
    ref, ref_total, ref_grads = run(False)
    got, total, grads = run(True)
    assert got.keys() == ref.keys()
    assert all(torch.isfinite(v).all() for v in got.values())
    assert all(torch.isfinite(g).all() for g in grads.values())
    assert grads.keys() == ref_grads.keys()
    assert total == pytest.approx(ref_total, rel=0.05)
    # the render loss runs through the float32 rasterizer: it stays close
    assert got['loss_render'].item() == pytest.approx(ref['loss_render'].item(), rel=0.05)


# -- MVSDet(autocast=...): only the convolution stacks run in reduced precision ------------------

def test_conv_autocast_none_keeps_an_enclosing_autocast():
    from mvsdet.models.precision import autocast_dtype, conv_autocast, to_float
    conv = torch.nn.Conv2d(3, 4, 3)
    x = torch.randn(1, 3, 8, 8)
    with torch.autocast('cpu', dtype=torch.bfloat16):
        with conv_autocast(None, x.device):  # an AMP wrapper's autocast still applies
            assert conv(x).dtype == torch.bfloat16
    with conv_autocast(torch.bfloat16, 'cpu'):
        y = conv(x)
    assert y.dtype == torch.bfloat16 and conv(x).dtype == torch.float32
    a, (b, c) = to_float((y, [y.half(), torch.arange(3)]))
    assert a.dtype == b.dtype == torch.float32 and c.dtype == torch.int64
    assert autocast_dtype(None, 'X') is None and autocast_dtype('bfloat16', 'X') == torch.bfloat16
    with pytest.raises(ValueError, match="X: autocast must be None or one of"):
        autocast_dtype('bf16', 'X')


def test_autocast_runs_the_conv_stacks_in_bf16_and_the_rest_in_float32(tiny_split, tiny_model):
    """Hooks record the dtype of what each stage gets and gives: the convolutions of the
    backbone, MVSNeck's regulariser, the 3D neck and the head give bf16; their normalisation
    layers, the depth, the lifting's inputs and outputs, the head's outputs and every loss are
    float32."""
    root, _ = tiny_split
    model = tiny_model(options={**COARSE, 'model.autocast': 'bfloat16'})
    assert model.depth_neck.autocast == model.bbox_head.autocast == torch.bfloat16
    batch = _batch(root, model, test_mode=False)
    seen = {}

    def hook(name):
        def fn(m, args, out):
            first = lambda t: t if torch.is_tensor(t) else first(t[0])  # noqa: E731
            seen[name] = (first(args).dtype if args else None, first(out).dtype)
        return fn
    conv3d = next(m for m in model.neck_3d.modules() if isinstance(m, torch.nn.Conv3d))
    bn3d = next(m for m in model.neck_3d.modules() if isinstance(m, torch.nn.BatchNorm3d))
    for name, m in [('backbone_conv', model.backbone.conv1.conv),
                    ('backbone_bn', model.backbone.conv1.bn),
                    ('regulariser_conv', model.depth_neck.regularizer.head),
                    ('regulariser_gn', model.depth_neck.regularizer.enc0[1]),
                    ('neck_3d_conv', conv3d), ('neck_3d_bn', bn3d),
                    ('backprojector', model.backprojector), ('head_cls', model.bbox_head.conv_cls)]:
        m.register_forward_hook(hook(name))
    depth, head = {}, []
    model.depth_neck.register_forward_hook(lambda m, a, out: depth.update(out))
    model.bbox_head.register_forward_hook(lambda m, a, out: head.append(out))
    losses = model(**batch, mode='loss')
    # each convolution casts its (float32, normalised) input down and gives bf16
    for conv in ('backbone_conv', 'regulariser_conv', 'neck_3d_conv', 'head_cls'):
        assert seen[conv] == (torch.float32, torch.bfloat16), conv
    # the normalisation layers get their inputs cast up and normalise in float32
    for norm in ('backbone_bn', 'regulariser_gn', 'neck_3d_bn'):
        assert seen[norm] == (torch.float32, torch.float32), norm
    assert seen['backprojector'] == (torch.float32, torch.float32)
    assert all(v.dtype == torch.float32 for v in depth.values())
    assert all(v.dtype == torch.float32 for v in losses.values())
    assert len(head) == 1 and all(t.dtype == torch.float32 for lvl in head[0] for t in lvl)


def test_bf16_losses_and_gradients_agree_on_the_release(tiny_split, tiny_model):
    """The released MVSDet-tiny (trained weights: the gradients of a training run, not of a
    random net), one training batch, float32 against ``autocast='bfloat16'``: every loss within
    LOSS_RTOL, and the gradient of each parameter group at a cosine of at least GRAD_COS with
    float32's (BACKBONE_COS for the backbone, whose gradient passes back through every bf16
    layer). Measured with oneDNN's emulated bf16 (an AVX2 CPU) on draws of this batch: every
    loss within 3.6 % (the classification loss moves most: a focal loss of few positives); at
    2 threads the backbone 0.915-0.942 and the other groups 0.966 or more; at 1 thread (the
    suite under pytest-xdist) the backbone 0.875 and the other groups 0.866-0.999, so the
    kernels' rounding moves with the threads. The bounds leave room for that and for another
    CPU's native bf16 rounding, and still fail a bf16 path whose gradients have lost their
    direction. On val scenes the three releases stay within 1 %
    (tools/analysis_tools/bf16_parity.py, docs/results.md)."""
    import os.path as osp
    from mmengine.runner import load_checkpoint
    root, _ = tiny_split
    models = []
    for amp in (None, 'bfloat16'):
        # seeded alike: the release holds no render head, which keeps the build's weights
        m = tiny_model(options={'model.autocast': amp}, init=False)
        load_checkpoint(m, osp.join(ROOT, 'checkpoints', 'mvsdet_tiny_synthrooms.pth'),
                        map_location='cpu', logger='silent')
        models.append(m)
    batch = _batch(root, models[0], test_mode=False)
    (want, want_g), (got, got_g) = (_loss_and_grads(m, batch) for m in models)
    rel = {k: got[k].item() / v.item() - 1 for k, v in want.items() if k.startswith('loss')}
    cos = {g: c['cosine'] for g, c in compare_gradients(got_g, want_g).items()}
    assert max(abs(r) for r in rel.values()) <= LOSS_RTOL, (rel, cos)
    assert cos['backbone'] >= BACKBONE_COS, (rel, cos)
    assert min(v for k, v in cos.items() if k != 'backbone') >= GRAD_COS, (rel, cos)


def test_compare_gradients_per_group_against_numpy():
    """Groups are name prefixes up to the dot ('neck' is not 'neck_3d'); each group's figures
    against numpy on its gradients concatenated by hand; a group with no parameters is left
    out, and a gradient on one side only is an error."""
    import numpy as np
    g = torch.Generator().manual_seed(4)
    want = {'neck.w': torch.randn(3, 4, generator=g), 'neck.b': torch.randn(4, generator=g),
            'neck_3d.w': torch.randn(5, generator=g)}
    got = {'neck.w': want['neck.w'] * 2, 'neck.b': -want['neck.b'],
           'neck_3d.w': want['neck_3d.w'] + 0.1}
    out = compare_gradients(got, want, ('neck', 'neck_3d', 'render_head'))
    assert set(out) == {'neck', 'neck_3d'}
    for grp, names in (('neck', ['neck.w', 'neck.b']), ('neck_3d', ['neck_3d.w'])):
        a = np.concatenate([got[k].numpy().ravel() for k in names]).astype(np.float64)
        b = np.concatenate([want[k].numpy().ravel() for k in names]).astype(np.float64)
        cos = a @ b / np.linalg.norm(a) / np.linalg.norm(b)
        assert out[grp]['cosine'] == pytest.approx(cos, abs=1e-6)
        assert out[grp]['rel_l2'] == pytest.approx(np.linalg.norm(a - b) / np.linalg.norm(b),
                                                   rel=1e-6)
    assert out['neck_3d']['cosine'] < 1 and out['neck']['cosine'] < 0.99
    with pytest.raises(KeyError, match="gradients of 'neck' only on one side"):
        compare_gradients({'neck.w': got['neck.w']}, want, ('neck',))
