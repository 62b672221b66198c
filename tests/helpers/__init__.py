"""Shared test helpers (import them as ``from tests.helpers import ...``): small shapes with
known answers built from trimesh primitives, the sibling ``../shared/data`` paths, web-app
and interrupt helpers, and the annotated photos of ``../shared/data/images``
(:mod:`tests.helpers.photo_annotations`). The pytest hooks and fixtures stay in conftest.py."""

from __future__ import annotations

import signal
import socket
import subprocess
import sys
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
           "requires_shared", "free_port", "wait_until", "interrupt_at", "interrupted_analyze",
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


def interrupted_analyze(tmp_path: Path, sig: int, *options: str, timeout: float = 45.0) -> tuple[int, str, Path]:
    """Run ``vizcraft analyze`` of 16 chairs (with ``options``) in a subprocess and send it
    ``sig`` once two shapes are catalogued; returns (exit status, stdout, corpus folder)."""
    from vizcraft.corpus import Corpus
    from vizcraft.geometry import write_shape

    root = tmp_path / "many"
    for i in range(16):
        write_shape(simple_chair(), root / f"chair{i:02d}.glb")
    corpus_dir = tmp_path / "corpus"
    proc = subprocess.Popen(
        [sys.executable, "-m", "vizcraft.cli", "analyze", str(root), "--corpus", str(corpus_dir), *options],
        stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))

    def catalogued() -> int:   # entries the catalog holds (a shape file alone is not finished)
        try:
            return len(Corpus(corpus_dir).names()) if (corpus_dir / "catalog.sqlite").exists() else 0
        except Exception:   # noqa: BLE001 - the catalog may be mid-creation
            return 0

    deadline = time.time() + 120
    while time.time() < deadline and catalogued() < 2:
        time.sleep(0.05)
    proc.send_signal(sig)
    out, _ = proc.communicate(timeout=timeout)
    return proc.returncode, out, corpus_dir
