"""The Anny body model in project conventions: metres, Y up, one instance per process.

Anny works Z-up with the person facing -Y; every array this module hands out is Y-up with the
person facing +Z (glTF), converted here and nowhere else. A body is described by Anny's
blendshape coefficients ``(B, K)``; :mod:`vizcraft.body.shape_space` maps its PCA shape
coefficients onto them, so any point of the PCA space can be posed with Anny's own rig.

Pose is a reduced skeleton, as in the thesis (15 joints there): :data:`POSE_JOINTS` names the
Anny bones that move, each with a rotation vector in world-aligned axes (Y-up), plus a root
translation. Hands, toes and face stay at rest.
"""

from __future__ import annotations

import collections
import functools
import logging
import threading
import warnings

import anny
import numpy as np
import torch
from anny.models.rigged_model import RiggedModelWithLinearBlendShapes
from anny.skinning.skinning import dense_linear_blend_skinning

__all__ = [
    "LOCAL_CHANGES", "POSE_JOINTS", "PHENOTYPES", "BodyModel", "body_model", "to_y_up", "to_z_up",
    "KEYPOINTS", "axis_angle_to_matrix",
]

log = logging.getLogger(__name__)

# Anny's local shape changes that matter for girths and leg length (the phenotypes alone tie
# waist, hips and chest together too tightly to edit them separately).
LOCAL_CHANGES = (
    "measure-bust-circ-incr", "measure-underbust-circ-incr", "measure-waist-circ-incr",
    "measure-hips-circ-incr", "buttocks-volume-incr", "stomach-pregnant-incr",
    "measure-thigh-circ-incr", "measure-upperarm-circ-incr", "upperlegs-height-incr",
    "lowerlegs-height-incr", "measure-shoulder-dist-incr", "torso-muscle-pectoral-incr",
)
PHENOTYPES = ("gender", "age", "muscle", "weight", "height", "proportions")

# The bones a pose moves (thesis: 15 joints, 28 parameters; here 13 joints x 3 + translation).
POSE_JOINTS = (
    "root", "spine03", "neck01",
    "upperarm01.L", "upperarm01.R", "lowerarm01.L", "lowerarm01.R",
    "upperleg01.L", "upperleg01.R", "lowerleg01.L", "lowerleg01.R", "foot.L", "foot.R",
)

# The shoulder girdle follows the arm: this share of each upper-arm rotation is applied at the
# shoulder (shoulder01) bone, the rest at the upper arm, so raised arms do not tear the armpit
# (linear blend skinning collapses skin blended across one large joint rotation).
SHOULDER_SHARE = 0.3
# How many rest models :meth:`BodyModel.posed_vertices` keeps (each ~0.3 MB).
REST_MODELS_KEPT = 4

# Anny's COCO regressor labels, in its order (23: the 17 COCO joints plus 6 foot points).
KEYPOINTS = (
    "nose", "left_eye", "right_eye", "left_ear", "right_ear", "left_shoulder", "right_shoulder",
    "left_elbow", "right_elbow", "left_wrist", "right_wrist", "left_hip", "right_hip",
    "left_knee", "right_knee", "left_ankle", "right_ankle", "left_big_toe", "right_big_toe",
    "left_small_toe", "right_small_toe", "left_heel", "right_heel",
)

# p_yup = Z_TO_Y @ p_zup: (x, y, z) -> (x, z, -y); Anny's front (-Y) becomes +Z. Both ways
# are the last two axes swapped (AXIS_SWAP), then a sign: Y_UP_SIGNS into Y-up, Z_UP_SIGNS
# back into Z-up ((x, y, z)_yup -> (x, -z, y)_zup). Negation is exact, so indexing and
# multiplying gives the same values as building the vectors anew.
Z_TO_Y = np.array([[1.0, 0, 0], [0, 0, 1.0], [0, -1.0, 0]])
AXIS_SWAP = np.array([0, 2, 1])
Y_UP_SIGNS, Z_UP_SIGNS = np.array([1.0, 1.0, -1.0]), np.array([1.0, -1.0, 1.0])
_AXIS_SWAP_T = torch.as_tensor(AXIS_SWAP)
_Y_UP_SIGNS_T, _Z_UP_SIGNS_T = torch.as_tensor(Y_UP_SIGNS), torch.as_tensor(Z_UP_SIGNS)


def to_y_up(points: torch.Tensor) -> torch.Tensor:
    """(..., 3) Anny Z-up points -> Y-up (a rotation: lengths and volumes are unchanged)."""
    return points[..., _AXIS_SWAP_T] * _Y_UP_SIGNS_T.to(points.dtype)


