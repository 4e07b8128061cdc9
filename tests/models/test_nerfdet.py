"""NeRF-Det pieces: the mean/variance lifting against a brute-force reference, the volume
rendering quadrature in closed form, and the NeRF branch's gradient reaching the density MLP."""
import math

import numpy as np
import torch

from mvsdet.models.backprojectors import NeRFDetBackprojector
from mvsdet.models.render import NeRFRenderHead, composite_along_rays

from .test_backprojectors import _inputs


def test_lifting_matches_brute_force_mean_variance():
    feats, _, _, proj, pts = _inputs(N=4, C=3, seed=9)
    m = NeRFDetBackprojector(in_channels=3, hidden=8, view_chunk=3).double()
    vol, valid = m(feats, None, None, proj, pts)
    f, P = feats.numpy(), proj.numpy()
    X, Y, Z = pts.shape[1:]
    for x in range(X):
        for y in range(Y):
            for z in range(Z):
                p = np.append(pts[:, x, y, z].numpy(), 1.0)
                seen = []
                for i in range(4):
                    u, v, d = P[i] @ p
                    if d <= 0:
                        continue
                    col, row = int(np.round(u / d)), int(np.round(v / d))
                    if 0 <= col < 8 and 0 <= row < 6:
                        seen.append(f[i, :, row, col])
                assert bool(valid[0, x, y, z]) == bool(seen)
                if not seen:
                    continue
                s = np.stack(seen)
                mean, var = s.mean(0), s.var(0)
                with torch.no_grad():
                    sig = m.density(torch.tensor(mean)[None], torch.tensor(var)[None])[0]
                expect = mean * (1 - math.exp(-float(sig) * m.voxel_extent))
                np.testing.assert_allclose(vol[:, x, y, z].detach().numpy(), expect, atol=1e-10)


def test_volume_rendering_closed_form():
    # constant density: accumulated opacity 1 - exp(-sigma * total length), expected colour c
    t = torch.linspace(1.0, 3.0, 21)[None]
    sigma = torch.full((1, 21), 0.7)
    col = torch.tensor([0.2, 0.4, 0.6]).expand(1, 21, 3)
    rgb, depth, acc = composite_along_rays(sigma, col, t)
    length = 2.0 + 2.0 / 20  # the last sample gets the mean spacing
    torch.testing.assert_close(acc, torch.tensor([1 - math.exp(-0.7 * length)]))
    torch.testing.assert_close(rgb, acc[:, None] * col[:, 0])
    # an opaque wall at the 11th sample: depth and colour come from it
    sigma = torch.zeros(1, 21)
    sigma[0, 10] = 1e4
    col = torch.zeros(1, 21, 3)
    col[0, 10] = torch.tensor([1.0, 0, 0])
    rgb, depth, acc = composite_along_rays(sigma, col, t)
    torch.testing.assert_close(depth, torch.tensor([2.0]))
    torch.testing.assert_close(rgb, torch.tensor([[1.0, 0, 0]]))


def test_nerf_branch_gradient_reaches_density(tiny_split):
    from mmdet3d.registry import MODELS
    from mmengine.config import Config

    from .test_mvsdet import ROOT, _batch
    cfg = Config.fromfile(f'{ROOT}/configs/nerfdet/nerfdet_tiny_synthrooms.py')
    cfg.model.backbone.pretrained = False
    model = MODELS.build(cfg.model)
    model.init_weights()
    root, _ = tiny_split
    batch = _batch(root, model, test_mode=False)
    losses = model(**batch, mode='loss')
    assert torch.isfinite(losses['loss_render'])
    losses['loss_render'].backward()
    g = model.backprojector.density_mlp[0].weight.grad
    assert g is not None and g.abs().sum() > 0
    assert model.render_head.blend[0].weight.grad.abs().sum() > 0
    assert isinstance(model.render_head, NeRFRenderHead)
