"""One module of ``vizcraft`` as it was at an earlier git revision, loaded beside today's,
so that a benchmark can race the two in one process (other jobs' load then falls on both
alike) and check that they give the same results.

    >>> old = module_at("HEAD", "vizcraft.blend.matching")     # doctest: +SKIP
    >>> old.__name__                                             # doctest: +SKIP
    'vizcraft.blend._matching_at_HEAD'
"""

from __future__ import annotations

import importlib.util
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def module_at(revision: str, module: str):
    """``module`` (dotted, e.g. ``vizcraft.reshape.line_warp``) from git ``revision``, under
    the name ``<package>._<name>_at_<revision>``; its relative imports resolve to today's
    package. Exits with a message where git has no such file at that revision."""
    package, _, name = module.rpartition(".")
    shown = subprocess.run(["git", "show", f"{revision}:src/{module.replace('.', '/')}.py"], cwd=ROOT,
                           capture_output=True, text=True)
    if shown.returncode != 0:
        raise SystemExit(f"{revision}: git has no {module} there ({shown.stderr.strip()})")
    loaded = f"{package}._{name}_at_{revision}"
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / f"{name}.py"
        path.write_text(shown.stdout)
        spec = importlib.util.spec_from_file_location(loaded, path)
        out = importlib.util.module_from_spec(spec)
        out.__package__ = package
        sys.modules[loaded] = out
        spec.loader.exec_module(out)
    return out
