"""The COCO keypoints convention, for every reader of COCO keypoint files: the 17 joint names,
and named joints put into the body fitter's keypoint order.

The body's own COCO reader (:func:`vizcraft.body.detect.keypoints_from_coco`, one person
for a fit, lenient) and ``vizcraft augment``'s (:mod:`vizcraft.augment.coco`, whole
annotated sets, strict) both name their joints with :data:`COCO_JOINTS` and map them with
:func:`in_keypoint_order`. This module imports numpy only: the annotation readers use it
without loading the body model.
"""

from __future__ import annotations

from itertools import repeat

import numpy as np

__all__ = ["COCO_JOINTS", "in_keypoint_order"]

# The COCO person keypoints, in the COCO files' order (also the first 17 of the fitter's
# keypoints, vizcraft.body.model.KEYPOINTS).
COCO_JOINTS: tuple[str, ...] = (
    "nose", "left_eye", "right_eye", "left_ear", "right_ear", "left_shoulder", "right_shoulder",
    "left_elbow", "right_elbow", "left_wrist", "right_wrist", "left_hip", "right_hip",
    "left_knee", "right_knee", "left_ankle", "right_ankle",
)


def in_keypoint_order(names, values, keep=None, fill: float = 0.0) -> np.ndarray:
    """Per-joint ``values`` of the joints ``names``, in the fitter's keypoint order.

    Parameters
    ----------
    names : sequence of str
        The joints' names (e.g. :data:`COCO_JOINTS`).
    values : array_like
        ``(N, ...)``: a value (a position, a confidence, ...) per joint of ``names``.
    keep : array_like of bool, optional
        ``(N,)``: only these joints are placed. Default: all.
    fill : float
        The value where no joint is placed.

    Returns
    -------
    numpy.ndarray
        ``(23, ...)`` float in the order of :data:`vizcraft.body.model.KEYPOINTS`. Names that
        are not keypoints are left out; a name given twice holds its last placed value; the
        pairs of ``names`` and ``values`` stop at the shorter.

    >>> in_keypoint_order(["left_hip", "neck"], [0.5, 1.0])[11:13]
    array([0.5, 0. ])
    """
    # the model module imports torch (1.4 s): this one stays light for the annotation readers
    from .model import KEYPOINTS

    values = np.asarray(values, float)
    out = np.full((len(KEYPOINTS), *values.shape[1:]), fill)
    for name, value, kept in zip(names, values, repeat(True) if keep is None else keep):
        if kept and name in KEYPOINTS:
            out[KEYPOINTS.index(name)] = value
    return out