def to_z_up(vectors: torch.Tensor) -> torch.Tensor:
    """(..., 3) Y-up vectors (rotation vectors, translations) -> Anny's Z-up axes."""
    return vectors[..., _AXIS_SWAP_T] * _Z_UP_SIGNS_T.to(vectors.dtype)


# [v]x = sum_c v_c B_c: CROSS_BASIS (3, 9), row c the flattened generator [e_c]x of rotations
# about axis c; <M, [e_c]x> is then the flattened M times row c
CROSS_BASIS = np.array([[0, 0, 0, 0, 0, -1, 0, 1, 0],
                        [0, 0, 1, 0, 0, 0, -1, 0, 0],
                        [0, -1, 0, 1, 0, 0, 0, 0, 0]], dtype=np.float64)
_CROSS_BASIS_T = torch.as_tensor(CROSS_BASIS)


def axis_angle_to_matrix(rotvec: torch.Tensor) -> torch.Tensor:
    """Rodrigues' formula, differentiable at zero. ``rotvec`` (..., 3) radians -> (..., 3, 3)."""
    theta2 = (rotvec * rotvec).sum(-1, keepdim=True)
    theta = torch.sqrt(theta2 + 1e-24)
    # sin(t)/t and (1-cos t)/t^2 with their Taylor series near zero (no NaN gradients).
    small = theta2 < 1e-8
    a = torch.where(small, 1 - theta2 / 6, torch.sin(theta) / theta)
    b = torch.where(small, 0.5 - theta2 / 24, (1 - torch.cos(theta)) / (theta2 + 1e-30))
    # the cross-product matrix [v]x as one product with its constant basis (fewer graph nodes
    # than stacking nine entries; the same values)
    k = (rotvec @ _CROSS_BASIS_T.to(rotvec.dtype)).reshape(*rotvec.shape[:-1], 3, 3)
    eye = torch.eye(3, dtype=rotvec.dtype, device=rotvec.device).expand_as(k)
    return eye + a[..., None] * k + b[..., None] * (k @ k)


