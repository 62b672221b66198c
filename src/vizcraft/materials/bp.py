"""Sum-product loopy belief propagation on pairwise factor graphs, vectorised.

The graph has N variables with C states each, a positive unary potential per variable
(N, C) and F pairwise factors, factor f joining variables ``edges[f] = (i, j)`` with a
positive (C, C) potential ``pairwise[f][c_i, c_j]``.

Messages live in the log domain (so products of many messages never under- or overflow),
but each update is done as a batched matrix product in a *shifted exponential* domain: the
cavity ``log q`` of every directed edge is shifted by its own maximum, exponentiated, and
multiplied by the factor matrix (``(2F, 1, C) @ (2F, C, C)``); the log of the result is the
new message. That is exact (the shift cancels in the normalisation) and is one BLAS call
per iteration instead of an element-wise log-sum-exp over (2F, C, C).

Updates are parallel ("flooding") with damping in the log domain, ``m <- (1 - lam) m_new +
lam m_old``; the run stops when the largest change of any message, scaled to maximum 1, in
the probability domain (:func:`_message_change`) falls below ``tol`` (or after ``max_iter``
iterations; ``fixed_iterations=True`` never stops early, for benchmarks). On a tree the fixed point gives the exact marginals.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.sparse import csr_matrix

# torch is imported in the functions that use it: it adds 1.7-2.1 s (python -X importtime, on
# top of vizcraft.materials.session's own imports) to every import of this module and of
# those importing it (materials.session, evaluate, the web app's materials page), long
# before any inference needs it.

TINY = 1e-300


@dataclass
class BPResult:
    """Marginals (N, C) (rows sum to 1), iterations run, whether it converged, last max change."""

    marginals: np.ndarray
    iterations: int
    converged: bool
    max_change: float
    messages: np.ndarray | None = None


class PairwiseBP:
    """Loopy BP on a fixed graph; the directed-edge bookkeeping is prepared once.

    The loop runs on torch CPU tensors (a declared dependency): its batched matrix product
    and small element-wise kernels have less per-call overhead than numpy's on (2F, C) arrays.

    Parameters
    ----------
    n_vars : N
    edges : (F, 2) int variable pairs (i != j)
    pairwise : (F, C, C) positive potentials, rows indexed by the state of ``edges[f, 0]``
    dtype : numpy float64 (exact tests, default) or float32 (about twice as fast)
    """

    def __init__(self, n_vars: int, edges: np.ndarray, pairwise: np.ndarray | None, dtype=np.float64,
                 shared: np.ndarray | None = None, is_shared: np.ndarray | None = None):
        """``shared`` (C, C), symmetric, with ``is_shared`` (F,) bool: those factors all have this
        potential (their ``pairwise`` entries are ignored; ``pairwise`` may then hold only the
        other factors, in order). Their messages are one dense GEMM ``q @ shared`` instead of a
        batched product: the similar-shape factors of a query all share ``rho_mat^beta``."""
        import torch

        self.n = int(n_vars)
        self.edges = np.asarray(edges, np.int64).reshape(-1, 2)
        F = len(self.edges)
        self.F = F
        is_shared = np.zeros(F, bool) if is_shared is None or shared is None else np.asarray(is_shared, bool)
        if shared is not None and pairwise is not None and len(pairwise) == F:
            pairwise = np.asarray(pairwise)[~is_shared]
        if pairwise is None:
            pairwise = np.zeros((0, len(shared), len(shared)))
        pairwise = np.asarray(pairwise, np.float64)
        C = len(shared) if shared is not None else (pairwise.shape[1] if F else 0)
        self.C = C
        own = np.flatnonzero(~is_shared)
        shr = np.flatnonzero(is_shared)
        # directed edges ordered [own i->j, own j->i, shared i->j, shared j->i]
        order = np.concatenate([own, shr]) if F else np.zeros(0, np.int64)
        self.edges = self.edges[order]
        self.n_own = len(own)
        self.shared = None if shared is None or not len(shr) else \
            torch.from_numpy(np.ascontiguousarray(shared, dtype=np.dtype(dtype)))
        self.order = order
        self.tdtype = torch.float32 if np.dtype(dtype) == np.float32 else torch.float64
        # directed edges: own factors first (i -> j uses psi, j -> i uses psi.T: source state on
        # rows), then the shared ones
        e_own, e_shr = self.edges[:self.n_own], self.edges[self.n_own:]
        src = np.concatenate([e_own[:, 0], e_own[:, 1], e_shr[:, 0], e_shr[:, 1]])
        dst = np.concatenate([e_own[:, 1], e_own[:, 0], e_shr[:, 1], e_shr[:, 0]])
        no, ns = self.n_own, len(e_shr)
        rev = np.concatenate([np.arange(no, 2 * no), np.arange(no),
                              2 * no + np.arange(ns, 2 * ns), 2 * no + np.arange(ns)])
        self.n_own_dir = 2 * no
        self.src, self.dst, self.rev = (torch.from_numpy(a.astype(np.int64)) for a in (src, dst, rev))
        mats = np.concatenate([pairwise, pairwise.transpose(0, 2, 1)]) if no else np.zeros((0, max(C, 1), max(C, 1)))
        self.matrices = torch.from_numpy(np.ascontiguousarray(mats, dtype=np.dtype(dtype)))
        # incidence (N, 2F): sums each variable's incoming messages in one sparse product
        # (torch's index_add with repeated indices is serial and slow on CPU)
        self.incoming = csr_matrix((np.ones(2 * F, np.dtype(dtype)), (dst, np.arange(2 * F))), shape=(self.n, 2 * F))

    def run(self, unary: np.ndarray, max_iter: int = 100, damping: float = 0.5, tol: float = 1e-6,
            fixed_iterations: bool = False, init: np.ndarray | None = None, keep_messages: bool = False) -> BPResult:
        """Run BP from uniform messages (or ``init`` (2F, C) log messages as a previous run returned them).

        Parameters
        ----------
        unary : (N, C) positive unary potentials
        max_iter, damping, tol : iteration cap, damping factor in [0, 1), convergence threshold
            on the largest change of a normalised log message
        fixed_iterations : run exactly ``max_iter`` iterations (no convergence test)
        """
        import torch

        unary = np.asarray(unary, np.float64)
        log_unary_np = np.log(np.maximum(unary, TINY))
        if self.F == 0:
            return BPResult(_normalise(log_unary_np), 0, True, 0.0)
        log_unary = torch.from_numpy(log_unary_np).to(self.tdtype)
        C = unary.shape[1]
        log_msg = torch.zeros((2 * self.F, C), dtype=self.tdtype) if init is None \
            else torch.from_numpy(np.asarray(init)).to(self.tdtype).clone()
        # one intra-op thread: the tensors are small, and on a loaded machine torch's thread
        # pool costs more than it gains (measured 10-50x slower per kernel on 2 busy cores)
        threads = torch.get_num_threads()
        torch.set_num_threads(1)
        try:
            return self._loop(log_unary, log_msg, C, max_iter, damping, tol, fixed_iterations, keep_messages)
        finally:
            torch.set_num_threads(threads)

    def _loop(self, log_unary, log_msg, C, max_iter, damping, tol, fixed_iterations, keep_messages) -> BPResult:
        import torch

        change, it, converged = float("inf"), 0, False
        tiny = torch.finfo(self.tdtype).tiny
        with torch.no_grad():
            for it in range(1, max_iter + 1):
                belief = torch.from_numpy(self.incoming @ log_msg.numpy()).add_(log_unary)
                cavity = belief.index_select(0, self.src).sub_(log_msg.index_select(0, self.rev))
                q = cavity.sub_(cavity.amax(1, keepdim=True)).exp_()        # per-message shift
                if self.shared is None:
                    out = torch.bmm(q[:, None, :], self.matrices)[:, 0, :]
                else:
                    k = self.n_own_dir
                    out = torch.cat([torch.bmm(q[:k, None, :], self.matrices)[:, 0, :], q[k:] @ self.shared])
                # no re-normalisation needed: q's max is 1, so log(out) stays within
                # [log(tiny), log(C max psi)] and scales cancel in the beliefs
                new = out.clamp_min_(tiny).log_()
                if damping > 0:
                    new = torch.lerp(log_msg, new, 1.0 - damping)
                if not fixed_iterations or it == max_iter:
                    change = _message_change(new, log_msg)
                log_msg = new
                if not fixed_iterations and change < tol:
                    converged = True
                    break
            belief = log_unary + torch.from_numpy(self.incoming @ log_msg.numpy())
        return BPResult(_normalise(belief.double().numpy()), it, converged or change < tol, change,
                        log_msg.double().numpy() if keep_messages else None)


def _message_change(new, old) -> float:
    """Largest change of a message, each scaled to maximum 1, in the probability domain.

    Not the change of the log messages: states a message all but rules out sit hundreds of
    log units below its maximum, where they swing by whole units from one iteration to the
    next without moving any belief (measured on the shared models: log changes of 0.1-1.6
    after 400 iterations at any damping on 5 of 67 development objects, whose beliefs had
    long settled).
    """
    # clamped at e^-40 (far below any tolerance): exp of the ruled-out states' log values
    # gives float32 denormals, which made this test 8 ms of a 10 ms iteration on (2310, 100)
    a = (new - new.amax(1, keepdim=True)).clamp_min_(-40.0).exp_()
    b = (old - old.amax(1, keepdim=True)).clamp_min_(-40.0).exp_()
    return float((a - b).abs_().max())


def _normalise(log_belief: np.ndarray) -> np.ndarray:
    b = np.asarray(log_belief, np.float64)
    b = np.exp(b - b.max(1, keepdims=True))
    return b / b.sum(1, keepdims=True)


def loopy_bp(unary: np.ndarray, edges: np.ndarray, pairwise: np.ndarray, **kwargs) -> BPResult:
    """One-shot :class:`PairwiseBP` run; see :meth:`PairwiseBP.run` for the options."""
    unary = np.asarray(unary, float)
    return PairwiseBP(len(unary), edges, pairwise).run(unary, **kwargs)


def brute_force_marginals(unary: np.ndarray, edges: np.ndarray, pairwise: np.ndarray) -> np.ndarray:
    """Exact marginals (N, C) by enumerating all C^N states (small graphs only: tests)."""
    unary = np.asarray(unary, float)
    n, c = unary.shape
    states = np.stack(np.meshgrid(*[np.arange(c)] * n, indexing="ij"), -1).reshape(-1, n)
    logp = np.log(unary[np.arange(n), states]).sum(1)
    for (i, j), psi in zip(np.asarray(edges).reshape(-1, 2), pairwise):
        logp += np.log(psi[states[:, i], states[:, j]])
    p = np.exp(logp - logp.max())
    p /= p.sum()
    out = np.zeros((n, c))
    for v in range(n):
        out[v] = np.bincount(states[:, v], weights=p, minlength=c)
    return out
