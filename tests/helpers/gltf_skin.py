"""Reading a skinned glTF back independently of the exporter: its accessors (pygltflib), its
nodes' world transforms at a time of its animation, and linear blend skinning with the
file's own joints, inverse bind matrices and weights (the glTF 2.0 specification's skinning:
``v' = sum_i w_i * (world(joint_i) @ IBM_i) @ v``)."""

from __future__ import annotations

import numpy as np
import pygltflib
from scipy.spatial.transform import Rotation

__all__ = ["load_glb", "accessor", "node_worlds", "skinned_vertices", "animation_times"]

_DTYPES = {pygltflib.FLOAT: np.float32, pygltflib.UNSIGNED_BYTE: np.uint8,
           pygltflib.UNSIGNED_SHORT: np.uint16, pygltflib.UNSIGNED_INT: np.uint32}
_WIDTHS = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT4": 16}


def load_glb(data: bytes) -> pygltflib.GLTF2:
    return pygltflib.GLTF2.load_from_bytes(data)


def accessor(gltf: pygltflib.GLTF2, index: int) -> np.ndarray:
    """An accessor's data as (count, width) (or (count,) for scalars); no sparse accessors."""
    acc = gltf.accessors[index]
    view = gltf.bufferViews[acc.bufferView]
    dtype = np.dtype(_DTYPES[acc.componentType])
    width = _WIDTHS[acc.type]
    start = (view.byteOffset or 0) + (acc.byteOffset or 0)
    stride = view.byteStride or dtype.itemsize * width
    assert stride == dtype.itemsize * width, "interleaved views are not read here"
    raw = np.frombuffer(gltf.binary_blob(), dtype, count=acc.count * width, offset=start)
    return raw.reshape(acc.count, width) if width > 1 else raw.copy()


def _matrix(t, q, s) -> np.ndarray:
    m = np.eye(4)
    m[:3, :3] = Rotation.from_quat(q).as_matrix() * np.asarray(s, float)[None, :]
    m[:3, 3] = t
    return m


def _sample(times: np.ndarray, values: np.ndarray, t: float) -> np.ndarray:
    """A LINEAR sampler's value at ``t`` (quaternions renormalised after the blend)."""
    k = int(np.clip(np.searchsorted(times, t, side="right") - 1, 0, len(times) - 1))
    if k == len(times) - 1 or t <= times[0]:
        return values[k].astype(float)
    a = (t - times[k]) / (times[k + 1] - times[k])
    v = (1 - a) * values[k].astype(float) + a * values[k + 1].astype(float)
    return v / np.linalg.norm(v) if values.shape[1] == 4 else v


def animation_times(gltf: pygltflib.GLTF2, animation: int = 0) -> np.ndarray:
    """The keyframe times (seconds) of an animation's first sampler."""
    return accessor(gltf, gltf.animations[animation].samplers[0].input).astype(float)


def node_worlds(gltf: pygltflib.GLTF2, time: float | None = None, animation: int = 0) -> np.ndarray:
    """(N, 4, 4) world transforms of every node, at ``time`` seconds of ``animation`` (None:
    the nodes' own transforms)."""
    trs = []
    for n in gltf.nodes:
        assert n.matrix is None, "matrices are not read here"
        trs.append([list(n.translation or [0, 0, 0]), list(n.rotation or [0, 0, 0, 1]), list(n.scale or [1, 1, 1])])
    if time is not None:
        anim = gltf.animations[animation]
        for ch in anim.channels:
            sampler = anim.samplers[ch.sampler]
            value = _sample(accessor(gltf, sampler.input).astype(float), accessor(gltf, sampler.output), time)
            trs[ch.target.node][{"translation": 0, "rotation": 1, "scale": 2}[ch.target.path]] = value
    local = [_matrix(*x) for x in trs]
    parent = {c: i for i, n in enumerate(gltf.nodes) for c in (n.children or [])}
    world = [None] * len(local)

    def resolve(i):
        if world[i] is None:
            world[i] = local[i] if i not in parent else resolve(parent[i]) @ local[i]
        return world[i]
    return np.stack([resolve(i) for i in range(len(local))])


def skinned_vertices(gltf: pygltflib.GLTF2, time: float | None = None, mesh_node: int | None = None) -> np.ndarray:
    """(V, 3) the skinned mesh's vertices as the file defines them (at ``time`` of its first
    animation, or in the nodes' own pose), every JOINTS_n / WEIGHTS_n set used."""
    if mesh_node is None:
        mesh_node = next(i for i, n in enumerate(gltf.nodes) if n.skin is not None)
    node = gltf.nodes[mesh_node]
    skin = gltf.skins[node.skin]
    prim = gltf.meshes[node.mesh].primitives[0]
    positions = accessor(gltf, prim.attributes.POSITION).astype(float)
    world = node_worlds(gltf, time)
    ibm = np.swapaxes(accessor(gltf, skin.inverseBindMatrices).reshape(-1, 4, 4), 1, 2).astype(float)
    joint_mats = world[np.asarray(skin.joints)] @ ibm                         # (J, 4, 4)
    blended = np.zeros((len(positions), 4, 4))
    s = 0
    while getattr(prim.attributes, f"JOINTS_{s}", None) is not None:
        joints = accessor(gltf, getattr(prim.attributes, f"JOINTS_{s}")).astype(np.int64)
        weights = accessor(gltf, getattr(prim.attributes, f"WEIGHTS_{s}")).astype(float)
        blended += np.einsum("vk,vkij->vij", weights, joint_mats[joints])
        s += 1
    return np.einsum("vij,vj->vi", blended, np.c_[positions, np.ones(len(positions))])[:, :3]
