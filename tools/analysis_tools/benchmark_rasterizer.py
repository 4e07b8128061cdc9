"""Time the pure-PyTorch Gaussian rasterizer: forward + backward of ~10k pixel-aligned Gaussians
at 120x160 (about one target view of a paper-scale training step, rendered from 3 sources).

    python tools/analysis_tools/benchmark_rasterizer.py [--gaussians 10000] [--tile 8] [--repeats 3]
"""
import argparse
import json
import time

import torch


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument('--gaussians', type=int, default=10000)
    p.add_argument('--tile', type=int, default=8)
    p.add_argument('--repeats', type=int, default=3)
    a = p.parse_args(argv)
    from mvsdet.models.render import rasterize_gaussians
    torch.manual_seed(0)
    n = int(round(a.gaussians ** 0.5))
    K = torch.tensor([[140., 0, 79.5], [0, 140., 59.5], [0, 0, 1]])
    v, u = torch.meshgrid(torch.linspace(0, 119, n), torch.linspace(0, 159, n), indexing='ij')
    z = 2 + 2 * torch.rand(n, n)
    means = torch.stack([(u - 79.5) / 140 * z, (v - 59.5) / 140 * z, z], -1).reshape(-1, 3)
    G = means.shape[0]
    leaves = [means, torch.randn(G, 4), 0.02 + 0.02 * torch.rand(G, 3), torch.rand(G),
              torch.rand(G, 3)]
    leaves = [t.requires_grad_(True) for t in leaves]
    fwd, bwd = [], []
    for _ in range(a.repeats):
        t0 = time.perf_counter()
        img, acc, info = rasterize_gaussians(*leaves, torch.eye(4), K, 160, 120, backend='torch',
                                             tile_size=a.tile)
        t1 = time.perf_counter()
        (img.sum() + acc.sum()).backward()
        t2 = time.perf_counter()
        fwd.append(t1 - t0)
        bwd.append(t2 - t1)
    print(json.dumps(dict(gaussians=G, size='120x160', tile=a.tile, threads=torch.get_num_threads(),
                          forward_s=min(fwd), backward_s=min(bwd), dropped=info['dropped'])))


if __name__ == '__main__':
    main()
