"""The pure-PyTorch Gaussian rasterizer: closed-form single Gaussian, compositing order,
tiled == dense, float64 gradcheck, and (GPU + gsplat only) agreement with gsplat."""
import pytest
import torch

from mvsdet.models.render.rasterizer import ALPHA_MAX, ALPHA_MIN, DILATION, rasterize_gaussians

K = torch.tensor([[50.0, 0, 23.5], [0, 50.0, 15.5], [0, 0, 1]], dtype=torch.float64)
EYE = torch.eye(4, dtype=torch.float64)


def _random(G, seed, dtype=torch.float64):
    g = torch.Generator().manual_seed(seed)
    means = torch.cat([(torch.rand(G, 2, generator=g, dtype=dtype) - 0.5) * 1.6,
                       1.5 + 2 * torch.rand(G, 1, generator=g, dtype=dtype)], 1)
    quats = torch.randn(G, 4, generator=g, dtype=dtype)
    scales = 0.03 + 0.1 * torch.rand(G, 3, generator=g, dtype=dtype)
    opac = 0.2 + 0.7 * torch.rand(G, generator=g, dtype=dtype)
    colors = torch.rand(G, 3, generator=g, dtype=dtype)
    return means, quats, scales, opac, colors


def test_single_isotropic_gaussian_closed_form():
    z, s, o = 2.0, 0.05, 0.8
    means = torch.tensor([[0.0, 0.0, z]], dtype=torch.float64)
    img, alpha, _ = rasterize_gaussians(means, torch.tensor([[1.0, 0, 0, 0]], dtype=torch.float64),
                                        torch.full((1, 3), s, dtype=torch.float64),
                                        torch.tensor([o], dtype=torch.float64),
                                        torch.tensor([[1.0, 0.5, 0.25]], dtype=torch.float64),
                                        EYE, K, 48, 32, backend='torch', tile_size=8)
    # on the optical axis J S J^T = (f s / z)^2 I exactly; 3DGS adds the dilation
    var = (50.0 * s / z) ** 2 + DILATION
    v, u = torch.meshgrid(torch.arange(32.), torch.arange(48.), indexing='ij')
    r2 = (u - 23.5) ** 2 + (v - 15.5) ** 2
    expect = (o * torch.exp(-0.5 * r2 / var)).clamp(max=ALPHA_MAX).double()
    expect = torch.where(expect >= ALPHA_MIN, expect, torch.zeros_like(expect))
    torch.testing.assert_close(alpha, expect)
    torch.testing.assert_close(img, expect[..., None] * torch.tensor([1.0, 0.5, 0.25],
                                                                     dtype=torch.float64))


def test_two_gaussians_composite_front_to_back():
    means = torch.tensor([[0.0, 0, 3.0], [0.0, 0, 2.0]], dtype=torch.float64)  # second is nearer
    q = torch.tensor([[1.0, 0, 0, 0]] * 2, dtype=torch.float64)
    sc = torch.full((2, 3), 0.2, dtype=torch.float64)
    op = torch.tensor([0.9, 0.6], dtype=torch.float64)
    col = torch.tensor([[1.0, 0, 0], [0, 1.0, 0]], dtype=torch.float64)
    a_near, a_far = 0.6, 0.9  # at the principal point both Gaussians are at their peak
    K2 = K.clone()  # put the principal point on a pixel centre
    K2[0, 2], K2[1, 2] = 24.0, 16.0
    img, alpha, _ = rasterize_gaussians(means, q, sc, op, col, EYE, K2, 48, 32, backend='torch')
    torch.testing.assert_close(img[16, 24], torch.tensor([(1 - a_near) * a_far, a_near, 0],
                                                         dtype=torch.float64))
    torch.testing.assert_close(alpha[16, 24], torch.tensor(1 - (1 - a_near) * (1 - a_far),
                                                           dtype=torch.float64))


@pytest.mark.parametrize('tile', [4, 8, 16])
def test_tiled_matches_dense(tile):
    args = _random(300, 1)
    dense = rasterize_gaussians(*args, EYE, K, 48, 32, backend='torch', tile_size=None)
    tiled = rasterize_gaussians(*args, EYE, K, 48, 32, backend='torch', tile_size=tile)
    torch.testing.assert_close(tiled[0], dense[0], atol=1e-5, rtol=0)
    torch.testing.assert_close(tiled[1], dense[1], atol=1e-5, rtol=0)
    assert tiled[2]['dropped'] == 0


def test_max_per_tile_cut_is_counted():
    args = _random(300, 2)
    _, _, info = rasterize_gaussians(*args, EYE, K, 48, 32, backend='torch', tile_size=16,
                                     max_per_tile=10)
    assert info['dropped'] > 0


def test_gradcheck_float64():
    means, quats, scales, opac, colors = _random(4, 3)
    means[:, 2] = torch.tensor([1.5, 1.8, 2.1, 2.4], dtype=torch.float64)  # distinct depths
    H, W = 10, 12
    Ks = K.clone()
    Ks[0, 2], Ks[1, 2], Ks[0, 0], Ks[1, 1] = 5.5, 4.5, 12.0, 12.0
    inputs = [t.clone().requires_grad_(True) for t in (means, quats, scales, opac, colors)]

    def f(m, q, s, o, c):
        img, acc, _ = rasterize_gaussians(m, q, s, o, c, EYE, Ks, W, H, backend='torch',
                                          tile_size=4)
        return img, acc
    assert torch.autograd.gradcheck(f, inputs, eps=1e-6, atol=1e-5)


@pytest.mark.skipif(not torch.cuda.is_available(), reason='gsplat comparison needs a CUDA GPU')
def test_gsplat_backend_agrees():
    gsplat = pytest.importorskip('gsplat', reason='gsplat is not installed')  # noqa: F841
    args = [t.float().cuda().requires_grad_(True) for t in _random(500, 4)]
    Kc, V = K.float().cuda(), EYE.float().cuda()
    a = rasterize_gaussians(*args, V, Kc, 48, 32, backend='torch')
    ga = torch.autograd.grad(a[0].sum(), args)
    b = rasterize_gaussians(*args, V, Kc, 48, 32, backend='gsplat')
    gb = torch.autograd.grad(b[0].sum(), args)
    torch.testing.assert_close(a[0], b[0], atol=2e-3, rtol=0)
    for x, y in zip(ga, gb):
        torch.testing.assert_close(x, y, atol=5e-2, rtol=5e-2)
