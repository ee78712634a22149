"""Independent reference implementations (oracles) that the tests check fso_ros.metrics against.

They were part of :mod:`fso_ros.metrics` but nothing in the package uses them: a direct
quadrature of eq. (22), the lognormal PDF eq. (1), the normalised Q function, a Monte Carlo
BER, the moment-matched sigma^2 of a scintillation index and the gains of two
:class:`~fso_ros.metrics.LinkMetrics`. They reuse the package's input checks, so a bad
argument is the same one-line :class:`~fso_ros.errors.ParameterError`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike
from scipy import integrate, special

from fso_ros.errors import ParameterError
from fso_ros.metrics import FloatArray, LinkMetrics, _check_sigma2, _snr_amplitude
from fso_ros.validation import as_float_array
from fso_ros.validation import ber_key as _ber_key
from fso_ros.validation import check_interval as _as_float


def lognormal_pdf(irradiance: ArrayLike, sigma2: float, i0: float = 1.0) -> FloatArray:
    r"""Lognormal PDF of the received irradiance (paper eq. (1)).

    .. math::
        p(I) = \frac{1}{\sqrt{2\pi\sigma^2}} \frac{1}{I}
               \exp\left\{-\frac{(\ln(I/I_0) + \sigma^2/2)^2}{2\sigma^2}\right\},
        \qquad I > 0,

    so that :math:`\ln(I/I_0) \sim \mathcal N(-\sigma^2/2, \sigma^2)` and
    :math:`\mathrm E[I] = I_0`.

    Parameters
    ----------
    irradiance : array_like
        Irradiance values ``I >= 0`` (the PDF is 0 at ``I = 0``).
    sigma2 : float
        Log-irradiance variance, ``> 0``.
    i0 : float, optional
        Irradiance without turbulence (the mean), ``> 0``. Default 1.

    Returns
    -------
    ndarray
        ``p(I)``, same shape as ``irradiance``.
    """
    s2 = _check_sigma2(sigma2)
    i0f = _as_float("i0", i0, 0.0, math.inf, low_open=True, high_open=True)
    x = as_float_array("irradiance", irradiance)
    if (x < 0.0).any():
        raise ParameterError(f"irradiance must be >= 0, got minimum {x.min()!r}")
    out = np.zeros_like(x)
    pos = x > 0.0
    xp = x[pos]
    out[pos] = np.exp(-((np.log(xp / i0f) + s2 / 2.0) ** 2) / (2.0 * s2)) / (xp * math.sqrt(2.0 * math.pi * s2))
    return out


def outage_probability_quadrature(margin: ArrayLike, sigma2: float) -> FloatArray:
    r"""Outage probability by direct numerical integration of eq. (22).

    .. math::
        P_o(m) = \int_0^{I_0/m} \frac{1}{\sqrt{2\pi\sigma^2}} \frac{1}{I}
                 \exp\left\{-\frac{(\ln(I/I_0)+\sigma^2/2)^2}{2\sigma^2}\right\} dI

    integrated in the variable ``I`` with :func:`scipy.integrate.quad` (``I_0 = 1``; the
    result does not depend on ``I_0``). Slow; meant as an independent check of
    :func:`outage_probability`.

    Parameters
    ----------
    margin : array_like
        Power margin ``m`` (ratio), ``> 0`` and finite.
    sigma2 : float
        Log-irradiance variance, ``> 0``.

    Returns
    -------
    ndarray
        :math:`P_o(m)`, same shape as ``margin``.
    """
    s2 = _check_sigma2(sigma2)
    m = as_float_array("margin", margin)
    if (m <= 0.0).any():
        raise ParameterError(f"margin must be > 0 (a power ratio, not dB), got minimum {m.min()!r}")
    norm = 1.0 / math.sqrt(2.0 * math.pi * s2)

    def pdf(i: float) -> float:
        if i <= 0.0:
            return 0.0
        return norm / i * math.exp(-((math.log(i) + s2 / 2.0) ** 2) / (2.0 * s2))

    # Mode of eq. (1), I_mode = I0 exp(-3 sigma^2/2): a breakpoint helps quad if it lies inside.
    mode = math.exp(-1.5 * s2)
    out = np.empty_like(m)
    for idx, mk in np.ndenumerate(m):
        upper = 1.0 / float(mk)
        points = [mode] if mode < upper else None
        val, _ = integrate.quad(pdf, 0.0, upper, points=points, epsabs=0.0, epsrel=1e-13, limit=500)
        out[idx] = val
    return out


def q_function(x: ArrayLike) -> FloatArray:
    r"""Gaussian tail function.

    .. math:: Q(x) = \frac{1}{\sqrt{2\pi}} \int_x^\infty e^{-t^2/2} dt
                   = \tfrac12 \operatorname{erfc}(x/\sqrt2)

    eq. (24) of the paper prints the integral without :math:`1/\sqrt{2\pi}`; this is the
    standard, normalised definition.
    """
    return np.asarray(special.ndtr(-as_float_array("x", x, finite=False)), dtype=np.float64)


@dataclass(frozen=True, eq=False)
class MonteCarloBer:
    """Monte Carlo estimate of an average BER.

    Attributes
    ----------
    ber : ndarray
        Sample mean of the conditional BER, shape of ``snr_db``.
    stderr : ndarray
        Standard error of that mean (sample std with ``ddof=1`` over ``sqrt(n)``).
    n_samples : int
        Number of fading samples.
    """

    ber: FloatArray
    stderr: FloatArray
    n_samples: int


def _make_rng(rng: np.random.Generator | int | None) -> np.random.Generator:
    if isinstance(rng, np.random.Generator):
        return rng
    if rng is None or (isinstance(rng, (int, np.integer)) and not isinstance(rng, bool)):
        return np.random.default_rng(rng)
    raise ParameterError(f"rng must be a numpy.random.Generator, an int seed or None, got {rng!r}")


def ber_ook_lognormal_mc(
    snr_db: ArrayLike,
    sigma2: float,
    n_samples: int,
    rng: np.random.Generator | int | None = None,
) -> MonteCarloBer:
    r"""Average BER of OOK in lognormal fading by Monte Carlo (independent check of eq. (24)).

    Draws :math:`I/I_0 = \exp(\sigma Z - \sigma^2/2)`, :math:`Z \sim \mathcal N(0,1)`
    (eq. (1)) and averages the conditional BER,

    .. math::
        \widehat{\mathrm{BER}} = \frac1n \sum_{k=1}^{n}
        Q\left(\sqrt{\tfrac{\mathrm{SNR}}{2}}\, \frac{I_k}{I_0}\right),

    with the same SNR definition as :func:`ber_ook_lognormal`. The same fading samples
    are used for every SNR.

    Parameters
    ----------
    snr_db : array_like
        Electrical SNR in dB.
    sigma2 : float
        Log-irradiance variance, ``> 0``.
    n_samples : int
        Number of fading samples, ``>= 2``.
    rng : numpy.random.Generator or int or None
        Random generator or seed.

    Returns
    -------
    MonteCarloBer
        Estimate and its standard error.
    """
    s2 = _check_sigma2(sigma2)
    if isinstance(n_samples, bool) or not isinstance(n_samples, (int, np.integer)) or n_samples < 2:
        raise ParameterError(f"n_samples = {n_samples!r} must be an integer >= 2")
    amp = _snr_amplitude(snr_db)
    gen = _make_rng(rng)
    h = np.exp(math.sqrt(s2) * gen.standard_normal(int(n_samples)) - s2 / 2.0)
    ber = np.empty(amp.shape, dtype=np.float64)
    err = np.empty(amp.shape, dtype=np.float64)
    for idx, a in np.ndenumerate(amp):
        q = special.ndtr(-float(a) * h)
        ber[idx] = q.mean()
        err[idx] = q.std(ddof=1) / math.sqrt(q.size)
    return MonteCarloBer(ber=ber, stderr=err, n_samples=int(n_samples))


def sigma2_from_scintillation_index(si: float) -> float:
    r"""Log-irradiance variance that gives a scintillation index under eq. (1).

    .. math:: \sigma^2 = \ln(1 + \sigma_I^2)

    (moment matching; inverse of :math:`\sigma_I^2 = e^{\sigma^2} - 1`).
    """
    s = _as_float("si", si, 0.0, math.inf, low_open=True, high_open=True)
    return math.log1p(s)


def compare_link_metrics(open_loop: LinkMetrics, closed_loop: LinkMetrics) -> dict[str, float]:
    r"""Gains of the closed loop over the open loop.

    .. math::
        \Delta\sigma^2_{\%} = 100\, \frac{\sigma^2_{OL} - \sigma^2_{CL}}{\sigma^2_{OL}},\quad
        \Delta m_{\mathrm{dB}} = m_{\mathrm{dB},OL} - m_{\mathrm{dB},CL},\quad
        \Delta\mathrm{SNR_{dB}} = \mathrm{SNR}_{\mathrm{dB},OL} - \mathrm{SNR}_{\mathrm{dB},CL}

    (positive = the closed loop needs less). The paper reports a 39 % variance
    reduction (0.0380 to 0.0231) and a 1.5 "dBm" margin reduction at ``P_o = 1e-6``.

    Parameters
    ----------
    open_loop, closed_loop : LinkMetrics
        Must share ``p_outage`` and ``ber_targets``.

    Returns
    -------
    dict
        ``sigma2_open_loop``, ``sigma2_closed_loop``, ``variance_reduction_pct``,
        ``margin_gain_exact_db``, ``margin_gain_chernoff_db`` and
        ``snr_gain_db_at_ber_<target>`` per target (str keys, float values).
    """
    if open_loop.p_outage != closed_loop.p_outage:
        raise ParameterError(
            f"p_outage differs: open loop {open_loop.p_outage!r}, closed loop {closed_loop.p_outage!r}; "
            "compare metrics computed for the same outage target"
        )
    if open_loop.ber_targets != closed_loop.ber_targets:
        raise ParameterError(
            f"ber_targets differ: open loop {open_loop.ber_targets!r}, closed loop {closed_loop.ber_targets!r}"
        )
    out: dict[str, float] = {
        "sigma2_open_loop": open_loop.sigma2,
        "sigma2_closed_loop": closed_loop.sigma2,
        "variance_reduction_pct": 100.0 * (open_loop.sigma2 - closed_loop.sigma2) / open_loop.sigma2,
        "margin_gain_exact_db": open_loop.margin_exact_db - closed_loop.margin_exact_db,
        "margin_gain_chernoff_db": open_loop.margin_chernoff_db - closed_loop.margin_chernoff_db,
    }
    for t, s_ol, s_cl in zip(open_loop.ber_targets, open_loop.snr_db, closed_loop.snr_db):
        out[f"snr_gain_db_at_ber_{_ber_key(t)}"] = float(s_ol - s_cl)
    return out
