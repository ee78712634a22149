r"""Tests of the shared control law (fso_ros.control_law) and of the latency-aware closed loop.

References
----------
* A transparent re-implementation of the law written from docs/control.md (lists, explicit loops):
  keep every control sent; the estimate of x~_{k-L} is the newest delivered measurement x~_s predicted
  forward over u_s .. u_{k-L-1}; u_k = u* - K (x^_{k-L}, u_{k-L}, ..., u_{k-1}).
* The minimum-variance reference of issue 10, sum_a P(a) C (sum_{j<=a} A^j R R' A^j') C', checked by
  a Monte Carlo of the dead-beat predictor on the *linear* plant (the reference's own assumptions).
"""

from __future__ import annotations

import numpy as np
import pytest
from numpy.testing import assert_allclose

from fso_ros.config import load_scenario
from fso_ros.control_law import ScalarControlLaw
from fso_ros.delay_design import minimum_variance_gain, predictor_gain, reference_variance
from fso_ros.design import spec_from_gain
from fso_ros.models.plant import augmented_plant

PAPER = load_scenario(None)
PLANT = augmented_plant(PAPER)


def _scenario(L: int, p: float = 0.0, source: str = "delay_aware"):
    return PAPER.with_values(**{"feedback.latency_steps": L, "feedback.drop_probability": p,
                                "control.gain_source": source})


def _positions(x_dev: np.ndarray) -> tuple[float, float]:
    """Measured (theta, alpha) of a deviation state (c^p = c^l = 1, x* = I0)."""
    return float(x_dev[0] + PLANT.x_star), float(x_dev[1])


class _ReferenceLaw:
    """The law of docs/control.md, written out with lists (one run)."""

    def __init__(self, K: np.ndarray, L: int) -> None:
        self.K, self.L = np.asarray(K, dtype=float).ravel(), L
        self.u: list[float] = []
        self.measured: tuple[int, np.ndarray] = (-1, np.zeros(2))  # nothing yet: at rest

    def control_at(self, j: int) -> float:
        return self.u[j] if 0 <= j < len(self.u) else 0.0

    def step(self, k: int, measurement: tuple[int, np.ndarray] | None) -> float:
        while len(self.u) < k:  # missed samples: no control, the channel applied u* (u~ = 0)
            self.u.append(0.0)
        if measurement is not None and measurement[0] > self.measured[0]:
            self.measured = measurement
        s, x = self.measured
        x = x.copy()
        for j in range(max(s, 0), k - self.L):
            x = PLANT.A @ x + PLANT.B[:, 0] * self.control_at(j)
        z = np.concatenate([x, [self.control_at(j) for j in range(k - self.L, k)]])
        u = -float(self.K @ z)
        self.u.append(u)
        return u


def test_no_latency_ideal_link_is_plain_state_feedback() -> None:
    K = np.array([0.8, -0.79])
    laws = [ScalarControlLaw(spec_from_gain(_scenario(0), PLANT, K, predict=True), extra_history=0)
            for _ in range(3)]
    rng = np.random.default_rng(1)
    for _ in range(5):
        x = rng.standard_normal((2, 3))
        u = np.array([law.step(True, float(x[0, j] + PLANT.x_star), float(x[1, j])) for j, law in enumerate(laws)])
        assert_allclose(u, PLANT.u_star - (K[0] * x[0] + K[1] * x[1]), rtol=0, atol=1e-15)


def test_fixed_law_holds_the_last_measurement() -> None:
    K = np.array([0.275, -0.019])
    law = ScalarControlLaw(spec_from_gain(_scenario(3, 0.5, "fixed"), PLANT, K, predict=False))
    u1 = law.step(True, PLANT.x_star + 0.3, 0.1)
    u2 = law.step(False, np.nan, np.nan)
    assert_allclose(u1, -(0.275 * 0.3 - 0.019 * 0.1), rtol=1e-14)
    assert_allclose(u2, u1, rtol=0, atol=0)


