"""The detector end to end: every config builds, the tiny config trains 2 iterations and is
scored by IndoorMetric + DepthMetric through mmengine's Runner, weights and bad inputs."""
import copy
import glob
import os.path as osp

import pytest
import torch
from mmdet3d.registry import DATASETS, MODELS
from mmengine.config import Config
from mmengine.dataset import pseudo_collate
from mmengine.runner import Runner
from tests.conftest import TINY_CONFIGS

ROOT = osp.dirname(osp.dirname(osp.dirname(osp.abspath(__file__))))
TINY = osp.join(ROOT, 'configs/mvsdet/mvsdet_tiny_synthrooms.py')
CONFIGS = sorted(glob.glob(osp.join(ROOT, 'configs/[!_]*/*.py')))


@pytest.mark.parametrize('path', CONFIGS, ids=[osp.basename(p) for p in CONFIGS])
def test_every_config_loads_and_builds(path):
    cfg = Config.fromfile(path)
    model = MODELS.build(cfg.model)
    assert sum(p.numel() for p in model.parameters()) > 0
    assert cfg.custom_imports['imports'] == ['mvsdet']


def test_paper_settings_in_r50_configs():
    cfg = Config.fromfile(osp.join(ROOT, 'configs/mvsdet/mvsdet_r50_scannet.py'))
    m = cfg.model
    assert m.n_voxels == [40, 40, 16] and m.voxel_size == [0.16, 0.16, 0.2]
    assert m.depth_neck.num_planes == 12 and tuple(m.depth_neck.depth_range) == (0.2, 5.0)
    assert m.backprojector.topk == 3 and m.backprojector.delta == 0.2
    assert cfg.optim_wrapper.optimizer.lr == 2e-4 and cfg.optim_wrapper.clip_grad.max_norm == 35
    assert cfg.train_cfg.max_epochs == 12 and cfg.param_scheduler[0].milestones == [8, 11]
    assert cfg.train_pipeline[0].num_views == 40 and cfg.train_pipeline[0].num_target_views == 2
    assert cfg.test_pipeline[0].num_views == 100
    assert cfg.default_hooks.checkpoint.save_best == 'mAP_0.25'
    ark = Config.fromfile(osp.join(ROOT, 'configs/mvsdet/mvsdet_r50_arkitscenes.py'))
    assert ark.model.bbox_head.with_yaw and ark.model.bbox_head.num_classes == 17


# the paper's (or, where it is silent, the official code's) value of every switch in which this
# implementation's recipe deviates: (module attribute, config key) -> value
PAPER_SWITCHES = {
    ('depth_neck', 'matching_prior'): False,
    ('depth_neck', 'prior_source'): 'features',
    ('depth_neck', 'cost_samples'): 'all',
    ('render_head', 'photometric'): 'l2',
    ('render_head', 'loss_scales'): (1,),
    ('render_head', 'opacity'): 'max_prob',
    ('render_head', 'scale_range'): (0.1, 3.0),
    ('render_head', 'init_scale'): 1.55,
    ('render_head', 'normalize_alpha'): False,
    ('render_head', 'smoothness_weight'): 0.0,
    (None, 'warp_loss'): None,
}


def _flat(d, prefix=''):
    out = {}
    for k, v in d.items():
        if isinstance(v, dict):
            out.update(_flat(v, f'{prefix}{k}.'))
        else:
            out[prefix + k] = tuple(v) if isinstance(v, list) else v
    return out


@pytest.mark.parametrize('preset,default', [
    ('mvsdet_tiny_synthrooms_paper.py', 'mvsdet_tiny_synthrooms.py'),
    ('mvsdet_r50_scannet_paper.py', 'mvsdet_r50_scannet.py')])
