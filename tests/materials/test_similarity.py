"""The similarity module's distances and bandwidths: the fast paths give the plain ones' values."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.distance import cdist

import vizcraft.materials.similarity as similarity
from vizcraft.materials.similarity import PART_SIGMA_FLOOR, l1_distances, part_bandwidth_direct, positive_quantile


@pytest.mark.parametrize("fraction", [0.01, 0.3, 0.5, 0.99, 1.0])
def test_the_bandwidths_are_each_rows_positive_quantile(fraction):
    rng = np.random.default_rng(1)
    d = (rng.random((40, 300)) * 60).astype(np.float32)
    d[rng.random(d.shape) < 0.1] = 0.0          # exact repeats, left out
    d[0] = 0.0                                  # a part that repeats every database part
    d[1, 1:] = 0.0                              # one valid distance
    d[2, 5] = np.inf
    expected = np.maximum([positive_quantile(row, fraction, default=1.0) for row in d], PART_SIGMA_FLOOR / 10)
    got = part_bandwidth_direct(d, fraction, floor=PART_SIGMA_FLOOR / 10)
    np.testing.assert_array_equal(got, expected)
    assert got[0] == 1.0                          # no valid distance: the default


def test_threaded_l1_distances_are_the_plain_ones(monkeypatch):
    rng = np.random.default_rng(2)
    a, b = rng.random((37, 45)) * 3, rng.random((2, 301, 45)) * 3
    plain = np.stack([cdist(a, rows, "cityblock") for rows in b])
    monkeypatch.setattr(similarity, "L1_THREADED_TERMS", 0)            # split over the cores
    np.testing.assert_array_equal(l1_distances(a, b), plain)
    np.testing.assert_array_equal(l1_distances(a, b[0], np.float32), plain[0].astype(np.float32))
    monkeypatch.setattr(similarity, "L1_THREADED_TERMS", 10 ** 12)     # one call
    np.testing.assert_array_equal(l1_distances(a, b, chunk=8), plain)
