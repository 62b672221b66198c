"""Where the keypoint detector puts its keypoints on an Anny body: a keypoint regressor
calibrated on the project's own renders.

Anny's COCO regressor gives anatomical joints; mediapipe, trained on people annotated by
hand, puts the hips 4-7 px higher and the ears ~6 px further out on a person 480 px tall.
Over the 17 body keypoints of 80 held-out renders (cameras all round, the detector's own
mistakes included) the calibrated regressor is 7.0 px from the detections on average, the
COCO one 8.2 px. A multi-view fit triangulates that difference into the body, so the
multi-view tracker uses it; one view gains nothing from it, so the monocular tracker keeps
the COCO regressor (``benchmarks/RESULTS.md`` has the figures).

The regressor ships as ``data/mediapipe_keypoints.npz``; :mod:`vizcraft.synthetic.keypoint_calibration`
makes it (``python -m vizcraft.synthetic.keypoint_calibration``, ~3 minutes).

>>> W = detector_regressor()
>>> tuple(W.shape), bool(torch.allclose(W.sum(1), torch.ones(len(W), dtype=W.dtype)))
((23, 13718), True)
"""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path

import numpy as np
import torch

from ..npzfile import NpzError, NpzKind
from .model import KEYPOINTS, body_model

__all__ = ["detector_regressor", "save_regressor", "REGRESSOR_FILE", "REGRESSOR"]

REGRESSOR_FILE = Path(__file__).resolve().parent / "data" / "mediapipe_keypoints.npz"
REGRESSOR = NpzKind("keypoint-regressor", 1, ("shape", "rows", "cols", "values"))


def save_regressor(W: np.ndarray, path=REGRESSOR_FILE) -> Path:
    """Write ``W`` (23, V) sparsely (its non-zero weights), atomically."""
    rows, cols = np.nonzero(W)
    return REGRESSOR.write(path, {}, dict(shape=np.array(W.shape), rows=rows.astype(np.int16),
                                          cols=cols.astype(np.int32), values=W[rows, cols].astype(np.float64)))


@lru_cache(maxsize=1)
def detector_regressor() -> torch.Tensor:
    """(23, V) weights: where mediapipe puts each keypoint, as a vertex combination of Anny's
    topology (the model's dtype). Raises ValueError when the shipped file does not fit it."""
    bm = body_model()
    remake = "remake it (python -m vizcraft.synthetic.keypoint_calibration)"
    try:
        z = REGRESSOR.read(REGRESSOR_FILE, check_version=False).arrays
        shape = tuple(int(x) for x in z["shape"])
        rows, cols, values = z["rows"], z["cols"], z["values"]
    except NpzError as e:
        raise ValueError(f"{REGRESSOR_FILE}: not a readable keypoint regressor ({e}); {remake}") from e
    if shape != (len(KEYPOINTS), bm.n_vertices):
        raise ValueError(f"{REGRESSOR_FILE}: a {shape} regressor for a body of {bm.n_vertices} vertices; {remake}")
    W = np.zeros(shape)
    W[rows, cols] = values
    return torch.as_tensor(W, dtype=bm.dtype)