def test_paper_presets_set_every_switch_to_the_papers_value(preset, default):
    """The built modules carry the paper's value of every switch; the preset's config differs
    from its default config in those switches only; and docs/method.md's deviations table names
    every switch that the default sets otherwise."""
    paper = Config.fromfile(osp.join(ROOT, 'configs/mvsdet', preset))
    base = Config.fromfile(osp.join(ROOT, 'configs/mvsdet', default))
    model = MODELS.build(paper.model)
    ours = MODELS.build(base.model)
    table = open(osp.join(ROOT, 'docs/method.md')).read()
    differ = []
    for (module, key), value in PAPER_SWITCHES.items():
        got = getattr(getattr(model, module) if module else model, key)
        mine = getattr(getattr(ours, module) if module else ours, key)
        if key == 'warp_loss':
            assert got is None
            continue
        got = tuple(got) if isinstance(got, (list, tuple)) else got
        mine = tuple(mine) if isinstance(mine, (list, tuple)) else mine
        assert got == value, (key, got)
        if mine != value:
            differ.append(key)
            assert f'`{key}' in table, f'docs/method.md does not name the switch {key}'
    assert {'matching_prior', 'cost_samples', 'photometric', 'opacity'} <= set(differ)
    a, b = _flat(paper.model.to_dict()), _flat(base.model.to_dict())
    switch_keys = {(f'{m}.' if m else '') + k for m, k in PAPER_SWITCHES}
    changed = {k for k in set(a) | set(b) if a.get(k) != b.get(k)}
    # a switch set to None replaces the whole module config (the warp loss)
    changed = {k for k in changed if not any(k.startswith(s + '.') for s in switch_keys)}
    assert changed <= switch_keys, changed - switch_keys


def test_missing_pretrained_weights_stop_unless_allowed(tmp_path):
    cfg = Config.fromfile(osp.join(ROOT, 'configs/mvsdet/mvsdet_r50_scannet.py'))
    cfg.model.backbone.init_cfg.checkpoint = str(tmp_path / 'resnet50_not_here.pth')
    with pytest.raises(RuntimeError, match='allow_scratch_backbone'):
        MODELS.build(cfg.model).init_weights()
    cfg.model.allow_scratch_backbone = True
    MODELS.build(cfg.model).init_weights()  # continues, from scratch, with a warning


def test_mobilenet_imagenet_weights_load_key_by_key():
    from mvsdet.models.backbones.mobilenet_v2_imagenet import (MobileNetV2ImageNet,
                                                              torchvision_checkpoint_path)
    tv = torch.load(torchvision_checkpoint_path(), weights_only=True)
    m = MobileNetV2ImageNet(out_indices=(1, 2, 4, 7))
    m.init_weights()
    ours = m.state_dict()
    tv_keys = [k for k in tv if not k.startswith('classifier.')]
    assert len(tv_keys) == len(ours) == 312
    for tk, ok in zip(tv_keys, ours):
        assert torch.equal(ours[ok], tv[tk]), (tk, ok)


def _tiny_cfg(root, tmp_path):
    cfg = Config.fromfile(TINY)
    for loader in ('train_dataloader', 'val_dataloader', 'test_dataloader'):
        cfg[loader].dataset.data_root = root
        cfg[loader].dataset.ann_file = 'synthrooms_infos_tiny.pkl'
    cfg.train_cfg = dict(type='IterBasedTrainLoop', max_iters=2, val_interval=2)
    cfg.param_scheduler = []
    cfg.default_hooks.checkpoint = dict(type='CheckpointHook', interval=2, by_epoch=False)
    cfg.default_hooks.logger = dict(type='LoggerHook', interval=1)
    cfg.log_processor = dict(by_epoch=False)
    cfg.work_dir = str(tmp_path)
    return cfg


def test_tiny_trains_two_iterations_and_is_scored(tiny_split, tmp_path):
    root, _ = tiny_split
    runner = Runner.from_cfg(_tiny_cfg(root, tmp_path))
    before = {k: v.clone() for k, v in runner.model.state_dict().items()}
    runner.train()
    after = runner.model.state_dict()
    assert any(not torch.equal(before[k], after[k]) for k in before if 'bbox_head' in k)
    metrics = runner.val()
    for key in ('mAP_0.25', 'mAP_0.50', 'depth_rmse', 'depth_absrel'):
        assert key in metrics and metrics[key] == metrics[key]  # present and not NaN
    assert 0 <= metrics['mAP_0.25'] <= 1 and metrics['depth_rmse'] > 0
    assert osp.exists(tmp_path / 'iter_2.pth')


