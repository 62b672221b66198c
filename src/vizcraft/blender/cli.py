"""``vizcraft blender-addon``: write the Blender add-on zip (registered by the main CLI).
``--json`` prints one object with ``"version": 1``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from ..clikit import emit_json, fail, out

# vizcraft.blender is imported inside the command, as every tool's cli module does with its
# tool (benchmarks/cli_startup.py measures why).


def blender_addon(
    output: Path = typer.Option(Path("vizcraft_addon.zip"), "-o", "--output", help="The add-on zip to write."),
    python: Optional[Path] = typer.Option(None, "--python",
                                          help="The Python the add-on runs vizcraft with (default: this one)."),
    as_json: bool = typer.Option(False, "--json", help="Print JSON."),
):
    """Write a Blender add-on (blend with a library model, assign materials, import a body) that
    runs this environment's vizcraft."""
    from . import ADDON_MODULE, recorded_settings, write_addon

    try:
        path = write_addon(output, python=python)
    except (ValueError, FileNotFoundError) as exc:
        fail(str(exc), 2)
    recorded = recorded_settings(python)
    if as_json:
        emit_json({"command": "blender-addon", "output": str(path), "module": ADDON_MODULE, **recorded})
    else:
        out.print(f"wrote {path}: in Blender, Edit > Preferences > Add-ons > Install from Disk, enable "
                  f"'vizcraft'; it runs {recorded['python']} -m vizcraft.cli", highlight=False)
