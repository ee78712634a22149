r"""Communication performance metrics of the FSO link (paper Section 5.2).

Pure numpy/scipy functions that turn a variance ``sigma^2`` or a record of received irradiance
into the paper's link metrics: pointing-error statistics, outage probability and power margin
(eq. (22), eq. (23)) and the OOK bit error rate in lognormal fading (eq. (24) with the PDF eq. (1)).
Two routes, and a user can compute both:

1. **The paper's route** (:func:`link_metrics`): the pointing-error variance is fed into
   ``sigma^2`` of the lognormal PDF eq. (1) as if it were the log-irradiance variance.
2. **From the simulated irradiance** (:func:`link_metrics_from_irradiance`): the received
   irradiance (turbulence fading times the geometric pointing loss,
   :mod:`fso_ros.models.photodetector`) gives ``sigma^2 = var(ln I)`` for the outage formulas,
   and the BER is the empirical average of the conditional BER over the samples.

The corrections to the paper (exact eq. (22); eq. (23) as printed, an upper bound of the exact
margin; ``m`` a power ratio whose paper "dBm" is ``10 log10(m) + 30`` (:func:`db_to_dbm_paper`);
the standard :math:`Q(x) = \tfrac12 \operatorname{erfc}(x/\sqrt2)` where eq. (24) drops
:math:`1/\sqrt{2\pi}`) are derived in ``docs/model.md`` section 5.

SNR convention (all BER functions): the electrical SNR is referred to the *mean* received
irradiance, :math:`\mathrm{SNR} = (\eta\, \mathrm{E}[I])^2 / N_0`, so that eq. (24)'s conditional
BER :math:`Q(\eta I / \sqrt{2 N_0})` (its reference YCT:14; the same IM/DD OOK form as in Zhu &
Kahn, IEEE Trans. Commun. 50(8), 2002, and Popoola & Ghassemlooy, where referring the SNR to the
mean is the usual choice) becomes :math:`Q\big(\sqrt{\mathrm{SNR}/2}\; I/\mathrm{E}[I]\big)` and
the BER without fading :math:`Q(\sqrt{\mathrm{SNR}/2})`. Definitions based on the peak power or
on :math:`Q(\sqrt{\mathrm{SNR}})` shift every SNR here by a constant number of dB (3 dB for the latter).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from functools import lru_cache, partial

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy import optimize, special

from fso_ros.errors import ParameterError
from fso_ros.validation import as_float_array
from fso_ros.validation import ber_key as _ber_key
from fso_ros.validation import check_ber_targets as _check_ber_targets
from fso_ros.validation import check_interval as _as_float
from fso_ros.validation import check_p_outage as _check_p_outage

FloatArray = NDArray[np.float64]

__all__ = [
    "LinkMetrics", "PointingStats", "ber_ook_awgn", "ber_ook_from_samples", "ber_ook_lognormal",
    "db_to_dbm_paper", "link_metrics", "link_metrics_from_irradiance", "log_irradiance_variance",
    "outage_margin_chernoff", "outage_margin_exact", "outage_probability", "pointing_error_stats",
    "ratio_to_db", "scintillation_index", "snr_for_ber",
]

_LOG_SQRT_PI = 0.5 * math.log(math.pi)


def _check_sigma2(sigma2: float) -> float:
    """``sigma2`` must be a finite positive variance."""
    return _as_float("sigma2", sigma2, 0.0, math.inf, low_open=True, high_open=True)


def _check_irradiance(name: str, irradiance: ArrayLike, *, positive: bool = False,
                      normalised: bool = False) -> FloatArray:
    """Flatten and validate irradiance samples (finite, >= 0 or > 0, non-zero mean); ``normalised``:
    divided by their mean."""
    arr = as_float_array(name, irradiance).ravel()
    if positive and (arr <= 0.0).any():
        raise ParameterError(f"{name} must be > 0 everywhere (the logarithm is taken), got minimum {arr.min()!r}")
    if (arr < 0.0).any():
        raise ParameterError(f"{name} must be >= 0 (an irradiance), got minimum {arr.min()!r}")
    if not arr.mean() > 0.0:
        raise ParameterError(f"{name} must have a positive mean, got {arr.mean()!r}")
    return arr / arr.mean() if normalised else arr


@dataclass(frozen=True)
class PointingStats:
    """Summary statistics of a pointing-error record: sample ``mean``, *population* variance ``var``
    (``ddof=0``), its square root ``std``, ``min`` and ``max`` in the unit of the record (mm in
    fso_ros), and the number of samples ``n``."""

    mean: float
    var: float
    std: float
    min: float
    max: float
    n: int

    def as_dict(self) -> dict[str, float | int]:
        """Return the statistics as a JSON-friendly ``dict`` (str keys, float/int values)."""
        return asdict(self)


def pointing_error_stats(y: ArrayLike) -> PointingStats:
    r"""Mean, variance, extremes of a pointing-error record ``y`` (any shape, flattened; non-empty, finite).

    The variance is the population variance (``ddof=0``),

    .. math:: \sigma^2 = \frac{1}{n} \sum_{k=1}^{n} (y_k - \bar y)^2,

    the quantity the paper calls the "output-error variance" (Section 5.1, 0.0380 open loop,
    0.0231 closed loop) and feeds into eq. (22) / eq. (24).

    Raises
    ------
    ParameterError
        If ``y`` is empty or contains NaN or inf.
    """
    arr = as_float_array("y", y).ravel()
    var = float(np.var(arr, ddof=0))
    return PointingStats(mean=float(np.mean(arr)), var=var, std=math.sqrt(var), min=float(np.min(arr)),
                         max=float(np.max(arr)), n=int(arr.size))


def outage_probability(margin: ArrayLike, sigma2: float) -> FloatArray:
    r"""Exact outage probability for a power margin ``m`` (closed form of eq. (22)).

    eq. (22) integrates the lognormal PDF eq. (1) over :math:`[0, I_0/m]`; with
    :math:`\ln(I/I_0) \sim \mathcal N(-\sigma^2/2, \sigma^2)`

    .. math::
        P_o(m) = \int_0^{I_0/m} p(I)\, dI = \Phi\left(\frac{\ln(1/m) + \sigma^2/2}{\sigma}\right),

    evaluated with :func:`scipy.special.ndtr` (accurate far into the tail), for a power margin
    ``margin`` as a ratio (not dB) ``> 0`` and a log-irradiance variance ``sigma2 > 0``; same shape
    as ``margin``.

    Raises
    ------
    ParameterError
        If ``sigma2 <= 0``, ``margin <= 0``, NaN or empty input.
    """
    s2 = _check_sigma2(sigma2)
    m = as_float_array("margin", margin, finite=False)
    if (m <= 0.0).any():
        raise ParameterError(f"margin must be > 0 (a power ratio, not dB), got minimum {m.min()!r}")
    return np.asarray(special.ndtr((s2 / 2.0 - np.log(m)) / math.sqrt(s2)), dtype=np.float64)


def outage_margin_exact(p_outage: float, sigma2: float) -> float:
    r"""Exact power margin (a ratio > 1; :func:`ratio_to_db` for dB) for a target outage probability
    ``p_outage`` in (0, 0.5) and a log-irradiance variance ``sigma2 > 0`` (inverse of eq. (22)).

    Inverting :func:`outage_probability` in closed form, with :math:`\Phi^{-1}` = :func:`scipy.special.ndtri`:

    .. math:: m = \exp\left(\frac{\sigma^2}{2} - \sigma\, \Phi^{-1}(P_o)\right)
    """
    p = _check_p_outage(p_outage)
    s2 = _check_sigma2(sigma2)
    return math.exp(s2 / 2.0 - math.sqrt(s2) * float(special.ndtri(p)))


def outage_margin_chernoff(p_outage: float, sigma2: float) -> float:
    r"""Approximate power margin (a ratio) of eq. (23), implemented as printed in the paper; ``p_outage``
    in (0, 0.5) (so that :math:`\ln(2 P_o) < 0`), ``sigma2 > 0``.

    .. math:: m \approx \exp\left(\sqrt{-2\sigma^2 \ln(2 P_o)} + \frac{\sigma^2}{2}\right)

    This replaces the Gaussian tail in the exact outage :math:`P_o = Q(x)`,
    :math:`x = (\ln m - \sigma^2/2)/\sigma`, by the bound :math:`Q(x) \le \tfrac12 e^{-x^2/2}`
    (valid for :math:`x \ge 0`) and solves :math:`\tfrac12 e^{-x^2/2} = P_o`. Because it bounds the
    outage from above, the margin is an upper bound of (never smaller than)
    :func:`outage_margin_exact`; conservative by a fraction of a dB for weak turbulence.
    """
    p = _check_p_outage(p_outage)
    s2 = _check_sigma2(sigma2)
    return math.exp(math.sqrt(-2.0 * s2 * math.log(2.0 * p)) + s2 / 2.0)


def ratio_to_db(m: ArrayLike) -> FloatArray:
    r"""Convert a power ratio ``m > 0`` to decibels, :math:`m_{\mathrm{dB}} = 10 \log_{10} m`
    (same shape as ``m``; 0-d for a scalar, use ``float(...)``)."""
    arr = as_float_array("m", m)
    if (arr <= 0.0).any():
        raise ParameterError(f"m must be > 0 (a power ratio), got minimum {arr.min()!r}")
    return np.asarray(10.0 * np.log10(arr), dtype=np.float64)


def db_to_dbm_paper(db: ArrayLike) -> FloatArray:
    r"""Add 30 dB: the unit convention under which the paper reports margins in "dBm",
    :math:`m_{\text{paper dBm}} = m_{\mathrm{dB}} + 30`.

    The margin ``m`` of eqs. (22)/(23) is a dimensionless power ratio, so dB is its proper unit;
    the paper's "dBm" figures (e.g. 34.3 and 33.2 "dBm" at :math:`P_o = 10^{-6}`) match
    ``10 log10(m) + 30``, the margin read as a power relative to 1 W in dBm. This only reproduces
    that convention for comparison with the paper; it has no physical meaning of its own.
    """
    return np.asarray(as_float_array("db", db) + 30.0, dtype=np.float64)


def _snr_amplitude(snr_db: ArrayLike) -> FloatArray:
    """``sqrt(SNR/2)`` for an SNR in dB: the argument of Q for ``I = E[I]``."""
    s = as_float_array("snr_db", snr_db, finite=False)
    return np.asarray(np.sqrt(10.0 ** (s / 10.0) / 2.0), dtype=np.float64)


@lru_cache(maxsize=32)
def _hermgauss(n_nodes: int) -> tuple[FloatArray, FloatArray]:
    """Gauss–Hermite nodes and log-weights (weight ``exp(-z^2)``), cached."""
    z, w = np.polynomial.hermite.hermgauss(n_nodes)
    with np.errstate(divide="ignore"):
        logw = np.log(w)
    z.setflags(write=False)
    logw.setflags(write=False)
    return z, logw


def _check_n_nodes(n_nodes: int) -> int:
    if isinstance(n_nodes, bool) or not isinstance(n_nodes, (int, np.integer)) or not 1 <= int(n_nodes) <= 500:
        raise ParameterError(f"n_nodes = {n_nodes!r} must be an integer in [1, 500]")
    return int(n_nodes)


def _log_ber_lognormal(amp: FloatArray, sigma2: float, n_nodes: int) -> FloatArray:
    """log BER by Gauss–Hermite for an array of Q amplitudes ``sqrt(SNR/2)``."""
    z, logw = _hermgauss(n_nodes)
    h = np.exp(math.sqrt(2.0) * math.sqrt(sigma2) * z - sigma2 / 2.0)  # I / E[I] at the nodes
    logq = special.log_ndtr(-amp[..., None] * h)
    return np.asarray(special.logsumexp(logw + logq, axis=-1) - _LOG_SQRT_PI, dtype=np.float64)


def _log_ber_samples(amp: FloatArray, h: FloatArray) -> FloatArray:
    """log of the sample mean of Q(amp * h) for normalised irradiance samples ``h``."""
    out = np.empty(amp.shape, dtype=np.float64)
    log_n = math.log(h.size)
    for idx, a in np.ndenumerate(amp):
        out[idx] = special.logsumexp(special.log_ndtr(-float(a) * h)) - log_n
    return out


def ber_ook_awgn(snr_db: ArrayLike) -> FloatArray:
    r"""BER of OOK without fading (the limit :math:`\sigma^2 \to 0` of eq. (24)), same shape as
    ``snr_db`` (electrical SNR in dB, definition in the module docstring):

    .. math:: \mathrm{BER} = Q\left(\sqrt{\mathrm{SNR}/2}\right), \qquad \mathrm{SNR} = (\eta I_0)^2 / N_0 .
    """
    return np.asarray(special.ndtr(-_snr_amplitude(snr_db)), dtype=np.float64)


def ber_ook_lognormal(snr_db: ArrayLike, sigma2: float, n_nodes: int = 30) -> FloatArray:
    r"""Average BER of OOK in lognormal fading (eq. (24) with eq. (1)), Gauss–Hermite.

    .. math::
        \mathrm{BER} = \int_0^\infty p(I)\, Q\left(\frac{\eta I}{\sqrt{2 N_0}}\right) dI
        = \int_0^\infty p(I)\, Q\left(\sqrt{\tfrac{\mathrm{SNR}}{2}}\,\frac{I}{I_0}\right) dI,
        \qquad \mathrm{SNR} = \frac{(\eta\, \mathrm E[I])^2}{N_0}, \; \mathrm E[I] = I_0 .

    With :math:`I/I_0 = \exp(\sqrt2\,\sigma z - \sigma^2/2)` the integral becomes
    :math:`\pi^{-1/2} \int e^{-z^2} Q(\cdot)\, dz`, evaluated as

    .. math::
        \mathrm{BER} \approx \frac{1}{\sqrt\pi} \sum_{i=1}^{n} w_i\,
        Q\left(\sqrt{\tfrac{\mathrm{SNR}}{2}}\, e^{\sqrt2 \sigma z_i - \sigma^2/2}\right)

    (nodes/weights from :func:`numpy.polynomial.hermite.hermgauss`), summed in the log domain so
    that very small BERs do not underflow. Accuracy: with 30 nodes and :math:`\sigma^2 \le 0.06`,
    relative error below ``1e-9`` for BER down to ~``1e-7``; the quadrature degrades at very high
    SNR (BER far below that) — raise ``n_nodes`` (in [1, 500]). ``snr_db``: electrical SNR in dB (the
    BER has its shape); ``sigma2 > 0``: the log-irradiance variance of eq. (1).
    """
    s2 = _check_sigma2(sigma2)
    n = _check_n_nodes(n_nodes)
    return np.asarray(np.exp(_log_ber_lognormal(_snr_amplitude(snr_db), s2, n)), dtype=np.float64)


def ber_ook_from_samples(snr_db: ArrayLike, irradiance_samples: ArrayLike) -> FloatArray:
    r"""Average OOK BER (same shape as ``snr_db``, in dB) over measured/simulated irradiance samples
    (finite, ``>= 0``, positive mean, any unit): eq. (24), empirical.

    The samples are normalised by their own mean, so the SNR keeps its definition
    :math:`\mathrm{SNR} = (\eta\,\mathrm E[I])^2/N_0` with :math:`\mathrm E[I] = \bar I`:

    .. math::
        \widehat{\mathrm{BER}} = \frac1n \sum_{k=1}^{n}
        Q\left(\sqrt{\tfrac{\mathrm{SNR}}{2}}\, \frac{I_k}{\bar I}\right), \qquad \bar I = \frac1n \sum_k I_k .

    No distribution is assumed: the "from the simulated irradiance" route (turbulence fading
    times geometric pointing loss). Samples with ``I = 0`` contribute ``Q(0) = 1/2`` at every SNR
    (a BER floor).
    """
    h = _check_irradiance("irradiance_samples", irradiance_samples, normalised=True)
    return np.asarray(np.exp(_log_ber_samples(_snr_amplitude(snr_db), h)), dtype=np.float64)


def snr_for_ber(target_ber: float, sigma2: float | None = None, samples: ArrayLike | None = None, *,
                n_nodes: int = 30) -> float:
    r"""Electrical SNR (dB) that achieves a target average BER ``target_ber`` in (0, 0.5).

    Solves :math:`\log \mathrm{BER}(\mathrm{SNR_{dB}}) = \log \mathrm{BER}_{target}` by
    :func:`scipy.optimize.brentq` on a bracket widened until it contains the root. The BER model
    inverted depends on the arguments:

    * neither ``sigma2`` nor ``samples``: no fading, :func:`ber_ook_awgn`, closed form
      :math:`\mathrm{SNR} = 2\,[Q^{-1}(\mathrm{BER})]^2`;
    * ``sigma2`` (log-irradiance variance ``> 0``): lognormal fading, :func:`ber_ook_lognormal`
      (eq. (24)) with ``n_nodes`` Gauss–Hermite nodes;
    * ``samples`` (irradiance, ``>= 0``, positive mean): empirical, :func:`ber_ook_from_samples`.

    Raises
    ------
    ParameterError
        If the target is outside (0, 0.5), if both ``sigma2`` and ``samples`` are given,
        or if the target is unreachable (e.g. below the BER floor of samples with zeros).
    """
    t = _as_float("target_ber", target_ber, 0.0, 0.5, low_open=True, high_open=True)
    if sigma2 is not None and samples is not None:
        raise ParameterError("give at most one of sigma2 and samples to snr_for_ber, not both")
    if sigma2 is None and samples is None:
        return 10.0 * math.log10(2.0 * float(special.ndtri(t)) ** 2)
    log_ber: Callable[[float], float]
    if sigma2 is not None:
        s2, n = _check_sigma2(sigma2), _check_n_nodes(n_nodes)
        log_ber = lambda snr: float(_log_ber_lognormal(_snr_amplitude(snr), s2, n))  # noqa: E731
    else:
        assert samples is not None
        h = _check_irradiance("samples", samples, normalised=True)
        log_ber = lambda snr: float(_log_ber_samples(_snr_amplitude(snr), h))  # noqa: E731
    log_t = math.log(t)

    def f(snr: float) -> float:
        return log_ber(snr) - log_t

    lo, hi, limit = -20.0, 60.0, 300.0
    while f(lo) <= 0.0:
        lo -= 40.0
        if lo < -limit:
            raise ParameterError(f"target_ber = {t!r} is unreachable: BER stays below it down to SNR = "
                                 f"{-limit:g} dB (targets must be < 0.5)")
    while f(hi) >= 0.0:
        hi += 40.0
        if hi > limit:
            raise ParameterError(f"target_ber = {t!r} is unreachable: BER is still {math.exp(log_ber(limit)):.3g} "
                                 f"at SNR = {limit:g} dB (a BER floor, e.g. irradiance samples at or near zero)")
    return float(optimize.brentq(f, lo, hi, xtol=1e-12, rtol=4.0 * np.finfo(float).eps, maxiter=200))


def scintillation_index(irradiance: ArrayLike) -> float:
    r"""Scintillation index :math:`\sigma_I^2 = \operatorname{var}(I) / \mathrm E[I]^2` of an irradiance
    record (finite, ``>= 0``, positive mean), with the population variance (``ddof=0``). For the
    lognormal eq. (1), :math:`\sigma_I^2 = e^{\sigma^2} - 1`."""
    arr = _check_irradiance("irradiance", irradiance)
    return float(np.var(arr, ddof=0)) / float(arr.mean()) ** 2


def log_irradiance_variance(irradiance: ArrayLike) -> float:
    r"""Variance of the log-irradiance, :math:`\hat\sigma^2 = \operatorname{var}(\ln I)`: the
    :math:`\sigma^2` of a lognormal fit (eq. (1)) to samples that are finite and ``> 0``
    (population variance, ``ddof=0``; the maximum-likelihood estimate of :math:`\sigma^2` for
    lognormal samples; the scale of ``I`` does not matter)."""
    arr = _check_irradiance("irradiance", irradiance, positive=True)
    return float(np.var(np.log(arr), ddof=0))


@dataclass(frozen=True)
class LinkMetrics:
    r"""Outage margins and required SNRs of the link for one value of :math:`\sigma^2`.

    Attributes
    ----------
    sigma2, p_outage : float
        Variance used in eq. (1); target outage probability of the margins.
    margin_exact_ratio, margin_exact_db, margin_exact_dbm_paper : float
        Exact margin (:func:`outage_margin_exact`) as ratio, dB, and dB + 30 (the paper's "dBm").
    margin_chernoff_ratio, margin_chernoff_db, margin_chernoff_dbm_paper : float
        Same for eq. (23) as printed (:func:`outage_margin_chernoff`).
    ber_targets, snr_db : tuple of float
        BER targets; the required electrical SNR (dB) for each.
    """

    sigma2: float
    p_outage: float
    margin_exact_ratio: float
    margin_exact_db: float
    margin_exact_dbm_paper: float
    margin_chernoff_ratio: float
    margin_chernoff_db: float
    margin_chernoff_dbm_paper: float
    ber_targets: tuple[float, ...]
    snr_db: tuple[float, ...]

    def as_dict(self) -> dict[str, float]:
        """Flat JSON-friendly dict (str keys, float values); the SNRs appear as
        ``"snr_db_at_ber_<target>"``, e.g. ``"snr_db_at_ber_0.001"``."""
        out: dict[str, float] = {k: v for k, v in asdict(self).items() if k not in ("ber_targets", "snr_db")}
        for t, s in zip(self.ber_targets, self.snr_db):
            out[f"snr_db_at_ber_{_ber_key(t)}"] = float(s)
        return out


#: The numeric failures that a tolerant build of the link metrics (:func:`link_values`) records as a
#: missing value instead of raising: an unreachable BER target, an overflow, a variance out of range.
NUMERIC_FAILURES = (ParameterError, OverflowError, ZeroDivisionError, FloatingPointError, ValueError)


def value_or_none(func: Callable[[], float], failures: list[Exception] | None = None) -> float | None:
    """``func()``, or None when it fails numerically (one of :data:`NUMERIC_FAILURES`, which is then
    appended to ``failures``) or is not finite."""
    try:
        value = float(func())
    except NUMERIC_FAILURES as exc:
        if failures is not None:
            failures.append(exc)
        return None
    return value if math.isfinite(value) else None


@dataclass(frozen=True)
class LinkValues:
    """The quantities of :class:`LinkMetrics`, in the order they are computed.

    ``margin_exact`` and ``margin_chernoff`` are (ratio, dB, dB + 30); in a tolerant build a margin
    or an SNR that failed is None, and ``failures`` holds the errors in that order.
    """

    margin_exact: tuple[float, float, float] | None
    margin_chernoff: tuple[float, float, float] | None
    snr_db: tuple[float | None, ...]
    failures: tuple[Exception, ...] = ()


def link_values(sigma2: float, p_outage: float, targets: Sequence[float], snr_of: Callable[[float], float], *,
                tolerant: bool = False) -> LinkValues:
    """The outage margins (eqs. (22), (23)) and the SNR of each BER target (``snr_of``) for ``sigma2``.

    The one computation behind :func:`link_metrics`, :func:`link_metrics_from_irradiance` (which raise
    on the first failure) and the bag analysis (``tolerant``: a value that fails is None, see
    :func:`value_or_none`, and the rest is still computed). Arguments are not checked here.
    """
    failures: list[Exception] = []

    def value(func: Callable[[], float]) -> float | None:
        return value_or_none(func, failures) if tolerant else float(func())

    def margin(func: Callable[[float, float], float]) -> tuple[float, float, float] | None:
        ratio = value(lambda: func(p_outage, sigma2))
        db = None if ratio is None else value(lambda: float(ratio_to_db(ratio)))
        return None if ratio is None or db is None else (ratio, db, float(db_to_dbm_paper(db)))

    exact, chernoff = margin(outage_margin_exact), margin(outage_margin_chernoff)
    snr = tuple(value(partial(snr_of, t)) for t in targets)
    return LinkValues(exact, chernoff, snr, tuple(failures))


def _build_link_metrics(sigma2: float, p_outage: float, targets: tuple[float, ...],
                        snr_of: Callable[[float], float]) -> LinkMetrics:
    values = link_values(sigma2, p_outage, targets, snr_of)
    snr = tuple(s for s in values.snr_db if s is not None)
    # not tolerant: a failure raised instead of leaving a None
    assert values.margin_exact is not None and values.margin_chernoff is not None and len(snr) == len(targets)
    return LinkMetrics(float(sigma2), float(p_outage), *values.margin_exact, *values.margin_chernoff, targets, snr)


def link_metrics(sigma2: float, p_outage: float = 1e-6, ber_targets: Sequence[float] = (1e-1, 1e-3), *,
                 n_nodes: int = 30) -> LinkMetrics:
    r"""Link metrics for a variance :math:`\sigma^2` (the paper's route).

    The paper feeds the pointing-error variance (0.0380 open loop, 0.0231 closed loop) into
    :math:`\sigma^2` of eq. (1) and reads off the outage margin (eq. (22), eq. (23)) and the SNR
    needed for a BER (eq. (24)). Both margins are returned:

    .. math::
        m_{exact} = e^{\sigma^2/2 - \sigma \Phi^{-1}(P_o)}, \qquad
        m_{Chernoff} = e^{\sqrt{-2\sigma^2 \ln(2P_o)} + \sigma^2/2},

    and :math:`\mathrm{SNR_{dB}}` solves :math:`\mathrm{BER}(\mathrm{SNR}) = ` target for each
    target (:func:`snr_for_ber` with ``sigma2`` and ``n_nodes`` Gauss–Hermite nodes). ``sigma2 > 0``;
    ``p_outage`` in (0, 0.5), default ``1e-6`` (the paper's example); ``ber_targets`` each in (0, 0.5).
    """
    s2 = _check_sigma2(sigma2)
    p = _check_p_outage(p_outage)
    targets = _check_ber_targets(ber_targets)
    n = _check_n_nodes(n_nodes)
    return _build_link_metrics(s2, p, targets, lambda t: snr_for_ber(t, sigma2=s2, n_nodes=n))


def link_metrics_from_irradiance(irradiance: ArrayLike, p_outage: float = 1e-6,
                                 ber_targets: Sequence[float] = (1e-1, 1e-3)) -> LinkMetrics:
    r"""Link metrics (``sigma2`` the fitted log-irradiance variance) from a record of received
    irradiance (finite, ``> 0``), route 2; ``p_outage`` and ``ber_targets`` as for :func:`link_metrics`.

    * :math:`\sigma^2 = \operatorname{var}(\ln I)` (:func:`log_irradiance_variance`), the
      lognormal fit, is used for the outage margins: an outage of ``1e-6`` cannot be
      resolved empirically from a finite record, so the tail is the lognormal one.
    * The SNRs are solved against the *empirical* BER average (:func:`ber_ook_from_samples`),
      with no distributional assumption.
    """
    arr = _check_irradiance("irradiance", irradiance, positive=True)
    s2 = log_irradiance_variance(arr)
    if not s2 > 0.0:
        raise ParameterError("irradiance must not be constant (var(ln I) = 0, sigma2 must be > 0)")
    p = _check_p_outage(p_outage)
    targets = _check_ber_targets(ber_targets)
    return _build_link_metrics(s2, p, targets, lambda t: snr_for_ber(t, samples=arr))