def _batch(root, model, test_mode=True, config='mvsdet'):
    """Scene 0 of the tiny split through ``config``'s (a ``TINY_CONFIGS`` name) pipeline and
    ``model``'s data preprocessor."""
    cfg = Config.fromfile(osp.join(ROOT, TINY_CONFIGS[config]))
    d = copy.deepcopy((cfg.val_dataloader if test_mode else cfg.train_dataloader).dataset)
    d.update(data_root=root, ann_file='synthrooms_infos_tiny.pkl')
    ds = DATASETS.build(d)
    return model.data_preprocessor(pseudo_collate([ds[0]]), not test_mode)


def test_bad_cameras_and_empty_volumes(tiny_split, tiny_model):
    root, _ = tiny_split
    model = tiny_model()
    batch = _batch(root, model, test_mode=False)
    x, s = batch['inputs'], batch['data_samples']
    bad = dict(x, cam2img=x['cam2img'][:, :5])
    with pytest.raises(ValueError, match='12 images but cam2img'):
        model(bad, s, mode='loss')
    nan = dict(x, cam2world=x['cam2world'].clone())
    nan['cam2world'][0, 3, 0, 0] = float('nan')
    with pytest.raises(ValueError, match='non-finite'):
        model(nan, s, mode='loss')
    sing = dict(x, cam2img=x['cam2img'] * 0)
    with pytest.raises(ValueError, match='singular'):
        model(sing, s, mode='loss')
    # a volume no view sees (origin far away): every loss stays finite, nothing is predicted
    far = [copy.deepcopy(t) for t in s]
    for t in far:
        t.set_metainfo(dict(origin=t.metainfo['origin'] + 100))
    losses = model(x, far, mode='loss')
    assert all(torch.isfinite(v) for v in losses.values())
    model.eval()
    with torch.no_grad():
        out = model(x, far, mode='predict')
    assert len(out[0].pred_instances_3d.scores_3d) == 0


def test_render_head_none_is_the_same_detector(tiny_split, tiny_model):
    """render_head=None: the same detection parameters and the same predictions."""
    root, _ = tiny_split
    with_r = tiny_model(init=False)
    without = tiny_model(options={'model.render_head': None}, init=False)
    a, b = with_r.state_dict(), without.state_dict()
    assert [k for k in a if not k.startswith('render_head.')] == list(b)
    assert all(torch.equal(a[k], b[k]) for k in b)
    with_r.eval(), without.eval()
    batch = _batch(root, without)
    with torch.no_grad():
        pa = with_r(**batch, mode='predict')[0]
        pb = without(**batch, mode='predict')[0]
    torch.testing.assert_close(pa.pred_instances_3d.scores_3d, pb.pred_instances_3d.scores_3d)
    torch.testing.assert_close(pa.pred_depth, pb.pred_depth)


def test_training_step_with_render_loss_reaches_depth(tiny_split, tiny_model):
    root, _ = tiny_split
    model = tiny_model()
    batch = _batch(root, model, test_mode=False)
    assert batch['inputs']['target_imgs'].shape[1:] == (2, 3, 60, 80)
    losses = model(**batch, mode='loss')
    assert torch.isfinite(losses['loss_render']) and 'render_psnr' in losses
    losses['loss_render'].backward()
    g = model.depth_neck.regularizer.head.weight.grad
    assert g is not None and g.abs().sum() > 0  # the photometric loss reaches the depth module


def _build_tiny(tiny_model, chunk=12, with_cp=False, backbone_chunk=12):
    return tiny_model(options={'model.depth_neck.view_chunk': chunk,
                               'model.depth_neck.with_cp': with_cp,
                               'model.backprojector.view_chunk': chunk,
                               'model.backbone_view_chunk': backbone_chunk,
                               # an untrained head: keep its boxes
                               'model.bbox_head.test_cfg.score_thr': 0.0})


def _to_double(batch):
    """The batch with its floating-point inputs (images, cameras) in float64."""
    x = {k: v.double() if torch.is_tensor(v) and v.is_floating_point() else v
         for k, v in batch['inputs'].items()}
    return dict(batch, inputs=x)


def _loss_and_grads(m, batch):
    torch.manual_seed(1)
    losses = m(batch['inputs'], batch['data_samples'], mode='loss')
    sum(v for k, v in losses.items() if k.startswith('loss')).backward()
    return losses, {n: p.grad for n, p in m.named_parameters() if p.grad is not None}


