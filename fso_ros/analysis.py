r"""``fso analyze``: link metrics of recorded bags (paper Section 5), open vs closed loop.

A bag recorded by the graph (``fso launch``/the MCAP recorder) holds ``std_msgs/msg/Float64``
topics ``/fso/beam_position``, ``/fso/aperture_position``, ``/fso/pointing_error`` (mm),
``/fso/irradiance`` (normalised), ``/fso/control``, ``/fso/feedback/beam_position``,
``/fso/feedback/aperture_position`` and optionally ``/fso/feedback/delivered``. Topic
names may carry a namespace (``/rig1/fso/pointing_error``): they are matched by suffix.
The bag's ``custom_data`` is not used.

:func:`analyze_bag` computes, from the messages alone, the pointing-error statistics and the
outage margins (exact and "Chernoff") and required SNRs by the two routes of
:mod:`fso_ros.metrics`: ``paper_route`` (:math:`\sigma^2 :=` the pointing-error variance) and
``irradiance_route`` (from the recorded ``/fso/irradiance``). :func:`compare` turns an open-loop
and a closed-loop result into the paper's comparison (variance reduction, margin and SNR gains).
Nothing here imports rclpy.

SNR convention: :math:`\mathrm{SNR} = (\eta\,\mathrm E[I])^2 / N_0` (see :mod:`fso_ros.metrics`).
"""

from __future__ import annotations

import argparse
import functools
import math
import os
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, ClassVar, TextIO

import numpy as np

from fso_ros.cliutil import jsonable
from fso_ros.errors import BagError, ParameterError
from fso_ros.topology import TOPIC_SUFFIXES  # role -> topic-name suffix of the graph's Float64 topics
from fso_ros.validation import ber_key as _ber_key
from fso_ros.validation import check_ber_targets as _check_ber_targets
from fso_ros.validation import check_p_outage as _check_p_outage

__all__ = ["TOPIC_SUFFIXES", "BagAnalysis", "BerRoute", "Comparison", "IrradianceStats", "Margin", "OutageRoute",
           "RouteGains", "analyze_bag", "analyze_data", "compare", "load_bag", "register", "resolve_topics"]

FLOAT64_TYPE = "std_msgs/msg/Float64"

PAPER_ROUTE_NOTE = (
    "paper route: sigma^2 := the pointing-error variance var(y) (mm^2), fed into the lognormal "
    "eq. (1) as if it were the log-irradiance variance, as the paper does (Sec. 5.2: 0.0380 open loop, "
    "0.0231 closed loop); it is not a log-irradiance variance, only the paper's convention"
)
IRRADIANCE_OUTAGE_NOTE = (
    "irradiance route: sigma^2 = var(ln I) of the recorded irradiance (lognormal fit of eq. (1)); an outage "
    "of p_outage cannot be resolved empirically from a finite record, so the margins use the fitted tail"
)
IRRADIANCE_BER_NOTE = (
    "irradiance route: SNR solved against the empirical BER mean_k Q(sqrt(SNR/2) I_k / mean(I)) over the "
    "recorded irradiance samples (no distribution assumed); snr_db_lognormal_fit_at_ber uses eq. (24) with "
    "the fitted sigma^2 = var(ln I)"
)
SNR_DEFINITION = "SNR = (eta E[I])^2 / N0; BER without fading Q(sqrt(SNR/2)); Q(x) = erfc(x/sqrt(2))/2"
MARGIN_NOTE = (
    "margin m is a power ratio: exact = exp(sigma^2/2 - sigma Phi^-1(P_o)) (eq. (22)), chernoff = "
    "eq. (23) as printed (an upper bound of the exact margin); dbm_paper = dB + 30, the unit convention "
    "of the paper's 'dBm' figures"
)

ProgressCallback = Callable[[int, int], None]


def resolve_topics(names: Sequence[str], where: str = "bag") -> dict[str, str]:
    """Map each role of :data:`TOPIC_SUFFIXES` to the bag's topic that ends with its suffix.

    An exact match (``/fso/pointing_error``) wins over namespaced ones; several namespaced
    candidates for one role are ambiguous (:class:`BagError`). Roles with no topic are left out.
    """
    found: dict[str, str] = {}
    for role, suffix in TOPIC_SUFFIXES.items():
        candidates = [suffix] if suffix in names else sorted(
            n for n in names if n.endswith(suffix) or n == suffix.lstrip("/"))
        if len(candidates) > 1:
            raise BagError(f"{where}: several topics end with {suffix}: {candidates}; analyse one namespace per bag")
        if candidates:
            found[role] = candidates[0]
    return found


