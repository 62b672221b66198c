"""Fast differentiable posing of PCA bodies: a vertex subset and the keypoints only.

Fitting and tracking evaluate the body hundreds of times per frame but need only a few
thousand vertices (for the silhouette) and the 23 keypoints. :class:`FastPoser` poses exactly
those with Anny's own rest skeleton, forward kinematics and skinning weights, and does the
per-pose work on the 15 bones a pose moves only (:class:`MainBones`), not Anny's 104:

* rest positions of the subset are linear in the PCA coefficients (precomputed basis);
* a bone that no pose moves keeps its rest placement relative to the nearest moving bone at
  or above it, so its skinning transform is that bone's posed transform times an offset of
  the shape alone (``T_b = W_group(b) S_b``): only the 15 moving bones are chained per pose;
* the rest skeleton's world poses, which those offsets need, have a closed form (no chain
  over Anny's 17 levels);
* skinning weights are sparse (a vertex hangs on 2.5 bones on average), so blending the
  bone transforms is one sparse product, forward and backward (:mod:`~vizcraft.body.
  skinning`, autograd nodes computed in numpy and scipy);
* keypoints are linear in the posed vertices and those are linear in the bone transforms, so
  ``kp_j = sum_b T_b m_jb`` with per-keypoint bone moments ``m_jb = sum_v W_jv w_vb [v_v, 1]``,
  themselves linear in the PCA coefficients (exact, no full-mesh skinning).

Everything is exact up to round-off against :meth:`BodyModel.forward` (tested).
"""

from __future__ import annotations

import numpy as np
import roma
import scipy.sparse
import torch

from .kinematics import posed_bones
from .model import _AXIS_SWAP_T, _Y_UP_SIGNS_T, BodyModel, body_model
from .shape_space import ShapeSpace, shape_space
from .skinning import held_products, homogeneous, skin, sparse_weights

__all__ = ["FastPoser", "MainBones"]

GROUPED_MAX_VERTICES = 4000   # larger vertex sets skip the held-shape grouping (see _pose_held)


def _keypoint_moments(regressor: np.ndarray, weights, points: np.ndarray) -> np.ndarray:
    """``m[s, j, b] = sum_v R[j, v] w[v, b] p[s, v]``: the keypoint regressor ``regressor``
    (23, V) dense, the skinning weights ``weights`` (V, J) sparse, per-vertex 4-vectors
    ``points`` (S, V, 4) (homogeneous rest positions, or PCA directions padded with 0).
    Returns (S, 23, J, 4). Sparse: the dense (23, V, J) product of regressor and weights
    would take 260 MB and ~0.4 s (13,718 vertices, 104 bones)."""
    coo = weights.tocoo()
    n_sets, n_vertices, _ = points.shape
    n_bones = weights.shape[1]
    # rows: vertices; columns: (set, bone, coordinate); one entry per weight and coordinate
    cols = (np.arange(n_sets)[:, None, None] * n_bones * 4 + coo.col[None, :, None] * 4
            + np.arange(4)[None, None, :])                                    # (S, nnz, 4)
    vals = coo.data[None, :, None] * points[:, coo.row, :]                    # (S, nnz, 4)
    rows = np.broadcast_to(coo.row[None, :, None], cols.shape)
    spread = scipy.sparse.csr_matrix((vals.ravel(), (rows.ravel(), cols.ravel())),
                                     shape=(n_vertices, n_sets * n_bones * 4))
    moments = np.asarray((spread.T @ regressor.T).T)                         # (23, S*J*4)
    return moments.reshape(len(regressor), n_sets, n_bones, 4).transpose(1, 0, 2, 3)


