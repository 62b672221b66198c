"""pytest hooks and fixtures only; the shared helpers live in tests/helpers
(``from tests.helpers import simple_chair, requires_shared, ...``)."""

from __future__ import annotations

import pytest

from tests.helpers import SHARED_DATA, SHARED_MODELS, simple_chair, single_person_photos
from vizcraft.geometry import Shape


@pytest.fixture
def chair() -> Shape:
    return simple_chair()


@pytest.fixture(scope="session")
def shared_corpus(tmp_path_factory):
    """(report, corpus folder) of every model in ../shared/data/models analysed once for the
    session (about two minutes on two cores); its tests share one xdist group
    (``shared_corpus``) so that one worker analyses it. Tests only read it."""
    from vizcraft.corpus import analyze_paths

    folder = tmp_path_factory.mktemp("shared_corpus") / "corpus"
    return analyze_paths([SHARED_MODELS], folder, workers=2), folder


def pytest_terminal_summary(terminalreporter):
    """Print the run summaries tests recorded with ``record_property("run_summary", text)``."""
    for report in terminalreporter.stats.get("passed", []) + terminalreporter.stats.get("failed", []):
        for key, value in getattr(report, "user_properties", []):
            if key == "run_summary" and report.when == "call":
                terminalreporter.write_sep("-", f"summary: {report.nodeid}")
                terminalreporter.write_line(str(value))


@pytest.fixture(scope="session")
def real_photo_fits():
    """The 10 annotated single-person photos of ../shared/data/images, each detected in the
    box round its annotation (as a user points with --person x,y,w,h) and fitted, once for
    the session: [(path, joints, height px, image, observation, fit)]. Its tests share one
    xdist group (``real_photos``)."""
    import cv2
    import numpy as np

    from vizcraft.body.detect import detect_person
    from vizcraft.body.fit import fit_person

    fits = []
    for path, joints, height in single_person_photos(SHARED_DATA):
        image = np.ascontiguousarray(cv2.imread(str(path))[..., ::-1])
        pts = np.array(list(joints.values()))
        lo, hi = pts.min(0), pts.max(0)
        pad = 0.15 * (hi - lo).max()
        obs = detect_person(image, (lo[0] - pad, lo[1] - pad, hi[0] - lo[0] + 2 * pad, hi[1] - lo[1] + 2 * pad),
                            str(path))
        fits.append((path, joints, height, image, obs, fit_person(obs)))
    return fits
