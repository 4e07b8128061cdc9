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
    torch.testing.assert_close(g['opacities'], torch.full((S * h * w,), 0.98))
    img = head.render(g, scene['P'][TARGET], scene['K'], 60, 80)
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
