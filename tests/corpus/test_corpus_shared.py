"""Integration: analyse every model in ../shared/data/models (skipped when absent)."""

from collections import Counter

import pytest

from tests.helpers import requires_shared
from vizcraft.corpus import Corpus

pytestmark = [requires_shared(), pytest.mark.shared, pytest.mark.slow, pytest.mark.xdist_group("shared_corpus")]


def test_analyse_the_whole_shared_corpus(shared_corpus, record_property):
    report, folder = shared_corpus
    total = len(report.analysed) + len(report.failed)
    assert total == 216
    assert len(report.analysed) >= 205, report.failed
    rows = sorted(report.analysed, key=lambda r: r["name"])
    lines = [f"{'shape':<66}{'parts':>6}{'contacts':>9}  {'symmetry':<12}{'levels':>6}"]
    lines += [f"{r['name']:<66}{r['parts']:>6}{r['contacts']:>9}  {r['symmetry']:<12}{r['levels']:>6}" for r in rows]
    lines += [f"NOT ANALYSED {f['name']}: {f['error']}" for f in report.failed]
    kinds = Counter(r["symmetry"] for r in rows)
    parts = sorted(r["parts"] for r in rows)
    lines.append(f"{len(rows)} of {total} analysed; symmetry found: {dict(kinds)}; median parts: "
                 f"{parts[len(parts) // 2]}; contacts (0.1 %) in all: {sum(r['contacts'] for r in rows)}")
    # printed at the end of the pytest run by conftest.pytest_terminal_summary (works under xdist)
    record_property("run_summary", "\n".join(lines))
    # welding matters: the median shape has a handful of parts, not ~100 seam fragments
    assert 3 <= parts[len(parts) // 2] <= 30
    assert kinds["reflection"] >= 60
    assert sum(r["contacts"] > 0 for r in rows) >= 150
    corpus = Corpus(folder)
    # names are relative paths: the duplicated file names stay distinct
    assert "quaternius_blend2glb/furniture_2017/Chair" in corpus
    assert "quaternius_fbx2glb/furniture_2019/Chair" in corpus
    a = corpus.load("khronos_gltf_sample_models/ReciprocatingSaw")
    assert len(a.parts) > 50
    spec_gloss = corpus.load("kenney_furniture_fbx2glb/bathroomSink")
    assert any(m.specular_glossiness is not None for m in spec_gloss.materials)
