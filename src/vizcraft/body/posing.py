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
        ids = self.vertex_ids
        self.sub_mean, self.sub_dirs = rest_mean[ids], rest_dirs[:, ids]
        self.sub_bones = a.vertex_bone_indices[ids]                        # (S, 9)
        self.sub_weights = a.vertex_bone_weights[ids].to(dt)
        # Keypoint bone moments m[j, b] = sum_v W[j, v] w[v, b] [v_v, 1], linear in lam.
        W = bm._keypoints.regression_weights.to(dt)                        # (23, V)
        J = len(bm.bone_labels)
        vb = torch.zeros(bm.n_vertices, J, dtype=dt)
        vb.scatter_add_(1, a.vertex_bone_indices, a.vertex_bone_weights.to(dt))
        A = W[:, :, None] * vb[None]                                       # (23, V, J)
        ones = torch.ones(bm.n_vertices, 1, dtype=dt)
        self.kp_mean = torch.einsum("jvb,vd->jbd", A, torch.cat([rest_mean, ones], 1))
        self.kp_dirs = torch.einsum("jvb,mvd->mjbd", A, torch.cat(
            [rest_dirs, torch.zeros(len(dirs), bm.n_vertices, 1, dtype=dt)], 2))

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

    def __call__(self, lam: torch.Tensor, rotvecs: torch.Tensor,
                 translation: torch.Tensor | None = None) -> dict[str, torch.Tensor]:
        """``vertices`` (B, S, 3) and ``keypoints`` (B, 23, 3), Y up, for PCA shapes ``lam``
        (B, M) in pose ``rotvecs`` (B, 13, 3)."""
        a = self.bm.anny
        lam = lam.to(self.bm.dtype)
        b = max(lam.shape[0], rotvecs.shape[0])
        c = self.c_mean + lam @ self.dirs
        if translation is None:
            translation = torch.zeros(rotvecs.shape[0], 3, dtype=self.bm.dtype)
        deltas = self.bm.delta_transforms(rotvecs, translation)
        rest_poses = self.rest_bone_poses(c)
        T, _ = a.get_bone_transforms(deltas, rest_poses)                  # (B, J, 4, 4)
        T = T.expand(b, -1, -1, -1)
        rest = self.sub_mean[None] + torch.einsum("bm,msd->bsd", lam, self.sub_dirs)
        rest = rest.expand(b, -1, -1)
        Ts = T[:, self.sub_bones]                                          # (B, S, 9, 4, 4)
        moved = torch.einsum("bskij,bsj->bski", Ts[..., :3, :3], rest) + Ts[..., :3, 3]
        verts = (self.sub_weights[None, :, :, None] * moved).sum(2)
        m = self.kp_mean[None] + torch.einsum("nm,mjkd->njkd", lam, self.kp_dirs)
        m = m.expand(b, -1, -1, -1)
        kps = torch.einsum("nkil,njkl->nji", T[:, :, :3, :], m)
        return {"vertices": to_y_up(verts), "keypoints": to_y_up(kps)}
