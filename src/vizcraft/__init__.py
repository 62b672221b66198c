"""vizcraft: data-driven tools for making new visual content from collections of old.

Tools: :mod:`vizcraft.reshape`, :mod:`vizcraft.augment`, :mod:`vizcraft.blend`,
:mod:`vizcraft.materials`, over shared foundations in :mod:`vizcraft.geometry`,
:mod:`vizcraft.analysis`, :mod:`vizcraft.corpus` and :mod:`vizcraft.render`.
"""

__version__ = "0.1.0"
