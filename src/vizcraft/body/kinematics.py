"""The main bones' forward kinematics as one autograd node, computed in numpy.

The fitter poses the body hundreds of times a frame, and each time the chain from the 13
rotation vectors to the 15 moving bones' world transforms (:meth:`MainBones.posed` after
:meth:`BodyModel.pose_rotations`) is ~60 torch operations on 3x3 and 3x4 matrices, forward
and backward. At these sizes each torch operation costs far more in dispatch than in
arithmetic: the chain took 1.6 ms of a ~5 ms iteration. Here the same arithmetic runs in
numpy, whose small-array operations cost a few microseconds, and its gradient is written
out by hand (reverse mode through Rodrigues' formula, the axis changes and the chain of
products), so that autograd sees one node.

:func:`posed_bones` gives what ``rig.posed(K, *bm.pose_rotations(rotvecs, translation))``
gives, to round-off, with gradients for the rotation vectors, the shape's rest transforms
``K`` and the root translation (tested against autograd through the torch version).
"""

from __future__ import annotations

import numpy as np
import torch

from .model import AXIS_SWAP, CROSS_BASIS, SHOULDER_SHARE, Y_UP_SIGNS, Z_UP_SIGNS

__all__ = ["posed_bones", "rodrigues", "rodrigues_backward"]

_SMALL = 1e-8          # theta^2 below which Rodrigues' coefficients use their series (as model.py)
_SMALL_GRAD = 1e-6     # ... and their derivatives (cancellation in the closed forms below 1e-3 rad)


def _cross(v: np.ndarray) -> np.ndarray:
    """Cross-product matrices (..., 3, 3) of vectors (..., 3)."""
    return (v @ CROSS_BASIS).reshape(*v.shape[:-1], 3, 3)


def _vee_skew(m: np.ndarray) -> np.ndarray:
    """``<M, [e_i]x>`` for i = x, y, z: (M21 - M12, M02 - M20, M10 - M01), of (..., 3, 3)."""
    return m.reshape(*m.shape[:-2], 9) @ CROSS_BASIS.T


def rodrigues(v: np.ndarray):
    """Rotation matrices (..., 3, 3) of rotation vectors ``v`` (..., 3) radians, with what
    :func:`rodrigues_backward` needs: ``R = I + a K + b K^2``, ``K = [v]x``, ``a = sin t / t``,
    ``b = (1 - cos t) / t^2`` (the same formula and series as
    :func:`~vizcraft.body.model.axis_angle_to_matrix`).

    >>> R, _ = rodrigues(np.array([0.0, 0.0, np.pi / 2]))
    >>> np.round(R @ [1.0, 0.0, 0.0], 12).tolist()
    [0.0, 1.0, 0.0]
    """
    t2 = (v * v).sum(-1)
    t = np.sqrt(t2 + 1e-24)              # >= 1e-12: no division by zero below
    small = t2 < _SMALL
    sin_t, cos_t = np.sin(t), np.cos(t)
    a = np.where(small, 1 - t2 / 6, sin_t / t)
    b = np.where(small, 0.5 - t2 / 24, (1 - cos_t) / (t2 + 1e-30))
    k = _cross(v)
    kk = k @ k
    R = k * a[..., None, None] + kk * b[..., None, None]
    R[..., _DIAGONAL, _DIAGONAL] += 1.0
    return R, (v, t, t2, a, b, k, kk, sin_t, cos_t)


