"""The streaming accumulation shared by every back-projector.

Every lifting rule here is a weighted sum over views of one pixel feature per (view, voxel):
``out[:, p] = sum_i a_i(p) F_i[:, pix_i(p)]``. We never build the per-view (N, C, voxels) volume
of the original implementation: per chunk of views, the non-zero weights form a sparse
(voxels x chunk pixels) matrix and one sparse-dense product adds the chunk's contribution.
Memory is O(chunk * h * w * C + nnz), flat in N; the product is differentiable w.r.t. both the
features and the weights.
"""
import torch


def weighted_pixel_sum(feats: torch.Tensor, pix: torch.Tensor, weight: torch.Tensor,
                       mask: torch.Tensor) -> torch.Tensor:
    """Sum over views of weighted nearest-pixel features.

    Args:
        feats (V, C, h, w) features of a chunk of views.
        pix (V, P) long flat pixel index per view and voxel.
        weight (V, P) float weights; mask (V, P) bool pairs that contribute (a masked-in pair of
        weight 0 still carries a gradient to its weight).
    Returns:
        (P, C) sum_i weight[i, p] * feats[i, :, pix[i, p]].
    """
    V, C, h, w = feats.shape
    P = pix.shape[1]
    view, vox = mask.nonzero(as_tuple=True)
    if view.numel() == 0:
        return feats.new_zeros(P, C) + 0 * feats.sum() + 0 * weight.sum()  # keep the graph
    cols = view * (h * w) + pix[view, vox]
    S = torch.sparse_coo_tensor(torch.stack([vox, cols]), weight[view, vox], (P, V * h * w),
                                check_invariants=False)
    rows = feats.permute(0, 2, 3, 1).reshape(V * h * w, C)
    return torch.sparse.mm(S, rows)
