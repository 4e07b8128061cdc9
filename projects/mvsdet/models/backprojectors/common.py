"""The streaming accumulation shared by every back-projector.

Every lifting rule here is a weighted sum over views of one pixel feature per (view, voxel):
``out[:, p] = sum_i a_i(p) F_i[:, pix_i(p)]``. We never build the per-view (N, C, voxels) volume
of the original implementation: per chunk of views, the non-zero weights form a sparse
(voxels x chunk pixels) matrix and one sparse-dense product adds the chunk's contribution.
Memory is O(chunk * h * w * C + nnz), flat in N; the product is differentiable w.r.t. both the
features and the weights.
"""
import torch

from ...geometry import full_precision


class _SparseRowGather(torch.autograd.Function):
    """out (P, C) = S @ F with S sparse (P x R) given by (rows, cols, values), F dense (R, C).

    torch's own sparse-mm backward builds the gradient of S densely (P x R), which is the whole
    voxels-by-pixels matrix; here it is computed only at the non-zeros:
    dL/dvalue_e = <dL/dout[row_e], F[col_e]>, and dL/dF = S^T dL/dout (sparse again).
    """

    @staticmethod
    def forward(ctx, values, rows, cols, dense, num_rows):
        S = torch.sparse_coo_tensor(torch.stack([rows, cols]), values, (num_rows, dense.shape[0]),
                                    check_invariants=False)
        ctx.save_for_backward(values, rows, cols, dense)
        return torch.sparse.mm(S, dense)

    @staticmethod
    def backward(ctx, grad_out):
        values, rows, cols, dense = ctx.saved_tensors
        g_vals = g_dense = None
        if ctx.needs_input_grad[0]:
            g_vals = (grad_out[rows] * dense[cols]).sum(1)
        if ctx.needs_input_grad[3]:
            St = torch.sparse_coo_tensor(torch.stack([cols, rows]), values,
                                         (dense.shape[0], grad_out.shape[0]),
                                         check_invariants=False)
            g_dense = torch.sparse.mm(St, grad_out)
        return g_vals, None, None, g_dense, None


@full_precision  # sparse products have no half kernels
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
    dense = feats.permute(0, 2, 3, 1).reshape(V * h * w, C)
    return _SparseRowGather.apply(weight[view, vox], vox, cols, dense, P)
