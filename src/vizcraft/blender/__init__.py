"""The Blender add-on: :func:`write_addon` zips :mod:`vizcraft.blender.addon` (which runs inside
Blender and imports ``bpy``, so nothing in vizcraft imports it) as an installable add-on that
runs this environment's vizcraft command line.

The zip holds one package, ``vizcraft_addon/``: the add-on's ``__init__.py`` and a
``recorded.json`` with the Python interpreter that has vizcraft (``python``), the folder to put on
its ``PYTHONPATH`` when vizcraft is not installed in it but run from a source checkout
(``source_path``, else empty) and the vizcraft version. The add-on's preferences start from
these and the user can change them in Blender.
"""

from __future__ import annotations

import json
import site
import sys
import zipfile
from pathlib import Path

from .. import __version__
from ..fileio import atomic_path

__all__ = ["ADDON_MODULE", "ADDON_SOURCE", "recorded_settings", "write_addon"]

ADDON_MODULE = "vizcraft_addon"
ADDON_SOURCE = Path(__file__).with_name("addon.py")


def recorded_settings(python: str | Path | None = None) -> dict:
    """What the add-on records: ``python`` (absolute; default: this interpreter),
    ``source_path`` (the folder holding this ``vizcraft`` package when it is not in the
    interpreter's site-packages, so that the add-on runs this very code; else ``""``) and
    ``vizcraft_version``."""
    python = Path(python if python is not None else sys.executable).absolute()
    if not python.is_file():
        raise FileNotFoundError(f"{python}: no such Python interpreter")
    package_root = Path(__file__).resolve().parents[2]
    site_dirs = {Path(p).resolve() for p in [*site.getsitepackages(), site.getusersitepackages()]}
    return {"python": str(python), "source_path": "" if package_root in site_dirs else str(package_root),
            "vizcraft_version": __version__}


def write_addon(path: str | Path, python: str | Path | None = None) -> Path:
    """Write the Blender add-on zip at ``path`` (atomically) and return ``path``.

    Parameters
    ----------
    path : str or Path
        The ``.zip`` to write; install it with Edit > Preferences > Add-ons > Install from Disk.
    python : str or Path, optional
        The interpreter the add-on runs ``python -m vizcraft.cli`` with (default: this one).

    Raises
    ------
    ValueError
        ``path`` does not end in ``.zip``.
    FileNotFoundError
        ``python`` is not a file.
    """
    path = Path(path)
    if path.suffix.lower() != ".zip":
        raise ValueError(f"{path}: the add-on is a .zip file (e.g. vizcraft_addon.zip)")
    recorded = recorded_settings(python)
    with atomic_path(path) as tmp, zipfile.ZipFile(tmp, "w", compression=zipfile.ZIP_DEFLATED) as zf:
        zf.writestr(f"{ADDON_MODULE}/__init__.py", ADDON_SOURCE.read_text(encoding="utf-8"))
        zf.writestr(f"{ADDON_MODULE}/recorded.json", json.dumps(recorded, indent=2) + "\n")
    return path
