"""MVSNeck: the plane-sweep homography against a closed-form textured plane, output contract,
chunk invariance, the one-view fallback and bad cameras."""
import math

import pytest
import torch

from mvsdet import geometry
from mvsdet.models.mvs_neck import MVSNeck

H, W = 30, 40
K = torch.tensor([[36.0, 0, 19.5], [0, 36.0, 14.5], [0, 0, 1]], dtype=torch.float64)


def _texture(x, y):
    """A smooth texture on the plane, in plane coordinates (metres). -> (3, ...)"""
    return torch.stack([torch.sin(7 * x) + torch.cos(5 * y), torch.sin(3 * x + 4 * y),
                        torch.cos(6 * x - 2 * y)])


def _pose(rvec, t):
    R = torch.linalg.matrix_exp(torch.tensor([[0, -rvec[2], rvec[1]], [rvec[2], 0, -rvec[0]],
                                              [-rvec[1], rvec[0], 0]], dtype=torch.float64))
    T = torch.eye(4, dtype=torch.float64)
    T[:3, :3], T[:3, 3] = R, torch.tensor(t, dtype=torch.float64)
    return T


def _render_plane(cam2world, d):
    """Closed form: the image of the textured plane z = d of the world (= reference camera) frame."""
    o, dirs = geometry.pixel_rays(K[None], cam2world[None], H, W)
    t = (d - o[0, 2]) / dirs[0, :, 2]
    p = o[0] + t[:, None] * dirs[0]
    return _texture(p[:, 0], p[:, 1]).reshape(3, H, W)


def _scene(d):
    poses = torch.stack([torch.eye(4, dtype=torch.float64),
                         _pose([0.02, -0.05, 0.01], [0.25, 0.05, 0.0]),
                         _pose([-0.03, 0.04, 0.0], [-0.2, -0.1, 0.05])])
    imgs = torch.stack([_render_plane(P, d) for P in poses])
    return imgs, poses


@pytest.mark.parametrize('m', [3, 7])
def test_plane_warps_onto_reference_at_its_plane(m):
    neck = MVSNeck(in_channels=3, match_channels=3, num_planes=12, depth_range=(0.5, 3.8)).double()
    d = neck.planes[m].item()
    imgs, poses = _scene(d)
    Ks = K[None].repeat(3, 1, 1)
    cost, vis = neck.variance_cost(imgs, Ks, poses, torch.tensor([0]), torch.tensor([[1, 2]]))
    cost = cost.sum(1)[0]  # (M, h, w)
    assert vis.shape == (1, 1, 12, H, W) and vis[0, 0, m, 4:-4, 5:-5].min() == 1
    # a (plane, pixel) that not every source sees carries no full matching evidence
    cost = torch.where(vis[0, 0] == 1, cost, torch.full_like(cost, float('inf')))
    inner = cost[:, 4:-4, 5:-5]  # where both sources see the plane
    # at plane m the warped sources equal the reference: the variance vanishes (interpolation only)
    finite = inner[torch.isfinite(inner)]
    assert inner[m].mean() < 1e-3 * finite.mean()
    assert (inner.argmin(0) == m).float().mean() > 0.97


def test_test_time_in_place_path_equals_the_autograd_path():
    torch.manual_seed(0)
    N, C = 4, 8
    feats = torch.randn(N, C, H, W, dtype=torch.float64)
    poses = torch.stack([_pose([0.0, 0.1 * i, 0.0], [0.3 * i, 0, 0]) for i in range(N)])
    neck = MVSNeck(in_channels=C, num_planes=8, topk=3, view_chunk=3).double().eval()
    with torch.no_grad():
        fast = neck(feats, K[None].repeat(N, 1, 1), poses)
    slow = neck(feats, K[None].repeat(N, 1, 1), poses)
    for k in fast:
        torch.testing.assert_close(fast[k], slow[k].detach(), rtol=1e-9, atol=1e-9, msg=k)


def test_outputs_contract_and_chunk_invariance():
    # float64: in float32 the variance's clamp at 0 flips on round-off, which moves single
    # gradients; the chunked and unchunked computations are the same mathematics
    torch.manual_seed(0)
    N, C = 5, 16
    feats = torch.randn(N, C, H, W, dtype=torch.float64)
    poses = torch.stack([_pose([0.0, 0.1 * i, 0.0], [0.3 * i, 0, 0]) for i in range(N)])
    Ks = K[None].repeat(N, 1, 1)
    a = MVSNeck(in_channels=C, num_planes=8, topk=3, view_chunk=1).double()
    b = MVSNeck(in_channels=C, num_planes=8, topk=3, view_chunk=5).double()
    b.load_state_dict(a.state_dict())
    fa = feats.clone().requires_grad_(True)
    fb = feats.clone().requires_grad_(True)
    oa, ob = a(fa, Ks, poses), b(fb, Ks, poses)
    for k in oa:
        torch.testing.assert_close(oa[k], ob[k], rtol=1e-5, atol=1e-5)
    oa['depth'].sum().backward()
    ob['depth'].sum().backward()
    torch.testing.assert_close(fa.grad, fb.grad, rtol=1e-10, atol=1e-12)
    o = oa
    assert o['prob'].shape == (N, 8, H, W) and o['depth'].shape == (N, H, W)
    torch.testing.assert_close(o['prob'].sum(1), torch.ones(N, H, W, dtype=torch.float64))
    torch.testing.assert_close(o['depth'], (o['prob'] * o['plane_depth']).sum(1))
    # offsets keep each plane inside its own bin
    half = a.spacing / 2
    assert ((o['plane_depth'] - a.planes.view(1, -1, 1, 1)).abs() <= half + 1e-6).all()
    assert o['topk_score'].shape == (N, 3, H, W)
    assert (o['topk_score'][:, :-1] >= o['topk_score'][:, 1:]).all()
    torch.testing.assert_close(o['topk_score'][:, 0], o['prob'].max(1).values)


def test_single_view_falls_back_without_neighbours():
    neck = MVSNeck(in_channels=8, num_planes=6).eval()
    out = neck(torch.randn(1, 8, H, W), K.float()[None], torch.eye(4)[None])
    assert torch.isfinite(out['depth']).all() and out['prob'].shape == (1, 6, H, W)


def test_bad_cameras_are_rejected():
    neck = MVSNeck(in_channels=8, num_planes=6)
    f = torch.randn(2, 8, H, W)
    Ks = K.float()[None].repeat(2, 1, 1)
    P = torch.eye(4)[None].repeat(2, 1, 1)
    with pytest.raises(ValueError, match='2 feature maps'):
        neck(f, Ks[:1], P)
    bad = P.clone()
    bad[1, 0, 3] = math.nan
    with pytest.raises(ValueError, match='non-finite'):
        neck(f, Ks, bad)
    with pytest.raises(ValueError, match='singular'):
        neck(f, Ks * 0, P)
