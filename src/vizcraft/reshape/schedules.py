"""The tracker's fitting schedules and the gates that send a frame to a second fit.

Every tracked frame starts from the previous one with a short schedule
(:data:`FOLLOW_ITERATIONS`). Two gates catch the frames it leaves behind, each relative to
the clip's usual error so that real footage, whose loose clothes keep every frame's error
higher, refits only the frames that stand out:

- :class:`RecoveryGate` on the keypoint energy: a fast movement; the frame is refitted with
  the longer schedule (:data:`RECOVER_ITERATIONS`);
- the same gate on the silhouette's miss (:func:`silhouette_miss`): the keypoints held the
  pose but the outline slid off the mask; the pose is polished against the silhouette
  (:func:`polish_silhouette`).

The values were chosen on the benchmark's rendered clips (``benchmarks/reshape_video.py``);
the trials behind each are in ``benchmarks/RESULTS.md``.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import cv2
import numpy as np

from ..body.fit import BodyFit, FitSettings, fit_person, silhouette_of
from ..geometry.camera import resized_camera

__all__ = ["TrackingSchedules", "tracking_schedules", "RecoveryGate", "silhouette_miss", "polish_silhouette",
           "energy_without_features", "RECOVER_KEYPOINT_ENERGY", "RECOVER_ITERATIONS", "FOLLOW_ITERATIONS",
           "POLISH_MISS", "POLISH_FACTOR", "POLISH_ITERATIONS", "POLISH_SILHOUETTE_GAIN", "POLISH_KEYPOINT_RISE"]

# After the short per-frame schedule, a keypoint energy above this floor and above twice the
# clip's usual (the median of the frames before; ~0.01-0.03 monocular, ~0.05 over four views
# whose side views detect worse) means a fast movement left the pose behind: refit it with
# the longer schedule (stages 1-3 of the photo fitter). The wide basin first matters most;
# its last, silhouette stage can be short.
RECOVER_KEYPOINT_ENERGY = 0.05
RECOVER_ITERATIONS = (0, 60, 40, 30)
FOLLOW_ITERATIONS = (0, 0, 15, 25)     # each frame from the previous one
# After that, a frame whose fitted silhouette misses more of the person's mask than this
# (1 - IoU) and POLISH_FACTOR times the clip's usual miss has lost the outline while the
# keypoints and the previous frame held the pose. Its pose is polished against the
# silhouette (POLISH_SILHOUETTE_GAIN times its usual weight, pose only) and kept if it
# overlaps the mask better. The factor is low enough to catch a fit drifting off the mask
# as the person turns (the usual miss rises with it), high enough not to polish frames for
# no better a worst frame.
POLISH_MISS = 0.07
POLISH_FACTOR = 1.4
POLISH_ITERATIONS = (0, 0, 0, 120)
POLISH_SILHOUETTE_GAIN = 10.0
# ... unless it moved the body off its detections: its keypoint energy may rise by this
# factor at most (a polish that drags a raised arm, the outline's odd part out, off its
# wrist keypoint raises it two- to threefold; a good one by 1.2-1.5)
POLISH_KEYPOINT_RISE = 1.75


@dataclass(frozen=True)
class TrackingSchedules:
    """The fitter's settings for each kind of tracked frame (monocular and multi-view alike).

    first: a frame with no previous fit (the full photo schedule); first_fixed: the same with
    the clip's shape held; follow / follow_fixed: the short schedule from the previous frame,
    with and without the shape; longer(settings): that frame's refit schedule."""
    first: FitSettings
    first_fixed: FitSettings
    follow: FitSettings
    follow_fixed: FitSettings

    @staticmethod
    def longer(settings: FitSettings) -> FitSettings:
        return replace(settings, iterations=RECOVER_ITERATIONS)


def tracking_schedules(settings: FitSettings | None = None) -> TrackingSchedules:
    """:class:`TrackingSchedules` from ``settings`` (default: frame to frame the body moves
    little, so fewer vertices and outline points than a photo fit, and a short schedule)."""
    base = settings or FitSettings(n_silhouette_vertices=2000, n_boundary_points=300,
                                   n_outline_vertices=400, outline_every=20)
    follow = replace(base, iterations=FOLLOW_ITERATIONS)
    return TrackingSchedules(base, replace(base, fit_shape=False), follow, replace(follow, fit_shape=False))


class RecoveryGate:
    """Decides which frames get a second fit: those whose error after the first (the keypoint
    energy after the short schedule, or the silhouette's miss) exceeds ``floor`` and
    ``factor`` times the median of the last ``window`` frames' (``floor`` None: never)."""

    def __init__(self, floor: float | None = RECOVER_KEYPOINT_ENERGY, window: int = 20,
                 factor: float = 2.0):
        self.floor, self.window, self.factor, self.history = floor, window, factor, []

    def needs_refit(self, error: float) -> bool:
        if self.floor is None:
            return False
        usual = float(np.median(self.history[-self.window:])) if self.history else 0.0
        return error > max(self.floor, self.factor * usual)

    def record(self, error: float | None) -> None:
        """Note an accepted frame's error (None: a fit that has none)."""
        if error is not None:
            self.history.append(float(error))


def silhouette_miss(fit: BodyFit, mask: np.ndarray, max_height: int = 400) -> float:
    """1 - IoU of the fit's rendered silhouette and the person's ``mask`` (H, W) bool, both
    at most ``max_height`` pixels high (a 1080p render costs ~110 ms, one of 711x400 ~25)."""
    w, h = fit.image_size
    f = min(1.0, max_height / h)
    if f < 1.0:
        size = (int(round(w * f)), int(round(h * f)))
        sil = silhouette_of(fit.vertices, resized_camera(fit.camera, f), size)
        mask = cv2.resize(mask.astype(np.uint8), size, interpolation=cv2.INTER_AREA) > 0
    else:
        sil = fit.silhouette()
    return 1.0 - float((sil & mask).sum()) / max(1, int((sil | mask).sum()))


def polish_silhouette(fit: BodyFit, obs, settings: FitSettings, miss: float, points=None,
                      smooth_to: BodyFit | None = None, constraints=None) -> tuple[BodyFit, float] | None:
    """``fit``'s pose refitted against the silhouette (:data:`POLISH_SILHOUETTE_GAIN` times
    its weight in ``settings``, :data:`POLISH_ITERATIONS`, the shape held) and its miss, or
    None when that overlaps ``obs.mask`` no better than ``miss`` or moved the body off its
    detections (keypoint energy up more than :data:`POLISH_KEYPOINT_RISE` times)."""
    gain = POLISH_SILHOUETTE_GAIN
    # the user's point tracks keep their say against the louder silhouette
    polished = fit_person(obs, replace(settings, iterations=POLISH_ITERATIONS, fit_shape=False,
                                       silhouette_weight=gain * settings.silhouette_weight,
                                       constraint_weight=gain * settings.constraint_weight),
                          init=fit, points=points, smooth_to=smooth_to, constraints=constraints)
    polished_miss = silhouette_miss(polished, obs.mask)
    rise_ok = polished.losses.get("keypoints", 0.0) <= POLISH_KEYPOINT_RISE * fit.losses.get("keypoints", 0.0)
    return (polished, polished_miss) if polished_miss < miss and rise_ok else None


def energy_without_features(fit, settings: FitSettings) -> float:
    """A fit's total energy less its feature-track term: refits leave that term out (the
    features of a fast limb are the least reliable), so a fit and its refit compare on the rest."""
    return fit.losses["total"] - settings.point_weight * fit.losses.get("points", 0.0)
