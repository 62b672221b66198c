"""The detection pass of a clip on a dask cluster, in chunks, equal to the pass run here.

A frame's detection depends on the frame and on the detection of the frame before it (the
box the detector follows, the mask its KLT features start from), so the pass is a chain. On
a cluster each chunk is detected from :data:`WARMUP` frames before its start, with no
memory of what came before them. Where its detection of the frame before its start equals
the previous chunk's (in one-person footage, always: the chains meet at the first frame
both see the person), the two passes agree from there on and the chunk's frames are taken;
where they differ (among several people, the warm-up followed another one), the chunk is
detected again here, continuing from the previous chunk. Either way the result is the pass
:func:`~vizcraft.reshape.detection_pass.detect_clip` makes alone.
"""

from __future__ import annotations

import pickle

from ..jobs import results_in_order
from ..video.payload import opened_source, source_payload
from ..video.sources import FrameSource
from .detection_pass import ClipDetections, detect_clip

__all__ = ["WARMUP", "detect_on_cluster"]

WARMUP = 3                  # frames detected before a chunk's start, for the chains to meet
CHUNKS_PER_WORKER = 3       # a video decodes from its start in each task: few, long chunks


def detect_on_cluster(client, source: FrameSource, frames_idx, detect_args: tuple, progress=None,
                      chunk_frames: int | None = None) -> ClipDetections:
    """:func:`detect_clip` ``(source, frames_idx, *detect_args)`` run on ``client``'s
    cluster in chunks of ``chunk_frames`` (default: :data:`CHUNKS_PER_WORKER` per worker);
    ``progress(done, total)`` after each chunk."""
    frames_idx = [int(i) for i in frames_idx]
    n = len(frames_idx)
    workers = max(1, len(client.scheduler_info()["workers"]))
    size = chunk_frames or max(1, -(-n // (CHUNKS_PER_WORKER * workers)))
    starts = list(range(0, n, size))
    tasks = [(frames_idx[max(0, a - WARMUP):min(a + size, n)], a == 0) for a in starts]
    merged = ClipDetections.empty(n)
    for c, part in enumerate(results_in_order(client, detect_chunk_on_worker, tasks,
                                              shared=(source_payload(source), detect_args),
                                              label="detect", window=2 * workers)):
        a = starts[c]
        skip = a - max(0, a - WARMUP)
        if skip and not _same_state(part, skip - 1, merged, a - 1):
            # the chains did not meet: detect the chunk here from the frame before, as the
            # pass saw it (its detection depends on the frame and the box before it only)
            part = detect_clip(source, frames_idx[a - 1:a + size], *detect_args,
                               near=_box(merged, a - 2) if a >= 2 else None, clip_start=a == 1)
            skip = 1
        _take(merged, part, skip, a, min(a + size, n) - a, frames_idx)
        if progress:
            progress(min(a + size, n), n)
    return merged


def detect_chunk_on_worker(payload: dict, detect_args: tuple, chunk_idx: list[int],
                           clip_start: bool) -> ClipDetections:
    """The pass over ``chunk_idx`` (a warm-up, then a chunk) as a cluster task."""
    with opened_source(payload) as source:
        return detect_clip(source, chunk_idx, *detect_args, clip_start=clip_start)


def _same_state(a: ClipDetections, i: int, b: ClipDetections, j: int) -> bool:
    """Whether frame ``i`` of ``a`` and frame ``j`` of ``b`` were detected alike (what the
    next frame's detection depends on: the observation and its mask)."""
    return a.masks[i] == b.masks[j] and pickle.dumps(a.observations[i]) == pickle.dumps(b.observations[j])


def _box(dets: ClipDetections, k: int):
    obs = dets.observations[k]
    return None if obs is None else obs.box


def _take(merged: ClipDetections, part: ClipDetections, skip: int, start: int, count: int, frames_idx) -> None:
    """Copy ``count`` frames of ``part`` from its frame ``skip`` into ``merged`` at ``start``."""
    for t in range(count):
        k, idx = start + t, frames_idx[start + t]
        merged.observations[k] = part.observations[skip + t]
        merged.masks[k] = part.masks[skip + t]
        if start + t > 0:
            merged.klt[k] = part.klt[skip + t]
        if idx in part.reasons:
            merged.reasons[idx] = part.reasons[idx]
        if part.observations[skip + t] is not None:
            merged.notices += part.observations[skip + t].notices