def load_bag(path: str | os.PathLike[str], progress: ProgressCallback | None = None) -> tuple[Any, dict[str, Any]]:
    """Check and read the fso topics of a bag: (the :class:`fso_ros.bag.BagData` of the resolved fso
    topics, :func:`fso_ros.bag.bag_info` of the bag); every topic of the bag is still checked by
    :func:`fso_ros.bag.read_bag`.

    Raises
    ------
    BagError
        Missing path, not a bag, corrupted bag, no ``/fso/pointing_error`` or an empty one,
        or an fso topic that is not Float64.
    """
    from fso_ros.bag import bag_info, read_bag

    info = bag_info(path)
    where = str(info["directory"])
    topic_info = info["topics"]
    roles = resolve_topics(list(topic_info), where)
    if "pointing_error" not in roles:
        raise BagError(f"{where}: no {TOPIC_SUFFIXES['pointing_error']} topic in the bag "
                       f"(it has {sorted(topic_info) or 'no topics'}); is it a bag of the fso graph?")
    for name in roles.values():
        if topic_info[name]["type"] != FLOAT64_TYPE:
            raise BagError(f"{where}: topic {name!r} is {topic_info[name]['type']!r}, expected {FLOAT64_TYPE}")
    if topic_info[roles["pointing_error"]]["message_count"] == 0:
        raise BagError(f"{where}: topic {roles['pointing_error']!r} has no messages; nothing to analyse")
    return read_bag(path, topics=list(roles.values()), progress=progress), info


class _Result:
    """Results are typed; ``as_dict()`` gives the JSON form of ``fso analyze --json``: the fields
    (``dataclasses.asdict``) without the ``_optional`` ones that are None."""

    _optional: ClassVar[tuple[str, ...]] = ()

    def as_dict(self) -> dict[str, Any]:
        fields = asdict(self)  # type: ignore[call-overload]  # (every subclass is a dataclass)
        return {k: v for k, v in fields.items() if v is not None or k not in self._optional}


@dataclass(frozen=True)
class Margin(_Result):
    """A power margin as a ratio, in dB and in the paper's 'dBm' (dB + 30); None where not computable."""

    ratio: float | None = None
    db: float | None = None
    dbm_paper: float | None = None


@dataclass(frozen=True)
class OutageRoute(_Result):
    """Outage margins of one route (``sigma2`` the variance used in eq. (1))."""

    sigma2: float | None
    margin_exact: Margin
    margin_chernoff: Margin
    note: str
    #: Why (part of) the route could not be computed, else None.
    unavailable: str | None = None
    _optional = ("unavailable",)


@dataclass(frozen=True)
class BerRoute(_Result):
    """Required SNR [dB] per BER target (keys :func:`fso_ros.validation.ber_key`) of one route."""

    sigma2: float | None
    model: str
    snr_db_at_ber: Mapping[str, float | None]
    #: Irradiance route only: the SNRs of the lognormal fit (None on the paper route).
    snr_db_lognormal_fit_at_ber: Mapping[str, float | None] | None
    note: str
    #: Irradiance route with zero samples: the BER no SNR can go below (Q(0) = 1/2 per zero sample).
    ber_floor: float | None = None
    unavailable: str | None = None
    _optional = ("snr_db_lognormal_fit_at_ber", "ber_floor", "unavailable")


@dataclass(frozen=True)
class IrradianceStats(_Result):
    """Statistics of the recorded irradiance (population variances)."""

    n: int
    mean: float
    var: float
    std: float
    min: float
    max: float
    scintillation_index: float
    #: Mean and variance of ln I; None when a sample is zero.
    log_mean: float | None
    log_variance: float | None
    zero_samples: int


