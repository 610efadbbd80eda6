"""The fitness of Eq. 1-3, per step and over an evaluation."""

from __future__ import annotations

import numpy as np
import pytest

from robot_agent.core.fitness import FitnessAccumulator, step_fitness

STEPS = 625


def _evaluate(proximity, wheels) -> tuple[float, float, float]:
    acc = FitnessAccumulator()
    for p, w in zip(proximity, wheels, strict=True):
        acc.add(p, w)
    f, fv, fi = acc.result()
    return float(f), float(fv), float(fi)


def test_standing_still_is_zero() -> None:
    assert _evaluate(np.zeros((STEPS, 9)), np.zeros((STEPS, 2)))[0] == 0.0


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_full_speed_in_free_space_is_one(sign) -> None:
    assert _evaluate(np.zeros((STEPS, 9)), np.full((STEPS, 2), sign)) == (1.0, 1.0, 0.0)


def test_touching_is_zero() -> None:
    p = np.zeros((STEPS, 9))
    p[:, 4] = 1.0
    assert _evaluate(p, np.ones((STEPS, 2)))[0] == 0.0


def test_spinning_on_the_spot_is_zero() -> None:
    w = np.tile([1.0, -1.0], (STEPS, 1))
    assert _evaluate(np.zeros((STEPS, 9)), w)[0] == 0.0


def test_mixed_case_by_hand() -> None:
    # 4 steps: f_v = (1 + 0.5 + 0.25 + 0) / 4 = 0.4375, f_i = (0 + 0.2 + 0.6 + 1) / 4 = 0.45
    p = np.zeros((4, 9))
    p[1, 0], p[1, 3] = 0.1, 0.2
    p[2, 8] = 0.6
    p[3, 2] = 1.0
    w = np.array([[1.0, 1.0], [0.5, 0.5], [-0.5, 1.0], [0.3, -0.3]])
    f, fv, fi = _evaluate(p, w)
    assert fv == pytest.approx(0.4375)
    assert fi == pytest.approx(0.45)
    assert f == pytest.approx(0.4375 * 0.55)
    # not the mean of the per-step fitness: Eq. 1 multiplies the means
    assert f != pytest.approx(step_fitness(p, w).mean())
    np.testing.assert_allclose(step_fitness(p, w), [1.0, 0.4, 0.1, 0.0])


def test_batched_with_mask_and_reset() -> None:
    rng = np.random.default_rng(0)
    p = rng.random((50, 3, 2, 9))
    w = rng.uniform(-1, 1, (50, 3, 2, 2))
    acc = FitnessAccumulator((3, 2))
    mask = np.array([[True, True], [True, False], [False, False]])
    for k in range(50):
        acc.add(p[k], w[k], mask=mask if k >= 30 else None)  # some runs stop at step 30
    f, fv, fi = acc.result()
    assert f.shape == (3, 2)
    for i in range(3):
        for j in range(2):
            n = 50 if mask[i, j] else 30
            ref = _evaluate(p[:n, i, j], w[:n, i, j])
            np.testing.assert_allclose((f[i, j], fv[i, j], fi[i, j]), ref)
    acc.reset(np.array([[True, False], [False, False], [False, False]]))
    assert acc.steps[0, 0] == 0 and acc.steps[0, 1] == 50
    assert np.isnan(acc.result()[0][0, 0])  # an empty evaluation has no fitness
    acc.reset()
    assert not acc.steps.any() and not acc.speed_sum.any()


def test_add_rejects_wrong_shape() -> None:
    with pytest.raises(ValueError, match="expected"):
        FitnessAccumulator((2,)).add(np.zeros(9), np.zeros(2))


def test_unbatched_reset_with_mask() -> None:
    acc = FitnessAccumulator()
    acc.add(np.zeros(9), np.ones(2))
    acc.reset(np.array(False))
    assert acc.steps == 1
    acc.reset(np.array(True))
    assert acc.steps == 0
