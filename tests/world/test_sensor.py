"""The IR sensor model: noise-free linear curve, monotone table, plausible noise, shapes."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from sim_server.world import sensor


def test_noise_free_curve_is_clipped_linear() -> None:
    d = np.array([-0.01, 0.0, 0.001, 0.0045, 0.02, 0.05, 0.0999, 0.1, 0.2, 0.4455, 5.0, np.inf])
    expected = np.clip(1.0 - d / 0.10, 0.0, 1.0)
    np.testing.assert_array_equal(sensor.proximity_from_distance(d), expected)
    assert sensor.proximity_from_distance(np.array(0.0)) == 1.0
    assert sensor.proximity_from_distance(np.array(np.inf)) == 0.0


def test_noise_free_curve_is_monotone() -> None:
    d = np.linspace(0.0, 0.5, 2001)
    p = sensor.proximity_from_distance(d)
    assert np.all(np.diff(p) <= 0.0)
    assert p[0] == 1.0 and p[-1] == 0.0


def test_table_is_monotone_and_inverse_matches_at_table_points() -> None:
    table = sensor.LOOKUP_TABLE
    assert np.all(np.diff(table[:, 0]) > 0)  # distances increase
    assert np.all(np.diff(table[:, 1]) < 0)  # raw values fall: the inverse is unique
    raw = sensor.raw_from_distance(table[:, 0])
    np.testing.assert_allclose(raw, table[:, 1])
    np.testing.assert_allclose(sensor.distance_from_raw(raw), table[:, 0], atol=1e-12)
    # Beyond the table's range (or no obstacle) the sensor reads its last value.
    assert sensor.raw_from_distance(np.array([np.inf]))[0] == table[-1, 1]
    assert sensor.MAX_RANGE == table[-1, 0]


@pytest.mark.parametrize("shape", [(), (9,), (4, 9), (2, 3, 9)])
def test_shapes_and_range(shape: tuple[int, ...]) -> None:
    rng = np.random.default_rng(0)
    d = rng.uniform(0.0, 0.3, size=shape)
    for noise in (None, np.random.default_rng(1)):
        p = sensor.proximity_from_distance(d, noise)
        assert np.shape(p) == shape
        assert np.asarray(p).dtype == np.float64
        assert np.all((p >= 0.0) & (p <= 1.0))


def test_noise_is_reproducible_per_generator() -> None:
    d = np.full((4, 9), 0.03)
    a = sensor.proximity_from_distance(d, np.random.default_rng(7))
    b = sensor.proximity_from_distance(d, np.random.default_rng(7))
    c = sensor.proximity_from_distance(d, np.random.default_rng(8))
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)


def test_noise_statistics_are_plausible() -> None:
    rng = np.random.default_rng(123)
    n = 20000

    def sample(dist: float) -> np.ndarray:
        return sensor.proximity_from_distance(np.full(n, dist), rng)

    # Touching: the table's noise is 0.15 % of the raw value, so the reading stays near 1.
    touch = sample(0.0)
    assert touch.mean() > 0.99 and touch.std() < 0.02
    # Mid range: the raw noise is about 23 %, several mm of distance; unbiased to first order.
    for dist in (0.03, 0.05, 0.07):
        p = sample(dist)
        clean = 1.0 - dist / 0.10
        assert abs(np.median(p) - clean) < 0.02, dist
        assert 0.01 < p.std() < 0.2, dist
    # Far away or nothing in range: practically always 0.
    for dist in (0.2, np.inf):
        p = sample(dist)
        assert np.mean(p > 0.0) < 1e-3, dist
    # Noise spreads readings but never reverses the ordering of the means.
    means = [sample(x).mean() for x in (0.0, 0.02, 0.04, 0.06, 0.08, 0.12)]
    assert all(a > b for a, b in itertools.pairwise(means))
