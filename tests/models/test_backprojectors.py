"""PSSW and naive back-projection against brute-force per-voxel, per-view references written from
the paper's equations, and hand-computed 1- and 2-view cases."""
import itertools

import numpy as np
import pytest
import torch

from mvsdet.models.backprojectors import NaiveBackprojector, PSSWBackprojector


def _cameras(N, h, w, seed):
    """Random cameras looking roughly at the origin from ~2-4 m: projection (N, 3, 4)."""
    g = torch.Generator().manual_seed(seed)
    P = []
    for _ in range(N):
        eye = torch.randn(3, generator=g, dtype=torch.float64)
        eye = eye / eye.norm() * (2 + 2 * torch.rand(1, generator=g, dtype=torch.float64))
        z = -eye / eye.norm()
        x = torch.linalg.cross(z, torch.tensor([0., 0., 1.], dtype=torch.float64))
        x = x / x.norm()
        y = torch.linalg.cross(z, x)
        R = torch.stack([x, y, z])  # world -> camera rotation (rows)
        K = torch.tensor([[w * 0.9, 0, (w - 1) / 2], [0, w * 0.9, (h - 1) / 2], [0, 0, 1]],
                         dtype=torch.float64)
        P.append(K @ torch.cat([R, -R @ eye[:, None]], 1))
    return torch.stack(P)


def _inputs(N=3, C=4, h=6, w=8, k=3, seed=0, ties=False):
    g = torch.Generator().manual_seed(seed)
    feats = torch.randn(N, C, h, w, generator=g, dtype=torch.float64)
    depth = 1.5 + 3 * torch.rand(N, k, h, w, generator=g, dtype=torch.float64)
    if ties and k > 1:
        depth[:, 1] = depth[:, 0] + 0.3  # a voxel at +0.15 m is equally near proposals 0 and 1
    score = torch.rand(N, k, h, w, generator=g, dtype=torch.float64)
    score = torch.sort(score, 1, descending=True).values
    proj = _cameras(N, h, w, seed)
    pts = torch.stack(torch.meshgrid(*[torch.linspace(-1.2, 1.2, n, dtype=torch.float64)
                                       for n in (5, 4, 3)], indexing='ij'))
    # some points far outside every view
    pts[:, 0, 0, 0] = torch.tensor([40.0, 40.0, 40.0])
    return feats, depth, score, proj, pts


def brute_force_pssw(feats, depth, score, proj, pts, delta, soft=True, renorm=True):
    """The paper's equations, one voxel and one view at a time, in plain Python."""
    N, C, h, w = feats.shape
    X, Y, Z = pts.shape[1:]
    vol = np.zeros((C, X, Y, Z))
    valid = np.zeros((1, X, Y, Z), bool)
    f, dp, sc, P, p3 = (t.numpy() for t in (feats, depth, score, proj, pts))
    for x, y, z in itertools.product(range(X), range(Y), range(Z)):
        p = np.append(p3[:, x, y, z], 1.0)
        acc_f, acc_gw, acc_g = np.zeros(C), 0.0, 0.0
        for i in range(N):
            u, v, d = P[i] @ p
            if d <= 0:
                continue
            col, row = int(np.round(u / d)), int(np.round(v / d))
            if not (0 <= col < w and 0 <= row < h):
                continue
            props = dp[i, :, row, col]
            s = sc[i, :, row, col]
            if renorm:
                s = s / s.sum()
            j = int(np.argmin(np.abs(d - props)))  # nearest proposal, first on ties
            if abs(d - props[j]) > delta:
                continue
            wgt = s[j] if soft else 1.0
            acc_f += wgt * f[i, :, row, col]
            acc_gw += wgt
            acc_g += 1
        if acc_g > 0:
            valid[0, x, y, z] = True
            v_hat = acc_f / acc_gw if acc_gw > 0 else np.zeros(C)
            s_score = acc_gw / acc_g
            vol[:, x, y, z] = s_score * v_hat
    return vol, valid


@pytest.mark.parametrize('k', [1, 3, 5])
@pytest.mark.parametrize('soft', [True, False])
@pytest.mark.parametrize('ties', [False, True])
def test_pssw_matches_brute_force(k, soft, ties):
    feats, depth, score, proj, pts = _inputs(N=4, k=k, seed=k, ties=ties)
    m = PSSWBackprojector(topk=k, delta=0.6, soft_weighting=soft, view_chunk=3)
    vol, valid = m(feats, depth, score, proj, pts)
    ref_vol, ref_valid = brute_force_pssw(feats, depth, score, proj, pts, 0.6, soft)
    assert ref_valid.any() and not ref_valid.all()  # the case exercises both branches
    np.testing.assert_array_equal(valid.numpy(), ref_valid)
    np.testing.assert_allclose(vol.numpy(), ref_vol, atol=1e-10)


