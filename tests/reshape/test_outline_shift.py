"""The shift that puts a body's silhouette on the outline of what shows of the person."""

from __future__ import annotations

import numpy as np
import pytest

from vizcraft.reshape.outline_shift import outline_shift
from vizcraft.synthetic.humans import make_distant_walker_clip


@pytest.fixture(scope="module")
def walker_silhouette():
    clip = make_distant_walker_clip(1, 320, 200, 90)
    return clip.true_fit(0).silhouette()


@pytest.mark.parametrize("hidden", ["nothing", "a post through the middle", "the left half"])
def test_the_shift_of_a_partly_hidden_person_is_found(walker_silhouette, hidden):
    body = walker_silhouette
    seen = np.roll(body, (-1, 3), axis=(0, 1))            # the person 3 px right and 1 px up of the fit
    cols = np.flatnonzero(seen.any(0))
    middle = (cols[0] + cols[-1]) // 2
    if hidden == "a post through the middle":
        seen[:, middle - 4:middle + 4] = False
    elif hidden == "the left half":
        seen[:, :middle] = False
    r = outline_shift(body, seen, 90.0)
    assert np.abs(r.shift - [3.0, -1.0]).max() <= 0.25, r.shift
    assert r.cost < 0.5 * r.cost_unshifted


def test_nothing_seen_moves_nothing(walker_silhouette):
    r = outline_shift(walker_silhouette, np.zeros_like(walker_silhouette), 90.0)
    assert r.outline_px == 0 and not r.shift.any()
    with pytest.raises(ValueError, match="differ in size"):
        outline_shift(walker_silhouette, walker_silhouette[1:], 90.0)
