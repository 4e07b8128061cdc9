"""The Gaussian render branch on SynthRooms: GT depth renders a held-out view well, wrong depth
renders it clearly worse, the render loss pulls a perturbed depth toward GT; SH basis and the head's
contract; the detector with and without the branch."""
import math

import pytest
import torch

from mvsdet import geometry
from mvsdet.data_tools.synthrooms import generate_scene
from mvsdet.models.render import GaussianRenderHead, pixel_gaussians, rasterize_gaussians
from mvsdet.models.render.spherical_harmonics import sh_basis


@pytest.fixture(scope='module')
def scene():
    g = generate_scene(seed=5, index=0, n_views=40, image_size=(60, 80))
    return dict(K=torch.tensor(g['K'], dtype=torch.float32),
                P=torch.tensor(g['cam2room'], dtype=torch.float32),
                rgb=torch.tensor(g['rgb']).float() / 255, depth=torch.tensor(g['depth']))


TARGET, SOURCES = 20, [17, 18, 23]


def _render(scene, depth):
    src = torch.tensor(SOURCES)
    K = scene['K']
    gs = pixel_gaussians(depth, K[None].repeat(len(src), 1, 1), scene['P'][src])
    cols = scene['rgb'][src].reshape(-1, 3)
    img, _, _ = rasterize_gaussians(gs['means'], gs['quats'], gs['scales'],
                                    torch.full((len(cols),), 0.98), cols,
                                    geometry.invert_rigid(scene['P'][TARGET]), K, 80, 60,
                                    backend='torch')
    return img


def _psnr(a, b):
    return float(-10 * torch.log10(((a - b) ** 2).mean()))


def test_gt_depth_renders_the_target_and_shifted_depth_does_not(scene):
    gt = scene['depth'][SOURCES]
    good = _psnr(_render(scene, gt), scene['rgb'][TARGET])
    bad = _psnr(_render(scene, gt + 0.3), scene['rgb'][TARGET])
    assert good >= 20.0, good
    assert good - bad >= 2.0, (good, bad)


def test_render_loss_gradient_moves_depth_toward_gt(scene):
    gt = scene['depth'][SOURCES]
    depth = (gt + 0.2).requires_grad_(True)
    loss = ((_render(scene, depth) - scene['rgb'][TARGET]) ** 2).mean()
    loss.backward()
    g = depth.grad
    assert torch.isfinite(g).all() and g.abs().max() > 0
    step = depth.detach() - 0.05 * g / g.abs().max()  # one normalised gradient step
    before = (depth.detach() - gt).abs()
    after = (step - gt).abs()
    moved = g.abs() > 1e-3 * g.abs().max()
    assert after[moved].mean() < before[moved].mean()
    assert (after[moved] < before[moved]).float().mean() > 0.5  # most pixels, not just a few


def test_sh_basis_is_orthonormal():
    # midpoint quadrature on the sphere
    n = 200
    th = (torch.arange(n, dtype=torch.float64) + 0.5) * math.pi / n
    ph = (torch.arange(2 * n, dtype=torch.float64) + 0.5) * math.pi / n
    T, Ph = torch.meshgrid(th, ph, indexing='ij')
    d = torch.stack([T.sin() * Ph.cos(), T.sin() * Ph.sin(), T.cos()], -1).reshape(-1, 3)
    w = (T.sin() * (math.pi / n) ** 2).reshape(-1)
    Y = sh_basis(d, 4)  # (P, 25)
    gram = (Y * w[:, None]).T @ Y
    torch.testing.assert_close(gram, torch.eye(25, dtype=torch.float64), atol=2e-4, rtol=0)
    torch.testing.assert_close(Y[:, 0], torch.full_like(Y[:, 0], 0.5 / math.sqrt(math.pi)))


