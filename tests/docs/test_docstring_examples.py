"""The examples in the modules' docstrings, and the ``pycon`` blocks of README.md and the
docs pages, run and give what they say. (``python`` blocks on those pages are illustrative:
the pages say so where they need data or a model the tests do not build.)"""

from __future__ import annotations

import doctest
import importlib
from pathlib import Path

import pytest

import vizcraft
from tests.helpers.docs_pages import REPO_ROOT, code_blocks, pages

ROOT = Path(vizcraft.__file__).parent
WITH_EXAMPLES = sorted(".".join(("vizcraft",) + path.relative_to(ROOT).with_suffix("").parts)
                       for path in ROOT.rglob("*.py") if path.name != "__init__.py" and ">>> " in path.read_text())


def test_some_modules_have_examples():
    assert {"vizcraft.geometry.camera", "vizcraft.reshape.warp_quality"} <= set(WITH_EXAMPLES)


@pytest.mark.parametrize("name", WITH_EXAMPLES)
def test_docstring_examples(name):
    result = doctest.testmod(importlib.import_module(name), optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE)
    assert result.failed == 0, f"{name}: {result.failed} of {result.attempted} examples failed (run python -m doctest -v)"


PAGES_WITH_EXAMPLES = [p.relative_to(REPO_ROOT).as_posix() for p in pages()
                       if any(b.info == "pycon" for b in code_blocks(p.read_text(encoding="utf-8")))]


def test_some_pages_have_examples():
    assert {"docs/api.md", "docs/file-formats.md"} <= set(PAGES_WITH_EXAMPLES)


@pytest.mark.parametrize("page", PAGES_WITH_EXAMPLES)
def test_page_examples(page, tmp_path, monkeypatch):
    """A page's ``pycon`` blocks run in order in one namespace, in an empty folder."""
    monkeypatch.chdir(tmp_path)
    text = (REPO_ROOT / page).read_text(encoding="utf-8")
    parser = doctest.DocTestParser()
    runner = doctest.DocTestRunner(optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE)
    namespace: dict = {}
    for block in (b for b in code_blocks(text) if b.info == "pycon"):
        test = parser.get_doctest(block.text, namespace, page, page, block.line)
        runner.run(test, clear_globs=False)
    result = runner.summarize(verbose=False)
    assert result.attempted > 0 and result.failed == 0, f"{page}: {result.failed} of {result.attempted} examples failed"
