"""Benchmark: frames a clip's detection pass leaves without the person (issue #25).

A frame without an observation is never fitted, and reshaping passes it through unwarped:
the edit blinks. For each clip this prints how many frames the pass left without the
person, how many it found by detection and how many it carried along the feature tracks,
the causes it gave, and its seconds per frame:

- ``synthetic_walker``: a person 90 px tall in 640x360, seen from behind, walking away and
  behind a post (``make_distant_walker_clip``), visible in every frame: the goal is 0;
- the real clips in ``../shared/data/video`` (every frame, or the first ``--frames``).

To compare with another checkout's pass (which may know no carrying or causes: those fields
are then absent, and it may have no walker clip to render), save the walker clip and run the
other's sources on it:

    PYTHONPATH=src .venv/bin/python benchmarks/reshape_footage.py [--frames 60] [--save-walker walker.mp4]
    PYTHONPATH=OTHER/src .venv/bin/python benchmarks/reshape_footage.py --walker walker.mp4
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from fractions import Fraction
from pathlib import Path

SHARED_VIDEO = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "video"


def detection_counts(path: Path, frames: int | None) -> dict:
    """The detection pass over ``path``'s first ``frames`` frames (None: all)."""
    from vizcraft.reshape.detection_pass import detect_clip
    from vizcraft.video import FrameSource

    source = FrameSource(path)
    idx = list(range(len(source) if frames is None else min(frames, len(source))))
    t0 = time.perf_counter()
    dets = detect_clip(source, idx)
    seconds = time.perf_counter() - t0
    sources = [None if o is None else o.source for o in dets.observations]
    out = {"frames": len(idx), "size": f"{source.info.width}x{source.info.height}",
           "passed_through": sum(s is None for s in sources),
           "detected": sum(s is not None and s != "carried" for s in sources),
           "s_per_frame": round(seconds / len(idx), 3)}
    if "carried" in sources or hasattr(dets, "causes"):
        out["carried"] = sources.count("carried")
        causes: dict[str, int] = {}
        for c in getattr(dets, "causes", {}).values():
            causes[c] = causes.get(c, 0) + 1
        out["causes"] = causes
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=60, help="frames of each real clip (default 60; 0: none)")
    ap.add_argument("--walker", type=Path, help="the walker clip saved by --save-walker (default: render it)")
    ap.add_argument("--save-walker", type=Path, help="keep the rendered walker clip here")
    args = ap.parse_args()

    result = {}
    with tempfile.TemporaryDirectory() as tmp:
        path = args.walker
        if path is None:
            from vizcraft.synthetic.humans import make_distant_walker_clip
            from vizcraft.video import write_video
            from vizcraft.video.io import VideoInfo

            clip = make_distant_walker_clip(15, 640, 360, 90, occluder=(0.47, 0.5))
            path = args.save_walker or Path(tmp) / "walker.mp4"
            write_video(path, clip.frames, VideoInfo(path, Fraction(12), 640, 360, 15, False, "video"))
        result["synthetic_walker"] = detection_counts(path, None)
    if SHARED_VIDEO.is_dir() and args.frames > 0:
        for path in sorted(SHARED_VIDEO.glob("*.mp4")):
            result[path.name] = detection_counts(path, args.frames)
    print(json.dumps(result, indent=1))


if __name__ == "__main__":
    main()
