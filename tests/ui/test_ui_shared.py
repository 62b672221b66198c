"""The blend and materials pages on real models from ../shared/data/models (skipped when
absent): the pages load a real corpus and query, respond to the same actions as in the
browser tests, and export what they show."""

from __future__ import annotations

import numpy as np
import pytest

from tests.helpers import SHARED_MODELS, requires_shared
from tests.helpers import free_port as _free_port, wait_until as _wait

pytestmark = [requires_shared(), pytest.mark.shared]

MODELS = ["kenney_starter_kit_racing/vehicle-truck-green.glb",
          "kenney_starter_kit_racing/vehicle-truck-purple.glb",
          "kenney_starter_kit_racing/vehicle-motorcycle.glb",
          "kenney_furniture_fbx2glb/desk.glb"]
QUERY = "kenney_starter_kit_racing/vehicle-truck-yellow.glb"


def test_blend_and_materials_pages_on_real_models(tmp_path):
    from vizcraft.corpus import analyze_paths
    from vizcraft.geometry import load_shape
    from vizcraft.ui.app import UiApp, UiSources
    from vizcraft.ui.materials_page import similar_parts

    analyze_paths([SHARED_MODELS / m for m in MODELS], tmp_path / "corpus", workers=1)
    app = UiApp(UiSources(corpus=tmp_path / "corpus", query=SHARED_MODELS / QUERY, out_dir=tmp_path / "ui",
                          pages=("blend", "materials")), port=_free_port())
    try:
        m, b = app.materials, app.blend
        _wait(lambda: (m.ready or m.error.visible) and (b.result is not None or b.error.visible),
              600, "both pages")
        assert not m.error.visible, m.error.content
        assert not b.error.visible, b.error.content
        # materials: the real truck's parts, a fixation that reaches its similar parts
        s = m.session
        assert s.n_parts == len(m.analysis.parts) >= 2
        part = next((p for p in range(s.n_parts) if similar_parts(s, p)), 0)
        m.select(part)
        assert len(m._buttons) == min(5, s.factors.n_candidates) and m.swatches.visible
        second = s.suggest(part, 2)[1].candidate
        n = m.updates
        m.fix(part, second)
        assert m.updates == n + 1 and s.fixed == {part: second} and m.changes.visible
        path = m.export_glb()
        assert len(load_shape(path).parts) == s.n_parts
        # blend: two real trucks, the weight to 1, one brush click, export
        green = next(n for n in b.names if n.endswith("truck-green"))
        purple = next(n for n in b.names if n.endswith("truck-purple"))
        b.source.value = green
        b.target.value = purple
        _wait(lambda: b.session is not None and b.session.target.name == purple, 120, "the pair")
        b.set_weight(1.0)
        assert b.selection.all()
        before = b.selection.copy()
        b.brush(0)
        assert (b.selection != before).sum() == 1
        out = b.export_glb()
        assert out.exists() and len(load_shape(out).parts) >= 2
        assert np.isfinite(np.concatenate([p.vertices for p in load_shape(out).parts])).all()
    finally:
        app.stop()
