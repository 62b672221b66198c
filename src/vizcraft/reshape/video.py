"""Reshaping every frame of a tracked clip consistently (thesis 4.4.2).

One edit of the clip's shape (the tracked shape is constant), applied in every frame's
tracked pose: the same warp controls as for photos, projected per frame. The line-preserving
warp (the default) fills the background a slimmer person uncovers from the clip's
:class:`~vizcraft.reshape.plate.BackgroundPlate` - the same pixels, seen in other frames, in
every frame - or from a clean plate the user gives. Frames without a
usable fit pass through unwarped and are listed, with the reason, in the JSON report written
beside the output. The input is never overwritten; the output is written atomically.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from ..body.edit import Body, edit_body
from ..fileio import atomic_write_bytes
from ..jobs import results_in_order
from ..video import FrameSource, write_video
from ..video.io import DEFAULT_CRF, VideoInfo, encode_segment, join_segments
from ..video.payload import opened_source, source_payload
from .photo import PersonWarp, warp_person
from .plate import BackgroundPlate, agreeing, build_plate
from .track_file import Track

__all__ = ["reshape_video", "report_path", "warp_frame"]

CHUNKS_PER_WORKER = 3               # few, long chunks: each piece starts with a keyframe of its own
# the lowest per-frame PSNR, in dB, of a clip rendered on a cluster against the same clip
# rendered here at the default crf (tests/cluster/test_video_cluster.py holds it)
CLUSTER_PSNR_FLOOR_DB = 40.0


def report_path(output) -> Path:
    """``out.mp4`` -> ``out.report.json``."""
    output = Path(output)
    return output.with_name(output.stem + ".report.json")


def reshape_video(source: FrameSource, track: Track, offsets: dict, output, locks=(),
                  kind: str = "lines", anchors: bool = True, progress=None, crf: int = DEFAULT_CRF, client=None,
                  chunk_frames: int | None = None, background: np.ndarray | None = None) -> dict:
    """Warp every tracked frame of ``source`` by the edit; returns the report (also saved).
    ``crf``: the output's H.264 constant rate factor (:func:`~vizcraft.video.io.write_video`).
    ``kind``: the warp (:data:`~vizcraft.reshape.warp.KINDS`); with ``"lines"`` what a slimmer
    person uncovers comes from ``background`` (H, W, 3) uint8, a clean plate of a static
    camera, when given, else from the clip's own :func:`~vizcraft.reshape.plate.build_plate`
    (one more pass over the frames, which ``progress(done, total)`` counts too).

    ``client`` (:func:`vizcraft.jobs.cluster_client`): the warps and the encoding run on its
    cluster, one task per ``chunk_frames`` frames (default: :data:`CHUNKS_PER_WORKER` tasks
    per worker), each sending back its frames as one H.264 piece, which this machine joins
    into the output without decoding them (:func:`~vizcraft.video.io.join_segments`). The
    output has the same frames, timestamps, audio and report as without a cluster; its
    pixels differ only by the encoder's rounding, because each piece's stream starts afresh
    (per-frame PSNR against the run without a cluster above
    :data:`CLUSTER_PSNR_FLOOR_DB` dB at the default ``crf``; at ``crf`` 0, lossless, the
    decoded frames are the same).
    """
    output = Path(output)
    if output.resolve() == Path(source.path).resolve():
        raise ValueError(f"{output}: refusing to overwrite the input")
    body = Body.from_pca(track.lam)
    edit = edit_body(body, offsets, locks)
    passed = {int(idx): track.reasons.get(int(idx), "no fit") for k, idx in enumerate(track.frames) if not track.ok[k]}
    frames_idx = [int(i) for i in track.frames]
    coefficients = edit.body.coefficients
    n = len(frames_idx)
    plate = None
    if kind == "lines":
        if background is not None:
            if background.shape != (source.info.height, source.info.width, 3):
                raise ValueError(f"the background plate is {background.shape[1::-1]} px, the video "
                                 f"{source.info.width}x{source.info.height}")
            plate = BackgroundPlate(background, np.ones(background.shape[:2], bool),
                                    np.repeat(np.eye(3)[None], n, axis=0), (source.info.width, source.info.height),
                                    [], True)
        elif track.ok.any():
            plate = build_plate(source, track, progress=(lambda d, _: progress(d, 2 * n)) if progress else None)
    rendered = (lambda d, _: progress(n + d, 2 * n)) if progress and plate is not None and background is None \
        else progress

    def frames_here():
        for k, (idx, frame) in enumerate(source.frames(frames_idx)):
            yield _warp_tracked(frame, track, k, coefficients, kind, anchors, plate) if track.ok[k] else frame

    def segments_on_cluster():
        workers = max(1, len(client.scheduler_info()["workers"]))
        size = chunk_frames or max(1, -(-len(frames_idx) // (CHUNKS_PER_WORKER * workers)))
        chunks = [list(range(a, min(a + size, len(frames_idx)))) for a in range(0, len(frames_idx), size)]
        pieces = results_in_order(client, render_chunk_on_worker, [(chunk,) for chunk in chunks],
                                  shared=(source_payload(source), source.info, int(crf), track, coefficients, kind,
                                          anchors, plate),
                                  label="warp", window=2 * workers)
        for chunk, piece in zip(chunks, pieces):
            yield chunk[0], piece

    frame_range = range(frames_idx[0], frames_idx[-1] + 1)
    if client is None:
        write_video(output, frames_here(), source.info, audio_from=source, frame_range=frame_range, crf=crf,
                    progress=rendered)
    else:
        join_segments(output, segments_on_cluster(), source.info, audio_from=source, frame_range=frame_range,
                      progress=rendered)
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
              "side_effects": edit.side_effects(), "video": source.info.to_dict(), "crf": int(crf),
              "warp": kind, "background": plate_report(plate, background is not None)}
    atomic_write_bytes(report_path(output), json.dumps(report, indent=1).encode())
    return report


def warp_frame(frame: np.ndarray, fit, mask: np.ndarray | None, coefficients, kind: str, anchors: bool,
               plate_view: tuple[np.ndarray, np.ndarray] | None = None) -> PersonWarp:
    """``frame`` (H, W, 3) uint8 with the person of ``fit`` (and ``mask`` (H, W) bool) warped
    into the edited body; ``plate_view``: ``(background, known)`` of the clip's plate in this
    frame (:meth:`~vizcraft.reshape.plate.BackgroundPlate.for_frame`), which fills what the
    person uncovers where it knows the background and agrees with the frame around the person
    (:func:`~vizcraft.reshape.plate.agreeing`)."""
    background, known = None, None
    if plate_view is not None:
        background, known = plate_view
        known = agreeing(frame, background, known, fit.silhouette() if mask is None else mask)
    return warp_person(frame, fit, coefficients, mask, kind, anchors, background=background,
                       background_known=known)


def _warp_tracked(frame, track: Track, k: int, coefficients, kind: str, anchors: bool,
                  plate: BackgroundPlate | None) -> np.ndarray:
    """Tracked frame ``k``, warped (:func:`warp_frame`)."""
    return warp_frame(frame, track.fit(k), track.mask(k), coefficients, kind, anchors,
                      None if plate is None else plate.for_frame(k)).image


def plate_report(plate: BackgroundPlate | None, given: bool) -> dict | None:
    """The report's account of the background plate: where it came from, which frames lent
    it pixels, whether the camera moved."""
    if plate is None:
        return None
    if given:
        return {"source": "given"}
    return {"source": "clip", "sampled_frames": plate.samples, "camera": "still" if plate.still else "moving",
            "known_share": round(float(plate.known.mean()), 3)}


# ------------------------------------------------------------------ cluster tasks
def render_chunk_on_worker(payload: dict, info: VideoInfo, crf: int, track: Track, coefficients, kind: str,
                           anchors: bool, plate: BackgroundPlate | None, ks: list[int]) -> bytes:
    """Tracked frames ``ks`` (consecutive) as a cluster task: warped (a frame without a
    usable fit as it is) and encoded like the output (``info``'s format, ``crf``) into one
    MP4 piece (:func:`~vizcraft.video.io.encode_segment`), its bytes."""
    with opened_source(payload) as source:
        decoded = source.frames([int(track.frames[k]) for k in ks])
        warped = (_warp_tracked(frame, track, k, coefficients, kind, anchors, plate) if track.ok[k] else frame
                  for k, (_, frame) in zip(ks, decoded))
        return encode_segment(warped, info, crf, name=f"{payload['name']} frames {ks[0]}-{ks[-1]}")
