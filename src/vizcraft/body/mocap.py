"""Motion capture: BVH files read, and retargeted onto the body model's reduced skeleton.

:func:`load_bvh` parses the hierarchy and motion of a BVH file and :meth:`Motion.positions`
runs its forward kinematics (Euler channels in the file's order, degrees). :func:`retarget`
maps the motion onto Anny's 13 pose joints by inverse kinematics with Anny's own bone lengths:
per frame, the joint rotations that make every main bone of the model (thighs, shins, upper
arms, forearms, spine, neck, the hip and shoulder lines) point along the same bone of the
capture. Joint names are matched across the common conventions (CMU, Mixamo, MotionBuilder).
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from .model import POSE_JOINTS, body_model, to_y_up
from .posing import FastPoser
from .shape_space import shape_space
from .threads import single_thread

__all__ = ["Motion", "load_bvh", "retarget", "Retargeted", "BVHError", "MAIN_JOINTS"]


class BVHError(ValueError):
    """A BVH file that cannot be read (named, with the line)."""


@dataclass
class Motion:
    """A parsed BVH: joint ``names``, ``parents`` (-1 for the root), rest ``offsets`` (J, 3),
    per-joint channel names, ``motion`` (F, C) channel values and ``frame_time`` (s)."""
    names: list
    parents: list
    offsets: np.ndarray
    channels: list
    motion: np.ndarray
    frame_time: float
    path: str = ""

    @property
    def n_frames(self) -> int:
        return len(self.motion)

    def positions(self, frames=None) -> np.ndarray:
        """World positions (F, J, 3) of every joint (file units and axes)."""
        data = self.motion if frames is None else self.motion[frames]
        f = len(data)
        J = len(self.names)
        rot = np.tile(np.eye(3), (f, J, 1, 1))
        pos = np.zeros((f, J, 3))
        col = 0
        local_t = np.tile(self.offsets, (f, 1, 1)).astype(float)
        local_r = np.tile(np.eye(3), (f, J, 1, 1))
        for j, chans in enumerate(self.channels):
            r = np.tile(np.eye(3), (f, 1, 1))
            for ch in chans:
                v = data[:, col]
                col += 1
                axis = ch[0].lower()
                if ch.lower().endswith("position"):
                    local_t[:, j, "xyz".index(axis)] = v
                else:
                    r = r @ _axis_rotation(axis, np.radians(v))
            local_r[:, j] = r
        for j in range(J):
            p = self.parents[j]
            if p < 0:
                rot[:, j], pos[:, j] = local_r[:, j], local_t[:, j]
            else:
                rot[:, j] = rot[:, p] @ local_r[:, j]
                pos[:, j] = pos[:, p] + np.einsum("fij,fj->fi", rot[:, p], local_t[:, j])
        return pos


def _axis_rotation(axis: str, angle: np.ndarray) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    o, z = np.ones_like(angle), np.zeros_like(angle)
    if axis == "x":
        m = [[o, z, z], [z, c, -s], [z, s, c]]
    elif axis == "y":
        m = [[c, z, s], [z, o, z], [-s, z, c]]
    else:
        m = [[c, -s, z], [s, c, z], [z, z, o]]
    return np.moveaxis(np.array(m), [0, 1], [-2, -1])


def load_bvh(path) -> Motion:
    """Parse a BVH file. Raises :class:`BVHError` naming the file and line."""
    path = Path(path)
    try:
        lines = path.read_text(errors="replace").splitlines()
    except OSError as e:
        raise BVHError(f"{path}: cannot read ({e})") from e
    names, parents, offsets, channels = [], [], [], []
    stack: list[int] = []
    i, last = 0, -1
    try:
        while i < len(lines):
            tok = lines[i].split()
            i += 1
            if not tok:
                continue
            key = tok[0].upper()
            if key in ("ROOT", "JOINT"):
                names.append(" ".join(tok[1:]))
                parents.append(stack[-1] if stack else -1)
                offsets.append([0.0, 0.0, 0.0])
                channels.append([])
                last = len(names) - 1
            elif key == "END":           # End Site: skip its block
                depth = 0
                while i < len(lines):
                    t = lines[i].strip()
                    i += 1
                    if t.startswith("{"):
                        depth += 1
                    elif t.startswith("}"):
                        depth -= 1
                        if depth == 0:
                            break
                last = -1
            elif key == "{":
                stack.append(last)
            elif key == "}":
                stack.pop()
            elif key == "OFFSET" and last >= 0:
                offsets[last] = [float(v) for v in tok[1:4]]
            elif key == "CHANNELS" and last >= 0:
                channels[last] = tok[2:2 + int(tok[1])]
            elif key == "MOTION":
                break
        n_frames = int(re.split(r"[:\s]+", lines[i].strip())[1])
        frame_time = float(re.split(r":", lines[i + 1])[1])
        data = [list(map(float, ln.split())) for ln in lines[i + 2:i + 2 + n_frames] if ln.strip()]
    except (IndexError, ValueError) as e:
        raise BVHError(f"{path}: malformed BVH near line {i + 1} ({e})") from e
    if not names:
        raise BVHError(f"{path}: no joints (not a BVH file?)")
    n_ch = sum(len(c) for c in channels)
    bad = [k for k, row in enumerate(data) if len(row) != n_ch]
    if bad or not data:
        got = len(data[bad[0]]) if bad else 0
        raise BVHError(f"{path}: motion rows have {got} values (first at frame {bad[0] if bad else 0}), "
                       f"the hierarchy {n_ch} channels")
    motion = np.array(data, float)
    return Motion(names, parents, np.array(offsets), channels, motion, frame_time, str(path))


# capture joint names by role, in order of preference (namespace prefixes are ignored)
MAIN_JOINTS = {
    "hips": ("Hips", "Hip", "Pelvis", "root"),
    "hip.L": ("LeftUpLeg", "LeftHip", "LHip", "LeftThigh"),
    "knee.L": ("LeftLeg", "LeftKnee", "LKnee", "LeftShin"),
    "ankle.L": ("LeftFoot", "LeftAnkle", "LAnkle"),
    "hip.R": ("RightUpLeg", "RightHip", "RHip", "RightThigh"),
    "knee.R": ("RightLeg", "RightKnee", "RKnee", "RightShin"),
    "ankle.R": ("RightFoot", "RightAnkle", "RAnkle"),
    "shoulder.L": ("LeftArm", "LeftUpArm", "LeftShoulder", "LShoulder"),
    "elbow.L": ("LeftForeArm", "LeftElbow", "LeftLowArm", "LElbow"),
    "wrist.L": ("LeftHand", "LeftWrist", "LWrist"),
    "shoulder.R": ("RightArm", "RightUpArm", "RightShoulder", "RShoulder"),
    "elbow.R": ("RightForeArm", "RightElbow", "RightLowArm", "RElbow"),
    "wrist.R": ("RightHand", "RightWrist", "RWrist"),
    "neck": ("Neck", "Neck1", "lowerneck", "NeckBase"),
    "head": ("Head",),
}
# the same roles on Anny's skeleton (bone heads)
_ANNY_JOINTS = {
    "hips": "root", "hip.L": "upperleg01.L", "knee.L": "lowerleg01.L", "ankle.L": "foot.L",
    "hip.R": "upperleg01.R", "knee.R": "lowerleg01.R", "ankle.R": "foot.R",
    "shoulder.L": "upperarm01.L", "elbow.L": "lowerarm01.L", "wrist.L": "wrist.L",
    "shoulder.R": "upperarm01.R", "elbow.R": "lowerarm01.R", "wrist.R": "wrist.R",
    "neck": "neck01", "head": "head",
}
# bones whose directions the retargeting matches (weights)
_BONES = [("hip.L", "knee.L", 1.0), ("knee.L", "ankle.L", 1.0), ("hip.R", "knee.R", 1.0),
          ("knee.R", "ankle.R", 1.0), ("shoulder.L", "elbow.L", 1.0), ("elbow.L", "wrist.L", 1.0),
          ("shoulder.R", "elbow.R", 1.0), ("elbow.R", "wrist.R", 1.0), ("hips", "neck", 2.0),
          ("neck", "head", 0.5), ("hip.R", "hip.L", 2.0), ("shoulder.R", "shoulder.L", 1.0)]


def _role_indices(motion: Motion) -> dict[str, int]:
    bare = [n.split(":")[-1] for n in motion.names]
    lower = [b.lower() for b in bare]
    roles = {}
    for role, candidates in MAIN_JOINTS.items():
        for c in candidates:
            if c.lower() in lower:
                roles[role] = lower.index(c.lower())
                break
    if "hips" not in roles:
        roles["hips"] = motion.parents.index(-1)
    if "neck" not in roles and "head" in roles and motion.parents[roles["head"]] >= 0:
        roles["neck"] = motion.parents[roles["head"]]     # e.g. Spine -> Head without a neck
    missing = [r for r in MAIN_JOINTS if r not in roles]
    if missing:
        raise BVHError(f"{motion.path}: cannot find the joints for {', '.join(missing)} "
                       f"(joints: {', '.join(bare[:40])})")
    return roles


@dataclass
class Retargeted:
    """rotvecs (F, 13, 3) for :data:`~vizcraft.body.model.POSE_JOINTS`; translation (F, 3)
    metres (root, Y up, first frame at the origin); fps; residual (F,) mean bone-direction
    error (radians)."""
    rotvecs: np.ndarray
    translation: np.ndarray
    fps: float
    residual: np.ndarray


def retarget(motion: Motion, frames=None, coefficients=None, face_camera: bool = True,
             iterations: int | tuple[int, ...] = 200, batch: int = 64) -> Retargeted:
    """Retarget ``motion`` (optionally a frame selection) onto the body with Anny blendshape
    ``coefficients`` (default: the shape space's mean). ``face_camera`` turns the motion
    about the vertical so the first frame faces +Z.

    Frames are solved ``batch`` at a time (independent problems summed into one loss, Adam for
    ``iterations`` steps; a tuple means its largest value). The spine and neck are held to
    their rest more firmly than the limbs, so the pelvis carries the torso's lean: without
    that, the pelvis tilt is a free gauge (the thighs and spine make up for it) and the same
    capture pose could come out with different body-relative limb rotations.
    """
    bm, sp = body_model(), shape_space()
    roles = _role_indices(motion)
    idx = np.arange(motion.n_frames) if frames is None else np.asarray(list(frames))
    pos = motion.positions(idx)
    order = list(MAIN_JOINTS)
    cap = pos[:, [roles[r] for r in order]]                       # (F, R, 3), file's axes (Y up)
    if face_camera:
        left = cap[0, order.index("hip.L")] - cap[0, order.index("hip.R")]
        fwd = np.cross(left, [0.0, 1.0, 0.0])
        yaw = np.arctan2(fwd[0], fwd[2])                          # rotate fwd onto +Z
        c, s = np.cos(-yaw), np.sin(-yaw)
        R = np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])
        cap = cap @ R.T
    bone = [(order.index(a), order.index(b), w) for a, b, w in _BONES]
    c = torch.as_tensor(sp.mean_coefficients if coefficients is None else coefficients)[None]
    bone_ids = torch.tensor([bm.bone_labels.index(_ANNY_JOINTS[r]) for r in order])
    rest_poses = None
    with torch.no_grad():
        poser = FastPoser(np.zeros(0, np.int64), sp)
        rest_poses = poser.rest_bone_poses(c.to(bm.dtype))
    heads_rest = rest_poses[0, bone_ids, :3, 3]
    a_i = torch.tensor([b[0] for b in bone])
    b_i = torch.tensor([b[1] for b in bone])
    w_b = torch.tensor([b[2] for b in bone], dtype=bm.dtype)
    target = torch.as_tensor(cap, dtype=bm.dtype)
    tdir = target[:, b_i] - target[:, a_i]
    tdir = tdir / tdir.norm(dim=-1, keepdim=True).clamp_min(1e-9)
    # capture units -> metres, by leg length (hip-knee-ankle) against the model's
    model_leg = float((heads_rest[order.index("hip.L")] - heads_rest[order.index("knee.L")]).norm()
                      + (heads_rest[order.index("knee.L")] - heads_rest[order.index("ankle.L")]).norm())
    cap_leg = float(np.median(np.linalg.norm(cap[:, order.index("hip.L")] - cap[:, order.index("knee.L")], axis=1)
                              + np.linalg.norm(cap[:, order.index("knee.L")] - cap[:, order.index("ankle.L")], axis=1)))
    scale = model_leg / max(cap_leg, 1e-9)
    root = cap[:, order.index("hips")] * scale
    translation = root - [root[0, 0], 0.0, root[0, 2]]
    translation[:, 1] -= root[0, 1]

    n = len(idx)
    n_it = int(max(iterations)) if isinstance(iterations, (tuple, list)) else int(iterations)
    rot_out = np.zeros((n, len(POSE_JOINTS), 3))
    resid = np.zeros(n)
    reg = torch.full((len(POSE_JOINTS), 1), 1e-3, dtype=bm.dtype)
    reg[0] = 0.0
    reg[POSE_JOINTS.index("spine03")] = 0.05
    reg[POSE_JOINTS.index("neck01")] = 0.02
    with single_thread():
        for start in range(0, n, batch):
            sel = slice(start, min(n, start + batch))
            b = sel.stop - sel.start
            rot = torch.zeros(b, len(POSE_JOINTS), 3, dtype=bm.dtype, requires_grad=True)
            opt = torch.optim.Adam([rot], lr=0.05)
            sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, n_it, eta_min=0.005)
            for _ in range(n_it):
                opt.zero_grad()
                deltas = bm.delta_transforms(rot, torch.zeros(b, 3, dtype=bm.dtype))
                T, _ = bm.anny.get_bone_transforms(deltas, rest_poses)
                Tj = T[:, bone_ids]
                heads = to_y_up(torch.einsum("bjik,jk->bji", Tj[..., :3, :3], heads_rest) + Tj[..., :3, 3])
                d = heads[:, b_i] - heads[:, a_i]
                d = d / d.norm(dim=-1, keepdim=True).clamp_min(1e-9)
                loss = (w_b * ((d - tdir[sel]) ** 2).sum(-1)).sum() + (reg * rot ** 2).sum()
                loss.backward()
                opt.step()
                sched.step()
            with torch.no_grad():
                cosines = (d * tdir[sel]).sum(-1).clamp(-1, 1)
                resid[sel] = torch.arccos(cosines).mean(-1).numpy()
                rot_out[sel] = rot.detach().numpy()
    fps = 1.0 / motion.frame_time if motion.frame_time > 0 else 30.0
    return Retargeted(rot_out, translation, fps, resid)
