"""Fast differentiable posing of PCA bodies: a vertex subset and the keypoints only.

Fitting and tracking evaluate the body hundreds of times per frame but need only a few
thousand vertices (for the silhouette) and the 23 keypoints. :class:`FastPoser` poses exactly
those with Anny's own rest skeleton, forward kinematics and skinning weights:

* rest positions of the subset are linear in the PCA coefficients (precomputed basis);
* keypoints are linear in the posed vertices and those are linear in the bone transforms, so
  ``kp_j = sum_b T_b m_jb`` with per-keypoint bone moments ``m_jb = sum_v W_jv w_vb [v_v, 1]``,
  themselves linear in the PCA coefficients (exact, no full-mesh skinning).

Everything is exact up to round-off against :meth:`BodyModel.forward` (tested).
"""

from __future__ import annotations

import numpy as np
import torch

from .model import BodyModel, body_model, to_y_up
from .shape_space import ShapeSpace, shape_space

__all__ = ["FastPoser"]


class FastPoser:
    """Pose ``vertex_ids`` and the keypoints of PCA bodies ``lam`` (B, M).

    Example
    -------
    >>> poser = FastPoser(np.arange(0, 13718, 5))
    >>> out = poser(torch.zeros(1, 20), torch.zeros(1, 13, 3))
    >>> out["vertices"].shape[1] == len(range(0, 13718, 5))
    True
    """

    def __init__(self, vertex_ids, space: ShapeSpace | None = None, model: BodyModel | None = None):
        self.bm = bm = model or body_model()
        self.sp = sp = space or shape_space()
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
        W = bm._keypoints.regression_weights.to(dt)                        # (23, V)
        vb = self._dense_weights(torch.arange(bm.n_vertices))
        A = W[:, :, None] * vb[None]                                       # (23, V, J)
        ones = torch.ones(bm.n_vertices, 1, dtype=dt)
        self.kp_mean = torch.einsum("jvb,vd->jbd", A, torch.cat([rest_mean, ones], 1))
        self.kp_dirs = torch.einsum("jvb,mvd->mjbd", A, torch.cat(
            [rest_dirs, torch.zeros(len(dirs), bm.n_vertices, 1, dtype=dt)], 2))

    def _dense_weights(self, ids: torch.Tensor) -> torch.Tensor:
        a = self.bm.anny
        return torch.zeros(len(ids), len(self.bm.bone_labels), dtype=self.bm.dtype).scatter_add_(
            1, a.vertex_bone_indices[ids], a.vertex_bone_weights[ids].to(self.bm.dtype))

    def vertex_set(self, vertex_ids) -> dict[str, torch.Tensor]:
        """What posing vertices ``vertex_ids`` (S,) needs: their rest positions (mean and PCA
        directions) and skinning weights as a dense (S, J) matrix - blending the bone
        transforms is then one matrix product (and so is its gradient), not a gather of nine
        transforms per vertex. Pass it to :meth:`pose` as ``extra``."""
        ids = torch.as_tensor(np.asarray(vertex_ids, np.int64))
        return {"ids": ids, "mean": self._rest_mean[ids], "dirs": self._rest_dirs[:, ids],
                "weights": self._dense_weights(ids)}

    def all_vertices(self) -> dict[str, torch.Tensor]:
        """The :meth:`vertex_set` of the whole mesh (built once)."""
        if not hasattr(self, "_all"):
            self._all = self.vertex_set(np.arange(self.bm.n_vertices))
        return self._all

    def rest_bone_poses(self, c: torch.Tensor) -> torch.Tensor:
        """Anny's rest bone poses (B, J, 4, 4) of coefficients ``c`` without the full mesh."""
        import roma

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

    def shape_state(self, lam: torch.Tensor) -> dict[str, torch.Tensor]:
        """Everything about PCA shapes ``lam`` (B, M) that posing needs: rest bone poses, the
        subset's rest vertices and the keypoints' bone moments. Compute it once (under
        ``torch.no_grad()``) while the shape is held and pass it to :meth:`pose`."""
        lam = lam.to(self.bm.dtype)
        c = self.c_mean + lam @ self.dirs
        return {"lam": lam, "rest_poses": self.rest_bone_poses(c), "rest": self._rest_of(self.subset, lam),
                "moments": self.kp_mean[None] + torch.einsum("nm,mjkd->njkd", lam, self.kp_dirs)}

    @staticmethod
    def _rest_of(vertex_set: dict, lam: torch.Tensor) -> torch.Tensor:
        return vertex_set["mean"][None] + torch.einsum("bm,msd->bsd", lam, vertex_set["dirs"])

    @staticmethod
    def _skin(T34: torch.Tensor, weights: torch.Tensor, rest: torch.Tensor) -> torch.Tensor:
        """Linear blend skinning of rest vertices (B, S, 3) by bone transforms (B, J, 3, 4)."""
        b = max(T34.shape[0], rest.shape[0])
        blended = torch.einsum("sj,bjk->bsk", weights, T34.flatten(2))
        blended = blended.reshape(*blended.shape[:2], 3, 4).expand(b, -1, -1, -1)
        return torch.einsum("bsij,bsj->bsi", blended[..., :3], rest.expand(b, -1, -1)) + blended[..., 3]

    def pose(self, state: dict[str, torch.Tensor], rotvecs: torch.Tensor,
             translation: torch.Tensor | None = None, extra: dict | None = None) -> dict[str, torch.Tensor]:
        """``vertices`` (B, S, 3) and ``keypoints`` (B, 23, 3), Y up, of the shapes in
        ``state`` (:meth:`shape_state`) in poses ``rotvecs`` (B, 13, 3); with ``extra`` (a
        :meth:`vertex_set`), also ``extra`` (B, E, 3), those vertices posed alike."""
        m = state["moments"]
        if translation is None:
            translation = torch.zeros(rotvecs.shape[0], 3, dtype=self.bm.dtype)
        deltas = self.bm.delta_transforms(rotvecs, translation)
        T, _ = self.bm.anny.get_bone_transforms(deltas, state["rest_poses"])   # (B, J, 4, 4)
        T34 = T[:, :, :3, :]
        verts = self._skin(T34, self.subset["weights"], state["rest"])
        # kp_j = sum_k T_k m_jk: one product over (bone, homogeneous coordinate)
        b, n_bones = verts.shape[0], T34.shape[1]
        kps = torch.matmul(m.expand(b, -1, -1, -1).reshape(b, m.shape[1], n_bones * 4),
                           T34.transpose(-1, -2).reshape(T34.shape[0], n_bones * 4, 3))
        out = {"vertices": to_y_up(verts), "keypoints": to_y_up(kps)}
        if extra is not None:
            out["extra"] = to_y_up(self._skin(T34, extra["weights"], self._rest_of(extra, state["lam"])))
        return out

    def __call__(self, lam: torch.Tensor, rotvecs: torch.Tensor,
                 translation: torch.Tensor | None = None) -> dict[str, torch.Tensor]:
        """``vertices`` (B, S, 3) and ``keypoints`` (B, 23, 3), Y up, for PCA shapes ``lam``
        (B, M) in pose ``rotvecs`` (B, 13, 3)."""
        return self.pose(self.shape_state(lam), rotvecs, translation)