def test_pssw_without_probabilistic_sampling_uses_expected_depth_and_max_prob():
    feats, depth, score, proj, pts = _inputs(N=3, k=1, seed=11)
    m = PSSWBackprojector(topk=3, delta=0.6, probabilistic_sampling=False)
    prob = torch.rand(3, 5, 6, 8, dtype=torch.float64).softmax(1)
    out = dict(depth=depth[:, 0], prob=prob)
    d, s = m.select_proposals(out)
    assert d.shape == (3, 1, 6, 8) and torch.equal(s[:, 0], prob.max(1).values)
    vol, valid = m(feats, d, s, proj, pts)
    ref_vol, ref_valid = brute_force_pssw(feats, d, s, proj, pts, 0.6, renorm=False)
    np.testing.assert_allclose(vol.numpy(), ref_vol, atol=1e-10)
    np.testing.assert_array_equal(valid.numpy(), ref_valid)


def test_pssw_chunking_and_gradients():
    feats, depth, score, proj, pts = _inputs(N=5, k=3, seed=4)
    feats.requires_grad_(True)
    score.requires_grad_(True)
    a = PSSWBackprojector(delta=0.6, view_chunk=1)(feats, depth, score, proj, pts)[0]
    b = PSSWBackprojector(delta=0.6, view_chunk=5)(feats, depth, score, proj, pts)[0]
    torch.testing.assert_close(a, b)
    torch.autograd.gradcheck(
        lambda f, s: PSSWBackprojector(delta=0.6, view_chunk=2)(f, depth, s, proj, pts)[0],
        (feats, score), eps=1e-6, atol=1e-6)


def test_pssw_hand_computed_one_and_two_views():
    # one pixel map per view; a single voxel on each camera's optical axis at depth 2
    K = torch.tensor([[1., 0, 0], [0, 1., 0], [0, 0, 1]], dtype=torch.float64)
    P1 = K @ torch.tensor([[1., 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0]], dtype=torch.float64)
    # view 2 looks along -z from z = 4: the voxel at z = 2 is at depth 2 too
    P2 = K @ torch.tensor([[-1., 0, 0, 0], [0, 1, 0, 0], [0, 0, -1, 4]], dtype=torch.float64)
    pts = torch.tensor([0., 0., 2.], dtype=torch.float64).view(3, 1, 1, 1)
    f = torch.tensor([[[[1.0]], [[2.0]]], [[[10.0]], [[20.0]]]], dtype=torch.float64)  # (2,2,1,1)
    d = torch.tensor([2.1, 3.0], dtype=torch.float64).view(1, 2, 1, 1).repeat(2, 1, 1, 1)
    s = torch.tensor([[0.6, 0.2], [0.3, 0.3]], dtype=torch.float64).view(2, 2, 1, 1)
    m = PSSWBackprojector(topk=2, delta=0.2)
    # 1 view: renormalised weight 0.75; s = 0.75, v_hat = f -> v = 0.75 f
    vol, valid = m(f[:1], d[:1], s[:1], P1[None], pts)
    torch.testing.assert_close(vol.flatten(), torch.tensor([0.75, 1.5], dtype=torch.float64))
    assert valid.all()
    # 2 views: weights 0.75 and 0.5; v_hat = (0.75 f1 + 0.5 f2) / 1.25; s = 1.25 / 2
    vol, _ = m(f, d, s, torch.stack([P1, P2]), pts)
    expect = (0.75 * f[0, :, 0, 0] + 0.5 * f[1, :, 0, 0]) / 1.25 * (1.25 / 2)
    torch.testing.assert_close(vol.flatten(), expect)
    # proposal too far (|2 - 2.5| > delta) in view 2 only: view 2 drops out
    d2 = d.clone()
    d2[1, 0] = 2.5
    vol, _ = m(f, d2, s, torch.stack([P1, P2]), pts)
    torch.testing.assert_close(vol.flatten(), 0.75 * f[0, :, 0, 0])
    # no view accepts the voxel: zero feature, invalid
    vol, valid = m(f, d + 5, s, torch.stack([P1, P2]), pts)
    assert not valid.any() and torch.all(vol == 0)


def test_naive_is_the_mean_over_views_it_projects_into():
    feats, depth, score, proj, pts = _inputs(N=4, seed=2)
    vol, valid = NaiveBackprojector(view_chunk=3)(feats, None, None, proj, pts)
    # the naive rule is PSSW with every proposal accepted and unit weights
    ref, ref_valid = brute_force_pssw(feats, depth * 0 + 1, score, proj, pts, delta=1e9,
                                      soft=False)
    np.testing.assert_allclose(vol.numpy(), ref, atol=1e-10)
    np.testing.assert_array_equal(valid.numpy(), ref_valid)


def test_mismatched_views_are_rejected():
    feats, depth, score, proj, pts = _inputs(N=3)
    with pytest.raises(ValueError, match='disagree on the views'):
        PSSWBackprojector()(feats, depth[:2], score[:2], proj, pts)
    with pytest.raises(ValueError, match='3 feature maps'):
        NaiveBackprojector()(feats, None, None, proj[:2], pts)