def test_head_starts_from_pixel_colours_and_reports_psnr(scene):
    torch.manual_seed(0)
    head = GaussianRenderHead(in_channels=8, sh_degree=2, num_sources=3)
    head.init_weights()
    S, h, w = 3, 60, 80
    src = torch.tensor(SOURCES)
    prob = torch.zeros(S, 6, h, w)
    prob[:, 0] = 0.98
    prob[:, 1:] = 0.02 / 5
    g = head.gaussians(torch.randn(S, 8, h, w), scene['depth'][src], prob,
                       scene['rgb'][src].permute(0, 3, 1, 2), scene['K'][None].repeat(S, 1, 1),
                       scene['P'][src])
    assert g['sh'].shape == (S * h * w, 9, 3)
    # learned opacity (the default) starts at init_opacity; 'max_prob' is the paper's max_m B
    torch.testing.assert_close(g['opacities'], torch.full((S * h * w,), head.init_opacity),
                               atol=1e-2, rtol=0)
    fp = g['scales'] / head.init_scale  # the footprint: depth / focal length
    torch.testing.assert_close(fp[:, 0], (scene['depth'][src] / scene['K'][0, 0]).reshape(-1),
                               rtol=1e-2, atol=0)
    paper = GaussianRenderHead(in_channels=8, sh_degree=2, num_sources=3, opacity='max_prob')
    paper.init_weights()
    gp = paper.gaussians(torch.randn(S, 8, h, w), scene['depth'][src], prob,
                         scene['rgb'][src].permute(0, 3, 1, 2), scene['K'][None].repeat(S, 1, 1),
                         scene['P'][src])
    torch.testing.assert_close(gp['opacities'], torch.full((S * h * w,), 0.98))
    const = GaussianRenderHead(in_channels=8, sh_degree=2, num_sources=3, opacity='constant',
                               init_opacity=0.9)
    gc = const.gaussians(torch.randn(S, 8, h, w), scene['depth'][src], prob,
                         scene['rgb'][src].permute(0, 3, 1, 2), scene['K'][None].repeat(S, 1, 1),
                         scene['P'][src])
    assert torch.equal(gc['opacities'], torch.full((S * h * w,), 0.9))
    img, _ = head.render(g, scene['P'][TARGET], scene['K'], 60, 80)
    assert _psnr(img, scene['rgb'][TARGET]) > 19.0  # ~ the GT-colour render at init
    scenes = [dict(feats=torch.randn(S, 8, h, w), K=scene['K'][None].repeat(S, 1, 1),
                   rgb=scene['rgb'][src].permute(0, 3, 1, 2),
                   depth_out=dict(depth=scene['depth'][src], prob=prob))]
    inputs = dict(cam2world=scene['P'][src][None],
                  target_imgs=scene['rgb'][TARGET].permute(2, 0, 1)[None, None],
                  target_cam2img=scene['K'][None, None], target_cam2world=scene['P'][TARGET][None, None])
    out = head.loss(scenes, inputs)
    assert out['loss_render'] > 0 and out['render_psnr'] > 15
    with pytest.raises(KeyError, match='num_target_views'):
        head.loss(scenes, dict(cam2world=inputs['cam2world']))


# -- learnability: the render loss alone moves a depth distribution toward the truth -------------


def _target_seen(gt, K, P, Kt, Pt, gt_t):
    """Source pixels whose GT surface point some target sees (inside it, not occluded: the
    target's own GT depth agrees within 5 %): the only pixels a render loss can inform.
    gt (S, h, w), K (S, 3, 3), P (S, 4, 4); Kt (3, 3), Pt (T, 4, 4), gt_t (T, Ht, Wt)."""
    S, h, w = gt.shape
    Ht, Wt = gt_t.shape[-2:]
    pts = geometry.depth_to_points(gt, K, P).reshape(-1, 3)
    seen = torch.zeros(pts.shape[0], dtype=torch.bool)
    for t in range(Pt.shape[0]):
        uv, z = geometry.project_points(pts, geometry.projection_matrices(Kt, Pt[t])[None])
        col, row = uv[0, :, 0].round().long(), uv[0, :, 1].round().long()
        inside = (z[0] > 0) & (col >= 0) & (col < Wt) & (row >= 0) & (row < Ht)
        there = gt_t[t][row.clamp(0, Ht - 1), col.clamp(0, Wt - 1)]
        seen |= inside & ((there - z[0]).abs() < 0.05 * z[0])
    return seen.reshape(S, h, w)


