"""Headless offscreen rendering of 3D shapes to PNG previews.

Plain functions over numpy arrays (Y up, metres, glTF conventions)::

    from vizcraft.render import RenderMesh, render_meshes, save_png, distinct_colors
    img = render_meshes([RenderMesh(vertices, faces, color=(0.8, 0.1, 0.1, 1.0))])
    save_png("out/preview.png", img)

See :mod:`vizcraft.render.offscreen` (GL rendering) and :mod:`vizcraft.render.sheet`
(PNG writing, contact sheets, colours).
"""

from .offscreen import (
    Camera,
    RenderMesh,
    default_camera,
    get_context,
    render_meshes,
    scene_bounds,
)
from .sheet import contact_sheet, distinct_colors, save_png, to_uint8_rgb

__all__ = [
    "Camera",
    "RenderMesh",
    "default_camera",
    "get_context",
    "render_meshes",
    "scene_bounds",
    "contact_sheet",
    "distinct_colors",
    "save_png",
    "to_uint8_rgb",
]
