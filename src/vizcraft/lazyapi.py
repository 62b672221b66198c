"""Package APIs that name their public functions up front and import them on first use.

A tool package's ``__init__`` lists its public API; importing the package must not pull in
torch, mediapipe and the body model, since the command line imports every tool's ``cli``
module (inside the package) just to list its commands (PEP 562 module ``__getattr__``, the
way scikit-image's ``lazy_loader`` does it)::

    __getattr__, __dir__, __all__ = lazy_api(__name__, {"track": ["track_video"]})
"""

from __future__ import annotations

import importlib
from typing import Callable

__all__ = ["lazy_api"]


def lazy_api(package: str, submodules: dict[str, list[str]]) -> tuple[Callable, Callable, list[str]]:
    """``(__getattr__, __dir__, __all__)`` for ``package`` exporting, from each submodule
    named in ``submodules``, the listed names (imported when first asked for)."""
    where = {name: sub for sub, names in submodules.items() for name in names}

    def __getattr__(name: str):
        if name in where:
            return getattr(importlib.import_module(f"{package}.{where[name]}"), name)
        raise AttributeError(f"module {package!r} has no attribute {name!r}")

    def __dir__() -> list[str]:
        return sorted(where)

    return __getattr__, __dir__, sorted(where)