@dataclass(frozen=True)
class BagAnalysis:
    """What :func:`analyze_bag` computes from one bag (:meth:`as_dict` documents the JSON form)."""

    bag: str
    steps: int
    messages: int
    topics: Mapping[str, int]
    topic_roles: Mapping[str, str]
    duration_s: float
    pointing_error_rate_hz: float | None
    pointing_error: Any  # fso_ros.metrics.PointingStats
    #: None when the bag has no usable irradiance record (then ``irradiance_unavailable`` says why).
    irradiance: IrradianceStats | None
    irradiance_topic: str | None
    irradiance_unavailable: str | None
    p_outage: float
    ber_targets: tuple[float, ...]
    outage_paper: OutageRoute
    outage_irradiance: OutageRoute
    awgn_snr_db_at_ber: Mapping[str, float | None]
    ber_paper: BerRoute
    ber_irradiance: BerRoute

    def as_dict(self) -> dict[str, Any]:
        """The JSON form (str keys, floats, None for what cannot be computed); see :func:`analyze_bag`."""
        return jsonable({
            "bag": self.bag, "steps": self.steps, "messages": self.messages, "topics": self.topics,
            "topic_roles": self.topic_roles, "duration_s": self.duration_s,
            "pointing_error_rate_hz": self.pointing_error_rate_hz,
            "units": {"pointing_error": "mm", "pointing_error_var": "mm^2", "irradiance": "normalised",
                      "margin": "ratio, dB, paper 'dBm' = dB + 30", "snr": "dB", "duration": "s"},
            "pointing_error": self.pointing_error,
            "irradiance": (self.irradiance if self.irradiance is not None
                           else {"topic": self.irradiance_topic, "unavailable": self.irradiance_unavailable}),
            "outage": {"p_outage": self.p_outage, "note": MARGIN_NOTE, "paper_route": self.outage_paper,
                       "irradiance_route": self.outage_irradiance},
            "ber": {"targets": self.ber_targets, "snr_definition": SNR_DEFINITION,
                    "awgn_snr_db_at_ber": self.awgn_snr_db_at_ber, "paper_route": self.ber_paper,
                    "irradiance_route": self.ber_irradiance},
        })


@dataclass(frozen=True)
class RouteGains(_Result):
    """Open- minus closed-loop figures of one route (positive = the closed loop needs less)."""

    sigma2_open_loop: float | None
    sigma2_closed_loop: float | None
    sigma2_reduction_pct: float | None
    margin_gain_exact_db: float | None
    margin_gain_chernoff_db: float | None
    snr_gain_db_at_ber: Mapping[str, float | None]
    snr_gain_db_lognormal_fit_at_ber: Mapping[str, float | None] | None = None
    _optional = ("snr_gain_db_lognormal_fit_at_ber",)


@dataclass(frozen=True)
class Comparison:
    """The paper's open- vs closed-loop comparison (:func:`compare`)."""

    p_outage: float
    ber_targets: tuple[float, ...]
    var_open_loop: float
    var_closed_loop: float
    variance_reduction_pct: float | None
    std_reduction_pct: float | None
    paper_route: RouteGains
    irradiance_route: RouteGains

    def as_dict(self) -> dict[str, Any]:
        return jsonable({
            "p_outage": self.p_outage, "ber_targets": self.ber_targets,
            "sign": "positive = the closed loop has the smaller variance / needs less margin or SNR",
            "pointing_error": {"var_open_loop": self.var_open_loop, "var_closed_loop": self.var_closed_loop,
                               "variance_reduction_pct": self.variance_reduction_pct,
                               "std_reduction_pct": self.std_reduction_pct},
            "paper_route": self.paper_route, "irradiance_route": self.irradiance_route,
        })


def _route_metrics(metrics: Any, sigma2: float, p: float, targets: Sequence[float], snr: Callable[[float], float],
                   unusable: str | None = None) -> tuple[Margin, Margin, list[float | None], str | None]:
    """Margins (exact, Chernoff) and SNRs of one route (:func:`fso_ros.metrics.link_values`, tolerant):
    each value that fails is None, and the first failure says why. With ``unusable`` (why ``sigma2``
    cannot be used): no margins, the SNRs ``snr`` still gives, and that reason."""
    if unusable is not None:
        return Margin(), Margin(), [metrics.value_or_none(functools.partial(snr, t)) for t in targets], unusable
    values = metrics.link_values(sigma2, p, targets, snr, tolerant=True)

    def margin(units: tuple[float, float, float] | None) -> Margin:
        return Margin() if units is None else Margin(*units)

    why = f"partly unavailable: {values.failures[0]}" if values.failures else None
    return margin(values.margin_exact), margin(values.margin_chernoff), list(values.snr_db), why


def _snr_dict(targets: Sequence[float], values: Sequence[float | None]) -> dict[str, float | None]:
    return {_ber_key(t): None if v is None or not math.isfinite(v) else float(v) for t, v in zip(targets, values)}


