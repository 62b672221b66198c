"""Shared test helpers (import them as ``from tests.helpers import ...``): small shapes with
known answers built from trimesh primitives, the sibling ``../shared/data`` paths, web-app
and interrupt helpers, and the annotated photos of ``../shared/data/images``
(:mod:`tests.helpers.photo_annotations`). The pytest hooks and fixtures stay in conftest.py."""

from __future__ import annotations

import socket
import time
from pathlib import Path

import numpy as np
import pytest
import trimesh

from vizcraft.geometry import Material, Part, Shape

from tests.helpers.photo_annotations import LIMB_JOINTS, body_height_px, single_person_photos

# tests/helpers/__init__.py -> parents[2] is the repository root; ../shared/data sits beside it
SHARED_DATA = Path(__file__).resolve().parents[2] / ".." / "shared" / "data"
SHARED_MODELS = SHARED_DATA / "models"

__all__ = ["SHARED_DATA", "SHARED_MODELS", "box_part", "make_shape", "simple_chair",
           "requires_shared", "free_port", "wait_until", "interrupt_at",
           "LIMB_JOINTS", "body_height_px", "single_person_photos"]


def box_part(name, center, extents, material=0, rotation=None) -> Part:
    m = trimesh.creation.box(extents=extents)
    if rotation is not None:
        T = np.eye(4)
        T[:3, :3] = rotation
        m.apply_transform(T)
    m.apply_translation(center)
    return Part(name, np.asarray(m.vertices, float), np.asarray(m.faces, np.int64), material, name)


def make_shape(parts, name="test", n_materials=1) -> Shape:
    mats = [Material.from_metallic_roughness(f"m{i}", (0.2 + 0.2 * i, 0.5, 0.5, 1.0)) for i in range(n_materials)]
    return Shape(name, list(parts), mats)


def simple_chair() -> Shape:
    """Seat on four legs plus a back; mirror plane x = 0; every leg touches the seat."""
    parts = [box_part("seat", [0, 0.45, 0], [0.5, 0.05, 0.5])]
    for sx in (-1, 1):
        for sz in (-1, 1):
            parts.append(box_part(f"leg_{sx}_{sz}", [0.2 * sx, 0.2125, 0.2 * sz], [0.05, 0.425, 0.05], 1))
    parts.append(box_part("back", [0, 0.75, -0.2], [0.45, 0.55, 0.05], 0))
    return make_shape(parts, "chair", 2)


def requires_shared():
    return pytest.mark.skipif(not SHARED_MODELS.is_dir(), reason=f"shared models not found at {SHARED_MODELS}")


def free_port() -> int:
    """A free TCP port on 127.0.0.1 (for a web app under test)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_until(cond, timeout: float, what: str) -> None:
    """Poll ``cond()`` until it holds; fail naming ``what`` after ``timeout`` seconds."""
    t0 = time.time()
    while time.time() - t0 < timeout:
        if cond():
            return
        time.sleep(0.2)
    raise AssertionError(f"timed out after {timeout:.0f} s waiting for {what}")


def interrupt_at(n: int):
    """A ``progress(done, total)`` callback that stops a run like Ctrl-C once ``n`` are done."""
    def progress(done, total):
        if done == n:
            raise KeyboardInterrupt
    return progress