@functools.lru_cache(maxsize=1)
def _anny():
    """The one Anny instance of this process (first build ~1-2 min, then cached on disk)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        log.info("building the Anny body model (first run only takes a minute or two)...")
        model = anny.Anny(rig="anny", topology="anny", local_changes=list(LOCAL_CHANGES),
                          skinning_method="lbs")
    model.requires_grad_(False)
    return model


class BodyModel:
    """Anny in project conventions.

    Use :func:`body_model` to get the shared instance. All tensors are float64.

    Attributes
    ----------
    faces : (F, 3) int64 numpy array of triangles.
    n_vertices : int
    bone_labels : list of Anny bone names.
    local_change_labels : list of the local changes, in Anny's order.
    """

    def __init__(self, anny_model):
        self.anny = anny_model
        self.dtype = anny_model.dtype
        self.faces = anny_model.faces.detach().cpu().numpy().astype(np.int64)
        self.n_vertices = int(anny_model.template_vertices.shape[0])
        self.bone_labels = list(anny_model.bone_labels)
        self.local_change_labels = list(anny_model.local_change_labels)
        self.phenotype_labels = list(anny_model.phenotype_labels)
        assert tuple(self.phenotype_labels) == PHENOTYPES, self.phenotype_labels
        self.pose_bone_indices = torch.tensor([self.bone_labels.index(b) for b in POSE_JOINTS])
        self._arm_joints = torch.tensor([POSE_JOINTS.index("upperarm01.L"), POSE_JOINTS.index("upperarm01.R")])
        self._shoulder_bones = torch.tensor([self.bone_labels.index("shoulder01.L"),
                                             self.bone_labels.index("shoulder01.R")])
        # (13, 1): the share of each pose joint's rotation its own bone takes (the shoulders
        # take SHOULDER_SHARE of the upper arms')
        self._joint_shares = torch.ones(len(POSE_JOINTS), 1, dtype=self.dtype)
        self._joint_shares[self._arm_joints] = 1.0 - SHOULDER_SHARE
        self._keypoints = anny.KeypointsRegressor.coco(anny_model)
        assert tuple(self._keypoints.labels) == KEYPOINTS, self._keypoints.labels
        # Dominant bone per vertex (for part-wise control points and clothing colours).
        w = anny_model.vertex_bone_weights.detach()
        idx = anny_model.vertex_bone_indices.detach()
        self.vertex_bone = idx.gather(1, w.argmax(1, keepdim=True))[:, 0].cpu().numpy()
        # (K, 3V) vertex offsets per blendshape coefficient: the rest mesh is linear in them
        self.blendshape_basis = anny_model.blendshapes.reshape(anny_model.blendshapes.shape[0], -1)
        self.n_coefficients = int(self.blendshape_basis.shape[0])
        # the last few rest models by their coefficients' bytes (:meth:`_rest_model`)
        self._rest_models: collections.OrderedDict = collections.OrderedDict()
        self._rest_lock = threading.Lock()

    # -- shape ---------------------------------------------------------------------------
    def coefficients(self, phenotypes, local_changes=None) -> torch.Tensor:
        """Blendshape coefficients ``(B, K)`` of phenotype values ``(B, 6)`` in [0, 1] (order
        :data:`PHENOTYPES`) and local changes ``(B, 12)`` in [-1, 1] (order
        :attr:`local_change_labels`; zeros when None)."""
        p = torch.as_tensor(phenotypes, dtype=self.dtype).reshape(-1, len(PHENOTYPES))
        lc = (torch.zeros(p.shape[0], len(self.local_change_labels), dtype=self.dtype)
              if local_changes is None else
              torch.as_tensor(local_changes, dtype=self.dtype).reshape(p.shape[0], -1))
        fa = torch.zeros(p.shape[0], 0, dtype=self.dtype)
        return self.anny._get_phenotype_blendshape_coefficients(p, lc, fa)

    def rest_vertices(self, coefficients: torch.Tensor) -> torch.Tensor:
        """Rest-pose (A-pose) vertices ``(B, V, 3)``, Y-up, metres, root at the origin."""
        c = torch.as_tensor(coefficients, dtype=self.dtype).reshape(-1, self.n_coefficients)
        return to_y_up(self.anny.get_rest_vertices(c))

    def flat_rest_vertices(self, coefficients: torch.Tensor) -> torch.Tensor:
        """Rest vertices in Anny's own frame, flattened ``(B, 3V)`` (for PCA)."""
        c = torch.as_tensor(coefficients, dtype=self.dtype).reshape(-1, self.n_coefficients)
        return (self.anny.template_vertices.reshape(1, -1) + c @ self.blendshape_basis)

    def coefficients_from_flat(self, flat: torch.Tensor) -> torch.Tensor:
        """Least-squares blendshape coefficients of flattened Anny-frame rest vertices
        ``(B, 3V)`` (exact for meshes in the model's span)."""
        if not hasattr(self, "_basis_pinv"):
            self._basis_pinv = torch.linalg.pinv(self.blendshape_basis)   # (3V, K)
        return (flat - self.anny.template_vertices.reshape(1, -1)) @ self._basis_pinv

    # -- pose ----------------------------------------------------------------------------
    @property
    def moving_bones(self) -> torch.Tensor:
        """Indices (15,) of the bones a pose moves, in :meth:`pose_rotations` order: the
        :data:`POSE_JOINTS` bones, then the two shoulder bones that take a share of the arms."""
        return torch.cat([self.pose_bone_indices, self._shoulder_bones])

    def pose_rotations(self, rotvecs: torch.Tensor, translation: torch.Tensor):
        """The moving bones' rotations ``(B, 15, 3, 3)`` and the root translation (B, 3), in
        Anny's Z-up world-aligned axes, from rotation vectors ``(B, len(POSE_JOINTS), 3)``
        in Y-up axes and a Y-up root translation (B, 3)."""
        rotvecs = torch.as_tensor(rotvecs, dtype=self.dtype)
        b = rotvecs.shape[0]
        rz = to_z_up(rotvecs)
        tz = to_z_up(torch.as_tensor(translation, dtype=self.dtype).reshape(b, 3))
        arm = rz[:, self._arm_joints]
        # same axis, so shoulder then upper arm compose to the full rotation
        return axis_angle_to_matrix(torch.cat([rz * self._joint_shares, SHOULDER_SHARE * arm], 1)), tz

    def delta_transforms(self, rotvecs: torch.Tensor, translation: torch.Tensor) -> torch.Tensor:
        """Anny 'local-ref' delta transforms ``(B, J, 4, 4)`` from rotation vectors
        ``(B, len(POSE_JOINTS), 3)`` in Y-up world-aligned axes and a root translation (B, 3)."""
        rot, tz = self.pose_rotations(rotvecs, translation)
        b = rot.shape[0]
        eye = torch.eye(4, dtype=self.dtype).expand(b, len(self.bone_labels), 4, 4)
        top = torch.cat([rot, torch.zeros(b, rot.shape[1], 3, 1, dtype=self.dtype)], -1)
        bottom = eye[:, :1, 3:4, :].expand(b, rot.shape[1], 1, 4)
        moved = torch.cat([top, bottom], -2).clone()
        moved[:, 0, :3, 3] = tz
        out = eye.clone()
        out[:, self.moving_bones] = moved
        return out

    def forward(self, coefficients: torch.Tensor, rotvecs: torch.Tensor | None = None,
                translation: torch.Tensor | None = None) -> dict[str, torch.Tensor]:
        """Posed body. Returns ``vertices`` (B, V, 3) and ``keypoints`` (B, 23, 3), Y-up.

        ``rotvecs`` (B, 13, 3) and ``translation`` (B, 3) default to the rest pose."""
        c = torch.as_tensor(coefficients, dtype=self.dtype).reshape(-1, self.n_coefficients)
        b = c.shape[0] if rotvecs is None else max(c.shape[0], rotvecs.shape[0])
        if rotvecs is None:
            rotvecs = torch.zeros(b, len(POSE_JOINTS), 3, dtype=self.dtype)
        if translation is None:
            translation = torch.zeros(rotvecs.shape[0], 3, dtype=self.dtype)
        deltas = self.delta_transforms(rotvecs, translation)
        out = RiggedModelWithLinearBlendShapes.forward(self.anny, deltas, c)
        keypoints = self._keypoints(out)
        return {"vertices": to_y_up(out["vertices"]), "keypoints": to_y_up(keypoints),
                "rest_vertices": to_y_up(out["rest_vertices"])}

    def posed_vertices(self, coefficients: torch.Tensor, rotvecs: torch.Tensor, vertex_ids,
                       translation: torch.Tensor | None = None) -> torch.Tensor:
        """The posed vertices ``vertex_ids`` (S,) only, ``(B, S, 3)`` Y-up: :meth:`forward`'s
        ``vertices[:, vertex_ids]`` (to round-off) without skinning the other vertices or
        regressing keypoints, for callers that need a few hundred vertices of each of many
        shapes (a reshape slider's controls)."""
        c = torch.as_tensor(coefficients, dtype=self.dtype).reshape(-1, self.n_coefficients)
        rotvecs = torch.as_tensor(rotvecs, dtype=self.dtype)
        if translation is None:
            translation = torch.zeros(rotvecs.shape[0], 3, dtype=self.dtype)
        ids = torch.as_tensor(np.asarray(vertex_ids, dtype=np.int64))
        a = self.anny
        if a._skinning_method is not dense_linear_blend_skinning:  # no per-vertex weights to pick from
            return self.forward(c, rotvecs, translation)["vertices"][:, ids]
        rest = self._rest_model(c)
        transforms, _ = a.get_bone_transforms(self.delta_transforms(rotvecs, translation), rest["rest_bone_poses"])
        rest_vertices = rest["rest_vertices"][:, ids].expand(transforms.shape[0], -1, -1)
        return to_y_up(dense_linear_blend_skinning(rest_vertices, a.dense_vertex_bone_weights[ids], transforms))

    def _rest_model(self, coefficients: torch.Tensor) -> dict[str, torch.Tensor]:
        """Anny's rest model (rest vertices and bone poses) of ``coefficients`` (B, K), kept
        for the last :data:`REST_MODELS_KEPT` coefficients: a clip's edit poses the same
        edited shape in every frame, and the rest model is a large part of what posing it costs.
        Coefficients that require gradients are not kept (their graph is the caller's)."""
        if coefficients.requires_grad:
            return self.anny.get_rest_model(coefficients)
        key = (tuple(coefficients.shape), coefficients.detach().cpu().numpy().tobytes())
        with self._rest_lock:
            rest = self._rest_models.get(key)
            if rest is not None:
                self._rest_models.move_to_end(key)
                return rest
        rest = self.anny.get_rest_model(coefficients)
        with self._rest_lock:
            self._rest_models[key] = rest
            while len(self._rest_models) > REST_MODELS_KEPT:
                self._rest_models.popitem(last=False)
        return rest

    def keypoints(self, vertices_y_up: torch.Tensor) -> torch.Tensor:
        """The 23 keypoints (B, 23, 3) regressed from any posed vertices of this topology."""
        return self._keypoints({"vertices": vertices_y_up})

    @property
    def keypoint_weights(self) -> torch.Tensor:
        """(23, V) the COCO keypoint regressor: each keypoint a weighted sum of vertices."""
        return self._keypoints.regression_weights


@functools.lru_cache(maxsize=1)
def body_model() -> BodyModel:
    """The process-wide :class:`BodyModel` (built on first use)."""
    return BodyModel(_anny())
