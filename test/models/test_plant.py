r"""Tests of fso_ros.models.plant: eq. (7) in deviation coordinates and the sector bound H.

References
----------
* Matrices: eq. (7) as corrected in docs/model.md Sec. 3: A = diag(a^p, a^l), B = [b^p; 0],
  E = [1; 0], R = diag(r^p, r^l) (w is 2-D), C = d [c^p, -c^l], H = [h, 0].
* phi~(x) = phi(x* + x) dt with x* the zero of the drift, so phi~(0) = 0; phi itself -> +inf as
  x -> 0+ (docs/model.md Sec. 1). With c = dt K / (2 sigma^2) and phi~(x) = -c (ln(x* + x) - m)/(x* + x),
  phi~'(0) = -c / x*^2, a lower bound of h = sup |phi~(x)/x| (the ratio tends to |phi~'(0)| at 0).
* h is checked against an independent brute-force grid of 1e6 points of the same ratio, written
  out again here from the formula above (not through the package's functions).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from numpy.testing import assert_allclose

from fso_ros.config import load_scenario
from fso_ros.errors import SynthesisError
from fso_ros.models import plant as P
from fso_ros.models.channel import drift_increment

PAPER = load_scenario(None)
OTHER = {"channel.a_p": 0.98, "channel.b_p": 2.0, "channel.c_p": 0.5, "aperture.c_l": 1.5, "link.d": 2.0,
         "aperture.a_l": 0.9, "aperture.r_l": 0.03, "synthesis.region_p": 1.5}


def _ratio_by_hand(x: np.ndarray, params) -> np.ndarray:
    """|phi~(x)/x| from the closed form of eqs. (3)-(4) (with the dt of docs/model.md Sec. 1)."""
    K = 2 * params.I0**2 * math.exp(params.sigma2) * (math.exp(params.sigma2) - 1) / params.tau_c
    c = params.dt * K / (2 * params.sigma2)
    m = math.log(params.I0) - (0.0 if params.drift == "paper" else 1.5 * params.sigma2)
    x_star = math.exp(m)
    z = x_star + x
    return np.abs(-c * (np.log(z) - m) / z / x)


@pytest.mark.parametrize("overrides", [{}, OTHER], ids=["paper", "other"])
def test_matrices_of_eq_proof1(overrides: dict[str, float]) -> None:
    scenario = PAPER.with_values(**overrides)
    ch, ap, d = scenario.channel, scenario.aperture, scenario.d
    plant = P.augmented_plant(scenario)
    r_p = math.sqrt(2 * ch.I0**2 * math.exp(ch.sigma2) * (math.exp(ch.sigma2) - 1) / ch.tau_c * ch.dt)
    assert plant.A.shape == (2, 2) and plant.B.shape == (2, 1) and plant.E.shape == (2, 1)
    assert plant.R.shape == (2, 2) and plant.C.shape == (1, 2) and plant.H.shape == (1, 2)
    assert_allclose(plant.A, [[ch.a_p, 0.0], [0.0, ap.a_l]], rtol=0, atol=0)
    assert_allclose(plant.B, [[ch.b_p], [0.0]], rtol=0, atol=0)
    assert_allclose(plant.E, [[1.0], [0.0]], rtol=0, atol=0)
    assert_allclose(plant.R, [[r_p, 0.0], [0.0, ap.r_l]], rtol=1e-13, atol=0)
    assert_allclose(plant.C, [[d * ch.c_p, -d * ap.c_l]], rtol=1e-15, atol=0)
    assert plant.H[0, 1] == 0.0 and plant.H[0, 0] > 0.0
    assert_allclose(plant.H[0, 0], P.lipschitz_bound(ch, scenario.region_p), rtol=1e-15)
    assert plant.region.p == scenario.region_p and plant.region.l == scenario.region_l
    assert_allclose(plant.x_star, ch.operating_point, rtol=1e-15)
    # u* makes x* a fixed point of the absolute dynamics: x* = a x* + phi(x*) dt + b u*.
    residual = ch.a_p * plant.x_star + float(drift_increment(plant.x_star, ch)) + ch.b_p * plant.u_star - plant.x_star
    assert_allclose(residual, 0.0, atol=1e-14)
    assert plant.as_dict()["C"] == plant.C.tolist()


def test_pointing_error_is_C_times_deviation_state() -> None:
    """y = d(theta - alpha - theta*) equals C x~ with x~ recovered from the positions."""
    scenario = PAPER.with_values(**OTHER)
    plant = P.augmented_plant(scenario)
    rng = np.random.default_rng(4)
    theta = rng.uniform(0.5, 3.0, 100)
    alpha = rng.normal(0.0, 0.3, 100)
    x_p, x_l = P.deviation_state(theta, alpha, scenario)
    assert_allclose(x_p, theta / scenario.channel.c_p - scenario.channel.operating_point, rtol=1e-14)
    y = P.pointing_error(theta, alpha, scenario)
    assert_allclose(y, (plant.C @ np.vstack([x_p, x_l]))[0], rtol=1e-12, atol=1e-14)
    K = np.array([[0.7, -0.2]])
    u = P.state_feedback(K, theta, alpha, plant, scenario)
    assert_allclose(u, plant.u_star - (K @ np.vstack([x_p, x_l]))[0], rtol=1e-13, atol=1e-15)


@pytest.mark.parametrize("drift", ["paper", "lognormal"])
def test_nonlinearity_vanishes_at_the_operating_point(drift: str) -> None:
    params = PAPER.with_values(**{"channel.drift": drift}).channel
    assert_allclose(P.deviation_nonlinearity(0.0, params), 0.0, atol=1e-16)
    # In absolute coordinates phi(0) = 0 is false: phi -> +inf as x -> 0+ (docs/model.md Sec. 1).
    assert float(drift_increment(1e-9, params)) > 1e6
    assert float(drift_increment(params.operating_point * 0.5, params)) > 0.0
    assert float(drift_increment(params.operating_point * 1.5, params)) < 0.0


@pytest.mark.parametrize("drift", ["paper", "lognormal"])
@pytest.mark.parametrize("region", [1e-3, 0.05, 1.0, 2.0, 3.5])
def test_lipschitz_bound_vs_brute_force(drift: str, region: float) -> None:
    """h vs max of |phi~(x)/x| on 1e6 grid points, and vs the derivative at 0.

    Second order: phi~(x)/x = phi~'(0) + phi~''(0) x / 2 + ..., phi~''(0) = 3 c / x*^3, so on a
    narrow region the sup (at x = -region) exceeds |phi~'(0)| = c/x*^2 by the factor 1 + 1.5 region/x*.
    """
    params = PAPER.with_values(**{"channel.drift": drift}).channel
    h = P.lipschitz_bound(params, region)
    grid = np.linspace(-region, region, 1_000_000)       # even count: 0 is not a grid point
    brute = float(_ratio_by_hand(grid, params).max())
    slope0 = params.drift_gain / params.operating_point**2      # |phi~'(0)| = c / x*^2
    assert h >= brute * (1 - 1e-12)                      # the bound is a supremum over the grid
    assert_allclose(h, brute, rtol=1e-9)
    assert h > slope0
    if region <= 1e-3:
        assert_allclose(h / slope0 - 1.0, 1.5 * region / params.operating_point, rtol=1e-2)


@pytest.mark.parametrize("region", [0.05, 2.0, 3.5])
def test_sector_inequality_holds_inside_and_is_tight(region: float) -> None:
    scenario = PAPER.with_values(**{"synthesis.region_p": region})
    plant = P.augmented_plant(scenario)
    params = scenario.channel
    rng = np.random.default_rng(9)
    x = np.vstack([rng.uniform(-region, region, 100_000), rng.normal(0.0, 1.0, 100_000)])
    phi = P.deviation_nonlinearity(x[0], params)
    bound = (plant.H @ x)[0] ** 2                      # x' H' H x
    assert np.all(phi**2 <= bound * (1 + 1e-12))
    # The supremum is attained at the end x~ = -region (towards x^p = 0) and violated just beyond it.
    edge = np.array([-region, -region * (1 + 1e-3), -region * (1 + 1e-2)])
    phi_edge = P.deviation_nonlinearity(edge, params)
    ratio = phi_edge**2 / (plant.H[0, 0] * edge) ** 2
    assert_allclose(ratio[0], 1.0, rtol=1e-9)
    assert ratio[1] > 1.0 and ratio[2] > ratio[1]


@pytest.mark.parametrize("region_factor", [1.0, 1.5, 0.0, -0.1])
def test_lipschitz_bound_refuses_a_region_reaching_zero(region_factor: float) -> None:
    params = PAPER.channel
    with pytest.raises(SynthesisError, match="x\\^p <= 0") as info:
        P.lipschitz_bound(params, region_factor * params.operating_point if region_factor else 0.0)
    assert info.value.exit_code == 3


def test_check_stabilisable() -> None:
    plant = P.augmented_plant(PAPER)
    P.check_stabilisable(plant)                                     # a_l = 0.995: fine
    unstable = dataclasses.replace(plant, A=np.diag([plant.A[0, 0], 1.01]))
    with pytest.raises(SynthesisError, match="1.01") as info:
        P.check_stabilisable(unstable)
    assert info.value.exit_code == 3
    assert "not actuated" in str(info.value)
    with pytest.raises(SynthesisError):
        P.check_stabilisable(dataclasses.replace(plant, A=np.diag([1.0, -1.0])))   # |lambda| = 1
    # An unstable channel mode is reachable through B: stabilisable (PBH), no error.
    P.check_stabilisable(dataclasses.replace(plant, A=np.diag([1.5, 0.995])))


def test_inside_region() -> None:
    region = P.Region(p=2.0, l=1.0)
    inside = P.inside_region(np.array([0.0, 2.0, -2.0, 2.1, 0.0]), np.array([0.0, 1.0, -1.0, 0.0, -1.1]), region)
    assert inside.tolist() == [True, True, True, False, False]


def test_scalar_pointing_error_gives_the_array_bits() -> None:
    """The photodetector node's float path against :func:`pointing_error` on arrays: equal bits."""
    sc = load_scenario(None)
    rng = np.random.default_rng(3)
    theta_star = sc.channel.c_p * sc.channel.operating_point
    theta, alpha = theta_star + rng.normal(size=20_000), rng.normal(scale=0.1, size=20_000)
    scalar = np.array([P.pointing_error_scalar(float(t), float(a), theta_star, sc.d) for t, a in zip(theta, alpha)])
    assert np.array_equal(scalar, P.pointing_error(theta, alpha, sc))