def _assert_same_training_step(got, want, rtol, grad_rtol):
    """Losses (or outputs) to ``rtol``; gradients per tensor to ``grad_rtol`` of its norm
    (summation orders differ), plus a floor of ``grad_rtol`` / 1000 of the largest gradient's
    norm for gradients that are zero in exact arithmetic (a bias before a shift-invariant
    BatchNorm or variance) and hold only rounding noise."""
    (got, got_g), (want, want_g) = got, want
    for k in want:
        torch.testing.assert_close(got[k], want[k], rtol=rtol, atol=rtol / 10, msg=k)
    assert got_g.keys() == want_g.keys()
    scale = max(g.norm().item() for g in want_g.values())
    _assert_close_in_norm(got_g, want_g, grad_rtol, grad_rtol * 1e-3 * scale)


def _assert_close_in_norm(got, want, rtol, atol):
    """Dicts of tensors: each |got - want| <= rtol |want| + atol (Frobenius norms); the worst
    five relative misfits in the message."""
    bad = {k: ((got[k] - want[k]).norm() / want[k].norm().clamp(min=1e-12)).item()
           for k in want if (got[k] - want[k]).norm() > rtol * want[k].norm() + atol}
    assert not bad, sorted(bad.items(), key=lambda kv: -kv[1])[:5]


def _assert_same_prediction(a, b):
    # 1e-4, not 1e-5: the matching prior's cost is scale-free (normalised by its view mean), so
    # the batch-size-dependent rounding of the convolutions is amplified by the untrained
    # features' mean / spread (~200 here); measured 3e-5 m on 2 of 14400 pixels
    torch.testing.assert_close(b.pred_depth, a.pred_depth, rtol=1e-4, atol=1e-4)
    pa, pb = a.pred_instances_3d, b.pred_instances_3d
    assert len(pa.scores_3d) == len(pb.scores_3d) > 0
    torch.testing.assert_close(pb.scores_3d, pa.scores_3d, rtol=1e-4, atol=1e-5)
    torch.testing.assert_close(pb.bboxes_3d.tensor, pa.bboxes_3d.tensor, rtol=1e-4, atol=1e-4)


def _predict(m, tb):
    with torch.no_grad():
        return m.eval()(tb['inputs'], copy.deepcopy(tb['data_samples']), mode='predict')[0]


def test_chunking_and_checkpointing_change_nothing(tiny_split, tiny_model):
    """The memory knobs (view chunks of the cost volume and the lifting, activation checkpointing of
    the regulariser; at test also the backbone's view chunks) leave losses, gradients and
    predictions unchanged up to float rounding."""
    root, _ = tiny_split
    ref = _build_tiny(tiny_model)
    batch = _to_double(_batch(root, ref, test_mode=False))
    # training, in float64: in float32 the gradients of the two summation orders differed by up
    # to 0.04 % of a tensor's norm on one machine and 0.12 % on a fresh one (BatchNorm over a
    # random-init net amplifies rounding), so no float32 tolerance both holds on every CPU and
    # stays tight; in float64 they differ by ~1e-12 and a real chunking fault by >= 1e-3.
    # BatchNorm sees all views of the backbone either way (its chunk stays whole).
    _assert_same_training_step(_loss_and_grads(_build_tiny(tiny_model, 5, True).double(), batch),
                               _loss_and_grads(ref.double(), batch), rtol=1e-9, grad_rtol=1e-8)
    # test: every chunk, the backbone's included (fresh models: training moved BN statistics)
    ref, small = _build_tiny(tiny_model), _build_tiny(tiny_model, 1, False, backbone_chunk=5)
    tb = _batch(root, ref, test_mode=True)
    _assert_same_prediction(_predict(ref, tb), _predict(small, tb))


