"""Procedural multi-part 3D fixtures with known answers (see :mod:`vizcraft.synthetic.procedural`)."""

from vizcraft.synthetic import procedural as _procedural
from vizcraft.synthetic.procedural import *  # noqa: F401,F403  (the public names are procedural.__all__)

__all__ = list(_procedural.__all__)