def _irradiance_stats(metrics: Any, values: np.ndarray) -> tuple[IrradianceStats | None, str | None]:
    """Statistics of the irradiance record, or (None, why it is unusable)."""
    if values.size == 0:
        return None, "the irradiance topic has no messages"
    finite = np.isfinite(values)
    if not finite.all():
        return None, f"the irradiance topic has {int((~finite).sum())} non-finite values"
    if (values < 0.0).any():
        return None, f"the irradiance topic has negative values (minimum {float(values.min())!r})"
    if not float(values.mean()) > 0.0:
        return None, "the irradiance record is zero everywhere"
    stats = metrics.pointing_error_stats(values)  # mean, population variance, extremes: the same statistics
    zeros = int(np.count_nonzero(values <= 0.0))
    log_i = np.log(values) if zeros == 0 else None
    return IrradianceStats(
        **stats.as_dict(), scintillation_index=stats.var / stats.mean**2, zero_samples=zeros,
        log_mean=None if log_i is None else float(log_i.mean()),
        log_variance=None if log_i is None else float(np.var(log_i))), None


def analyze_data(data: Any, p_outage: float = 1e-6, ber_targets: Sequence[float] = (1e-1, 1e-3), *,
                 info: Mapping[str, Any] | None = None) -> BagAnalysis:
    """Analyse a :class:`fso_ros.bag.BagData` (see :func:`analyze_bag` for the result)."""
    from fso_ros import metrics

    p = _check_p_outage(p_outage)
    targets = _check_ber_targets(ber_targets)
    where = str(getattr(data, "directory", "bag"))
    roles = resolve_topics(list(data.topics), where)
    if "pointing_error" not in roles:
        raise BagError(f"{where}: no {TOPIC_SUFFIXES['pointing_error']} topic in the bag")
    pe_topic = data.topics[roles["pointing_error"]]
    y = np.asarray(pe_topic.values, dtype=np.float64)
    if y.size == 0:
        raise BagError(f"{where}: topic {pe_topic.name!r} has no messages; nothing to analyse")
    if not np.isfinite(y).all():
        raise BagError(f"{where}: topic {pe_topic.name!r} has {int((~np.isfinite(y)).sum())} non-finite values")
    if info is not None:
        counts = {name: int(t["message_count"]) for name, t in info["topics"].items()}
        duration_s = int(info["duration_ns"]) * 1e-9
        total = int(info["message_count"])
    else:
        counts = {name: len(t) for name, t in data.topics.items()}
        logs = [t.log_time_ns for t in data.topics.values() if len(t)]
        duration_s = (max(int(x[-1]) for x in logs) - min(int(x[0]) for x in logs)) * 1e-9 if logs else 0.0
        total = sum(counts.values())
    pe_logs = pe_topic.log_time_ns
    pe_span = (int(pe_logs[-1]) - int(pe_logs[0])) * 1e-9 if len(pe_logs) > 1 else 0.0
    pe = metrics.pointing_error_stats(y)
    none: list[float | None] = [None] * len(targets)

    # paper route: sigma^2 := var(y) (with var(y) = 0 every SNR fails too: sigma2 must be > 0)
    s2_paper = float(pe.var)
    exact, chernoff, snr_paper, why = _route_metrics(
        metrics, s2_paper, p, targets, lambda t: metrics.snr_for_ber(t, sigma2=s2_paper),
        None if s2_paper > 0.0 else "the pointing-error variance is 0 (constant record): sigma^2 must be > 0")
    outage_paper = OutageRoute(s2_paper, exact, chernoff, PAPER_ROUTE_NOTE, why)
    ber_paper = BerRoute(s2_paper, "eq. (24) with the lognormal eq. (1), Gauss-Hermite (30 nodes)",
                         _snr_dict(targets, snr_paper), None, PAPER_ROUTE_NOTE, unavailable=why)

    # irradiance route: sigma^2 = var(ln I), empirical BER
    irr: IrradianceStats | None = None
    irr_name = data.topics[roles["irradiance"]].name if "irradiance" in roles else None
    if irr_name is not None:
        samples = np.asarray(data.topics[roles["irradiance"]].values, dtype=np.float64)
        irr, irr_reason = _irradiance_stats(metrics, samples)
    else:
        irr_reason = f"the bag has no {TOPIC_SUFFIXES['irradiance']} topic"
    s2_irr = irr.log_variance if irr is not None else None
    snr_fit: list[float | None] = list(none)
    if irr is None:
        why, exact, chernoff, snr_emp = irr_reason, Margin(), Margin(), list(none)
    else:
        unusable = ("the irradiance has zero samples (ln I undefined): no lognormal fit" if s2_irr is None else
                    None if s2_irr > 0.0 else "the irradiance is constant (var(ln I) = 0): no lognormal fit")
        # the empirical SNRs are None where the target is below the BER floor
        exact, chernoff, snr_emp, why = _route_metrics(
            metrics, s2_irr or 0.0, p, targets, functools.partial(metrics.snr_for_ber, samples=samples), unusable)
        if unusable is None:
            snr_fit = [metrics.value_or_none(functools.partial(metrics.snr_for_ber, t, sigma2=s2_irr))
                       for t in targets]
    # Q(0) = 1/2 for every zero sample at any SNR: targets below this floor are unreachable.
    floor = 0.5 * irr.zero_samples / irr.n if irr is not None and irr.zero_samples else None
    return BagAnalysis(
        bag=where, steps=int(y.size), messages=total, topics=counts, topic_roles=roles, duration_s=duration_s,
        pointing_error_rate_hz=(len(pe_logs) - 1) / pe_span if pe_span > 0 else None, pointing_error=pe,
        irradiance=irr, irradiance_topic=irr_name, irradiance_unavailable=irr_reason if irr is None else None,
        p_outage=p, ber_targets=targets, outage_paper=outage_paper,
        outage_irradiance=OutageRoute(s2_irr, exact, chernoff, IRRADIANCE_OUTAGE_NOTE, why),
        awgn_snr_db_at_ber=_snr_dict(targets, [metrics.snr_for_ber(t) for t in targets]), ber_paper=ber_paper,
        ber_irradiance=BerRoute(s2_irr, "empirical mean of the conditional OOK BER over the recorded irradiance",
                                _snr_dict(targets, snr_emp), _snr_dict(targets, snr_fit), IRRADIANCE_BER_NOTE,
                                ber_floor=floor, unavailable=why))


