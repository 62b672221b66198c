"""Integration: blend pairs of real models from ../shared/data/models (skipped when absent)."""

import itertools

import numpy as np
import pytest

from tests.helpers import requires_shared
from vizcraft.blend import BlendSession, contact_gaps
from vizcraft.corpus import Corpus
from vizcraft.geometry import load_shape, write_shape

pytestmark = [requires_shared(), pytest.mark.shared, pytest.mark.slow, pytest.mark.xdist_group("shared_corpus")]

FOLDERS = ("kenney_furniture_fbx2glb", "quaternius_blend2glb/furniture_2017", "quaternius_glb/house_interior")


def test_blend_real_models_within_and_across_categories(shared_corpus, tmp_path, record_property):
    corpus = Corpus(shared_corpus[1])
    names = [n for n in corpus.names() if (corpus.entry(n).n_parts or 0) >= 3 and n.startswith(FOLDERS)]
    assert len(names) >= 20
    by_folder = {}
    for n in names:
        by_folder.setdefault(corpus.entry(n).source.split("/models/")[1].rsplit("/", 1)[0], []).append(n)
    rng = np.random.default_rng(0)
    within = [p for g in by_folder.values() for p in itertools.permutations(g[:6], 2)]
    across = [(a, b) for a, b in itertools.permutations(names, 2)
              if corpus.entry(a).source.rsplit("/", 1)[0] != corpus.entry(b).source.rsplit("/", 1)[0]]
    pairs = {"within": [within[i] for i in rng.permutation(len(within))[:12]],
             "across": [across[i] for i in rng.permutation(len(across))[:12]]}
    lines, shares = [], {}
    for kind, chosen in pairs.items():
        held, total = 0, 0
        for a, b in chosen:
            session = BlendSession(corpus.load(a), corpus.load(b))
            result = session.blend(0.5)
            out = write_shape(result.shape, tmp_path / "out" / f"{kind}_{total}.glb")
            back = load_shape(out)  # a valid file that reads back with every part
            assert len(back.parts) >= len(result.shape.parts) > 0
            gaps = contact_gaps(session, result)
            worst = float(gaps.max() / session.source.diagonal) if len(gaps) else 0.0
            held += worst <= 0.005
            total += 1
            lines.append(f"{kind:<7}{a:>40} -> {b:<40} worst gap {100 * worst:6.3f} %")
        shares[kind] = held / total
        lines.append(f"{kind}: {held}/{total} blends with every mutual contact within 0.5 % of the diagonal")
    record_property("run_summary", "\n".join(lines))
    # issue #3 asks for 95 % over many blends (benchmarks/blend.py measures that); on this
    # small sample allow one failing blend of twelve per kind
    assert min(shares.values()) >= 11 / 12, shares