@pytest.mark.parametrize("L", [0, 1, 4])
def test_predicting_law_over_losses_equals_the_written_out_law(L: int) -> None:
    rng = np.random.default_rng(10 + L)
    K = rng.uniform(-1, 1, 2 + L)
    law = ScalarControlLaw(spec_from_gain(_scenario(L, 0.5), PLANT, K, predict=True), extra_history=0)
    ref = _ReferenceLaw(K, L)
    states = rng.standard_normal((200, 2)) * 0.2
    for k in range(200):
        delivered = k >= L and rng.random() > 0.4
        x = states[k - L] if delivered else np.zeros(2)
        theta, alpha = _positions(x)
        u = law.step(delivered, theta, alpha)
        expected = ref.step(k, (k - L, x) if delivered else None)
        assert_allclose(u, PLANT.u_star + expected, rtol=1e-12, atol=1e-14, err_msg=f"k={k}")


def test_real_time_ages_and_missed_slots_equal_the_written_out_law() -> None:
    """Measurements of varying age (older and fresher than L, repeated, out of date) and missed slots."""
    L = 2
    rng = np.random.default_rng(5)
    K = rng.uniform(-1, 1, 2 + L)
    law = ScalarControlLaw(spec_from_gain(_scenario(L), PLANT, K, predict=True))
    ref = _ReferenceLaw(K, L)
    states = rng.standard_normal((400, 2)) * 0.2
    k = 0
    while k < 300:
        k += 1 if rng.random() > 0.15 else int(rng.integers(2, 5))  # sometimes slots are missed
        law.skip_to(k)
        age = int(rng.integers(0, 7))
        sample = max(k - age, 0)
        delivered = rng.random() > 0.3
        x = states[sample]
        theta, alpha = _positions(x)
        u = law.step(delivered, theta, alpha, sample)
        expected = ref.step(k, (sample, x) if delivered else None)
        assert_allclose(u, PLANT.u_star + expected, rtol=1e-12, atol=1e-14, err_msg=f"k={k}")
    assert law.predicted > 0


def test_measurement_older_than_the_history_is_not_used() -> None:
    L = 1
    law = ScalarControlLaw(spec_from_gain(_scenario(L), PLANT, np.array([0.5, -0.5, 0.5]), predict=True),
                           extra_history=4)
    law.skip_to(20)
    law.step(True, PLANT.x_star + 1.0, 0.0, 10)
    assert law.too_old == 1


@pytest.mark.parametrize("L, p", [(1, 0.0), (3, 0.3), (5, 0.5)])
def test_dead_beat_predictor_on_the_linear_plant_reaches_the_reference(L: int, p: float) -> None:
    """Monte Carlo of the reference's own set-up: 300 runs x 2,000 steps after 200 of warm-up."""
    runs, steps, warm = 300, 2200, 200
    K = predictor_gain(PLANT, minimum_variance_gain(PLANT), L)
    spec = spec_from_gain(_scenario(L, p), PLANT, K, predict=True)
    laws = [ScalarControlLaw(spec, extra_history=0) for _ in range(runs)]
    rng = np.random.default_rng(100 + L)
    x = np.zeros((2, runs))
    queue: list[np.ndarray] = []
    ys = []
    for k in range(steps):
        queue.append(x.copy())
        arrived = queue.pop(0) if len(queue) > L else None
        delivered = np.zeros(runs, dtype=bool) if arrived is None else rng.random(runs) >= p
        shown = np.zeros((2, runs)) if arrived is None else arrived
        u = np.array([law.step(bool(delivered[j]), float(shown[0, j] + PLANT.x_star), float(shown[1, j]))
                      for j, law in enumerate(laws)]) - PLANT.u_star
        x = PLANT.A @ x + PLANT.B @ u[None, :] + PLANT.R @ rng.standard_normal((2, runs))
        if k >= warm:
            ys.append(PLANT.C @ x)
    var = float(np.var(np.concatenate(ys)))
    assert_allclose(var, reference_variance(PLANT, L, p), rtol=0.03)


