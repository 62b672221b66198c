"""Reshaping every frame of a tracked clip consistently (thesis 4.4.2).

One edit of the clip's shape (the tracked shape is constant), applied in every frame's
tracked pose: the same warp controls as for photos, projected per frame. Frames without a
usable fit pass through unwarped and are listed, with the reason, in the JSON report written
beside the output. The input is never overwritten; the output is written atomically.
"""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np

from ..body.edit import Body, edit_body
from ..fileio import atomic_write_bytes
from ..jobs import results_in_order
from ..video import FrameSource, write_video
from ..video.io import DEFAULT_CRF
from ..video.payload import opened_source, source_payload
from .photo import warp_person
from .track_file import Track

__all__ = ["reshape_video", "report_path"]

CHUNKS_PER_WORKER = 3               # a video decodes from its start in each task: few, long chunks


def report_path(output) -> Path:
    """``out.mp4`` -> ``out.report.json``."""
    output = Path(output)
    return output.with_name(output.stem + ".report.json")


def reshape_video(source: FrameSource, track: Track, offsets: dict, output, locks=(),
                  kind: str = "affine", anchors: bool = True, progress=None, crf: int = DEFAULT_CRF, client=None,
                  chunk_frames: int | None = None) -> dict:
    """Warp every tracked frame of ``source`` by the edit; returns the report (also saved).
    ``crf``: the output's H.264 constant rate factor (:func:`~vizcraft.video.io.write_video`).

    ``client`` (:func:`vizcraft.jobs.cluster_client`): the warps run on its cluster, one
    task per ``chunk_frames`` frames (default: :data:`CHUNKS_PER_WORKER` tasks per worker);
    each task sends back only the pixels its warps
    changed (a losslessly compressed box per frame), which this machine pastes into the
    decoded frames and encodes as one stream: the output is the same file as without a
    cluster, with no seam where chunks meet.
    """
    output = Path(output)
    if output.resolve() == Path(source.path).resolve():
        raise ValueError(f"{output}: refusing to overwrite the input")
    body = Body.from_pca(track.lam)
    edit = edit_body(body, offsets, locks)
    passed = {int(idx): track.reasons.get(int(idx), "no fit") for k, idx in enumerate(track.frames) if not track.ok[k]}
    frames_idx = [int(i) for i in track.frames]
    coefficients = edit.body.coefficients

    def frames_here():
        for k, (idx, frame) in enumerate(source.frames(frames_idx)):
            yield warp_person(frame, track.fit(k), coefficients, track.mask(k), kind, anchors).image if track.ok[k] \
                else frame

    def frames_on_cluster():
        workers = max(1, len(client.scheduler_info()["workers"]))
        size = chunk_frames or max(1, -(-len(frames_idx) // (CHUNKS_PER_WORKER * workers)))
        chunks = [list(range(a, min(a + size, len(frames_idx)))) for a in range(0, len(frames_idx), size)]
        changes = results_in_order(client, warp_chunk_on_worker, [(chunk,) for chunk in chunks],
                                   shared=(source_payload(source), track, coefficients, kind, anchors),
                                   label="warp", window=2 * workers)
        decoded = source.frames(frames_idx)
        for chunk_changes in changes:
            for change in chunk_changes:
                _, frame = next(decoded)
                yield paste_change(frame, change)

    frame_range = range(frames_idx[0], frames_idx[-1] + 1)
    write_video(output, frames_here() if client is None else frames_on_cluster(), source.info, audio_from=source,
                frame_range=frame_range, crf=crf, progress=progress)
    report = {"version": 1, "input": str(source.path), "output": str(output),
              "frames": len(frames_idx), "first_frame": frames_idx[0],
              # a multi-view camera's track (multiview.ViewTrack) knows no causes, carries or gaps
              "passed_through": [{"frame": f, "reason": r} | ({"cause": track.causes.get(f, "not found")}
                                                               if hasattr(track, "causes") else {})
                                 for f, r in sorted(passed.items())],
              "carried": list(getattr(track, "carried", [])), "interpolated": list(getattr(track, "interpolated", [])),
              "before": edit.before, "after": edit.after, "requested": edit.requested,
              "locks": list(edit.locks), "sigma": edit.sigma, "sigma_before": edit.sigma_before,
              "plausibility_note": edit.plausibility_note(),
              "warnings": edit.warnings(track.shape_source() if hasattr(track, "shape_source") else
                                        "the body fitted to this clip"),
              "side_effects": edit.side_effects(), "video": source.info.to_dict(), "crf": int(crf)}
    atomic_write_bytes(report_path(output), json.dumps(report, indent=1).encode())
    return report


# ------------------------------------------------------------------ cluster tasks
def warp_chunk_on_worker(payload: dict, track: Track, coefficients, kind: str, anchors: bool,
                         ks: list[int]) -> list:
    """The warps of tracked frames ``ks`` (consecutive) as a cluster task: per frame the box
    ``(x0, y0, x1, y1)`` of the pixels its warp changed and their PNG (``None`` for a frame
    passed through or left unchanged)."""
    changes = []
    with opened_source(payload) as source:
        for k, (_, frame) in zip(ks, source.frames([int(track.frames[k]) for k in ks])):
            if not track.ok[k]:
                changes.append(None)
                continue
            warped = warp_person(frame, track.fit(k), coefficients, track.mask(k), kind, anchors).image
            changes.append(changed_box(frame, warped))
    return changes


def changed_box(before: np.ndarray, after: np.ndarray):
    """``((x0, y0, x1, y1), PNG bytes of after[y0:y1, x0:x1])`` of the pixels that differ,
    or None when none does."""
    ys, xs = np.nonzero((before != after).any(axis=2))
    if not len(ys):
        return None
    x0, y0, x1, y1 = int(xs.min()), int(ys.min()), int(xs.max()) + 1, int(ys.max()) + 1
    ok, png = cv2.imencode(".png", np.ascontiguousarray(after[y0:y1, x0:x1, ::-1]))
    return (x0, y0, x1, y1), png.tobytes()


def paste_change(frame: np.ndarray, change) -> np.ndarray:
    """``frame`` with a :func:`changed_box` change pasted back (the warped frame, exactly)."""
    if change is None:
        return frame
    (x0, y0, x1, y1), png = change
    out = frame.copy()
    out[y0:y1, x0:x1] = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR)[..., ::-1]
    return out
