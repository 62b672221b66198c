"""An animated body export opened in Blender: what Blender's own glTF importer makes of it,
against the project's posed body. Prints JSON.

    python benchmarks/export_blender.py [--frames 300] [--blender blender]

Makes a synthetic track (arms raised and lowered, a knee bending, the person moving across
the image; 30 fps), exports it as `vizcraft body export --track` does (all influences, and
the default four), imports each into Blender in the background, and at a few frames compares
Blender's deformed mesh (glTF +Z front becomes Blender's -Y: converted back) with
:func:`~vizcraft.body.edit.pose_body` (``tests/body/blender_import.py`` does the Blender side).
Also reports the export's time and size.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

CHECK_FRAMES = (0, 37, 75, 150, 299)
# the Blender side, shared with tests/body/test_export.py
BLENDER_SCRIPT = Path(__file__).resolve().parents[1] / "tests" / "body" / "blender_import.py"


def main() -> None:
    import argparse
    import subprocess
    import tempfile

    import numpy as np

    from vizcraft.body.edit import Body, pose_body
    from vizcraft.body.export import export_body
    from vizcraft.body.model import POSE_JOINTS
    from vizcraft.body.shape_space import shape_space
    from vizcraft.reshape.track_file import Track

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=300)
    ap.add_argument("--blender", default="blender")
    args = ap.parse_args()
    n = args.frames
    t = np.linspace(0, 2 * np.pi, n)
    rot = np.zeros((n, len(POSE_JOINTS), 3))
    rot[:, POSE_JOINTS.index("upperarm01.L"), 2] = 0.8 * np.sin(t)
    rot[:, POSE_JOINTS.index("upperarm01.R"), 2] = -0.8 * np.sin(t)
    rot[:, POSE_JOINTS.index("upperleg01.L"), 0] = 0.5 * np.sin(t)
    rot[:, POSE_JOINTS.index("lowerleg01.L"), 0] = 0.6 * (1 + np.sin(t)) / 2
    offset = np.c_[320 + 80 * np.sin(t / 2), np.full(n, 240.0)]
    sp = shape_space()
    track = Track("synthetic.mp4", {"width": 640, "height": 480, "fps": 30.0}, np.arange(n), np.ones(n, bool),
                  np.zeros(sp.n_components), rot, np.full(n, 200.0), offset, np.full(n, 350.0), [b""] * n, {}, n)
    frames, times, rotvecs, translation = track.keyframes()
    body = Body(sp.coefficients(track.lam)[0].numpy())
    report = {"frames": n}
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        checked = [f for f in CHECK_FRAMES if f < n]
        np.savez(tmp / "expected.npz", frames=np.array(checked),
                 **{f"f{f}": pose_body(body, rotvecs[f], translation[f])[0] for f in checked})
        for label, influences in (("all_influences", None), ("four_influences", 4)):
            t0 = time.perf_counter()
            glb = export_body(body, rotvecs, translation, times, max_influences=influences)
            seconds = time.perf_counter() - t0
            (tmp / f"{label}.glb").write_bytes(glb)
            subprocess.run([args.blender, "-b", "--python", str(BLENDER_SCRIPT), "--", str(tmp / f"{label}.glb"),
                            str(tmp / "expected.npz"), str(tmp / f"{label}.json")],
                           check=True, capture_output=True)
            report[label] = {"export_seconds": round(seconds, 2), "megabytes": round(len(glb) / 1e6, 2),
                             "blender": json.loads((tmp / f"{label}.json").read_text())}
            report[label]["blender"]["max_error_mm"] = {k: round(v, 4) for k, v in
                                                        report[label]["blender"]["max_error_mm"].items()}
    version = subprocess.run([args.blender, "--version"], capture_output=True, text=True).stdout.splitlines()[0]
    report["blender_version"] = version
    print(json.dumps(report, indent=1))


if __name__ == "__main__":
    main()