def rodrigues_backward(grad_R: np.ndarray, saved) -> np.ndarray:
    """The gradient (..., 3) with respect to the rotation vectors of a loss whose gradient
    with respect to :func:`rodrigues`' matrices is ``grad_R`` (..., 3, 3)."""
    v, t, t2, a, b, k, kk, sin_t, cos_t = saved
    small = t2 < _SMALL_GRAD
    t2_safe = np.maximum(t2, _SMALL_GRAD)   # the closed forms' values where small are unused
    # a'(t)/t and b'(t)/t: the derivatives of a and b along v are these times v
    da = np.where(small, -1.0 / 3 + t2 / 30, (t * cos_t - sin_t) / (t * t2_safe))
    db = np.where(small, -1.0 / 12 + t2 / 180, (t * sin_t - 2 * (1 - cos_t)) / (t2_safe * t2_safe))
    g_k = (grad_R * k).sum((-1, -2))
    g_kk = (grad_R * kk).sum((-1, -2))
    # d(K^2)/dv_i = E_i K + K E_i, so <G, d(K^2)/dv_i> = <G K^T + K^T G, E_i>, K^T = -K
    g_sq = _vee_skew(grad_R @ k + k @ grad_R)
    return (da * g_k + db * g_kk)[..., None] * v + a[..., None] * _vee_skew(grad_R) - b[..., None] * g_sq


_DIAGONAL = np.arange(3)


class _PosedBones(torch.autograd.Function):
    """See :func:`posed_bones`; ``rig`` holds the rig's constants (:func:`_rig_arrays`)."""

    @staticmethod
    def forward(ctx, rotvecs, K, translation, rig):
        order, Um, levels, ancestor, arm, share = rig
        rv, Kn, tr = rotvecs.detach().numpy(), K.detach().numpy(), translation.detach().numpy()
        B = max(rv.shape[0], Kn.shape[0])
        rz, tz = _to_z_up(rv), _to_z_up(tr)
        # the shoulders take a share of the upper arms' rotation (same axis: they compose)
        vecs = np.concatenate([rz * share, SHOULDER_SHARE * rz[:, arm]], 1)      # (B, 15, 3)
        R, saved_r = rodrigues(vecs)
        E = np.broadcast_to(np.swapaxes(Um, -1, -2) @ R[:, order] @ Um, (B,) + R.shape[1:])
        KR = np.broadcast_to(Kn[..., :3], (B,) + Kn.shape[1:2] + (3, 3))
        Kt = np.broadcast_to(Kn[..., 3:], (B,) + Kn.shape[1:2] + (3, 1))
        KE_R = KR @ E
        W = np.empty((B, len(order), 3, 4))
        W[:, 0, :, :3] = E[:, 0]
        W[:, 0, :, 3] = (Um[0].T @ tz[..., None])[..., 0]
        for level in levels:                     # W_c = W_a [K_c E_c | K_c t]
            a = W[:, ancestor[level]]
            W[:, level, :, :3] = a[..., :3] @ KE_R[:, level]
            W[:, level, :, 3:] = a[..., :3] @ Kt[:, level] + a[..., 3:]
        ctx.saved = (saved_r, E, KR, KE_R, Kt, W, rig, Kn.shape[0], rv.shape[0], tr.shape[0])
        return torch.from_numpy(W)

    @staticmethod
    @torch.autograd.function.once_differentiable
    def backward(ctx, grad_W):
        saved_r, E, KR, KE_R, Kt, W, rig, n_k, n_rot, n_tr = ctx.saved
        order, Um, levels, ancestor, arm, share = rig
        G = grad_W.numpy().copy()                                               # (B, 15, 3, 4)
        g_KE_R, g_Kt = np.zeros_like(KE_R), np.zeros_like(Kt)
        for level in reversed(levels):           # children first: their ancestors gather
            anc = ancestor[level]
            a_R_t = np.swapaxes(W[:, anc, :, :3], -1, -2)
            Gc = G[:, level]
            g_KE_R[:, level] = a_R_t @ Gc[..., :3]
            g_Kt[:, level] = a_R_t @ Gc[..., 3:]
            g_a = np.concatenate([Gc[..., :3] @ np.swapaxes(KE_R[:, level], -1, -2)
                                  + Gc[..., 3:] @ np.swapaxes(Kt[:, level], -1, -2), Gc[..., 3:]], -1)
            np.add.at(G, (slice(None), anc), g_a)       # siblings share an ancestor
        g_rot = g_K = g_t = None
        if ctx.needs_input_grad[1]:
            g_K = np.zeros(G.shape)
            g_K[:, 1:, :, :3] = g_KE_R[:, 1:] @ np.swapaxes(E[:, 1:], -1, -2)
            g_K[:, 1:, :, 3:] = g_Kt[:, 1:]
            g_K = torch.from_numpy(summed_to_batch(g_K, n_k))
        if ctx.needs_input_grad[2]:
            g_t = torch.from_numpy(summed_to_batch(_from_z_up((Um[0] @ G[:, 0, :, 3:])[..., 0]), n_tr))
        if ctx.needs_input_grad[0]:
            g_E = np.concatenate([G[:, :1, :, :3], np.swapaxes(KR[:, 1:], -1, -2) @ g_KE_R[:, 1:]], 1)
            g_R = np.empty_like(g_E)
            g_R[:, order] = Um @ g_E @ np.swapaxes(Um, -1, -2)
            g_vecs = rodrigues_backward(g_R, saved_r)                           # (B, 15, 3)
            n = len(share)
            g_rz = g_vecs[:, :n] * share
            np.add.at(g_rz, (slice(None), arm), SHOULDER_SHARE * g_vecs[:, n:])
            g_rot = torch.from_numpy(summed_to_batch(_from_z_up(g_rz), n_rot))
        return g_rot, g_K, g_t, None


