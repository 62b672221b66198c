"""The examples in the modules' docstrings run and give what they say."""

from __future__ import annotations

import doctest
import importlib
from pathlib import Path

import pytest

import vizcraft

ROOT = Path(vizcraft.__file__).parent
WITH_EXAMPLES = sorted(".".join(("vizcraft",) + path.relative_to(ROOT).with_suffix("").parts)
                       for path in ROOT.rglob("*.py") if path.name != "__init__.py" and ">>> " in path.read_text())


def test_some_modules_have_examples():
    assert {"vizcraft.geometry.camera", "vizcraft.reshape.warp_quality"} <= set(WITH_EXAMPLES)


@pytest.mark.parametrize("name", WITH_EXAMPLES)
def test_docstring_examples(name):
    result = doctest.testmod(importlib.import_module(name), optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE)
    assert result.failed == 0, f"{name}: {result.failed} of {result.attempted} examples failed (run python -m doctest -v)"
