"""Bodies as glTF 2.0 binaries (.glb): the mesh on Anny's skeleton, skinned, posed or animated.

A file holds one skinned mesh (positions, unit normals, triangle indices, ``JOINTS_n`` /
``WEIGHTS_n``), Anny's 104 bones as a node hierarchy (the joint ``root`` at the scene's root,
each node's translation and rotation its rest or posed transform relative to its parent), a
skin (the joints and their inverse bind matrices: the inverses of the bones' rest world
transforms) and, for a tracked clip, one animation: per keyframe a rotation for every bone
that moves and the root's translation, linearly interpolated.

Everything is in the project's frame, which is glTF's: metres, Y up, the person facing +Z,
the feet of the rest pose at y = 0 (:meth:`~vizcraft.body.edit.Body.rest_mesh`). Skinning the
file's rest mesh with its own joints reproduces the project's posed body
(:func:`~vizcraft.body.edit.pose_body`) to float32 round-off when every one of Anny's bone
influences is kept (``max_influences=None``: up to 9 a vertex, in sets of four). Many engines
read only the first set of four, so the default keeps each vertex's four largest weights,
renormalised to sum to one; that moves a few vertices near the joints by millimetres in a
strong pose (``tests/body/test_export.py`` measures it).

Example
-------
``export_body(Body.default())`` is the default body's GLB bytes; the influences it keeps:

>>> idx, w = limit_influences(np.array([[3, 5, 3, 7, 2, 9]]), np.array([[0.3, 0.1, 0.2, 0.2, 0.1, 0.1]]))
>>> idx.tolist(), np.round(w, 3).tolist()
([[3, 7, 5, 2]], [[0.556, 0.222, 0.111, 0.111]])
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pygltflib
import torch
import trimesh
from scipy.spatial.transform import Rotation

from .. import __version__
from .edit import Body
from .model import POSE_JOINTS, Z_TO_Y, body_model

__all__ = ["Skeleton", "BodyAnimation", "body_to_glb", "export_body", "body_skeleton", "body_poses",
           "limit_influences", "vertex_normals", "local_transforms", "INFLUENCES_PER_SET"]

# glTF's JOINTS_n / WEIGHTS_n attributes hold four influences each
INFLUENCES_PER_SET = 4

# Anny's Z-up axes -> the project's (and glTF's) Y-up, as a 4x4 transform
_Z_TO_Y4 = np.eye(4)
_Z_TO_Y4[:3, :3] = Z_TO_Y

_SKIN_COLOUR = (0.80, 0.62, 0.52, 1.0)


@dataclass
class Skeleton:
    """A joint hierarchy.

    names : J joint names; parents : (J,) int, each joint's parent index (-1 for the root,
    parents before children); rest : (J, 4, 4) each joint's rest world transform (rigid,
    metres, Y up).
    """
    names: list[str]
    parents: np.ndarray
    rest: np.ndarray


@dataclass
class BodyAnimation:
    """Keyframes of a skeleton: ``times`` (F,) seconds, strictly increasing; ``poses``
    (F, J, 4, 4) the joints' world transforms at each keyframe (rigid, metres, Y up)."""
    times: np.ndarray
    poses: np.ndarray


def local_transforms(world: np.ndarray, parents: np.ndarray) -> np.ndarray:
    """Each joint's transform relative to its parent ``(..., J, 4, 4)`` from world transforms
    ``world`` (..., J, 4, 4) (rigid); the root's is its world transform."""
    world = np.asarray(world, float)
    parents = np.asarray(parents)
    local = world.copy()
    child = parents >= 0
    parent_world = world[..., parents[child], :, :]
    inv = np.linalg.inv(parent_world)
    local[..., child, :, :] = inv @ world[..., child, :, :]
    return local