def summed_to_batch(g: np.ndarray, n: int) -> np.ndarray:
    """A batch's gradient (B, ...) summed back to an input broadcast from ``n`` = 1 rows
    (``n`` = B: as it is). Shared by the numpy autograd nodes here and in ``skinning``."""
    return g.sum(0, keepdims=True) if n == 1 and g.shape[0] > 1 else g


def _to_z_up(v: np.ndarray) -> np.ndarray:
    """:func:`~vizcraft.body.model.to_z_up` of numpy vectors."""
    return v[..., AXIS_SWAP] * Z_UP_SIGNS


def _from_z_up(g: np.ndarray) -> np.ndarray:
    """The gradient with respect to Y-up vectors of one with respect to their Z-up forms
    (:func:`_to_z_up`): the map is a rotation, so its transpose is the way back to Y-up."""
    return g[..., AXIS_SWAP] * Y_UP_SIGNS


def _rig_arrays(rig, bm) -> tuple:
    """The constants of :class:`~vizcraft.body.posing.MainBones` ``rig`` as numpy arrays."""
    if not hasattr(rig, "_numpy"):
        rig._numpy = (rig.order.numpy(), rig.U[rig.moving].numpy(), [lv.numpy() for lv in rig.levels],
                      rig.ancestor.numpy(), bm._arm_joints.numpy(), bm._joint_shares.numpy())
    return rig._numpy


def posed_bones(rig, bm, K: torch.Tensor, rotvecs: torch.Tensor, translation: torch.Tensor) -> torch.Tensor:
    """World transforms (B, 15, 3, 4) of ``rig``'s moving bones: the same as
    ``rig.posed(K, *bm.pose_rotations(rotvecs, translation))`` (see
    :meth:`~vizcraft.body.posing.MainBones.posed`), as one autograd node.

    ``K`` (1 or B, 15, 3, 4): each moving bone's rest pose relative to its moving ancestor
    (the shape's, :meth:`~vizcraft.body.posing.MainBones.shape_transforms`); ``rotvecs``
    (B, 13, 3) Y-up rotation vectors; ``translation`` (B or 1, 3) the Y-up root translation.
    Float64 tensors on the CPU (as the body model's).
    """
    return _PosedBones.apply(rotvecs.to(torch.float64), K.to(torch.float64),
                             translation.to(torch.float64).reshape(-1, 3), _rig_arrays(rig, bm))
