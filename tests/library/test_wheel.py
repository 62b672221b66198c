"""The wheel: built from a copy of the checkout, it carries every module, the body data, the
built-in libraries and py.typed, and nothing else (no tests, no shared data)."""

from __future__ import annotations

import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

from vizcraft.library import LIBRARY_DIR, MANIFEST_FILE, read_manifest

REPO = Path(__file__).resolve().parents[2]
PACKAGE = REPO / "src" / "vizcraft"


def test_the_wheel_carries_the_package_and_its_data(tmp_path):
    # built from a copy, so the build's egg-info and build/ never land in the checkout
    shutil.copytree(REPO / "src", tmp_path / "src", ignore=shutil.ignore_patterns("__pycache__", "*.egg-info"))
    for name in ("pyproject.toml", "README.md", "MANIFEST.in"):
        shutil.copy(REPO / name, tmp_path / name)
    run = subprocess.run([sys.executable, "-m", "build", "--wheel", "--no-isolation", "--outdir",
                          str(tmp_path / "dist"), str(tmp_path)], capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stdout[-3000:] + run.stderr[-3000:]
    (wheel,) = (tmp_path / "dist").glob("vizcraft-*.whl")
    names = set(zipfile.ZipFile(wheel).namelist())

    modules = {f"vizcraft/{p.relative_to(PACKAGE).as_posix()}" for p in PACKAGE.rglob("*.py")}
    packages = {m for m in modules if m.endswith("/__init__.py")}
    assert len(packages) >= 14 and not modules - names, f"missing modules: {sorted(modules - names)[:10]}"
    library = {f"vizcraft/library/data/{n}" for n in [*read_manifest()["outputs"], MANIFEST_FILE]}
    body_data = {f"vizcraft/{p.relative_to(PACKAGE).as_posix()}" for p in (PACKAGE / "body" / "data").glob("*.npz")}
    assert body_data and not library - names and not body_data - names, sorted((library | body_data) - names)
    assert "vizcraft/py.typed" in names
    pages = {f"vizcraft/{p.relative_to(PACKAGE).as_posix()}" for p in PACKAGE.rglob("*.html")}
    assert pages and not pages - names, f"web pages missing from the wheel: {sorted(pages - names)}"
    # nothing else: no tests, no shared models, clips or images, no stray files
    package_files = {n for n in names if not n.split("/")[0].endswith(".dist-info")}
    extra = package_files - modules - library - body_data - pages - {"vizcraft/py.typed"}
    assert not extra, f"unexpected files in the wheel: {sorted(extra)[:10]}"
    assert not any(n.startswith("tests/") for n in names)
    assert len(library) == len([p for p in LIBRARY_DIR.rglob("*") if p.is_file()])
    (entry_points,) = [n for n in names if n.endswith(".dist-info/entry_points.txt")]
    assert "vizcraft = vizcraft.cli:app" in zipfile.ZipFile(wheel).read(entry_points).decode()
