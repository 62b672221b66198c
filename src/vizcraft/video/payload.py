"""A frame source sent to a cluster worker: as bytes, or as a path the worker shares.

A task that reads frames on a dask worker (the warps and detections of a clip's chunk) gets
the clip from :func:`source_payload`, scattered once to every worker, and reads it with
:func:`opened_source`, which unpacks the bytes into a temporary folder for the task.
"""

from __future__ import annotations

import contextlib
import tempfile
from pathlib import Path

from .sources import FrameSource

__all__ = ["SEND_LIMIT_BYTES", "source_payload", "opened_source"]

SEND_LIMIT_BYTES = 1 << 30          # larger sources are read by the workers from a shared path


def source_payload(source: FrameSource) -> dict:
    """What a worker needs to read ``source``'s frames: the file's or folder's bytes (sent
    once to each worker), or its path when it is larger than :data:`SEND_LIMIT_BYTES` (the
    workers must then see it at the same path). The name and frame rate travel with it, so
    that messages name the user's file and timings agree."""
    path = Path(source.path)
    files = [path] if path.is_file() else list(getattr(source, "files", []))
    payload = {"name": path.name, "path": str(path), "fps": source.info.fps}
    if files and sum(f.stat().st_size for f in files) <= SEND_LIMIT_BYTES:
        payload["files"] = {("" if f == path else f.name): f.read_bytes() for f in files}
    return payload


@contextlib.contextmanager
def opened_source(payload: dict):
    """The frame source of a :func:`source_payload`, unpacked into a temporary folder of
    the same name (or read from its path)."""
    if "files" not in payload:
        yield FrameSource(payload["path"], fps=payload["fps"])
        return
    with tempfile.TemporaryDirectory(prefix="vizcraft-frames-") as tmp:
        target = Path(tmp) / payload["name"]
        if "" in payload["files"]:
            target.write_bytes(payload["files"][""])
        else:
            target.mkdir()
            for name, data in payload["files"].items():
                (target / name).write_bytes(data)
        yield FrameSource(target, fps=payload["fps"])