@pytest.mark.parametrize("L, p", [(1, 0.0), (3, 0.3), (5, 0.5)])
def test_delay_aware_closed_loop_meets_the_variance_goal(L: int, p: float) -> None:
    """Issue 10's bar on the nonlinear loop: var(y) <= 1.3 var_ref and below the open loop."""
    from fso_ros.simulation import simulate

    scenario = _scenario(L, p)
    closed = simulate(scenario, steps=6000, runs=10, seed=3, warmup_steps=500)
    open_ = simulate(scenario, steps=6000, runs=10, seed=3, warmup_steps=500, open_loop=True)
    ratio = closed.pointing_error["var"] / reference_variance(PLANT, L, p)
    assert ratio <= 1.3, ratio
    assert closed.pointing_error["var"] < open_.pointing_error["var"]


def test_delay_aware_loop_is_stable_over_the_parameter_range() -> None:
    """The corners L = 20 and p = 0.9: finite, below the open loop, near the reference."""
    from fso_ros.simulation import simulate

    for L, p in ((0, 0.9), (20, 0.9)):
        scenario = _scenario(L, p)
        result = simulate(scenario, steps=4000, runs=8, seed=4, warmup_steps=400)
        open_ = simulate(scenario, steps=4000, runs=8, seed=4, warmup_steps=400, open_loop=True)
        var = result.pointing_error["var"]
        assert np.isfinite(var) and var < open_.pointing_error["var"]
        assert var <= 1.5 * reference_variance(PLANT, L, p), (L, p, var)


@pytest.mark.parametrize("L, predict", [(0, False), (0, True), (3, True), (3, False)])
def test_scalar_law_gives_the_same_bits_as_the_compiled_law(L: int, predict: bool) -> None:
    """The controller node's ScalarControlLaw (law_step interpreted, lists) against the simulator's
    compiled law_step (fso_ros.loop_kernel, numpy arrays, a run's ring at a non-zero offset): exact
    equality (no tolerance) over losses, real-time ages (older and fresher than L, out of date) and
    missed samples."""
    from fso_ros import loop_kernel
    from fso_ros.control_law import EVENT_PREDICTED, EVENT_TOO_OLD, EXTRA_HISTORY, law_parameters

    rng = np.random.default_rng(40 + L + 10 * predict)
    K = rng.uniform(-1, 1, 2 + L if predict else 2)
    spec = spec_from_gain(_scenario(L, 0.3, "delay_aware" if predict else "fixed"), PLANT, K, predict=predict)
    scalar = ScalarControlLaw(spec)
    size = scalar.size
    assert size == (L + 1 + EXTRA_HISTORY if predict else 1)
    off = 2 * size                                    # run 2 of a 3-run history
    history = np.full(3 * size, 7.0)
    history[off:off + size] = 0.0
    law_t, K_u = law_parameters(spec), np.array(spec.K[2:], dtype=float)
    law_L = L if predict else 0
    base_p, base_l, base_sample, base_at = 0.0, 0.0, -1, -1 - law_L
    predicted = too_old = 0
    k = compiled_k = 0
    for _ in range(400):
        k += 1 if rng.random() > 0.1 else int(rng.integers(2, 4))
        scalar.skip_to(k)
        while compiled_k < k:
            if predict:
                base_p, base_l, base_at = loop_kernel.advance_base(compiled_k, law_L, base_p, base_l, base_at,
                                                                   history, off, size, law_t)
            history[off + compiled_k % size] = 0.0
            compiled_k += 1
        theta, alpha = float(PLANT.x_star + rng.normal(0, 0.3)), float(rng.normal(0, 0.1))
        delivered = bool(rng.random() > 0.3)
        sample = None if rng.random() < 0.3 else max(k - int(rng.integers(0, 8)), 0)
        u_compiled, base_p, base_l, base_sample, base_at, event = loop_kernel.law_step(
            k, delivered, theta, alpha, sample is not None, 0 if sample is None else sample, law_L, predict,
            base_p, base_l, base_sample, base_at, history, off, size, law_t, K_u)
        predicted += event == EVENT_PREDICTED
        too_old += event == EVENT_TOO_OLD
        compiled_k += 1
        u_scalar = scalar.step(delivered, theta, alpha, sample)
        assert u_compiled == u_scalar, k
        assert history[off:off + size].tolist() == scalar.history, k
    assert (predicted, too_old) == (scalar.predicted, scalar.too_old)
    assert np.all(history[:off] == 7.0)               # the other runs' rings are untouched
    if predict and L > 0:
        assert predicted > 0
