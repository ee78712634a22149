r"""Geometric pointing loss of a Gaussian beam on a circular photodetector.

The beam at the receiver plane has a Gaussian intensity profile of waist ``w``
(:math:`1/e^2` intensity radius) and unit total power,

.. math:: I_b(\rho) = \frac{2}{\pi w^2} \exp\left(-\frac{2\rho^2}{w^2}\right),

and its centre is displaced by ``r = |y|`` from the centre of a circular detector of
radius ``a`` (paper Table 1: detector diameter 0.5 mm, so ``a = 0.25 mm``). The
fraction of the beam power collected by the detector,

.. math:: h_p(r; a, w) = \int_{|\mathbf s| \le a} I_b(|\mathbf s - \mathbf r|)\, d^2\mathbf s,

is the pointing-loss factor that multiplies the turbulence fading in the received
irradiance (Farid & Hranilovic, J. Lightwave Technol. 25(7), 2007). The paper itself
does not model this loss; it is what turns the simulated pointing error ``y`` into a
received irradiance for the "metrics from the simulated irradiance" route of
:mod:`fso_ros.metrics`.

All lengths (``r``, ``radius``, ``waist``) must be in the same unit (mm in fso_ros).
Displacements may be signed (the 1-D pointing error ``y``): by radial symmetry only
``|r|`` matters.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy import special

from fso_ros.errors import ParameterError
from fso_ros.validation import as_float_array

FloatArray = NDArray[np.float64]

__all__ = [
    "PAPER_DETECTOR_DIAMETER_MM",
    "PAPER_DETECTOR_RADIUS_MM",
    "DetectorGeometry",
    "ScalarIrradiance",
    "collected_fraction",
    "collected_fraction_approx",
    "equivalent_waist",
    "gaussian_beam_intensity",
    "on_axis_fraction",
    "received_irradiance",
]

#: Detector diameter of the APD210 in the paper's Table 1, in mm.
PAPER_DETECTOR_DIAMETER_MM: float = 0.5
#: Detector radius ``a`` derived from Table 1, in mm.
PAPER_DETECTOR_RADIUS_MM: float = PAPER_DETECTOR_DIAMETER_MM / 2.0

# Upper bound on the number of elements of one (r, node) block, to bound memory.
_BLOCK_ELEMENTS = 1 << 21


# --------------------------------------------------------------------------------------
# Validation
# --------------------------------------------------------------------------------------
def _positive_length(name: str, value: float) -> float:
    try:
        x = float(value)
    except (TypeError, ValueError) as exc:
        raise ParameterError(f"{name} must be a real number (a length), got {value!r}") from exc
    if not (math.isfinite(x) and x > 0.0):
        raise ParameterError(f"{name} = {x!r} is outside the allowed range (0, inf): a finite positive length")
    return x


# --------------------------------------------------------------------------------------
# Beam profile and collected fraction
# --------------------------------------------------------------------------------------
def gaussian_beam_intensity(rho: ArrayLike, waist: float) -> FloatArray:
    r"""Unit-power Gaussian beam intensity at distance ``rho`` from the beam centre.

    .. math:: I_b(\rho) = \frac{2}{\pi w^2} \exp\left(-\frac{2\rho^2}{w^2}\right)

    Parameters
    ----------
    rho : array_like
        Distance from the beam centre (same unit as ``waist``).
    waist : float
        Beam waist ``w`` (:math:`1/e^2` intensity radius) at the receiver, ``> 0``.

    Returns
    -------
    ndarray
        Intensity per unit area (1/length^2), same shape as ``rho``.
    """
    w = _positive_length("waist", waist)
    x = as_float_array("rho", rho)
    return np.asarray(2.0 / (math.pi * w * w) * np.exp(-2.0 * x * x / (w * w)), dtype=np.float64)


def on_axis_fraction(radius: float, waist: float) -> float:
    r"""Fraction collected with the beam centred on the detector (``r = 0``).

    .. math:: h_p(0) = 1 - \exp\left(-\frac{2a^2}{w^2}\right)

    (computed as ``-expm1(-2 a^2/w^2)`` for accuracy when ``a << w``).

    Parameters
    ----------
    radius : float
        Detector radius ``a``, ``> 0``.
    waist : float
        Beam waist ``w``, ``> 0``.

    Returns
    -------
    float
    """
    a = _positive_length("radius", radius)
    w = _positive_length("waist", waist)
    return -math.expm1(-2.0 * a * a / (w * w))


@lru_cache(maxsize=16)
def _legendre(n: int) -> tuple[FloatArray, FloatArray]:
    """Gauss–Legendre nodes/weights on [0, 1], cached."""
    x, wt = np.polynomial.legendre.leggauss(n)
    nodes = 0.5 * (x + 1.0)
    weights = 0.5 * wt
    nodes.setflags(write=False)
    weights.setflags(write=False)
    return nodes, weights


def _n_legendre(a: float, w: float) -> int:
    """Node count: the integrand varies on the scale ``w/2`` over ``[0, a]``."""
    return int(min(8192, 24 + math.ceil(5.0 * a / w)))


def _quadrature(a: float, w: float) -> tuple[FloatArray, FloatArray]:
    """Gauss–Legendre nodes ``rho`` and weights on ``[0, a]`` for the collected-fraction integral."""
    nodes01, weights01 = _legendre(_n_legendre(a, w))
    return a * nodes01, a * weights01


def _integrand(rho: FloatArray, r: FloatArray | float, inv_w2: float) -> FloatArray:
    """The Bessel-reduced integrand of :func:`collected_fraction` (``r`` broadcasts against ``rho``)."""
    return rho * np.exp(-2.0 * (rho - r) ** 2 * inv_w2) * special.i0e(4.0 * r * rho * inv_w2)


def collected_fraction(r: ArrayLike, radius: float, waist: float) -> FloatArray:
    r"""Exact fraction of the beam power on the detector for a displacement ``r``.

    Integrating the Gaussian profile over the disk in polar coordinates centred on the
    detector, the angular integral gives a modified Bessel function:

    .. math::
        h_p(r) = \frac{4}{w^2} \int_0^a \rho\,
        \exp\left(-\frac{2(\rho^2 + r^2)}{w^2}\right)
        I_0\left(\frac{4 r \rho}{w^2}\right) d\rho
        = \frac{4}{w^2} \int_0^a \rho\,
        e^{-2(\rho - r)^2/w^2}\, \mathrm{i0e}\left(\frac{4 r \rho}{w^2}\right) d\rho ,

    where :math:`\mathrm{i0e}(x) = e^{-x} I_0(x)` (:func:`scipy.special.i0e`) keeps every
    factor bounded. The 1-D integral is evaluated by Gauss–Legendre quadrature on
    with ``24 + ceil(5 a / w)`` nodes on :math:`[0, a]`, vectorised (in blocks) over ``r``.
    The integrand is positive, so far-off-axis values keep full relative accuracy (no
    ``1 - ...`` cancellation). Observed agreement with the non-central chi-square CDF
    out to ``r = a + 5w``: better than 2e-14 absolute and 5e-13 relative for
    ``0.1 <= w/a <= 80``, 2e-12 absolute at ``w/a = 0.01``. (Equivalently,
    :math:`h_p(r) = F_{\chi'^2_2(4r^2/w^2)}(4a^2/w^2)`, which the tests use as a check.)

    Parameters
    ----------
    r : array_like
        Displacement of the beam centre from the detector centre (signed values are
        allowed; only ``|r|`` is used). Finite.
    radius : float
        Detector radius ``a``, ``> 0``.
    waist : float
        Beam waist ``w`` (:math:`1/e^2` radius) at the receiver, ``> 0``.

    Returns
    -------
    ndarray
        Fraction in [0, 1], same shape as ``r``.

    Raises
    ------
    ParameterError
        If ``radius`` or ``waist`` is not a finite positive number, or ``r`` is empty or
        not finite.
    """
    a = _positive_length("radius", radius)
    w = _positive_length("waist", waist)
    rr = np.abs(as_float_array("r", r))
    rho, wts = _quadrature(a, w)
    inv_w2 = 1.0 / (w * w)
    flat = rr.ravel()
    out = np.empty_like(flat)
    block = max(1, _BLOCK_ELEMENTS // rho.size)
    for start in range(0, flat.size, block):
        rb = flat[start : start + block, None]
        out[start : start + block] = 4.0 * inv_w2 * (_integrand(rho, rb, inv_w2) @ wts)
    return np.asarray(np.clip(out, 0.0, 1.0).reshape(rr.shape), dtype=np.float64)


def _approx_parameters(a: float, w: float) -> tuple[float, float]:
    """``(A0, w_zeq^2)`` of the Farid–Hranilovic approximation."""
    v = math.sqrt(math.pi) * a / (math.sqrt(2.0) * w)
    erf_v = math.erf(v)
    a0 = erf_v * erf_v
    w_eq2 = w * w * math.sqrt(math.pi) * erf_v / (2.0 * v * math.exp(-v * v))
    return a0, w_eq2


def equivalent_waist(radius: float, waist: float) -> float:
    r"""Equivalent beam width :math:`w_{z_{eq}}` of the Farid–Hranilovic approximation.

    .. math::
        w_{z_{eq}}^2 = w^2 \frac{\sqrt\pi\, \operatorname{erf}(v)}{2 v e^{-v^2}}, \qquad
        v = \frac{\sqrt\pi\, a}{\sqrt2\, w}

    Parameters
    ----------
    radius : float
        Detector radius ``a``, ``> 0``.
    waist : float
        Beam waist ``w``, ``> 0``.

    Returns
    -------
    float
        :math:`w_{z_{eq}}` (same unit as the inputs).
    """
    a = _positive_length("radius", radius)
    w = _positive_length("waist", waist)
    return math.sqrt(_approx_parameters(a, w)[1])


def collected_fraction_approx(r: ArrayLike, radius: float, waist: float) -> FloatArray:
    r"""Farid & Hranilovic (2007) approximation of the collected fraction.

    .. math::
        h_p(r) \approx A_0 \exp\left(-\frac{2 r^2}{w_{z_{eq}}^2}\right), \qquad
        A_0 = \operatorname{erf}(v)^2, \qquad
        v = \frac{\sqrt\pi\, a}{\sqrt2\, w}, \qquad
        w_{z_{eq}}^2 = w^2 \frac{\sqrt\pi\, \operatorname{erf}(v)}{2 v e^{-v^2}} .

    It replaces the circular detector by a square of equal area; it is good when the
    beam is much wider than the detector. Observed against :func:`collected_fraction`
    (see the tests): for ``w/a >= 4`` the absolute error is below 0.3 % of ``A0`` and the
    relative error below 0.5 % for ``r <= w``; the relative error grows in the far tail
    (about 5 % at ``r = 2w`` for ``w/a = 4``).

    Parameters
    ----------
    r : array_like
        Displacement (signed allowed; only ``|r|`` matters), finite.
    radius : float
        Detector radius ``a``, ``> 0``.
    waist : float
        Beam waist ``w``, ``> 0``.

    Returns
    -------
    ndarray
        Approximate fraction, same shape as ``r``.
    """
    a = _positive_length("radius", radius)
    w = _positive_length("waist", waist)
    rr = as_float_array("r", r)
    a0, w_eq2 = _approx_parameters(a, w)
    return np.asarray(a0 * np.exp(-2.0 * rr * rr / w_eq2), dtype=np.float64)


def received_irradiance(channel_gain: ArrayLike, r: ArrayLike, radius: float, waist: float) -> FloatArray:
    r"""Received irradiance: turbulence fading times geometric pointing loss.

    .. math:: I_k = h_{a,k}\; h_p(r_k; a, w)

    where :math:`h_a` is the dimensionless turbulence channel gain (e.g.
    :math:`x^p_k / I_0`) and :math:`h_p` is :func:`collected_fraction`. The result is
    dimensionless (fraction of the transmitted power times the fading); multiply by the
    received power scale if needed. Inputs broadcast against each other.

    Parameters
    ----------
    channel_gain : array_like
        Turbulence gain, finite and ``>= 0``.
    r : array_like
        Displacement of the beam centre (e.g. the pointing error ``y``), finite.
    radius : float
        Detector radius ``a``, ``> 0``.
    waist : float
        Beam waist ``w``, ``> 0``.

    Returns
    -------
    ndarray
        Broadcast shape of ``channel_gain`` and ``r``.

    Raises
    ------
    ParameterError
        On ``radius <= 0``, ``waist <= 0``, NaN/inf, negative gain, empty or
        non-broadcastable inputs.
    """
    a = _positive_length("radius", radius)
    w = _positive_length("waist", waist)
    gain = as_float_array("channel_gain", channel_gain)
    if (gain < 0.0).any():
        raise ParameterError(f"channel_gain must be >= 0, got minimum {gain.min()!r}")
    rr = as_float_array("r", r)
    try:
        g_b, r_b = np.broadcast_arrays(gain, rr)
    except ValueError as exc:
        raise ParameterError(
            f"channel_gain (shape {gain.shape}) and r (shape {rr.shape}) cannot be broadcast together"
        ) from exc
    return np.asarray(g_b * collected_fraction(r_b, a, w), dtype=np.float64)


class ScalarIrradiance:
    r""":func:`received_irradiance` for one sample at a time, for the photodetector node.

    The quadrature of :func:`collected_fraction` (the same nodes and integrand functions), with
    the nodes and weights prepared once: about 10 us per sample instead of 60 us
    for the general function, whose validation and array handling dominate for a scalar. Values
    agree with :func:`received_irradiance` to rounding (the tests bound the difference by 1e-14).

    .. math:: I = h_a\, h_p(|r|; a, w)

    Raises
    ------
    ParameterError
        At construction for a bad ``radius``/``waist``; per call for a non-finite or negative
        gain or a non-finite displacement.
    """

    def __init__(self, radius: float, waist: float) -> None:
        a = _positive_length("radius", radius)
        w = _positive_length("waist", waist)
        self._rho, self._weights = _quadrature(a, w)
        self._inv_w2 = 1.0 / (w * w)

    def __call__(self, channel_gain: float, r: float) -> float:
        if not (math.isfinite(channel_gain) and channel_gain >= 0.0):
            raise ParameterError(f"channel_gain must be finite and >= 0, got {channel_gain!r}")
        if not math.isfinite(r):
            raise ParameterError(f"r must be finite, got {r!r}")
        fraction = 4.0 * self._inv_w2 * float(_integrand(self._rho, abs(r), self._inv_w2) @ self._weights)
        return channel_gain * min(max(fraction, 0.0), 1.0)


@dataclass(frozen=True)
class DetectorGeometry:
    """Circular detector of radius ``radius`` illuminated by a Gaussian beam of ``waist``.

    Attributes
    ----------
    radius : float
        Detector radius ``a`` (> 0). The paper's APD210 has ``a = 0.25`` mm
        (:data:`PAPER_DETECTOR_RADIUS_MM`).
    waist : float
        Beam waist ``w`` (:math:`1/e^2` radius) at the receiver (> 0), same unit.
    """

    radius: float
    waist: float

    def __post_init__(self) -> None:
        object.__setattr__(self, "radius", _positive_length("radius", self.radius))
        object.__setattr__(self, "waist", _positive_length("waist", self.waist))

    @classmethod
    def paper(cls, waist: float) -> DetectorGeometry:
        """The paper's 0.5 mm detector (``a = 0.25`` mm) with a beam waist in mm."""
        return cls(radius=PAPER_DETECTOR_RADIUS_MM, waist=waist)

    def on_axis_fraction(self) -> float:
        r"""Fraction for a centred beam, :math:`1 - e^{-2a^2/w^2}` (:func:`on_axis_fraction`)."""
        return on_axis_fraction(self.radius, self.waist)

    def collected_fraction(self, r: ArrayLike) -> FloatArray:
        """Exact collected fraction at displacement ``r`` (:func:`collected_fraction`)."""
        return collected_fraction(r, self.radius, self.waist)

    def collected_fraction_approx(self, r: ArrayLike) -> FloatArray:
        """Farid–Hranilovic approximation (:func:`collected_fraction_approx`)."""
        return collected_fraction_approx(r, self.radius, self.waist)

    def equivalent_waist(self) -> float:
        """Equivalent beam width of the approximation (:func:`equivalent_waist`)."""
        return equivalent_waist(self.radius, self.waist)

    def received_irradiance(self, channel_gain: ArrayLike, r: ArrayLike) -> FloatArray:
        """Fading times pointing loss (:func:`received_irradiance`)."""
        return received_irradiance(channel_gain, r, self.radius, self.waist)