def analyze_bag(path: str | os.PathLike[str], p_outage: float = 1e-6, ber_targets: Sequence[float] = (1e-1, 1e-3),
                progress: ProgressCallback | None = None) -> BagAnalysis:
    """Pointing-error statistics, outage margins and required SNRs of one bag, by two routes.

    Parameters
    ----------
    path : str or Path
        rosbag2 MCAP bag directory of the fso graph.
    p_outage : float
        Target outage probability of the margins, in (0, 0.5).
    ber_targets : sequence of float
        BER targets, each in (0, 0.5).
    progress : callable, optional
        ``progress(done, total)`` in messages while the bag is read (:func:`fso_ros.bag.read_bag`).

    Returns
    -------
    BagAnalysis
        Typed; :meth:`BagAnalysis.as_dict` is the JSON form (str keys, floats, ``None`` for
        what cannot be computed):

        * ``steps`` — messages on the pointing-error topic; ``messages``; ``topics`` —
          ``{topic: message count}`` of the whole bag; ``topic_roles`` — role -> topic;
          ``duration_s`` (first to last log time of the bag); ``pointing_error_rate_hz``;
        * ``pointing_error`` — ``mean, var, std, min, max, n`` (mm; population variance);
        * ``irradiance`` — ``n, mean, var, std, min, max, scintillation_index, log_mean,
          log_variance, zero_samples`` (or ``{"unavailable": reason}``);
        * ``outage`` — ``p_outage`` and, for ``paper_route`` and ``irradiance_route``,
          ``sigma2``, ``margin_exact`` and ``margin_chernoff`` each as ``{ratio, db, dbm_paper}``
          and a ``note``;
        * ``ber`` — ``targets``, ``awgn_snr_db_at_ber`` and, per route, ``snr_db_at_ber``
          ``{"0.1": dB, "0.001": dB}`` (the irradiance route also the lognormal-fit SNRs and,
          when the record has zero samples, its ``ber_floor``).

        A value that cannot be computed (zero variance, zero irradiance samples, a BER target
        below the floor, overflow for absurd variances) is ``None`` and the route carries an
        ``unavailable`` string saying why.

    Raises
    ------
    BagError
        As :func:`load_bag`.
    ParameterError
        Bad ``p_outage`` or ``ber_targets``.
    """
    p = _check_p_outage(p_outage)
    targets = _check_ber_targets(ber_targets)
    data, info = load_bag(path, progress=progress)
    return analyze_data(data, p, targets, info=info)


def _reduction_pct(open_v: float | None, closed_v: float | None) -> float | None:
    return None if open_v is None or closed_v is None or not open_v > 0.0 else 100.0 * (1.0 - closed_v / open_v)


