"""The Khronos glTF validator (npm ``gltf-validator``) for tests: :func:`validate_files` runs
it on GLB files (:func:`validate_glb` on bytes) and returns its reports;
:func:`validator_or_skip` finds (or, once, installs) it and skips the calling test, with the
reason, where node or the package is missing.

The package lives in ``~/.cache/vizcraft/node`` (``VIZCRAFT_NODE_PREFIX`` overrides), out of
the repository; ``make gltf-validator`` installs it, and so does the first call here when npm
can reach its registry.
"""

from __future__ import annotations

import functools
import json
import os
import shutil
import subprocess
import tempfile
from pathlib import Path

import pytest

__all__ = ["validator_or_skip", "validate_glb", "validate_files", "errors_of", "NODE_PREFIX"]

# the validator's only releases are pre-releases, which a range such as "@2" does not match;
# the Makefile's gltf-validator target installs the same
VALIDATOR_PACKAGE = "gltf-validator@2.0.0-dev.3.10"
NODE_PREFIX = Path(os.environ.get("VIZCRAFT_NODE_PREFIX", Path.home() / ".cache" / "vizcraft" / "node"))

# validates each GLB of the JSON list of paths on stdin; prints one JSON list of the reports
_SCRIPT = """
const fs = require('fs');
const validator = require('gltf-validator');
const paths = JSON.parse(fs.readFileSync(0, 'utf8'));
Promise.all(paths.map((p) => validator.validateBytes(new Uint8Array(fs.readFileSync(p)), {maxIssues: 200})))
  .then((reports) => { console.log(JSON.stringify(reports)); })
  .catch((error) => { console.error(String(error)); process.exit(3); });
"""


@functools.lru_cache(maxsize=1)
def _find() -> tuple[str | None, str]:
    """(the node executable, "") when node and the validator are ready, else (None, why)."""
    node = shutil.which("node")
    if node is None:
        return None, "node is not installed (apt-get install nodejs npm)"
    package = NODE_PREFIX / "node_modules" / "gltf-validator"
    if not package.exists():
        npm = shutil.which("npm")
        if npm is None:
            return None, f"the npm package gltf-validator is not in {NODE_PREFIX} and npm is missing"
        try:
            subprocess.run([npm, "install", "--prefix", str(NODE_PREFIX), "--no-audit", "--no-fund",
                            VALIDATOR_PACKAGE], check=True, capture_output=True, timeout=180)
        except (subprocess.SubprocessError, OSError) as e:
            return None, f"could not install gltf-validator into {NODE_PREFIX} ({e})"
    return node, ""


def validator_or_skip() -> str:
    """The node executable when the validator can run; skips the test otherwise."""
    node, why = _find()
    if node is None:
        pytest.skip(f"glTF validator unavailable: {why}")
    return node


def validate_files(paths) -> dict[Path, dict]:
    """The validator's report (its JSON; ``issues.messages`` the findings) of each GLB file
    in ``paths``, by path (one node process for all)."""
    node = validator_or_skip()
    paths = [Path(p) for p in paths]
    env = {**os.environ, "NODE_PATH": str(NODE_PREFIX / "node_modules")}
    done = subprocess.run([node, "-e", _SCRIPT], input=json.dumps([str(p) for p in paths]), capture_output=True,
                          text=True, env=env, timeout=300)
    if done.returncode != 0:
        raise RuntimeError(f"gltf-validator failed: {done.stderr.strip()}")
    return dict(zip(paths, json.loads(done.stdout)))


def validate_glb(data: bytes) -> dict:
    """The validator's report of GLB bytes ``data``."""
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "file.glb"
        path.write_bytes(data)
        return validate_files([path])[path]


def errors_of(report: dict) -> list[str]:
    """The report's errors (severity 0) as 'CODE at POINTER: message' lines."""
    return [f"{m['code']} at {m.get('pointer', '')}: {m['message']}"
            for m in report["issues"]["messages"] if m["severity"] == 0]
