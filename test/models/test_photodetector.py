"""Tests of fso_ros.models.photodetector: Gaussian beam on a circular detector.

References: the on-axis closed form 1 - exp(-2a^2/w^2); a direct 2-D integration of the
beam profile over the disk (scipy.integrate.dblquad, Cartesian coordinates, independent
of the Bessel reduction used by the code); the non-central chi-square CDF
(scipy.special.chndtr), which equals the collected fraction because the beam profile is
a 2-D Gaussian with per-axis variance w^2/4.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from numpy.testing import assert_allclose
from scipy import integrate, special

from fso_ros.errors import ParameterError
from fso_ros.models import photodetector as P

A = P.PAPER_DETECTOR_RADIUS_MM  # 0.25 mm (Table 1: 0.5 mm diameter)


def _dblquad_fraction(r: float, a: float, w: float) -> float:
    """Beam power on the disk x^2 + y^2 <= a^2 for a beam centred at (r, 0), by dblquad."""

    def intensity(y: float, x: float) -> float:
        return 2.0 / (math.pi * w * w) * math.exp(-2.0 * ((x - r) ** 2 + y * y) / (w * w))

    def half_chord(x: float) -> float:
        return math.sqrt(max(a * a - x * x, 0.0))

    val, _ = integrate.dblquad(intensity, -a, a, lambda x: -half_chord(x), half_chord, epsabs=0.0, epsrel=1e-11)
    return float(val)


def _chi2_fraction(r: np.ndarray, a: float, w: float) -> np.ndarray:
    """P(|X| <= a), X ~ N((r, 0), (w/2)^2 I): noncentral chi-square, 2 dof, nc = 4r^2/w^2."""
    return np.asarray(special.chndtr(4.0 * a * a / (w * w), 2, 4.0 * r * r / (w * w)))


def test_paper_detector_radius() -> None:
    assert P.PAPER_DETECTOR_DIAMETER_MM == 0.5
    assert A == 0.25


@pytest.mark.parametrize("w", [0.05, 0.25, 0.5, 1.0, 2.0, 5.0, 20.0])
def test_on_axis_fraction_closed_form(w: float) -> None:
    """r = 0: 1 - exp(-2a^2/w^2) (evaluated as -expm1 to keep digits when a << w), rtol 1e-12."""
    ref = -math.expm1(-2.0 * A * A / (w * w))
    assert_allclose(P.collected_fraction(0.0, A, w), ref, rtol=1e-12)
    assert_allclose(P.on_axis_fraction(A, w), ref, rtol=1e-15)
    assert_allclose(P.DetectorGeometry(A, w).on_axis_fraction(), ref, rtol=1e-15)


@pytest.mark.parametrize("w", [0.5, 2.0])
@pytest.mark.parametrize("r", [0.0, 0.1, 0.25, 0.5, 1.0, 2.0])
def test_exact_matches_direct_2d_integration(r: float, w: float) -> None:
    """Reference: dblquad of the profile over the disk (epsrel 1e-11); rtol 1e-7
    (observed ~1e-15, 1e-14 at the 4e-13 tail value r=2, w=0.5)."""
    assert_allclose(P.collected_fraction(r, A, w), _dblquad_fraction(r, A, w), rtol=1e-7)


@pytest.mark.parametrize("w", [0.0025, 0.025, 0.1, 0.25, 1.0, 2.0, 20.0])
def test_exact_matches_noncentral_chi2(w: float) -> None:
    """Against chndtr over r in [0, a + 5w], w/a from 0.01 to 80: atol 1e-11, rtol 1e-9."""
    r = np.linspace(0.0, A + 5.0 * w, 301)
    assert_allclose(P.collected_fraction(r, A, w), _chi2_fraction(r, A, w), rtol=1e-9, atol=1e-11)


def test_vectorised_shapes_blocks_and_sign() -> None:
    """2-D input keeps its shape; > one block of r values; f(-r) = f(r)."""
    w = 2.0
    r = np.linspace(-6.0, 6.0, 200_001)
    h = P.collected_fraction(r, A, w)
    assert h.shape == r.shape
    assert_allclose(h, _chi2_fraction(np.abs(r), A, w), rtol=1e-11, atol=1e-15)
    assert_allclose(h, h[::-1], rtol=1e-14)
    r2 = np.array([[0.0, 0.5], [1.0, 2.0]])
    assert P.collected_fraction(r2, A, w).shape == (2, 2)
    assert P.collected_fraction(0.3, A, w).shape == ()


@pytest.mark.parametrize("w", [0.125, 0.25, 1.0, 2.0, 4.0])
def test_monotone_decreasing_in_r(w: float) -> None:
    r = np.linspace(0.0, A + 5.0 * w, 2001)
    h = P.collected_fraction(r, A, w)
    assert np.all(np.diff(h) < 0.0)
    assert np.all((h > 0.0) & (h <= 1.0))


@pytest.mark.parametrize("ratio", [4.0, 5.0, 6.0, 8.0, 10.0, 20.0])
def test_farid_hranilovic_approximation_accuracy(ratio: float) -> None:
    """Observed bounds for w/a >= 4 (measured when writing the test, worst at w/a = 4:
    0.275 % of A0 absolute over r in [0, 3w], 0.47 % relative for r <= w). Asserted:
    absolute error <= 0.3 % of A0 and relative error <= 0.5 % for r <= w."""
    w = ratio * A
    r = np.linspace(0.0, 3.0 * w, 601)
    exact = P.collected_fraction(r, A, w)
    approx = P.collected_fraction_approx(r, A, w)
    a0 = math.erf(math.sqrt(math.pi) * A / (math.sqrt(2.0) * w)) ** 2
    assert_allclose(approx[0], a0, rtol=1e-15)
    assert np.max(np.abs(approx - exact)) <= 3e-3 * a0
    near = r <= w
    assert np.max(np.abs(approx[near] / exact[near] - 1.0)) <= 5e-3


def test_equivalent_waist_formula() -> None:
    """w_zeq^2 = w^2 sqrt(pi) erf(v) / (2 v exp(-v^2)), v = sqrt(pi) a / (sqrt(2) w), by hand;
    for a << w, w_zeq -> w (v -> 0)."""
    w = 2.0
    v = math.sqrt(math.pi) * A / (math.sqrt(2.0) * w)
    ref = math.sqrt(w * w * math.sqrt(math.pi) * math.erf(v) / (2.0 * v * math.exp(-v * v)))
    assert_allclose(P.equivalent_waist(A, w), ref, rtol=1e-15)
    assert_allclose(P.equivalent_waist(1e-6, 1.0), 1.0, rtol=1e-9)


def test_received_irradiance_broadcasts() -> None:
    gain = np.array([[0.9], [1.1]])
    r = np.array([0.0, 0.5, 1.0])
    out = P.received_irradiance(gain, r, A, 2.0)
    assert out.shape == (2, 3)
    assert_allclose(out, gain * P.collected_fraction(r, A, 2.0), rtol=1e-15)
    geom = P.DetectorGeometry.paper(waist=2.0)
    assert geom.radius == A
    assert_allclose(geom.received_irradiance(gain, r), out, rtol=1e-15)
    assert_allclose(geom.collected_fraction(r), P.collected_fraction(r, A, 2.0), rtol=1e-15)
    assert_allclose(geom.collected_fraction_approx(r), P.collected_fraction_approx(r, A, 2.0), rtol=1e-15)


def test_gaussian_profile_unit_power() -> None:
    """2 pi * integral of rho * I_b(rho) over [0, inf) = 1 (quad)."""
    val, _ = integrate.quad(lambda rho: 2.0 * math.pi * rho * float(P.gaussian_beam_intensity(rho, 2.0)), 0, np.inf)
    assert_allclose(val, 1.0, rtol=1e-10)


def test_detector_geometry_frozen_and_validated() -> None:
    g = P.DetectorGeometry(radius=0.25, waist=2.0)
    with pytest.raises(dataclasses.FrozenInstanceError):
        g.radius = 1.0  # type: ignore[misc]
    with pytest.raises(ParameterError, match="radius"):
        P.DetectorGeometry(radius=0.0, waist=2.0)
    with pytest.raises(ParameterError, match="waist"):
        P.DetectorGeometry(radius=0.25, waist=float("nan"))


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        ({"radius": 0.0}, "radius"),
        ({"radius": -0.25}, "radius"),
        ({"radius": float("nan")}, "radius"),
        ({"radius": float("inf")}, "radius"),
        ({"waist": 0.0}, "waist"),
        ({"waist": -2.0}, "waist"),
        ({"waist": float("nan")}, "waist"),
        ({"r": float("nan")}, "r"),
        ({"r": []}, "r"),
        ({"r": [0.0, float("inf")]}, "r"),
        ({"channel_gain": -0.1}, "channel_gain"),
        ({"channel_gain": float("nan")}, "channel_gain"),
        ({"channel_gain": [1.0, 1.0], "r": [0.0, 0.1, 0.2]}, "broadcast"),
    ],
)
def test_bad_inputs_raise_parameter_error(kwargs: dict[str, object], name: str) -> None:
    args: dict[str, object] = {"channel_gain": 1.0, "r": 0.1, "radius": A, "waist": 2.0}
    args.update(kwargs)
    with pytest.raises(ParameterError, match=name):
        P.received_irradiance(**args)  # type: ignore[arg-type]
    if "channel_gain" not in kwargs:
        with pytest.raises(ParameterError, match=name):
            P.collected_fraction(args["r"], args["radius"], args["waist"])  # type: ignore[arg-type]
        with pytest.raises(ParameterError, match=name):
            P.collected_fraction_approx(args["r"], args["radius"], args["waist"])  # type: ignore[arg-type]


@pytest.mark.parametrize("w", [0.05, 0.5, 2.0, 20.0])
def test_scalar_irradiance_equals_general_function_and_chi2(w: float) -> None:
    # The node's scalar path must give the general function's values (same quadrature: rounding
    # only) and, independently, the non-central chi-square reference (quadrature accuracy).
    scalar = P.ScalarIrradiance(A, w)
    r = np.linspace(-(A + 5 * w), A + 5 * w, 301)
    values = np.array([scalar(0.7, float(x)) for x in r])
    assert_allclose(values, P.received_irradiance(0.7, r, A, w), rtol=1e-13, atol=1e-16)
    assert_allclose(values, 0.7 * _chi2_fraction(np.abs(r), A, w), rtol=1e-9, atol=1e-13)


@pytest.mark.parametrize(("gain", "r", "name"), [(-0.1, 0.0, "channel_gain"), (math.nan, 0.0, "channel_gain"),
                                                 (math.inf, 0.0, "channel_gain"), (1.0, math.nan, "r"),
                                                 (1.0, -math.inf, "r")])
def test_scalar_irradiance_rejects_bad_samples(gain: float, r: float, name: str) -> None:
    with pytest.raises(ParameterError, match=name):
        P.ScalarIrradiance(A, 2.0)(gain, r)
    with pytest.raises(ParameterError, match="waist"):
        P.ScalarIrradiance(A, 0.0)
