r"""Tests of fso_ros.models.aperture: the AR(1) receiving-aperture motion of eq. (6).

References
----------
* Stationary variance of x_{k+1} = a x_k + r w_k: Var = a^2 Var + r^2, so r^2 / (1 - a^2); lag-1
  autocorrelation a. The simulation starts in the stationary law, so no warm-up is needed.
  Tolerance: the sample variance of a Gaussian AR(1) pooled over R independent runs of N steps has
  relative standard error sqrt(2 tau / (R N)) with tau = (1 + a^2)/(1 - a^2) (integrated
  autocorrelation time of x^2); the lag-1 estimate has standard error sqrt((1 - a^2)/(R N)).
  The tests allow 4 standard errors.
* coefficients_from_physics: a^l = 1 - k1 dT / gamma1 (paper, eq. (6)) and the noise gain of
  the Euler step of gamma1 dx = -k1 x dt + sqrt(2 kB T gamma1) dW, i.e. sqrt(2 kB T dT / gamma1)
  (docs/model.md Sec. 2); as dT -> 0 its stationary variance must tend to equipartition, kB T / k1.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from numpy.testing import assert_allclose

from fso_ros import noise
from fso_ros.config import ApertureParams
from fso_ros.errors import ParameterError
from fso_ros.models.aperture import aperture_step, aperture_step_scalar, coefficients_from_physics, \
    stationary_variance


@pytest.mark.parametrize("a, r", [(0.995, 0.01), (0.9, 0.05), (-0.5, 1.0), (0.0, 2.0)])
def test_stationary_variance_formula(a: float, r: float) -> None:
    assert_allclose(stationary_variance(ApertureParams(a_l=a, r_l=r, c_l=1.0)), r * r / (1 - a * a), rtol=1e-14)


def test_step_formula() -> None:
    params = ApertureParams(a_l=0.9, r_l=0.05, c_l=1.0)
    x = np.array([0.0, 1.0, -2.0])
    w = np.array([1.0, -1.0, 0.5])
    assert_allclose(aperture_step(x, w, params), [0.05, 0.85, -1.775], rtol=1e-15)


@pytest.mark.parametrize("a, r, runs, steps", [
    (0.995, 0.01, 2000, 2000),   # paper scenario (stationary std 0.1 mm)
    (0.9, 0.05, 1000, 1000),
    (-0.5, 1.0, 500, 1000),
])
def test_stationary_variance_by_simulation(a: float, r: float, runs: int, steps: int) -> None:
    params = ApertureParams(a_l=a, r_l=r, c_l=1.0)
    var = r * r / (1 - a * a)
    rng = noise.stream(3, noise.APERTURE_STREAM, 0)
    x = rng.standard_normal(runs) * math.sqrt(var)       # stationary start
    w = rng.standard_normal((steps, runs))
    trace = np.empty((steps, runs))
    for k in range(steps):
        trace[k] = x
        x = aperture_step(x, w[k], params)
    n = runs * steps
    tau = (1 + a * a) / (1 - a * a)
    measured_var = float(np.mean(trace**2))              # known mean 0
    measured_lag1 = float(np.mean(trace[1:] * trace[:-1]) / measured_var)
    print(f"a={a}: var {measured_var:.6g} (theory {var:.6g}), lag-1 {measured_lag1:.5f}")
    assert_allclose(measured_var, var, rtol=4 * math.sqrt(2 * tau / n))
    assert_allclose(measured_lag1, a, atol=4 * math.sqrt((1 - a * a) / n))


def test_coefficients_from_physics() -> None:
    k1, gamma1, kB_T, dT = 5.0, 1.0, 2e-3, 1e-3
    a, r = coefficients_from_physics(k1, gamma1, kB_T, dT)
    assert_allclose(a, 1 - k1 * dT / gamma1, rtol=1e-15)                  # 0.995
    assert_allclose(r, math.sqrt(2 * kB_T * dT / gamma1), rtol=1e-14)     # same quantity, other grouping
    assert_allclose(a, 0.995, rtol=1e-15)


@pytest.mark.parametrize("dT", [1e-2, 1e-3, 1e-4])
def test_physics_coefficients_reach_equipartition(dT: float) -> None:
    """Var = r^2/(1-a^2) = (kB T / k1) / (1 - k1 dT / (2 gamma1)) -> kB T / k1 as dT -> 0."""
    k1, gamma1, kB_T = 5.0, 2.0, 3e-3
    a, r = coefficients_from_physics(k1, gamma1, kB_T, dT)
    var = stationary_variance(ApertureParams(a_l=a, r_l=r, c_l=1.0))
    assert_allclose(var, (kB_T / k1) / (1 - k1 * dT / (2 * gamma1)), rtol=1e-9)
    assert_allclose(var, kB_T / k1, rtol=1.01 * k1 * dT / (2 * gamma1) / (1 - k1 * dT / (2 * gamma1)))


@pytest.mark.parametrize("name, kwargs", [
    ("k1", dict(k1=0.0)), ("gamma1", dict(gamma1=-1.0)), ("kB_T", dict(kB_T=math.nan)), ("dT", dict(dT=math.inf)),
])
def test_coefficients_from_physics_refuses_bad_input(name: str, kwargs: dict[str, float]) -> None:
    args = dict(k1=5.0, gamma1=1.0, kB_T=1e-3, dT=1e-3)
    args.update(kwargs)
    with pytest.raises(ParameterError, match=f"'{name}'"):
        coefficients_from_physics(**args)


def test_scalar_step_gives_the_array_steps_bits() -> None:
    """The node's float path and the simulator's array path: the same IEEE operations, equal bits."""
    params = ApertureParams(a_l=0.999, r_l=0.0013, c_l=1.0)
    rng = np.random.default_rng(7)
    x, w = rng.normal(scale=0.05, size=20_000), rng.standard_normal(20_000)
    scalar = np.array([aperture_step_scalar(float(a), float(b), params) for a, b in zip(x, w)])
    assert np.array_equal(scalar, aperture_step(x, w, params))
