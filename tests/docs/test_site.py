"""The docs build as a MkDocs site with no warning: no broken link or anchor, no page
left out of the navigation, no link to a repository file that does not exist."""

from __future__ import annotations

import importlib.util
import subprocess
import sys

import pytest

from tests.helpers.docs_pages import REPO_ROOT


@pytest.mark.skipif(importlib.util.find_spec("mkdocs") is None,
                    reason="mkdocs is not installed (it comes with the test extra: pip install -e '.[test]')")
def test_mkdocs_build_strict(tmp_path):
    # not --quiet: it hides the warnings that --strict counts, and the build then passes
    result = subprocess.run([sys.executable, "-m", "mkdocs", "build", "--strict",
                             "--config-file", str(REPO_ROOT / "mkdocs.yml"), "--site-dir", str(tmp_path / "site")],
                            cwd=REPO_ROOT, capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, f"mkdocs build --strict failed:\n{result.stdout}\n{result.stderr}"
    assert (tmp_path / "site" / "index.html").exists()
    assert (tmp_path / "site" / "reshape" / "index.html").exists()
