"""The wording of what tracking reports per frame: why a frame has no fit, and the
detector's notices over a clip summarised one line per kind."""

from __future__ import annotations

import re

__all__ = ["frame_reason", "summarize_notices"]


def frame_reason(idx: int, message: str) -> str:
    """Why frame ``idx`` has no fit, naming the frame once: ``message`` as it is when it
    already names it (the detector's do: "clip.mp4 frame 6: no person found"), else with
    "frame IDX: " before it.

    >>> frame_reason(6, "clip.mp4 frame 6: no person found")
    'clip.mp4 frame 6: no person found'
    >>> frame_reason(6, "the person is found in 1 view(s)")
    'frame 6: the person is found in 1 view(s)'
    """
    return message if re.search(rf"\bframe {idx}\b", message) else f"frame {idx}: {message}"


def summarize_notices(notices: list[str]) -> list[str]:
    """The detector's notices over a clip (``"<clip or view> frame N: what"``), one line per
    kind of notice and clip or view: its first occurrence, and in how many other frames it
    came up.

    >>> summarize_notices(["a.mp4 frame 0: 2 people seen; using the largest",
    ...                    "a.mp4 frame 4: 3 people seen; using the largest",
    ...                    "a.mp4 frame 7: the person mask leaves out the left_knee"])
    ['a.mp4 frame 0: 2 people seen; using the largest (and in 1 other frame)', 'a.mp4 frame 7: the person mask leaves out the left_knee']
    """
    first: dict[str, str] = {}
    count: dict[str, int] = {}
    for n in notices:
        where, _, what = n.partition(": ") if ": " in n else ("", "", n)
        # the same kind of notice in the same clip or view: numbers aside, the same start
        key = re.sub(r"\s*frame \d+", "", where) + ": " + " ".join(re.sub(r"\d+", "#", what).split()[:4])
        first.setdefault(key, n)
        count[key] = count.get(key, 0) + 1
    return [first[k] + (f" (and in {count[k] - 1} other frame{'s' if count[k] > 2 else ''})" if count[k] > 1 else "")
            for k in first]
