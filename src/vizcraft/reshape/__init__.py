"""reshape: make a person in a photo, a video or a calibrated multi-view clip taller,
heavier, slimmer... in cm, kg and % (thesis chapter 4).

The public API (imported on first use, so that ``import vizcraft.reshape`` stays light):

- photos: :func:`reshape_photo` (fit, edit, warp) and :func:`warp_person`;
- video: :func:`track_video` (a :class:`Track`, saved and resumable) then :func:`reshape_video`;
- multi-view: :func:`open_multiview`, :func:`track_multiview`, :func:`reshape_multiview`;
- the warp: :func:`mls_deform`, :func:`warp_image`; the user's point tracks:
  :func:`load_constraints`; quality measures: :func:`warp_closure`, :func:`track_accuracy`.

Modules, in the order data flows: ``controls`` (which body vertices steer the warp),
``warp`` (moving least squares), ``photo``; for clips ``features`` (KLT), ``masks``,
``detection_pass`` (every frame's person, on a thread), ``schedules`` (the fitter per frame
and the refit gates), ``global_search``, ``track`` (the driver), ``track_file`` (its file),
``video`` (warping a tracked clip), ``multiview``; ``warp_quality`` judges the results.
"""

from ..lazyapi import lazy_api

__getattr__, __dir__, __all__ = lazy_api(__name__, {
    "photo": ["reshape_photo", "warp_person", "PhotoReshape"],
    "track": ["track_video"],
    "track_file": ["Track", "TrackError", "is_track_file"],
    "video": ["reshape_video"],
    "multiview": ["open_multiview", "track_multiview", "reshape_multiview", "MultiViewTrack", "MultiViewError"],
    "warp": ["mls_deform", "warp_image"],
    "constraints": ["load_constraints", "load_multiview_constraints", "PointConstraints", "ConstraintError"],
    "warp_quality": ["warp_closure", "track_accuracy", "line_deviation", "edit_flicker"],
})
