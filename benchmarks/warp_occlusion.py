"""Benchmark: an arm in front of the torso - the fit's depth order and what the warp does there.

The spec (reshape.md, warping) asks for occlusion awareness: an arm crossing the torso must
not inherit the torso's deformation. This measures where the pipeline stands, on a rendered
photo (480x600) of the demo body with its left forearm raised across the chest:

* depth order: the forearm's mean depth minus the chest's (m, camera axes, + away from the
  camera) in the truth, in the photo fit, and in a fit given mediapipe's own 3D arm joints
  (its world landmarks, as ``PersonObservation.joints_3d``);
* the warp at the arm: for the forearm and hand points the true render shows over the torso,
  how far (px) the warp's backward map at the edited point lands from the point's source,
  against how far the point itself moves under the edit and how differently the torso
  under it moves (what the arm would inherit).

Prints one JSON object.

    .venv/bin/python benchmarks/warp_occlusion.py
"""

from __future__ import annotations

import json
from dataclasses import replace

import cv2
import numpy as np
from scipy.spatial import cKDTree

EDIT = {"weight": 10.0, "height": 5.0, "waist": -4.0}      # the video benchmark's
WIDTH, HEIGHT = 480, 600


def arm_across_pose():
    """The standing pose with the left upper arm turned in and the elbow bent, so that the
    forearm rises across the chest towards the face."""
    from vizcraft.body.model import POSE_JOINTS
    from vizcraft.synthetic.humans import standing_pose

    j = {n: i for i, n in enumerate(POSE_JOINTS)}
    rot = standing_pose(0)
    rot[j["upperarm01.L"]] = [-0.5, -1.5, -0.3]
    rot[j["lowerarm01.L"]] = [-1.8, 0.0, 0.0]
    return rot


def depth_gap(vertices, R, t, forearm, chest) -> float:
    """Mean camera depth of the ``forearm`` vertices minus the ``chest`` ones (m)."""
    depth = (np.asarray(vertices) @ np.asarray(R).T + t)[:, 2]
    return float(depth[forearm].mean() - depth[chest].mean())


def mediapipe_arm_joints(image) -> np.ndarray:
    """(23, 3) mediapipe's world landmarks (m, camera axes) of the shoulders, elbows, wrists
    and hips in Anny's keypoint order, NaN elsewhere."""
    from vizcraft.body.detect import MEDIAPIPE_TO_KEYPOINTS, _mediapipe
    from vizcraft.body.model import KEYPOINTS

    world = _mediapipe(image).pose_world_landmarks.landmark
    out = np.full((len(KEYPOINTS), 3), np.nan)
    wanted = {f"{side}_{part}" for side in ("left", "right") for part in ("shoulder", "elbow", "wrist", "hip")}
    for i, key in MEDIAPIPE_TO_KEYPOINTS.items():
        if key in wanted:
            out[KEYPOINTS.index(key)] = [world[i].x, world[i].y, world[i].z]
    return out


def main() -> None:
    from vizcraft.body.detect import detect_person
    from vizcraft.body.edit import Body, edit_body
    from vizcraft.body.fit import fit_person
    from vizcraft.synthetic.humans import DEMO_PHENOTYPES, _framing_camera, render_person, room_background
    from vizcraft.reshape.controls import BODY_PARTS, part_of_vertices
    from vizcraft.reshape.photo import PreparedWarp, feet_aligned

    body = Body.from_phenotypes(DEMO_PHENOTYPES)
    cam, _, _ = _framing_camera(body, WIDTH, HEIGHT, 14.0)
    rot = arm_across_pose()
    render, true_vertices, _ = render_person(body, rot, cam, room_background(WIDTH, HEIGHT, 0))
    parts, names = part_of_vertices(), list(BODY_PARTS)
    forearm = parts == names.index("forearm.L")
    arm = np.isin(parts, [names.index("forearm.L"), names.index("hand.L")])
    chest = parts == names.index("chest")
    torso = np.isin(parts, [names.index(p) for p in ("chest", "abdomen", "pelvis")])

    obs = detect_person(render.image, None, "arm_across")
    fit = fit_person(obs)
    with_depth = fit_person(replace(obs, joints_3d=mediapipe_arm_joints(render.image)))
    result = {"benchmark": "warp_occlusion", "image": f"{WIDTH}x{HEIGHT}", "edit": EDIT,
              "forearm_minus_chest_depth_m": {
                  "truth": round(depth_gap(true_vertices, cam.R, cam.t, forearm, chest), 3),
                  "fit": round(depth_gap(fit.vertices, fit.camera.R, 0.0, forearm, chest), 3),
                  "fit_with_mediapipe_arm_depths": round(depth_gap(with_depth.vertices, with_depth.camera.R, 0.0,
                                                                    forearm, chest), 3)}}

    # the arm points the true render shows over the torso: skin-coloured pixels (the
    # torso wears the blue shirt) inside the torso's projection
    uv_true = cam.project(true_vertices)
    torso_px = np.zeros((HEIGHT, WIDTH), np.uint8)
    ti = np.clip(np.round(uv_true[torso]).astype(int), 0, [WIDTH - 1, HEIGHT - 1])
    torso_px[ti[:, 1], ti[:, 0]] = 1
    torso_px = cv2.dilate(torso_px, np.ones((7, 7), np.uint8)) > 0
    ui = np.clip(np.round(uv_true).astype(int), 0, [WIDTH - 1, HEIGHT - 1])
    colour = render.image[ui[:, 1], ui[:, 0]].astype(int)
    skin = colour[:, 0] > colour[:, 2] + 30
    over = arm & skin & torso_px[ui[:, 1], ui[:, 0]]

    edited = edit_body(Body(fit.coefficients), EDIT).body.coefficients
    maps = PreparedWarp(fit, obs.mask).warp(render.image, edited).maps
    src = fit.project(fit.vertices)
    dst = fit.project(feet_aligned(fit.vertices, fit.posed(edited)))
    at = dst[over].astype(np.float32)[:, None]
    back = np.stack([cv2.remap(m, at[..., 0], at[..., 1], cv2.INTER_LINEAR)[:, 0] for m in maps], 1)
    miss = np.linalg.norm(back - src[over], axis=1)
    motion = dst - src
    # the torso's motion under each arm point: the nearest torso vertex in the image
    _, near = cKDTree(src[torso]).query(src[over])
    inherit = np.linalg.norm(motion[torso][near] - motion[over], axis=1)
    result["arm_over_torso"] = {
        "points": int(over.sum()),
        "warp_miss_px_median_p90": [round(float(np.median(miss)), 2), round(float(np.percentile(miss, 90)), 2)],
        "arm_motion_px_median": round(float(np.median(np.linalg.norm(motion[over], axis=1))), 2),
        "torso_minus_arm_motion_px_median": round(float(np.median(inherit)), 2)}
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
