"""Synthetic content with known answers, made by the project itself: procedural multi-part
3D objects (:mod:`vizcraft.synthetic.procedural`: parts, contacts and symmetry known) and
rendered people (:mod:`vizcraft.synthetic.humans`: photos, clips and multi-view clips of
Anny bodies of known shape and pose). Tests, benchmarks, the demo and the detector's
keypoint calibration (:mod:`vizcraft.synthetic.keypoint_calibration`) use them; the measures
that judge results against the truth live beside the code they judge.
"""

from vizcraft.synthetic import procedural as _procedural
from vizcraft.synthetic.procedural import *  # noqa: F401,F403  (the public names are procedural.__all__)

__all__ = list(_procedural.__all__)