def test_channels_last_backbone_changes_nothing(tiny_split, tiny_model, monkeypatch):
    """The backbone runs channels-last (oneDNN's CPU convolutions are faster on it) and computes
    the same thing as the default layout. In float64 the 2D features and every gradient agree to
    1e-9 of their norms (rounding there is ~1e-15; a layout bug is O(1)), so the float32 results
    can differ by rounding alone; their features agree to 1e-5. Float32 gradients are not compared
    per tensor: channels-last BatchNorm sums a bias gradient over the N*H*W positions in a
    sequential order, and on the near-cancelling sums of a random-init net that measured up to
    0.4 % of the tensor's norm on one machine (the default layout's pairwise sums: 3e-7 against
    float64), which no tolerance fixed in advance bounds on every CPU. BatchNorm runs on its
    running statistics (eval) so both layouts see the same normalisation."""
    from mvsdet.models.mvsdet import MVSDet
    root, _ = tiny_split
    fast = _build_tiny(tiny_model)
    assert fast.memory_format_2d == torch.channels_last
    imgs = _batch(root, fast, test_mode=False)['inputs']['imgs'][0]
    probe = torch.randn(fast.extract_2d(imgs).shape, generator=torch.Generator().manual_seed(2))

    def features_and_grads(dtype):
        m = _build_tiny(tiny_model).eval().to(dtype)
        f, s0 = m.extract_2d(imgs.to(dtype), with_stage0=True)
        assert f.is_contiguous(memory_format=m.memory_format_2d)
        (f * probe.to(dtype)).sum().backward()
        return ({'fpn': f.detach(), 'stage0': s0},
                {n: p.grad for n, p in m.named_parameters() if p.grad is not None})
    got64, got32 = features_and_grads(torch.float64), features_and_grads(torch.float32)
    monkeypatch.setattr(MVSDet, 'memory_format_2d', torch.contiguous_format)
    want64, want32 = features_and_grads(torch.float64), features_and_grads(torch.float32)
    for k in want32[0]:
        torch.testing.assert_close(got32[0][k], want32[0][k], rtol=1e-5, atol=1e-5, msg=k)
    (f, g), (wf, wg) = got64, want64
    assert g.keys() == wg.keys() and len(g) > 100
    _assert_close_in_norm({**f, **g}, {**wf, **wg}, 1e-9, 0.0)


def test_channels_last_3d_changes_nothing(tiny_split, tiny_model):
    """The 3D neck and the head convolve a channels-last volume (``channels_last_3d=True``)
    and compute the same training step as on the contiguous layout: in float64, in
    train mode (the 3D neck's BatchNorm on batch statistics), every loss to 1e-10 and every
    gradient to 1e-9 of its norm (rounding there is ~1e-15; a layout bug is O(1)). The render
    and warp branches, which never see the volume, are off."""
    root, _ = tiny_split
    off = {'model.render_head': None, 'model.warp_loss': None}
    models = {cl: tiny_model(options={**off, 'model.channels_last_3d': cl}).double()
              for cl in (True, False)}
    layouts = []
    for cl, m in models.items():
        m.neck_3d.register_forward_pre_hook(lambda mod, args, cl=cl: layouts.append(
            (cl, args[0].is_contiguous(memory_format=torch.channels_last_3d))))
    batch = _to_double(_batch(root, models[True], test_mode=False))
    got, want = (_loss_and_grads(models[cl], batch) for cl in (True, False))
    # a volume of one channel per voxel would be both layouts at once: this one is not
    assert layouts == [(True, True), (False, False)]
    assert len(got[1]) > 100 and any(k.startswith('neck_3d.') for k in got[1])
    _assert_same_training_step(got, want, 1e-10, 1e-9)
    with pytest.raises(ValueError, match='channels_last_3d must be True or False'):
        tiny_model(options={'model.channels_last_3d': 'yes'})


@pytest.mark.parametrize('detach', [False, True])
def test_detach_proposal_scores_cuts_detection_from_the_depth(tiny_split, tiny_model, detach):
    """The diagnostic switch: with it the detection loss no longer reaches MVSNeck (without it,
    it does, through the soft weights)."""
    root, _ = tiny_split
    # only the detection loss, which the switch is about
    model = tiny_model(options={'model.render_head': None, 'model.warp_loss': None,
                                'model.detach_proposal_scores': detach})
    assert model.depth_neck.prior_source == 'image'
    batch = _batch(root, model, test_mode=False)
    losses = model(**batch, mode='loss')
    sum(v for k, v in losses.items() if k.startswith('loss')).backward()
    g = model.depth_neck.regularizer.head.weight.grad
    reached = g is not None and g.abs().sum() > 0
    assert reached != detach
    with pytest.raises(ValueError, match='detach_proposal_scores'):
        tiny_model(options={'model.detach_proposal_scores': 1}, init=False)
