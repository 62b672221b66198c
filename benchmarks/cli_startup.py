"""How long the command line takes to start, against importing every tool's modules: the
measured reason the CLI modules import their tools inside each command. Prints JSON.

    python benchmarks/cli_startup.py [--repeats 3]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

TOOLS = ("vizcraft.reshape.track", "vizcraft.reshape.multiview", "vizcraft.reshape.photo", "vizcraft.augment.dataset",
         "vizcraft.materials.session", "vizcraft.blend.synthesis", "vizcraft.corpus.build", "vizcraft.ui.app")


def _seconds(args: list[str]) -> float:
    t0 = time.perf_counter()
    subprocess.run(args, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    return time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    vizcraft = str(Path(sys.executable).with_name("vizcraft"))
    help_s = [_seconds([vizcraft, "--help"]) for _ in range(args.repeats)]
    tools_s = [_seconds([sys.executable, "-c", "import " + ", ".join(TOOLS)]) for _ in range(args.repeats)]
    print(json.dumps({"benchmark": "cli_startup", "repeats": args.repeats,
                      "vizcraft_help_s": round(min(help_s), 3), "import_every_tool_s": round(min(tools_s), 3),
                      "ratio": round(min(tools_s) / min(help_s), 1)}))


if __name__ == "__main__":
    main()
