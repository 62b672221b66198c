"""Reshaping every frame of a tracked clip consistently (thesis 4.4.2).

One edit of the clip's shape (the tracked shape is constant), applied in every frame's
tracked pose: the same warp controls as for photos, projected per frame. Frames without a
usable fit pass through unwarped and are listed, with the reason, in the JSON report written
beside the output. The input is never overwritten; the output is written atomically.
"""

from __future__ import annotations

import json
from pathlib import Path

from ..body.edit import Body, edit_body
from ..fileio import atomic_write_bytes
from ..video import FrameSource, write_video
from ..video.io import DEFAULT_CRF
from .photo import warp_person
from .track_file import Track

__all__ = ["reshape_video", "report_path"]


def report_path(output) -> Path:
    """``out.mp4`` -> ``out.report.json``."""
    output = Path(output)
    return output.with_name(output.stem + ".report.json")


def reshape_video(source: FrameSource, track: Track, offsets: dict, output, locks=(),
                  kind: str = "affine", anchors: bool = True, progress=None, crf: int = DEFAULT_CRF) -> dict:
    """Warp every tracked frame of ``source`` by the edit; returns the report (also saved).
    ``crf``: the output's H.264 constant rate factor (:func:`~vizcraft.video.io.write_video`)."""
    output = Path(output)
    if output.resolve() == Path(source.path).resolve():
        raise ValueError(f"{output}: refusing to overwrite the input")
    body = Body.from_pca(track.lam)
    edit = edit_body(body, offsets, locks)
    passed: dict[int, str] = {}
    frames_idx = [int(i) for i in track.frames]

    def frames():
        for k, (idx, frame) in enumerate(source.frames(frames_idx)):
            if not track.ok[k]:
                passed[idx] = track.reasons.get(idx, "no fit")
                yield frame
                continue
            yield warp_person(frame, track.fit(k), edit.body.coefficients, track.mask(k),
                              kind, anchors).image

    frame_range = range(frames_idx[0], frames_idx[-1] + 1)
    write_video(output, frames(), source.info, audio_from=source, frame_range=frame_range,
                crf=crf, progress=progress)
    report = {"version": 1, "input": str(source.path), "output": str(output),
              "frames": len(frames_idx), "first_frame": frames_idx[0],
              # a multi-view camera's track (multiview.ViewTrack) knows no causes, carries or gaps
              "passed_through": [{"frame": f, "reason": r} | ({"cause": track.causes.get(f, "not found")}
                                                               if hasattr(track, "causes") else {})
                                 for f, r in sorted(passed.items())],
              "carried": list(getattr(track, "carried", [])), "interpolated": list(getattr(track, "interpolated", [])),
              "before": edit.before, "after": edit.after, "requested": edit.requested,
              "locks": list(edit.locks), "sigma": edit.sigma, "sigma_before": edit.sigma_before,
              "plausibility_note": edit.plausibility_note(), "video": source.info.to_dict(), "crf": int(crf)}
    atomic_write_bytes(report_path(output), json.dumps(report, indent=1).encode())
    return report