def _compose(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Rigid transforms (..., 3, 4) ``a`` after ``b``: ``a`` times ``b`` made homogeneous
    (one product, which keeps the fitter's graph small)."""
    bottom = _HOMOGENEOUS_ROW.to(b.dtype).expand(*b.shape[:-2], 1, 4)
    return a @ torch.cat([b, bottom], -2)


_HOMOGENEOUS_ROW = torch.tensor([[0.0, 0.0, 0.0, 1.0]], dtype=torch.float64)


def _invert(a: torch.Tensor) -> torch.Tensor:
    """Inverse of rigid transforms (..., 3, 4) (or (..., 4, 4), read as their top rows)."""
    rt = a[..., :3, :3].transpose(-1, -2)
    return torch.cat([rt, -rt @ a[..., :3, 3:]], -1)


def _y_up_rows(transforms: torch.Tensor) -> torch.Tensor:
    """Transforms (..., 3, 4) that map into Anny's Z-up world, made to map into Y-up: the
    same as :func:`~vizcraft.body.model.to_y_up` on every posed point, applied once to the
    transforms instead (one node of the fitter's graph, not one for each point set; equal to
    the last bit)."""
    return transforms[..., _AXIS_SWAP_T, :] * _Y_UP_SIGNS_T.to(transforms.dtype)[:, None]


def _linear_in(coefficients: torch.Tensor, directions: torch.Tensor) -> torch.Tensor:
    """``sum_m c_bm D_m...`` for coefficients (B, M) and directions (M, ...): one matrix
    product over the flattened directions (einsum's permutes and copies cost more than the
    product at these sizes, in the forward and the backward pass alike)."""
    flat = directions.reshape(directions.shape[0], -1)
    return (coefficients @ flat).reshape(coefficients.shape[0], *directions.shape[1:])


class MainBones:
    """The bones a pose moves and how Anny's other bones hang from them (shape-independent).

    ``moving`` (15,): the moving bones (:meth:`BodyModel.moving_bones`) ordered by depth, so
    each one's moving ancestor comes before it; ``order``: their positions in
    :meth:`BodyModel.pose_rotations`; ``group`` (J,): for every bone, the position in
    ``moving`` of the nearest moving bone at or above it; ``ancestor`` (15,): each moving
    bone's nearest moving strict ancestor (-1 for the root); ``levels``: positions in
    ``moving`` by depth below the root.
    """

    def __init__(self, bm: BodyModel):
        a = bm.anny
        parents = [int(p) for p in a.bone_parents]
        moving = [int(b) for b in bm.moving_bones]
        pos = {b: i for i, b in enumerate(moving)}
        group = {}

        def nearest(b: int) -> int:            # nearest moving bone at or above b
            if b not in group:
                group[b] = b if b in pos else nearest(parents[b])
            return group[b]

        depth = {}

        def depth_of(b: int) -> int:
            if b not in depth:
                depth[b] = 0 if parents[b] < 0 else 1 + depth_of(nearest(parents[b]))
            return depth[b]

        ranked = sorted(moving, key=depth_of)
        assert depth_of(ranked[0]) == 0 and ranked[0] == 0, "the root must be a moving bone"
        where = {b: i for i, b in enumerate(ranked)}
        n_bones = len(parents)
        self.moving = torch.tensor(ranked)
        self.order = torch.tensor([pos[b] for b in ranked])
        self.group = torch.tensor([where[nearest(b)] for b in range(n_bones)])
        self.ancestor = torch.tensor([-1] + [where[nearest(parents[b])] for b in ranked[1:]])
        self.levels = [torch.tensor([i for i, b in enumerate(ranked) if depth_of(b) == d])
                       for d in range(1, max(depth_of(b) for b in ranked) + 1)]
        self.parent = torch.tensor([max(p, 0) for p in parents])
        # path[c, e] = 1 when bone e (not the root) lies on the path from the root to c
        path = torch.zeros(n_bones, n_bones, dtype=bm.dtype)
        for c in range(n_bones):
            e = c
            while parents[e] >= 0:
                path[c, e] = 1.0
                e = parents[e]
        self.path = path
        self.U = a.reference_bone_orientations.to(bm.dtype)            # (J, 3, 3)

    def rest_world(self, rest_poses: torch.Tensor) -> torch.Tensor:
        """World poses (B, J, 3, 4) of the bones for identity deltas ('local-ref'), from the
        rest bone poses (B, J, 4, 4): a bone's orientation is ``U_0^T U_c``; its head is the
        sum over the edges of its path of ``U_0^T A_p (h_c - h_p)``, with ``A_p = U_p R_p^T``
        (``A_0 = I``), which is what Anny's chain of products gives."""
        R, h = rest_poses[..., :3, :3], rest_poses[..., :3, 3]
        U, u0t = self.U, self.U[0].transpose(-1, -2)
        A = U @ R.transpose(-1, -2)
        A = torch.cat([torch.eye(3, dtype=R.dtype).expand_as(A[..., :1, :, :]), A[..., 1:, :, :]], -3)
        edge = (u0t @ A[..., self.parent, :, :] @ (h - h[..., self.parent, :])[..., None])[..., 0]
        heads = self.path @ edge                                        # (B, J, 3)
        rot = (u0t @ U).expand(*rest_poses.shape[:-2], 3, 3)
        return torch.cat([rot, heads[..., None]], -1)

    def shape_transforms(self, rest_poses: torch.Tensor):
        """``(S, K)`` for rest bone poses (B, J, 4, 4): S (B, J, 3, 4), each bone's skinning
        transform relative to its group's posed transform (``T_b = W_group(b) S_b``), and K
        (B, 15, 3, 4), each moving bone's rest pose relative to its moving ancestor's."""
        W0 = self.rest_world(rest_poses)
        W0m = W0[..., self.moving, :, :]
        inv_m = _invert(W0m)
        S = _compose(_compose(inv_m[..., self.group, :, :], W0), _invert(rest_poses))
        K = _compose(inv_m[..., self.ancestor.clamp_min(0), :, :], W0m)
        return S, K

    def posed(self, K: torch.Tensor, rotations: torch.Tensor, root_translation: torch.Tensor) -> torch.Tensor:
        """Posed world transforms (B, 15, 3, 4) of the moving bones: ``W_c = W_a K_c E_c``,
        ``E_c = [U_c^T D_c U_c | U_c^T d_c]`` the delta in the bone's reference axes.
        ``rotations`` (B, 15, 3, 3) in :meth:`BodyModel.pose_rotations` order.

        The posers use :func:`~vizcraft.body.kinematics.posed_bones`, the same arithmetic
        as one hand-differentiated node; this is its reference (tested against it)."""
        D = rotations[:, self.order]
        Um = self.U[self.moving]
        E_rot = Um.transpose(-1, -2) @ D @ Um
        root = torch.cat([E_rot[:, :1], (Um[0].transpose(-1, -2) @ root_translation[..., None])[:, None]], -1)
        KE = torch.cat([K[..., :3] @ E_rot, K[..., 3:].expand(*E_rot.shape[:-1], 1)], -1)
        W = root
        for level in self.levels:
            W = torch.cat([W, _compose(W[:, self.ancestor[level]], KE[:, level])], 1)
        return W


class FastPoser:
    """Pose ``vertex_ids`` and the keypoints of PCA bodies ``lam`` (B, M).

    Example
    -------
    >>> poser = FastPoser(np.arange(0, 13718, 5))
    >>> out = poser(torch.zeros(1, 20), torch.zeros(1, 13, 3))
    >>> out["vertices"].shape[1] == len(range(0, 13718, 5))
    True
    """

    def __init__(self, vertex_ids, space: ShapeSpace | None = None, model: BodyModel | None = None,
                 keypoint_weights: torch.Tensor | None = None):
        """``keypoint_weights`` (23, V): the keypoint regressor (default Anny's COCO one; e.g.
        :func:`~vizcraft.body.detector_keypoints.detector_regressor`)."""
        self.bm = bm = model or body_model()
        self.sp = sp = space or shape_space()
        self.rig = MainBones(bm)
        # (G, J): 1 where bone j hangs from moving bone g (for the held-shape path)
        self._group_of_bone = torch.nn.functional.one_hot(self.rig.group, len(self.rig.moving)).T.to(bm.dtype)
        a = bm.anny
        dt = bm.dtype
        self.vertex_ids = torch.as_tensor(np.asarray(vertex_ids, np.int64))
        basis = a.blendshapes                                              # (K, V, 3)
        dirs = torch.as_tensor(sp.directions, dtype=dt)                    # (M, K)
        c_mean = torch.as_tensor(sp.mean_coefficients, dtype=dt)
        self.c_mean, self.dirs = c_mean, dirs
        rest_mean = a.template_vertices + torch.einsum("k,kvd->vd", c_mean, basis)   # (V, 3)
        rest_dirs = torch.einsum("mk,kvd->mvd", dirs, basis)                         # (M, V, 3)
        self._rest_mean, self._rest_dirs = rest_mean, rest_dirs
        self.subset = self.vertex_set(self.vertex_ids)
        # Keypoint bone moments m[j, b] = sum_v W[j, v] w[v, b] [v_v, 1], linear in lam.
        W = (bm.keypoint_weights if keypoint_weights is None else keypoint_weights).to(dt)   # (23, V)
        n_bones = len(bm.bone_labels)
        everyone = sparse_weights(a.vertex_bone_indices.numpy(), a.vertex_bone_weights.numpy(), n_bones)[0]
        self.kp_mean = torch.from_numpy(_keypoint_moments(
            W.numpy(), everyone, homogeneous(rest_mean.numpy())[None]))[0]     # (23, J, 4)
        # contiguous: a permuted view would be copied again at every product with the shape
        # (1 ms a shape-fitting iteration)
        self.kp_dirs = torch.from_numpy(np.ascontiguousarray(_keypoint_moments(
            W.numpy(), everyone, homogeneous(rest_dirs.numpy(), 0.0))))

    def vertex_set(self, vertex_ids) -> dict:
        """What posing vertices ``vertex_ids`` (S,) needs: their rest positions (mean and PCA
        directions) and skinning weights as sparse matrices (:func:`~vizcraft.body.skinning.
        sparse_weights`: a vertex hangs on 2.5 bones on average, and blending the bone
        transforms is then a sparse product, forward and backward). Pass it to :meth:`pose`
        as ``extra``."""
        ids = torch.as_tensor(np.asarray(vertex_ids, np.int64))
        a = self.bm.anny
        return {"ids": ids, "mean": self._rest_mean[ids], "dirs": self._rest_dirs[:, ids],
                "sparse": sparse_weights(a.vertex_bone_indices[ids].numpy(),
                                         a.vertex_bone_weights[ids].numpy(), len(self.bm.bone_labels))}

    def all_vertices(self) -> dict[str, torch.Tensor]:
        """The :meth:`vertex_set` of the whole mesh (built once)."""
        if not hasattr(self, "_all"):
            self._all = self.vertex_set(np.arange(self.bm.n_vertices))
        return self._all

    def rest_bone_poses(self, c: torch.Tensor) -> torch.Tensor:
        """Anny's rest bone poses (B, J, 4, 4) of coefficients ``c`` without the full mesh."""
        a = self.bm.anny
        heads = a.template_bone_heads[None] + torch.einsum("cpd,bc->bpd", a.bone_heads_blendshapes, c)
        M = a.bone_template_orientation_matrices[None] + torch.einsum(
            "ba,akij->bkij", c, a.bone_orientation_blendshapes)
        R = roma.special_procrustes(M)
        if a.rest_orientation_refiner is not None:
            R = a.rest_orientation_refiner(R, heads)
        poses = roma.Rigid(linear=R, translation=heads).to_homogeneous()
        if a.root_identity_orientation:
            poses = poses.clone()
            poses[:, 0, :3, :3] = torch.eye(3, dtype=poses.dtype)
        return poses

    def skeleton(self, lam: torch.Tensor):
        """The main bones' rest transforms ``(S, K)`` (:meth:`MainBones.shape_transforms`)
        of PCA shapes ``lam`` (B, M)."""
        return self.rig.shape_transforms(self.rest_bone_poses(self.c_mean + lam.to(self.bm.dtype) @ self.dirs))

    def linear_skeleton(self, lam0: torch.Tensor, step: float = 1e-5) -> dict[str, torch.Tensor]:
        """:meth:`skeleton` near the shape ``lam0`` (M,) to first order (forward differences
        of ``step`` standard deviations), for :meth:`shape_state`. The bone heads are linear
        in the shape and the orientations nearly so: a shape 0.1 (0.3) standard deviations
        from ``lam0`` in every component poses within 0.04 (0.3) mm of the exact skeleton's,
        at a fraction of its cost and gradient."""
        with torch.no_grad():
            lam0 = lam0.detach().to(self.bm.dtype).reshape(-1)
            h = step * torch.as_tensor(self.sp.stdev, dtype=self.bm.dtype)
            S, K = self.skeleton(torch.cat([lam0[None], lam0[None] + torch.diag(h)]))
            return {"lam0": lam0, "S": S[:1], "K": K[:1],
                    "dS": (S[1:] - S[:1]) / h[:, None, None, None], "dK": (K[1:] - K[:1]) / h[:, None, None, None]}

    def shape_state(self, lam: torch.Tensor, skeleton: dict | None = None) -> dict[str, torch.Tensor]:
        """Everything about PCA shapes ``lam`` (B, M) that posing needs: the main bones' rest
        transforms (:meth:`skeleton`, or its first-order ``skeleton`` from
        :meth:`linear_skeleton`), the subset's rest vertices and the keypoints' bone moments.
        Compute it once (under ``torch.no_grad()``) while the shape is held and pass it to
        :meth:`pose`."""
        lam = lam.to(self.bm.dtype)
        if skeleton is None:
            S, K = self.skeleton(lam)
        else:
            d = lam - skeleton["lam0"]
            S = skeleton["S"] + _linear_in(d, skeleton["dS"])
            K = skeleton["K"] + _linear_in(d, skeleton["dK"])
        return {"lam": lam, "S": S, "K": K, "rest": self._rest_of(self.subset, lam),
                "moments": self.kp_mean[None] + _linear_in(lam, self.kp_dirs)}

    @staticmethod
    def _rest_of(vertex_set: dict, lam: torch.Tensor) -> torch.Tensor:
        return vertex_set["mean"][None] + _linear_in(lam, vertex_set["dirs"])


    def bone_transforms(self, state: dict[str, torch.Tensor], rotvecs: torch.Tensor,
                        translation: torch.Tensor | None = None) -> torch.Tensor:
        """Skinning transforms (B, J, 3, 4) of all Anny's bones for the shapes in ``state``
        in poses ``rotvecs`` (B, 13, 3): each bone's is its moving group's posed transform
        times its rest offset (``T_b = W_group(b) S_b``)."""
        W = self._posed_bones(state, rotvecs, translation)
        return _compose(W[:, self.rig.group], state["S"])

    def _posed_bones(self, state: dict, rotvecs: torch.Tensor, translation: torch.Tensor | None) -> torch.Tensor:
        """The moving bones' world transforms (B, 15, 3, 4): :meth:`MainBones.posed` of
        :meth:`BodyModel.pose_rotations`, as one numpy-computed autograd node
        (:func:`~vizcraft.body.kinematics.posed_bones`)."""
        if translation is None:
            translation = torch.zeros(rotvecs.shape[0], 3, dtype=self.bm.dtype)
        return posed_bones(self.rig, self.bm, state["K"], rotvecs, translation)

    def pose(self, state: dict[str, torch.Tensor], rotvecs: torch.Tensor,
             translation: torch.Tensor | None = None, extra: dict | None = None,
             vertices: bool = True) -> dict[str, torch.Tensor]:
        """``vertices`` (B, S, 3) and ``keypoints`` (B, 23, 3), Y up, of the shapes in
        ``state`` (:meth:`shape_state`) in poses ``rotvecs`` (B, 13, 3); with ``extra`` (a
        :meth:`vertex_set`), also ``extra`` (B, E, 3), those vertices posed alike.
        ``vertices=False`` leaves the subset's vertices out (keypoints and ``extra`` only).

        A state without gradients (a held shape: the tracker's every frame after the shape
        phase) takes :meth:`_pose_held`, the same result from the 15 moving bones alone."""
        if not any(state[k].requires_grad for k in ("S", "K", "rest", "moments")):
            return self._pose_held(state, rotvecs, translation, extra, vertices)
        m = state["moments"]
        T34 = _y_up_rows(self.bone_transforms(state, rotvecs, translation))
        # kp_j = sum_k T_k m_jk: one product over (bone, homogeneous coordinate)
        b, n_bones = max(T34.shape[0], m.shape[0]), T34.shape[1]
        kps = torch.matmul(m.expand(b, -1, -1, -1).reshape(b, m.shape[1], n_bones * 4),
                           T34.transpose(-1, -2).reshape(T34.shape[0], n_bones * 4, 3))
        out = {"keypoints": kps}
        if vertices:
            out["vertices"] = skin(T34, state["rest"], self.subset["sparse"])
        if extra is not None:
            out["extra"] = skin(T34, self._rest_of(extra, state["lam"]), extra["sparse"])
        return out

    def _pose_held(self, state: dict, rotvecs: torch.Tensor, translation: torch.Tensor | None,
                   extra: dict | None, vertices: bool) -> dict[str, torch.Tensor]:
        """:meth:`pose` for a fixed shape. Every bone's transform is its group's posed one
        times a shape-only offset, ``T_b = W_g S_b``, so a skinned vertex is
        ``sum_g W_g u_g`` with ``u_g = sum_{b in g} w_b S_b [v, 1]``: 15 transforms a vertex
        instead of Anny's 104, the ``u_g`` computed once per shape (:meth:`_grouped`). On
        the tracker's 2,000 vertices and 400 outline vertices, a forward and backward pass
        took 2.8 ms instead of 4.1 (one thread, a microbenchmark)."""
        W = self._posed_bones(state, rotvecs, translation)                   # (B, G, 3, 4)
        Wy = _y_up_rows(W)
        # the points as (B, 3, N) products of (3, G*4) and (G*4, N), then viewed as (B, N, 3):
        # BLAS multiplies an (N, G*4) matrix by a 3-column one ~3x slower (2,000 vertices:
        # 231 us forward against 65, 389 against 187 with the backward)
        rows = Wy.permute(0, 2, 1, 3).reshape(W.shape[0], 3, -1)            # (B, 3, G*4)
        names = ["keypoints"] + (["vertices"] if vertices else [])
        sets = ["moments"] + (["subset"] if vertices else [])
        large = extra is not None and len(extra["ids"]) > GROUPED_MAX_VERTICES
        if extra is not None and not large:
            names.append("extra")
            sets.append(extra)
        out = dict(zip(names, held_products(rows, *[self._grouped(state, what) for what in sets])))
        if large:
            # a set this large is posed a few times at most (the fitter's whole mesh, for the
            # outline render): grouping it would cost more than skinning it
            T34 = _compose(Wy[:, self.rig.group], state["S"])
            out["extra"] = skin(T34, self._rest_of(extra, state["lam"]), extra["sparse"])
        return out

    def _grouped(self, state: dict, what) -> torch.Tensor:
        """The per-group homogeneous vectors (B, G*4, N) of :meth:`_pose_held` for the
        keypoints' moments ("moments"), the subset ("subset") or a :meth:`vertex_set`,
        cached in ``state`` (the outline's vertex sets change as the pose does: the four
        used last are kept, which covers the fitter's outline and feature-track sets)."""
        cache = state.setdefault("_grouped", {})
        key = what if isinstance(what, str) else id(what)
        hit = cache.pop(key, None)
        if hit is not None and (isinstance(what, str) or hit[0] is what):
            cache[key] = hit                                                # most recent last
            return hit[1]
        S = state["S"]                                                      # (Bs, J, 3, 4)
        n_groups = len(self.rig.moving)
        if what == "moments":
            m = state["moments"]                                            # (Bs, 23, J, 4)
            xyz = (S[:, None, :, :, :3] * m[..., None, :3]).sum(-1) + S[:, None, :, :, 3] * m[..., 3:]
            parts = torch.cat([xyz, m[..., 3:]], -1)                        # S_b m_jb: (Bs, 23, J, 4)
            grouped = torch.zeros(*parts.shape[:2], n_groups, 4, dtype=parts.dtype).index_add_(
                2, self.rig.group, parts)
        else:
            vs = self.subset if what == "subset" else what
            rest = state["rest"] if what == "subset" else self._rest_of(vs, state["lam"])   # (Bs, N, 3)
            weights = vs["sparse"][0]                                       # (N, J)
            one_hot = self._group_of_bone.T.numpy()                         # (J, G)
            # each vertex's blend of its group's offsets, sum_{b in g} w_b S_b: one sparse
            # product per shape
            by_group = one_hot[None, :, :, None] * S.flatten(2).numpy()[:, :, None, :]   # (Bs, J, G, 12)
            A = np.stack([weights @ x.reshape(len(one_hot), -1) for x in by_group])
            A = A.reshape(*rest.shape[:2], n_groups, 3, 4)
            xyz = np.einsum("bngij,bnj->bngi", A, homogeneous(rest.numpy()))    # (Bs, N, G, 3)
            mass = np.broadcast_to(weights @ one_hot, xyz.shape[:3])
            grouped = torch.from_numpy(np.concatenate([xyz, mass[..., None]], -1))
        grouped = grouped.reshape(*grouped.shape[:2], n_groups * 4).transpose(1, 2).contiguous()
        if not isinstance(what, str):
            for old in [k for k in cache if not isinstance(k, str)][:-4]:   # keep the last used few
                del cache[old]
        cache[key] = (what, grouped)
        return grouped

    def __call__(self, lam: torch.Tensor, rotvecs: torch.Tensor,
                 translation: torch.Tensor | None = None) -> dict[str, torch.Tensor]:
        """``vertices`` (B, S, 3) and ``keypoints`` (B, 23, 3), Y up, for PCA shapes ``lam``
        (B, M) in pose ``rotvecs`` (B, 13, 3)."""
        return self.pose(self.shape_state(lam), rotvecs, translation)
