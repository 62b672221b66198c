"""Linear blend skinning for the fitter, as autograd nodes computed in numpy and scipy.

The fitter poses a few thousand vertices hundreds of times a frame. In torch, each
product here is a batched matrix product whose backward runs on transposed operands, which
costs several times its forward at these sizes (a (2,000, 104) weight matrix times the
bones' (104, 12) transforms: ~0.7 ms forward and ~0.5 ms backward inside a fit). Anny's
vertices hang on 2.5 bones on average (9 at most), so the blend is a sparse product, and
numpy and scipy do these small products with a few microseconds of overhead each:

* :func:`skin` blends bone transforms (B, J, 3, 4) by sparse weights and applies them to
  rest vertices (B, N, 3), with gradients for both (the shape-fitting path, and the whole
  mesh for the outline search, where it replaces a (13,718, 104) dense product);
* :func:`held_products` is the held-shape posing's (3, G*4) x (G*4, N) products
  (:meth:`~vizcraft.body.posing.FastPoser._pose_held`), with the gradient for the rows.

Both equal the dense torch arithmetic to round-off (tested).
"""

from __future__ import annotations

import numpy as np
import scipy.sparse
import torch

from .kinematics import summed_to_batch

__all__ = ["held_products", "homogeneous", "skin", "sparse_weights"]


def sparse_weights(bone_indices: np.ndarray, bone_weights: np.ndarray, n_bones: int):
    """Skinning weights of N vertices as sparse (N, J) and (J, N) CSR matrices, from each
    vertex's bone indices and weights (N, k) (Anny's ``vertex_bone_indices`` and
    ``vertex_bone_weights``; zero weights are dropped, repeated bones add up)."""
    idx = np.asarray(bone_indices, np.int64)
    w = np.asarray(bone_weights, np.float64)
    rows = np.repeat(np.arange(len(idx)), idx.shape[1])
    keep = w.ravel() != 0
    m = scipy.sparse.csr_matrix((w.ravel()[keep], (rows[keep], idx.ravel()[keep])), shape=(len(idx), n_bones))
    m.sum_duplicates()
    return m, m.T.tocsr()


def _dense(grad: torch.Tensor) -> np.ndarray:
    """An incoming gradient as an array BLAS can take (a sum's gradient arrives expanded,
    with zero strides, which numpy's products would loop over element by element)."""
    g = grad.numpy()
    return np.ascontiguousarray(g) if 0 in g.strides else g


def homogeneous(points: np.ndarray, w: float = 1.0) -> np.ndarray:
    """Points (..., 3) with a fourth coordinate ``w`` appended (1: positions; 0: directions)."""
    return np.concatenate([points, np.full(points.shape[:-1] + (1,), w)], -1)


class _Skin(torch.autograd.Function):
    """See :func:`skin`."""

    @staticmethod
    def forward(ctx, T34, rest, weights, weights_t):
        Tn, rn = T34.detach().numpy(), rest.detach().numpy()
        n_bones = Tn.shape[1]
        blended = np.stack([weights @ t.reshape(n_bones, 12) for t in Tn]).reshape(len(Tn), -1, 3, 4)
        b = max(len(Tn), len(rn))
        bl = np.broadcast_to(blended, (b,) + blended.shape[1:])
        r1 = homogeneous(rn)
        r1 = np.broadcast_to(r1, (b,) + r1.shape[1:])
        ctx.saved = (bl, r1, weights_t, len(Tn), len(rn))
        # einsum, not products and a sum over the last axis: 32 us against 230 (2,000 vertices)
        return torch.from_numpy(np.einsum("bnij,bnj->bni", bl, r1))

    @staticmethod
    @torch.autograd.function.once_differentiable
    def backward(ctx, grad):
        bl, r1, weights_t, n_t, n_r = ctx.saved
        g = _dense(grad)                                                    # (B, N, 3)
        g_T = g_rest = None
        if ctx.needs_input_grad[0]:
            g_bl = summed_to_batch(g[..., :, None] * r1[:, :, None, :], n_t)     # (B, N, 3, 4)
            g_T = torch.from_numpy(np.stack([weights_t @ x.reshape(-1, 12) for x in g_bl]).reshape(n_t, -1, 3, 4))
        if ctx.needs_input_grad[1]:
            g_rest = torch.from_numpy(summed_to_batch(np.einsum("bnij,bni->bnj", bl[..., :3], g), n_r))
        return g_T, g_rest, None, None


def skin(T34: torch.Tensor, rest: torch.Tensor, weights) -> torch.Tensor:
    """Linear blend skinning: rest vertices ``rest`` (B, N, 3) moved by bone transforms
    ``T34`` (B, J, 3, 4) (either batch may be 1) blended by ``weights``, the vertices'
    :func:`sparse_weights`. Returns (B, N, 3); differentiable in ``T34`` and ``rest``."""
    return _Skin.apply(T34, rest, *weights)


class _HeldProducts(torch.autograd.Function):
    """See :func:`held_products`."""

    @staticmethod
    def forward(ctx, rows, *grouped):
        ctx.set_materialize_grads(False)
        r = rows.detach().numpy()
        ctx.grouped, ctx.n_rows = [g.numpy() for g in grouped], rows.shape[0]
        return tuple(torch.from_numpy(np.swapaxes(r @ g, -1, -2)) for g in ctx.grouped)

    @staticmethod
    @torch.autograd.function.once_differentiable
    def backward(ctx, *grads):
        total = None
        for grad, g in zip(grads, ctx.grouped):
            if grad is not None:          # an output the energy did not use has none
                term = np.swapaxes(_dense(grad), -1, -2) @ np.swapaxes(g, -1, -2)
                total = term if total is None else total + term
        none = [None] * len(grads)
        return (None if total is None else torch.from_numpy(summed_to_batch(total, ctx.n_rows)), *none)


def held_products(rows: torch.Tensor, *grouped: torch.Tensor) -> tuple[torch.Tensor, ...]:
    """``rows`` (B, 3, K) times each constant ``grouped`` (Bs, K, N) (Bs 1 or B), as points
    (B, N, 3): the held-shape posing's products (:meth:`~vizcraft.body.posing.FastPoser.
    _pose_held`). Torch's batched product took ~60 us forward and ~250 backward on
    (3, 60) x (60, 2,000) here, numpy's 34 and 50. The constants take no gradient."""
    return _HeldProducts.apply(rows, *grouped)