def _diff(a: float | None, b: float | None) -> float | None:
    return None if a is None or b is None else a - b


def _route_gains(o_out: OutageRoute, c_out: OutageRoute, o_ber: BerRoute, c_ber: BerRoute,
                 targets: Sequence[float]) -> RouteGains:
    """The gains of one route from its open-loop (``o_``) and closed-loop (``c_``) results."""
    o_fit, c_fit = o_ber.snr_db_lognormal_fit_at_ber, c_ber.snr_db_lognormal_fit_at_ber

    def gains(o: Mapping[str, float | None], c: Mapping[str, float | None]) -> dict[str, float | None]:
        return {k: _diff(o.get(k), c.get(k)) for k in map(_ber_key, targets)}

    return RouteGains(
        sigma2_open_loop=o_out.sigma2, sigma2_closed_loop=c_out.sigma2,
        sigma2_reduction_pct=_reduction_pct(o_out.sigma2, c_out.sigma2),
        margin_gain_exact_db=_diff(o_out.margin_exact.db, c_out.margin_exact.db),
        margin_gain_chernoff_db=_diff(o_out.margin_chernoff.db, c_out.margin_chernoff.db),
        snr_gain_db_at_ber=gains(o_ber.snr_db_at_ber, c_ber.snr_db_at_ber),
        snr_gain_db_lognormal_fit_at_ber=None if o_fit is None or c_fit is None else gains(o_fit, c_fit))


def compare(open_result: BagAnalysis, closed_result: BagAnalysis) -> Comparison:
    r"""The paper's open- vs closed-loop comparison of two :func:`analyze_bag` results.

    .. math::
        \Delta\sigma^2_{\%} = 100\,(1 - \sigma^2_{CL}/\sigma^2_{OL}),\qquad
        \Delta m = m_{OL,\mathrm{dB}} - m_{CL,\mathrm{dB}},\qquad
        \Delta\mathrm{SNR} = \mathrm{SNR}_{OL} - \mathrm{SNR}_{CL}

    (positive = the closed loop is better / needs less), for the pointing-error variance
    and, per route, for the margins (exact and Chernoff) and the SNR at each BER target.
    The paper reports a 39 % variance reduction (0.0380 -> 0.0231) and 1.5 "dBm" of margin.

    Raises
    ------
    ParameterError
        If the two results were computed for different ``p_outage`` or BER targets.
    """
    o, c = open_result, closed_result
    if o.p_outage != c.p_outage:
        raise ParameterError(f"p_outage differs: open loop {o.p_outage!r}, closed loop {c.p_outage!r}")
    t_o, t_c = list(o.ber_targets), list(c.ber_targets)
    if t_o != t_c:
        raise ParameterError(f"BER targets differ: open loop {t_o!r}, closed loop {t_c!r}")
    var_o, var_c = float(o.pointing_error.var), float(c.pointing_error.var)
    return Comparison(
        p_outage=o.p_outage, ber_targets=tuple(t_o), var_open_loop=var_o, var_closed_loop=var_c,
        variance_reduction_pct=_reduction_pct(var_o, var_c),
        std_reduction_pct=_reduction_pct(float(o.pointing_error.std), float(c.pointing_error.std)),
        paper_route=_route_gains(o.outage_paper, c.outage_paper, o.ber_paper, c.ber_paper, t_o),
        irradiance_route=_route_gains(o.outage_irradiance, c.outage_irradiance, o.ber_irradiance, c.ber_irradiance,
                                      t_o))


class _Progress:
    """Progress of read_bag on stderr: a rewritten line on a TTY, a line per 10 % otherwise."""

    def __init__(self, label: str, stream: TextIO, tty: bool) -> None:
        self.label, self.stream, self.tty = label, stream, tty
        self._last, self._bucket, self._done, self._written = 0.0, -1, -1, False
        self._start = time.perf_counter()

    def __call__(self, done: int, total: int) -> None:
        if done == self._done:
            return
        self._done = done
        frac = done / total if total else 1.0
        now = time.perf_counter()
        if self.tty:
            if done < total and now - self._last < 0.1:
                return
            self._last = now
            self.stream.write(f"\rfso analyze: reading {self.label}: {100 * frac:5.1f} % "
                              f"({done:,}/{total:,} messages, {now - self._start:.1f} s)")
            self._written = True
        else:
            if int(10 * frac) == self._bucket:
                return
            self._bucket = int(10 * frac)
            self.stream.write(f"fso analyze: reading {self.label}: {100 * frac:3.0f} % ({done:,}/{total:,} messages)\n")
        self.stream.flush()

    def message(self, text: str) -> None:
        self.finish()
        self.stream.write(f"fso analyze: {text}\n")
        self.stream.flush()

    def finish(self) -> None:
        if self.tty and self._written:
            self.stream.write("\n")
            self.stream.flush()
            self._written = False