@pytest.mark.parametrize('uncovered', ['ignore', 'penalty'])
def test_render_loss_alone_moves_a_uniform_depth_toward_gt(uncovered):
    """(b) Free per-pixel logits over MVSNeck's planes, from a uniform start, optimised by the
    render loss alone through GaussianRenderHead and the rasterizer: the expected depth's RMSE
    (pixels some target sees, GT within the planes) falls by >= 30 % within 50 steps."""
    import torch.nn.functional as F

    from mvsdet.models.mvs_neck import MVSNeck
    frames = [8, 9, 10, 11, 12]  # sources 8, 10, 12; held-out targets 9, 11
    g = generate_scene(seed=5, index=3, n_views=24, image_size=(120, 160), frames=frames)
    K0 = torch.tensor(g['K'], dtype=torch.float32)
    P = torch.tensor(g['cam2room'], dtype=torch.float32)
    rgb = torch.tensor(g['rgb']).float().permute(0, 3, 1, 2) / 255
    depth = torch.tensor(g['depth'])[:, None]
    src, tgt = [0, 2, 4], [1, 3]
    K = geometry.scale_intrinsics(K0, 40 / 160, 30 / 120)[None].repeat(3, 1, 1)
    Kt = geometry.scale_intrinsics(K0, 80 / 160, 60 / 120)
    gt = F.interpolate(depth[src], size=(30, 40), mode='nearest-exact')[:, 0]
    gt_t = F.interpolate(depth[tgt], size=(60, 80), mode='nearest-exact')[:, 0]
    planes = MVSNeck(in_channels=8).planes
    sel = _target_seen(gt, K, P[src], Kt, P[tgt], gt_t) & (gt > 0) & (gt <= planes[-1])
    assert sel.float().mean() > 0.5
    torch.manual_seed(0)
    head = GaussianRenderHead(in_channels=8, sh_degree=2, num_sources=3, hidden=32,
                              uncovered=uncovered)
    head.init_weights()
    feats = torch.randn(3, 8, 30, 40)
    logits = torch.zeros(3, len(planes), 30, 40, requires_grad=True)
    inputs = dict(cam2world=P[src][None],
                  target_imgs=F.interpolate(rgb[tgt], size=(60, 80), mode='area')[None],
                  target_cam2img=Kt[None, None].expand(1, 2, 3, 3), target_cam2world=P[tgt][None])
    opt = torch.optim.Adam([logits], lr=0.1)

    def expected_depth():
        prob = logits.softmax(1)
        return (prob * planes.view(1, -1, 1, 1)).sum(1), prob

    def rmse():
        return float((expected_depth()[0] - gt)[sel].square().mean().sqrt())
    before = rmse()
    for _ in range(50):
        d, prob = expected_depth()
        out = head.loss([dict(feats=feats, K=K, rgb=rgb[src],
                              depth_out=dict(depth=d, prob=prob))], inputs)
        opt.zero_grad()
        sum(v for k, v in out.items() if k.startswith('loss')).backward()
        opt.step()
    after = rmse()
    print(f'render-only depth RMSE {before:.3f} -> {after:.3f} m ({after / before:.3f})')
    assert after <= 0.7 * before, (before, after)


@pytest.mark.parametrize('kw, match', [
    (dict(opacity='max'), 'opacity'), (dict(photometric='ssim'), 'photometric'),
    (dict(scale_range=(0.5, 0.2)), 'scale_range'), (dict(init_scale=2.0), 'init_scale'),
    (dict(init_opacity=1.0), 'init_opacity'), (dict(loss_scales=(1, 0)), 'loss_scales'),
    (dict(ssim_weight=1.5), 'ssim_weight'), (dict(num_sources=0), 'num_sources')])
def test_bad_options_are_named(kw, match):
    with pytest.raises(ValueError, match=match):
        GaussianRenderHead(in_channels=8, **kw)


def test_edge_aware_smoothness_closed_form():
    from mvsdet.models.render import edge_aware_smoothness
    flat = torch.full((1, 4, 6), 2.0)
    img = torch.zeros(1, 3, 4, 6)
    assert float(edge_aware_smoothness(flat, img)) == 0.0
    step = flat.clone()
    step[..., 3:] = 4.0  # inverse depth 0.5 -> 0.25, mean 0.375: one jump of 2/3 per row
    want = (2 / 3) * 4 / (4 * 5)  # mean over the (4, 5) horizontal differences
    assert float(edge_aware_smoothness(step, img)) == pytest.approx(want, rel=1e-5)
    edge = img.clone()
    edge[..., 3:] = 1.0  # the colour jumps where the depth does: exp(-1 / 0.05) ~ 0
    assert float(edge_aware_smoothness(step, edge)) < 1e-6


