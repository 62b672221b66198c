"""Imports a body GLB with Blender's own glTF importer and writes, as JSON, what the scene
holds and how far Blender's deformed mesh lies from the expected vertices at given frames.

Run in its own process (Blender's state is process-wide), by Blender-as-a-module
(``python blender_import.py GLB EXPECTED.npz OUT.json``, with ``bpy`` installed: the
``blender`` extra) or by Blender (``blender -b --python blender_import.py -- GLB ...``).
EXPECTED.npz holds ``frames`` (the scene frames to check, at 30 fps) and ``f<frame>`` (V, 3)
vertices in glTF axes (metres, Y up, +Z front).
"""

import json
import os
import sys
from pathlib import Path

import bpy
import numpy as np

FPS = 30


def main(glb: str, expected_npz: str, out: str) -> None:
    if "bool" not in np.__dict__:        # Debian's Blender 3.4 importer still uses np.bool
        np.bool = bool
    bpy.ops.wm.read_factory_settings(use_empty=True)
    scene = bpy.context.scene
    scene.render.fps = FPS
    bpy.ops.import_scene.gltf(filepath=glb)
    arm = next(o for o in scene.objects if o.type == "ARMATURE")
    mesh = next(o for o in scene.objects if o.type == "MESH")
    expected = np.load(expected_npz)
    action = arm.animation_data.action if arm.animation_data else None
    result = {"bones": len(arm.data.bones), "vertices": len(mesh.data.vertices),
              "vertex_groups": len(mesh.vertex_groups), "modifiers": [m.type for m in mesh.modifiers],
              "action_frames": list(action.frame_range) if action else None, "max_error_mm": {}}
    for frame in expected["frames"]:
        scene.frame_set(int(frame))
        evaluated = mesh.evaluated_get(bpy.context.evaluated_depsgraph_get())
        v = np.array([tuple(mesh.matrix_world @ p.co) for p in evaluated.data.vertices])
        v = v[:, [0, 2, 1]] * [1.0, 1.0, -1.0]        # Blender (Z up, -Y front) -> glTF (Y up, +Z front)
        err = np.linalg.norm(v - expected[f"f{int(frame)}"], axis=1)
        result["max_error_mm"][str(int(frame))] = float(err.max()) * 1000
    Path(out).write_text(json.dumps(result))


if __name__ == "__main__":
    args = sys.argv[sys.argv.index("--") + 1:] if "--" in sys.argv else sys.argv[1:]
    main(*args)
    # Blender-as-a-module 4.2 crashes in its own teardown at interpreter exit (SIGSEGV after
    # the report is written); leave without it
    sys.stdout.flush()
    os._exit(0)