def _fmt(value: Any, spec: str = ".6g") -> str:
    if value is None:
        return "n/a"
    return f"{value:,}" if isinstance(value, int) else format(float(value), spec)


def _get(result: Any, *keys: str) -> Any:
    """``result[k1][k2]...``, None where a key is missing."""
    for k in keys:
        if not isinstance(result, Mapping) or k not in result:
            return None
        result = result[k]
    return result


def _table_rows(results: Sequence[Mapping[str, Any]], comparison: Mapping[str, Any] | None) -> list[list[str]]:
    """The table's rows from the JSON forms of the results (their keys name the rows)."""
    cmp = comparison or {}
    rows: list[list[str]] = []

    def add(label: str, *keys: str, gain: Any = None) -> None:
        gains = [] if comparison is None else ["" if gain is None else _fmt(gain, ".4g")]
        rows.append([label] + [_fmt(_get(r, *keys)) for r in results] + gains)

    add("steps (pointing-error messages)", "steps")
    add("duration [s]", "duration_s")
    reductions = {"var": "variance_reduction_pct", "std": "std_reduction_pct"}
    for key, unit in (("mean", "mm"), ("var", "mm^2"), ("std", "mm"), ("min", "mm"), ("max", "mm")):
        add(f"pointing error {key} [{unit}]", "pointing_error", key,
            gain=_get(cmp, "pointing_error", reductions[key]) if key in reductions else None)
    add("irradiance mean", "irradiance", "mean")
    add("irradiance scintillation index", "irradiance", "scintillation_index")
    add("irradiance var(ln I)", "irradiance", "log_variance")
    p = results[0]["outage"]["p_outage"]
    keys = [_ber_key(t) for t in results[0]["ber"]["targets"]]
    for route, title in (("paper_route", "paper route, sigma^2 = var(y)"),
                         ("irradiance_route", "irradiance route, sigma^2 = var(ln I)")):
        rows.append([f"[{title}]"] + [""] * len(results) + ([""] if comparison else []))
        add("  sigma^2", "outage", route, "sigma2", gain=_get(cmp, route, "sigma2_reduction_pct"))
        for kind, label in (("exact", "exact"), ("chernoff", "Chernoff")):
            add(f"  margin {label} @ P_o={p:g} [dB]", "outage", route, f"margin_{kind}", "db",
                gain=_get(cmp, route, f"margin_gain_{kind}_db"))
            add(f"  margin {label} [paper 'dBm']", "outage", route, f"margin_{kind}", "dbm_paper")
        for k in keys:
            add(f"  SNR {'empirical ' if route == 'irradiance_route' else ''}@ BER {k} [dB]", "ber", route,
                "snr_db_at_ber", k, gain=_get(cmp, route, "snr_gain_db_at_ber", k))
            if route == "irradiance_route":
                add(f"  SNR lognormal fit @ BER {k} [dB]", "ber", route, "snr_db_lognormal_fit_at_ber", k,
                    gain=_get(cmp, route, "snr_gain_db_lognormal_fit_at_ber", k))
    for k in keys:
        add(f"AWGN reference SNR @ BER {k} [dB]", "ber", "awgn_snr_db_at_ber", k)
    return rows


def format_table(results: Sequence[BagAnalysis], labels: Sequence[str], comparison: Comparison | None = None) -> str:
    """A compact human-readable table of one or two analyses (and the gains)."""
    header = ["", *labels] + (["gain (OL-CL; % = reduction)"] if comparison is not None else [])
    rows = [header] + _table_rows([r.as_dict() for r in results],
                                  None if comparison is None else comparison.as_dict())
    widths = [max(len(r[i]) for r in rows) for i in range(len(header))]
    lines = []
    for i, row in enumerate(rows):
        cells = [row[0].ljust(widths[0])] + [c.rjust(w) for c, w in zip(row[1:], widths[1:])]
        lines.append("  ".join(cells).rstrip())
        if i == 0:
            lines.append("-" * len(lines[0]))
    return "\n".join(lines)


