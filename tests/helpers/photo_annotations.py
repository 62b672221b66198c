"""The single-person annotated photos of ../shared/data/images/mmpose_testdata, their joints
mapped onto Anny's COCO keypoint names (tests only; conventions as published by mmpose)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

COCO = ["nose", "left_eye", "right_eye", "left_ear", "right_ear", "left_shoulder",
        "right_shoulder", "left_elbow", "right_elbow", "left_wrist", "right_wrist", "left_hip",
        "right_hip", "left_knee", "right_knee", "left_ankle", "right_ankle"]
MPII = ["right_ankle", "right_knee", "right_hip", "left_hip", "left_knee", "left_ankle", "pelvis",
        "thorax", "upper_neck", "head_top", "right_wrist", "right_elbow", "right_shoulder",
        "left_shoulder", "left_elbow", "left_wrist"]
# Joints compared with the fitted model: the limbs (the conventions agree on these).
LIMB_JOINTS = ["left_shoulder", "right_shoulder", "left_elbow", "right_elbow", "left_wrist",
               "right_wrist", "left_hip", "right_hip", "left_knee", "right_knee", "left_ankle",
               "right_ankle"]


def _coco_style(root: Path, json_name: str, single_only=True):
    d = json.loads((root / json_name).read_text())
    names = d["categories"][0]["keypoints"]
    by_image = {}
    for a in d["annotations"]:
        if a.get("num_keypoints", 1) == 0:
            continue
        by_image.setdefault(a["image_id"], []).append(a)
    out = []
    for im in d["images"]:
        anns = by_image.get(im["id"], [])
        if single_only and len(anns) != 1:
            continue
        path = root / im["file_name"]
        if not path.exists():
            continue
        kp = np.asarray(anns[0]["keypoints"], float).reshape(-1, 3)
        joints = {n: kp[i, :2] for i, n in enumerate(names) if kp[i, 2] > 0}
        out.append((path, joints))
    return out


def single_person_photos(data_root: Path):
    """[(image path, {joint name: (x, y)}, body height in pixels)] for the 10 photos."""
    root = data_root / "images" / "mmpose_testdata"
    photos = []
    photos += _coco_style(root / "coco", "test_coco.json")
    photos += _coco_style(root / "ochuman", "test_ochuman.json")
    for path, joints in _coco_style(root / "jhmdb", "test_jhmdb_sub1.json"):
        photos.append((path, joints))   # names are already COCO-style (plus neck/belly/head)
    for rec in json.loads((root / "mpii" / "test_mpii.json").read_text()):
        path = root / "mpii" / rec["image"]
        if not path.exists():
            continue
        joints = {n: np.asarray(p, float) for n, p, v in zip(MPII, rec["joints"], rec["joints_vis"]) if v}
        photos.append((path, joints))
    result = []
    for path, joints in photos:
        result.append((path, joints, body_height_px(joints)))
    return result


def body_height_px(joints: dict) -> float:
    """Standing height estimate from annotated limb lengths (robust to bent poses): the sum of
    the longest chain head/shoulder -> hip -> knee -> ankle, times 1.2 for the head and feet."""
    def seg(a, b):
        return float(np.linalg.norm(joints[a] - joints[b])) if a in joints and b in joints else None

    best = 0.0
    for side in ("left", "right"):
        parts = [seg(f"{side}_shoulder", f"{side}_hip"), seg(f"{side}_hip", f"{side}_knee"),
                 seg(f"{side}_knee", f"{side}_ankle")]
        known = [p for p in parts if p is not None]
        if len(known) >= 2:
            # typical proportions of shoulder-hip : hip-knee : knee-ankle = 0.30 : 0.245 : 0.245
            ratio = np.array([0.30, 0.245, 0.245])
            mask = np.array([p is not None for p in parts])
            scale = sum(known) / ratio[mask].sum()
            best = max(best, scale)
    return best / 0.818 * 1.0 if best else 0.0