@pytest.mark.parametrize('which', ['rendered', 'all'])
def test_smoothness_acts_on_the_views_that_render(scene, which):
    """smooth_views='rendered': the smoothness reaches exactly the source views nearest to some
    target (a view no target uses has no photometric term, and the smoothness alone would only
    flatten it); 'all' reaches every view. The value is edge_aware_smoothness of those views."""
    from mvsdet.models.render import edge_aware_smoothness
    torch.manual_seed(0)
    N, h, w = 6, 15, 20
    views = [0, 5, 10, 17, 21, 23]  # the target (20) itself is not a source
    P = scene['P'][views]
    K = geometry.scale_intrinsics(scene['K'], w / 80, h / 60)[None].repeat(N, 1, 1)
    rgb = scene['rgb'][views].permute(0, 3, 1, 2)
    depth = (1 + torch.rand(N, h, w)).requires_grad_()
    prob = torch.full((N, 4, h, w), 0.25)
    head = GaussianRenderHead(in_channels=8, sh_degree=0, num_sources=2, hidden=8,
                              smoothness_weight=1.0, smooth_views=which)
    head.init_weights()
    near = torch.sort((P[:, :3, 3] - scene['P'][TARGET][:3, 3]).norm(dim=-1)).indices[:2]
    inputs = dict(cam2world=P[None],
                  target_imgs=scene['rgb'][TARGET].permute(2, 0, 1)[None, None],
                  target_cam2img=scene['K'][None, None],
                  target_cam2world=scene['P'][TARGET][None, None])
    out = head.loss([dict(feats=torch.randn(N, 8, h, w), K=K, rgb=rgb,
                          depth_out=dict(depth=depth, prob=prob))], inputs)
    out['loss_render_smooth'].backward()
    reached = sorted(int(i) for i in (depth.grad.flatten(1).abs().sum(1) > 0).nonzero()[:, 0])
    want = sorted(near.tolist()) if which == 'rendered' else list(range(N))
    assert reached == want
    small = torch.nn.functional.interpolate(rgb, size=(h, w), mode='area')
    torch.testing.assert_close(out['loss_render_smooth'],
                               edge_aware_smoothness(depth[want], small[want]))
    with pytest.raises(ValueError, match='smooth_views'):
        GaussianRenderHead(in_channels=8, smooth_views='some')


@pytest.mark.parametrize('photometric', ['l1_ssim', 'l2'])
def test_uncovered_pixels_cost_the_uninformed_guess(photometric):
    """uncovered='penalty': covered pixels compare colours, uncovered ones cost what the target's
    mean colour would, averaged over all pixels (so uncovering a pixel is not free); fully
    covered, it is the 'ignore' loss. Closed form at one loss scale."""
    from mvsdet.models.losses.photometric import photometric_loss
    torch.manual_seed(0)
    H, W = 12, 16
    img, target = torch.rand(H, W, 3), torch.rand(3, H, W)
    kw = dict(in_channels=8, loss_scales=(1,), photometric=photometric)
    pen = GaussianRenderHead(uncovered='penalty', **kw)
    ign = GaussianRenderHead(uncovered='ignore', **kw)
    full = torch.ones(H, W)
    torch.testing.assert_close(pen.target_loss(img, full, target),
                               ign.target_loss(img, full, target))
    acc = full.clone()
    acc[:, :5] = 0.2  # below min_coverage
    m = (acc >= 0.5)[None, None]
    p, t = img.permute(2, 0, 1)[None], target[None]
    flat = t.mean((2, 3), keepdim=True).expand_as(t)
    if photometric == 'l2':
        err = lambda a: (a - t).square().mean(1, keepdim=True)  # noqa: E731
        want = ((err(p) * m).sum() + (err(flat) * ~m).sum()) / m.numel()
    else:
        want = (photometric_loss(p, t, m, 0.15) * m.sum()
                + photometric_loss(flat, t, ~m, 0.15) * (~m).sum()) / m.numel()
    torch.testing.assert_close(pen.target_loss(img, acc, target), want)
    assert float(ign.target_loss(img, acc, target)) != pytest.approx(float(want))
    with pytest.raises(ValueError, match='uncovered'):
        GaussianRenderHead(in_channels=8, uncovered='drop')