def vertex_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Unit vertex normals (V, 3) (trimesh's, float64); a vertex on no face, or only on
    degenerate ones, gets +Y (glTF requires unit normals)."""
    n = np.array(trimesh.Trimesh(vertices, faces, process=False).vertex_normals, float)
    length = np.linalg.norm(n, axis=1, keepdims=True)
    return np.where(length > 0.5, n / np.maximum(length, 1e-30), [0.0, 1.0, 0.0])


def limit_influences(indices: np.ndarray, weights: np.ndarray, max_influences: int | None = INFLUENCES_PER_SET):
    """Per-vertex joint influences in glTF's sets of four: ``(V, n)`` joint indices and
    weights, ``n`` the smallest multiple of four holding ``max_influences`` (None: all
    influences of ``indices`` / ``weights`` (V, k)). Each vertex keeps its largest weights,
    renormalised to sum to one, in decreasing order; unused slots have joint 0, weight 0.
    Repeated joints of a vertex are merged first."""
    idx = np.asarray(indices, np.int64)
    w = np.asarray(weights, float).copy()
    if idx.shape != w.shape or idx.ndim != 2:
        raise ValueError(f"joint indices {idx.shape} and weights {w.shape} must be the same (V, k)")
    if max_influences is not None and max_influences < 1:
        raise ValueError(f"max_influences must be at least 1, not {max_influences}")
    # merge repeated joints: add each slot's weight into the first slot of the same joint
    for a in range(idx.shape[1]):
        for b in range(a + 1, idx.shape[1]):
            same = (idx[:, a] == idx[:, b]) & (w[:, b] != 0)
            w[same, a] += w[same, b]
            w[same, b] = 0.0
    w[w < 0] = 0.0
    keep = idx.shape[1] if max_influences is None else min(max_influences, idx.shape[1])
    used = int((w > 0).sum(1).max(initial=1))
    keep = max(1, min(keep, used))
    order = np.argsort(-w, axis=1, kind="stable")[:, :keep]
    w_kept = np.take_along_axis(w, order, 1)
    idx_kept = np.take_along_axis(idx, order, 1)
    total = w_kept.sum(1, keepdims=True)
    if (total <= 0).any():
        raise ValueError(f"{int((total <= 0).sum())} vertices have no positive joint weight")
    w_kept = w_kept / total
    idx_kept[w_kept == 0] = 0
    n = INFLUENCES_PER_SET * math.ceil(keep / INFLUENCES_PER_SET)
    out_idx = np.zeros((len(idx), n), np.int64)
    out_w = np.zeros((len(idx), n))
    out_idx[:, :keep], out_w[:, :keep] = idx_kept, w_kept
    return out_idx, out_w


# -- Anny ---------------------------------------------------------------------------------

def _to_y_up_transforms(t: np.ndarray) -> np.ndarray:
    """Anny's Z-up transforms (..., 4, 4) in Y-up axes (a change of frame: A T A^T)."""
    return _Z_TO_Y4 @ t @ _Z_TO_Y4.T


def body_skeleton(coefficients: np.ndarray) -> tuple[Skeleton, np.ndarray, np.ndarray]:
    """The skeleton of the body of Anny blendshape ``coefficients`` (K,), its rest vertices
    (V, 3) and the lift (3,) that puts the rest pose's feet at y = 0 (already applied to both;
    metres, Y up)."""
    bm = body_model()
    with torch.no_grad():
        rest = bm.anny.get_rest_model(torch.as_tensor(np.asarray(coefficients, float))[None])
    vertices = rest["rest_vertices"][0].numpy() @ Z_TO_Y.T
    lift = np.array([0.0, -vertices[:, 1].min(), 0.0])
    world = _to_y_up_transforms(rest["rest_bone_poses"][0].numpy())
    world[:, :3, 3] += lift
    parents = np.asarray(bm.anny.bone_parents, np.int64)
    return Skeleton(list(bm.bone_labels), parents, world), vertices + lift, lift


def body_poses(coefficients: np.ndarray, rotvecs: np.ndarray, translation: np.ndarray | None = None,
               batch: int = 256, progress=None) -> np.ndarray:
    """The bones' world transforms (F, J, 4, 4) (metres, Y up, rest feet at y = 0) of the
    body of ``coefficients`` (K,) in F poses: ``rotvecs`` (F, 13, 3) the
    :data:`~vizcraft.body.model.POSE_JOINTS` rotation vectors, ``translation`` (F, 3) the
    root's (zeros when None), as :func:`~vizcraft.body.edit.pose_body` poses the body.
    ``batch`` poses are evaluated at a time (~5 ms a pose), ``progress(done, total)`` called
    after each batch."""
    bm = body_model()
    rotvecs = np.asarray(rotvecs, float).reshape(-1, len(POSE_JOINTS), 3)
    translation = (np.zeros((len(rotvecs), 3)) if translation is None
                   else np.asarray(translation, float).reshape(len(rotvecs), 3))
    c = torch.as_tensor(np.asarray(coefficients, float))[None]
    out = []
    with torch.no_grad():
        rest = bm.anny.get_rest_model(c)
        lift = -(rest["rest_vertices"][0].numpy() @ Z_TO_Y.T)[:, 1].min()
        for start in range(0, len(rotvecs), batch):
            deltas = bm.delta_transforms(torch.as_tensor(rotvecs[start:start + batch]),
                                         torch.as_tensor(translation[start:start + batch]))
            _, posed = bm.anny.get_bone_transforms(deltas, rest["rest_bone_poses"])
            out.append(_to_y_up_transforms(posed.numpy()))
            if progress is not None:
                progress(min(start + batch, len(rotvecs)), len(rotvecs))
    poses = np.concatenate(out) if out else np.zeros((0, len(bm.bone_labels), 4, 4))
    poses[..., 1, 3] += lift
    return poses


def export_body(body: Body, rotvecs: np.ndarray | None = None, translation: np.ndarray | None = None,
                times: np.ndarray | None = None, max_influences: int | None = INFLUENCES_PER_SET,
                name: str = "body", progress=None) -> bytes:
    """A body as GLB bytes (see the module's docstring).

    ``rotvecs`` None: the rest pose; (13, 3) (and ``translation`` (3,)): the nodes posed so;
    (F, 13, 3) with ``times`` (F,) seconds (and ``translation`` (F, 3)): an animation with one
    keyframe per pose, the nodes at rest. ``max_influences``: bone influences kept a vertex
    (None: all of Anny's). ``progress(done, total)`` follows the posing of an animation."""
    skeleton, vertices, _ = body_skeleton(body.coefficients)
    bm = body_model()
    idx, w = limit_influences(bm.anny.vertex_bone_indices.numpy(), bm.anny.vertex_bone_weights.numpy(),
                              max_influences)
    pose = animation = None
    if rotvecs is not None:
        rotvecs = np.asarray(rotvecs, float)
        if times is None:
            if rotvecs.shape != (len(POSE_JOINTS), 3):
                raise ValueError(f"one pose's rotation vectors must be ({len(POSE_JOINTS)}, 3), not {rotvecs.shape}")
            pose = body_poses(body.coefficients, rotvecs[None],
                              None if translation is None else np.asarray(translation, float)[None])[0]
        else:
            times = np.asarray(times, float)
            if rotvecs.ndim != 3 or len(rotvecs) != len(times):
                raise ValueError(f"an animation needs one pose (13, 3) per keyframe time: rotation vectors "
                                 f"{rotvecs.shape}, {len(times)} times")
            animation = BodyAnimation(times, body_poses(body.coefficients, rotvecs, translation, progress=progress))
    return body_to_glb(vertices, bm.faces, skeleton, idx, w, pose=pose, animation=animation, name=name,
                       extras={"vizcraft": {"body": body.source}})


# -- glTF ---------------------------------------------------------------------------------

class _Buffer:
    """The binary chunk: each accessor's data in a bufferView of its own, 4-byte aligned."""

    def __init__(self, gltf: pygltflib.GLTF2):
        self.gltf, self.chunks, self.length = gltf, [], 0

    def add(self, data: np.ndarray, component: int, kind: str, target: int | None = None,
            min_max: bool = False) -> int:
        raw = np.ascontiguousarray(data).tobytes()
        view = pygltflib.BufferView(buffer=0, byteOffset=self.length, byteLength=len(raw), target=target)
        self.gltf.bufferViews.append(view)
        pad = -len(raw) % 4
        self.chunks.append(raw + b"\0" * pad)
        self.length += len(raw) + pad
        count = len(data)
        acc = pygltflib.Accessor(bufferView=len(self.gltf.bufferViews) - 1, componentType=component,
                                 count=count, type=kind)
        if min_max:
            flat = np.asarray(data).reshape(count, -1)
            acc.min, acc.max = flat.min(0).tolist(), flat.max(0).tolist()
        self.gltf.accessors.append(acc)
        return len(self.gltf.accessors) - 1

    def blob(self) -> bytes:
        return b"".join(self.chunks)


def _trs(local: np.ndarray) -> tuple[list[float], list[float]]:
    """Translation and unit quaternion (x, y, z, w) of a rigid transform (4, 4)."""
    return local[:3, 3].tolist(), Rotation.from_matrix(local[:3, :3]).as_quat().tolist()


def _continuous_quaternions(q: np.ndarray) -> np.ndarray:
    """Quaternions (F, J, 4) with each keyframe's sign flipped to lie on its predecessor's
    side, so that interpolation takes the short way."""
    q = q.copy()
    for k in range(1, len(q)):
        flip = (q[k] * q[k - 1]).sum(-1) < 0
        q[k, flip] *= -1
    return q


def body_to_glb(vertices: np.ndarray, faces: np.ndarray, skeleton: Skeleton, joint_indices: np.ndarray,
                joint_weights: np.ndarray, pose: np.ndarray | None = None,
                animation: BodyAnimation | None = None, name: str = "body", extras: dict | None = None) -> bytes:
    """A skinned mesh as GLB bytes.

    vertices (V, 3) the rest mesh (metres, Y up), bound to ``skeleton``'s rest pose;
    faces (F, 3); joint_indices / joint_weights (V, 4n) per-vertex influences in sets of four
    (:func:`limit_influences`); pose (J, 4, 4) the joints' world transforms the nodes are put
    in (None: the rest pose); animation: keyframes of the joints (the nodes stay at ``pose``);
    extras: JSON stored in the scene's ``extras``.
    """
    vertices = np.asarray(vertices, float)
    faces = np.asarray(faces, np.int64)
    parents = np.asarray(skeleton.parents, np.int64)
    n_joints = len(skeleton.names)
    joint_indices = np.asarray(joint_indices, np.int64)
    joint_weights = np.asarray(joint_weights, float)
    if vertices.ndim != 2 or vertices.shape[1] != 3 or faces.ndim != 2 or faces.shape[1] != 3:
        raise ValueError(f"vertices {vertices.shape} and faces {faces.shape} must be (V, 3) and (F, 3)")
    if faces.min() < 0 or faces.max() >= len(vertices):
        raise ValueError(f"faces index vertices 0..{len(vertices) - 1}, found {faces.min()}..{faces.max()}")
    if joint_indices.shape != joint_weights.shape or joint_indices.shape[0] != len(vertices) \
            or joint_indices.shape[1] % INFLUENCES_PER_SET:
        raise ValueError(f"joint indices {joint_indices.shape} and weights {joint_weights.shape} must be "
                         f"({len(vertices)}, 4n)")
    if parents.shape != (n_joints,) or (parents[1:] >= np.arange(1, n_joints)).any() or parents[0] != -1:
        raise ValueError("skeleton parents must list each joint's parent before it, the root (-1) first")

    gltf = pygltflib.GLTF2(asset=pygltflib.Asset(version="2.0", generator=f"vizcraft {__version__}"))
    buf = _Buffer(gltf)
    # -- mesh
    positions = vertices.astype(np.float32)
    normals = vertex_normals(vertices, faces).astype(np.float32)
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)       # unit in float32 too
    attrs = pygltflib.Attributes(
        POSITION=buf.add(positions, pygltflib.FLOAT, pygltflib.VEC3, pygltflib.ARRAY_BUFFER, min_max=True),
        NORMAL=buf.add(normals, pygltflib.FLOAT, pygltflib.VEC3, pygltflib.ARRAY_BUFFER))
    joint_type, joint_dtype = ((pygltflib.UNSIGNED_BYTE, np.uint8) if n_joints <= 256
                               else (pygltflib.UNSIGNED_SHORT, np.uint16))
    for s in range(joint_indices.shape[1] // INFLUENCES_PER_SET):
        cols = slice(INFLUENCES_PER_SET * s, INFLUENCES_PER_SET * (s + 1))
        w32 = joint_weights[:, cols].astype(np.float32)
        setattr(attrs, f"JOINTS_{s}", buf.add(joint_indices[:, cols].astype(joint_dtype), joint_type,
                                              pygltflib.VEC4, pygltflib.ARRAY_BUFFER))
        setattr(attrs, f"WEIGHTS_{s}", buf.add(w32, pygltflib.FLOAT, pygltflib.VEC4, pygltflib.ARRAY_BUFFER))
    index_type, index_dtype = ((pygltflib.UNSIGNED_SHORT, np.uint16) if len(vertices) < 65535
                               else (pygltflib.UNSIGNED_INT, np.uint32))
    indices = buf.add(faces.reshape(-1).astype(index_dtype), index_type, pygltflib.SCALAR,
                      pygltflib.ELEMENT_ARRAY_BUFFER, min_max=True)
    gltf.materials.append(pygltflib.Material(
        name="skin", pbrMetallicRoughness=pygltflib.PbrMetallicRoughness(
            baseColorFactor=list(_SKIN_COLOUR), metallicFactor=0.0, roughnessFactor=0.7)))
    gltf.meshes.append(pygltflib.Mesh(name=name, primitives=[pygltflib.Primitive(
        attributes=attrs, indices=indices, material=0, mode=pygltflib.TRIANGLES)]))

    # -- skeleton: joints are nodes 0..J-1, the mesh's node J
    shown = skeleton.rest if pose is None else np.asarray(pose, float)
    local = local_transforms(shown, parents)
    for j, label in enumerate(skeleton.names):
        t, q = _trs(local[j])
        gltf.nodes.append(pygltflib.Node(name=label, translation=t, rotation=q,
                                         children=[int(c) for c in np.nonzero(parents == j)[0]]))
    ibm = np.linalg.inv(skeleton.rest)
    ibm[:, 3] = [0.0, 0.0, 0.0, 1.0]        # exact affine rows (the validator checks them)
    ibm_acc = buf.add(np.swapaxes(ibm, 1, 2).astype(np.float32), pygltflib.FLOAT, pygltflib.MAT4)
    gltf.skins.append(pygltflib.Skin(name=f"{name} skeleton", joints=list(range(n_joints)),
                                     skeleton=0, inverseBindMatrices=ibm_acc))
    gltf.nodes.append(pygltflib.Node(name=name, mesh=0, skin=0))
    gltf.scenes.append(pygltflib.Scene(name=name, nodes=[0, n_joints], extras=extras or {}))
    gltf.scene = 0

    if animation is not None:
        _add_animation(gltf, buf, animation, parents, local, name)
    gltf.buffers.append(pygltflib.Buffer(byteLength=buf.length))
    gltf.set_binary_blob(buf.blob())
    return b"".join(gltf.save_to_bytes())


def _add_animation(gltf, buf: _Buffer, animation: BodyAnimation, parents, shown_local, name: str) -> None:
    """One animation: a rotation channel for each joint whose rotation relative to its parent
    changes from the nodes' (``shown_local`` (J, 4, 4)) in some keyframe, and the root's
    translation (the other joints keep their offsets: Anny's bones are rigid)."""
    times = np.asarray(animation.times, float)
    poses = np.asarray(animation.poses, float)
    if times.ndim != 1 or len(times) == 0 or poses.shape[:1] != times.shape:
        raise ValueError(f"an animation needs F >= 1 times and (F, J, 4, 4) poses: {times.shape}, {poses.shape}")
    if (np.diff(times) <= 0).any():
        raise ValueError("keyframe times must increase strictly")
    local = local_transforms(poses, parents)                                    # (F, J, 4, 4)
    moving = np.abs(local[..., :3, :3] - shown_local[None, :, :3, :3]).max((0, 2, 3)) > 1e-7
    moving[0] = True
    joints = np.nonzero(moving)[0]
    quats = Rotation.from_matrix(local[:, joints, :3, :3].reshape(-1, 3, 3)).as_quat()
    quats = _continuous_quaternions(quats.reshape(len(times), len(joints), 4))
    time_acc = buf.add(times.astype(np.float32), pygltflib.FLOAT, pygltflib.SCALAR, min_max=True)
    samplers, channels = [], []
    for k, j in enumerate(joints):
        out = buf.add(quats[:, k].astype(np.float32), pygltflib.FLOAT, pygltflib.VEC4)
        samplers.append(pygltflib.AnimationSampler(input=time_acc, output=out, interpolation="LINEAR"))
        channels.append(pygltflib.AnimationChannel(sampler=len(samplers) - 1,
                                                   target=pygltflib.AnimationChannelTarget(node=int(j), path="rotation")))
    out = buf.add(local[:, 0, :3, 3].astype(np.float32), pygltflib.FLOAT, pygltflib.VEC3)
    samplers.append(pygltflib.AnimationSampler(input=time_acc, output=out, interpolation="LINEAR"))
    channels.append(pygltflib.AnimationChannel(sampler=len(samplers) - 1,
                                               target=pygltflib.AnimationChannelTarget(node=0, path="translation")))
    gltf.animations.append(pygltflib.Animation(name=f"{name} motion", samplers=samplers, channels=channels))
