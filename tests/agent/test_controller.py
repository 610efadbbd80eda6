"""The Braitenberg controller (Eq. 4) and its CC / CD / DD discretisations."""

from __future__ import annotations

import numpy as np
import pytest

from robot_agent.core.controller import CONTROLS, binarise, braitenberg, quantise


def test_linear_map_by_hand() -> None:
    w = np.zeros(20)
    w[0], w[1], w[9] = 0.1, 0.5, -0.2  # left: bias, ds0, ds8
    w[10], w[14] = -0.3, 0.25  # right: bias, ds3 (i_4 = ds3 -> w_14)
    p = np.array([0.4, 0, 0, 0.8, 0, 0, 0, 0, 0.5])
    np.testing.assert_allclose(
        braitenberg(w, p), [0.1 + 0.5 * 0.4 - 0.2 * 0.5, -0.3 + 0.25 * 0.8]
    )


def test_clipped_to_unit_range() -> None:
    w = np.zeros(20)
    w[0], w[10] = 7.0, -3.0
    np.testing.assert_array_equal(braitenberg(w, np.zeros(9)), [1.0, -1.0])


@pytest.mark.parametrize(
    ("levels", "speeds", "expected"),
    [
        (3, [-1, -0.6, -0.5, -0.4, 0, 0.4, 0.5, 0.51, 1], [-1, -1, 0, 0, 0, 0, 0, 1, 1]),
        (
            5,
            [-1, -0.8, -0.75, -0.7, -0.25, -0.1, 0.1, 0.25, 0.26, 0.5, 0.74, 0.75, 0.76, 1],
            [-1, -1, -0.5, -0.5, 0, 0, 0, 0, 0.5, 0.5, 0.5, 0.5, 1, 1],
        ),
    ],
)
def test_quantise_nearest_ties_towards_zero(levels, speeds, expected) -> None:
    np.testing.assert_array_equal(quantise(np.array(speeds), levels), expected)


def test_cd_and_dd_by_hand() -> None:
    w = np.zeros(20)
    w[0], w[1] = 0.2, 0.7  # left = 0.2 + 0.7 * ds0
    w[10], w[11] = -0.3, -0.5  # right = -0.3 - 0.5 * ds0
    p = np.zeros(9)
    p[0] = 0.6  # continuous: left 0.62, right -0.6
    np.testing.assert_array_equal(braitenberg(w, p, "cd"), [1.0, -1.0])
    # dd: ds0 >= 0.5 -> 1: left 0.9 -> 1.0, right -0.8 -> -1.0
    np.testing.assert_array_equal(braitenberg(w, p, "dd"), [1.0, -1.0])
    p[0] = 0.4  # cd: 0.48 -> 0, -0.5 -> 0 (tie towards 0); dd: ds0 -> 0: 0.2 -> 0, -0.3 -> -0.5
    np.testing.assert_array_equal(braitenberg(w, p, "cd"), [0.0, 0.0])
    np.testing.assert_array_equal(braitenberg(w, p, "dd"), [0.0, -0.5])


def test_binarise_threshold_counts_as_obstacle() -> None:
    np.testing.assert_array_equal(binarise(np.array([0.0, 0.4999, 0.5, 1.0])), [0, 0, 1, 1])


@pytest.mark.parametrize("control", CONTROLS)
def test_batched_equals_loop(control) -> None:
    rng = np.random.default_rng(3)
    w = rng.uniform(-2, 2, (4, 3, 20))
    p = rng.random((4, 3, 9))
    out = braitenberg(w, p, control)
    assert out.shape == (4, 3, 2)
    for i in range(4):
        for j in range(3):
            np.testing.assert_array_equal(out[i, j], braitenberg(w[i, j], p[i, j], control))
    # one weight vector broadcast over many scans
    np.testing.assert_array_equal(braitenberg(w[0, 0], p, control)[1, 2],
                                  braitenberg(w[0, 0], p[1, 2], control))


def test_bad_shapes_and_control() -> None:
    with pytest.raises(ValueError, match="weights"):
        braitenberg(np.zeros(19), np.zeros(9))
    with pytest.raises(ValueError, match="proximity"):
        braitenberg(np.zeros(20), np.zeros(8))
    with pytest.raises(ValueError, match="control"):
        braitenberg(np.zeros(20), np.zeros(9), "xx")  # type: ignore[arg-type]