def cmd_analyze(args: argparse.Namespace) -> int:
    from fso_ros import link_budget, link_cli  # issue 15: --turbulence, the h_a h_p budget of the recorded error
    from fso_ros.cliutil import print_json

    p = _check_p_outage(args.p_outage)
    targets = _check_ber_targets(args.ber_target or (1e-1, 1e-3))
    link_args = link_cli.check_analyze_arguments(args) if link_cli.analyze_requested(args) else None
    paths = [args.bag] + ([args.bag2] if args.bag2 else [])
    labels = ["open loop", "closed loop"] if len(paths) == 2 else [Path(args.bag).name or "bag"]
    show = bool(args.progress) or sys.stderr.isatty()
    plots_dir = Path(args.plots) if args.plots else None
    if plots_dir is not None:
        try:
            plots_dir.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise ParameterError(f"--plots {plots_dir}: cannot create the directory ({exc.strerror or exc})") from None
    results: list[BagAnalysis] = []
    datas: list[Any] = []
    for path, label in zip(paths, labels):
        reporter = _Progress(f"{path} ({label})" if len(paths) == 2 else str(path), sys.stderr, sys.stderr.isatty())
        try:
            data, info = load_bag(path, progress=reporter if show else None)
            if show:
                reporter.message(f"analysing {path}")
            results.append(analyze_data(data, p, targets, info=info))
        finally:
            reporter.finish()
        datas.append(data)
    comparison = compare(results[0], results[1]) if len(results) == 2 else None
    link: dict[str, Any] | None = None
    if link_args is not None:
        errors = [d.topics[resolve_topics(list(d.topics))["pointing_error"]].values for d in datas]
        link = link_budget.analyze_link(*link_args, errors, labels, p)
    written: list[Path] = []
    if plots_dir is not None:
        from fso_ros.plots import write_plots

        if show:
            print("fso analyze: writing plots", file=sys.stderr)
        written = write_plots(list(zip(labels, [r.as_dict() for r in results], datas)), plots_dir)
        if link_args is not None:
            written += link_budget.write_link_plots(link_budget.link_plot_curves(*link_args, errors, labels),
                                                    plots_dir)
    if args.json:
        out: dict[str, Any] = (results[0].as_dict() if comparison is None else
                               {"open": results[0].as_dict(), "closed": results[1].as_dict(),
                                "comparison": comparison.as_dict()})
        if plots_dir is not None:
            out["plots"] = [str(f) for f in written]
        if link is not None:
            out["link_budget"] = link
        print_json(out)
        return 0
    for r, label in zip(results, labels):
        print(f"{label}: {r.bag}  ({len(r.topics)} topics, {r.messages:,} messages, "
              f"{r.duration_s:.3f} s; {r.steps:,} samples on {r.topic_roles['pointing_error']})")
    print(f"\n{format_table(results, labels, comparison)}\n")
    print(f"{PAPER_ROUTE_NOTE}.")
    print("irradiance route: sigma^2 = var(ln I) (lognormal fit) for the margins; SNRs against the empirical BER.")
    print(f"{SNR_DEFINITION}; margins as power ratios in dB, paper 'dBm' = dB + 30.")
    if link is not None:
        print(f"\n{link_budget.format_link_table(link, labels)}")
    if written:
        print(f"wrote {len(written)} plots to {plots_dir}: " + ", ".join(f.name for f in written))
    return 0


def register(sub: Any) -> None:
    """Add the ``analyze`` sub-command to the ``fso`` parser."""
    from fso_ros.link_cli import add_analyze_arguments

    p = sub.add_parser("analyze", help="link metrics of recorded bags (open loop, closed loop)",
                       description="Pointing-error statistics, outage margins and BER of one bag, or of an "
                                   "open-loop bag and a closed-loop bag with the paper's comparison.")
    p.add_argument("bag", help="bag directory (the open-loop run when two are given)")
    p.add_argument("bag2", nargs="?", help="second bag directory: the closed-loop run")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--plots", metavar="DIR", help="write the paper's figures (PNG) to DIR")
    p.add_argument("--p-outage", type=float, default=1e-6, metavar="P",
                   help="target outage probability of the margins (default 1e-6)")
    p.add_argument("--ber-target", type=float, action="append", metavar="BER",
                   help="BER target (repeatable; default 1e-1 and 1e-3)")
    p.add_argument("--progress", action="store_true",
                   help="report reading progress on stderr even when it is not a terminal")
    add_analyze_arguments(p)  # issue 15: --turbulence and its options
    p.set_defaults(func=cmd_analyze)
