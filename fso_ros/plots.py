r"""Figures of ``fso analyze --plots``: the paper's Section 2 and 5 figures from recorded bags.

:func:`write_plots` takes the results of :func:`fso_ros.analysis.analyze_data` (one per
loop, e.g. ``"open loop"`` and ``"closed loop"``) together with the bags' data and writes
PNG files a reader of the paper recognises:

* ``beam_position.png`` — beam position :math:`\theta_k` vs time (Fig. beam-position);
* ``aperture_position.png`` — receiving-aperture position :math:`\alpha_k` vs time (Fig. Brownian);
* ``pointing_error.png`` — pointing error :math:`y_k` vs time (Fig. Pointing), one panel per loop;
* ``pointing_error_histogram_<label>.png`` — per loop, the histogram of :math:`y_k` with the
  fitted normal density (Figs. OO and CC);
* ``outage_probability.png`` — outage probability vs power margin (dB, log-y), exact
  eq. (22) (solid) and the Chernoff approximation behind eq. (23) (dashed), both loops,
  for the paper route and the irradiance route (Fig. Outage);
* ``ber_snr.png`` — OOK BER vs SNR (dB, log-y): the lognormal eq. (24) curve (Gauss–Hermite)
  for each :math:`\sigma^2`, the AWGN reference and, on the irradiance-route panel, the
  empirical BER of the recorded irradiance (Fig. BER).

Time axes are the simulated time ``k * dt`` for lockstep bags (dt from the recorder's custom_data),
otherwise ``(log_time - first log time of the bag)`` in s. matplotlib is imported
lazily and used through its Agg canvas only (no pyplot, no display).
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from fso_ros import metrics
from fso_ros.errors import ParameterError

__all__ = ["write_plots"]

_DPI = 110
#: Above this many samples a time series is drawn as its per-bin min/max envelope.
_MAX_POINTS = 20_000
_ROUTES = (
    ("paper_route", r"paper route: $\sigma^2$ = var(pointing error)"),
    ("irradiance_route", r"irradiance route: $\sigma^2$ = var(ln I) of the recorded irradiance"),
)


def _slug(label: str) -> str:
    return re.sub(r"[^a-z0-9]+", "_", label.lower()).strip("_") or "bag"


def _colour(i: int) -> str:
    return ("tab:red", "tab:blue", "tab:green", "tab:purple", "tab:orange")[i % 5]


def _new_figure(width: float = 8.0, height: float = 4.5) -> Any:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width, height), dpi=_DPI)
    FigureCanvasAgg(fig)
    return fig


def _layout(fig: Any, *, top_in: float = 0.7, bottom_in: float = 0.6, left_in: float = 0.8, right_in: float = 0.25,
            hspace: float = 0.45, wspace: float = 0.22) -> None:
    """Fixed margins in inches (much cheaper than tight_layout, which draws the figure twice)."""
    w, h = fig.get_size_inches()
    fig.subplots_adjust(left=left_in / w, right=1.0 - right_in / w, bottom=bottom_in / h, top=1.0 - top_in / h,
                        hspace=hspace, wspace=wspace)


def _save(fig: Any, path: Path) -> Path:
    try:
        fig.savefig(path, dpi=_DPI)
    except OSError as exc:
        raise ParameterError(f"cannot write {path}: {exc.strerror or exc}") from None
    return path


def _bag_start_ns(data: Any) -> int:
    firsts = [int(t.log_time_ns[0]) for t in data.topics.values() if len(t)]
    return min(firsts) if firsts else 0


def _sample_period(data: Any) -> float | None:
    """dt of a lockstep recording (custom_data written by mcap_recorder), else None."""
    custom = (getattr(data, "metadata", None) or {}).get("custom_data") or {}
    try:
        dt = float(custom["sample_period_s"])
    except (KeyError, TypeError, ValueError):
        return None
    return dt if custom.get("mode") == "lockstep" and dt > 0 else None


def _time_axis(topic: Any, data: Any) -> np.ndarray:
    """Simulated time k*dt for lockstep bags (the k-th message is sample k); else the log time."""
    dt = _sample_period(data)
    if dt is not None:
        return np.arange(len(topic), dtype=np.float64) * dt
    return (np.asarray(topic.log_time_ns, dtype=np.int64) - _bag_start_ns(data)) * 1e-9


def _envelope(t: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per-bin (min, max) pairs of a long series; looks the same as the full line."""
    n = len(v)
    if n <= _MAX_POINTS:
        return t, v
    bins = _MAX_POINTS // 2
    edges = np.linspace(0, n, bins + 1).astype(np.int64)
    starts = edges[:-1]
    vmin = np.minimum.reduceat(v, starts)
    vmax = np.maximum.reduceat(v, starts)
    imin = starts  # time of each bin: its first sample (and the next one for the max)
    tt = np.empty(2 * bins)
    vv = np.empty(2 * bins)
    tt[0::2] = t[imin]
    tt[1::2] = t[np.minimum(imin + 1, n - 1)]
    vv[0::2] = vmin
    vv[1::2] = vmax
    return tt, vv


def _topic(result: Mapping[str, Any], data: Any, role: str) -> Any | None:
    name = result.get("topic_roles", {}).get(role)
    if name is None or name not in data.topics or not len(data.topics[name]):
        return None
    return data.topics[name]


def _time_series(results: Sequence[tuple[str, Mapping[str, Any], Any]], role: str, ylabel: str, title: str,
                 path: Path, *, detector_lines: bool = False) -> Path:
    n = len(results)
    fig = _new_figure(8.0, 1.2 + 2.6 * n)
    axes = fig.subplots(n, 1, squeeze=False)[:, 0]
    for i, ((label, result, data), ax) in enumerate(zip(results, axes)):
        topic = _topic(result, data, role)
        if topic is None:
            ax.text(0.5, 0.5, f"no {role.replace('_', ' ')} topic in this bag", ha="center", va="center",
                    transform=ax.transAxes)
        else:
            t = _time_axis(topic, data)
            v = np.asarray(topic.values, dtype=np.float64)
            tt, vv = _envelope(t, v)
            finite = v[np.isfinite(v)]
            stats = f": mean {finite.mean():.4g} mm, var {finite.var():.4g} mm$^2$" if finite.size else ""
            ax.plot(tt, vv, lw=0.6, color=_colour(i))
            if detector_lines:
                from fso_ros.models.photodetector import PAPER_DETECTOR_RADIUS_MM as a

                ax.axhline(a, color="k", ls="--", lw=0.8, label=f"detector edge $\\pm${a:g} mm (0.5 mm diameter)")
                ax.axhline(-a, color="k", ls="--", lw=0.8)
                ax.legend(loc="lower right", fontsize=7, framealpha=0.8)
            ax.set_title(f"{label} ({topic.name}{stats})", fontsize=9)
        ax.set_ylabel(ylabel)
        if topic is None:
            ax.set_title(label, fontsize=9)
        ax.grid(True, alpha=0.3)
    axes[-1].set_xlabel("Time [s]" + (" (sample k x dt)" if all(_sample_period(d) for _, _, d in results)
                                      else " (receive time)"))
    fig.suptitle(title)
    _layout(fig, top_in=0.75, hspace=0.55)
    return _save(fig, path)


def _histogram(label: str, result: Mapping[str, Any], data: Any, path: Path) -> Path:
    fig = _new_figure(7.0, 4.5)
    ax = fig.subplots()
    topic = _topic(result, data, "pointing_error")
    y = np.asarray(topic.values if topic is not None else [], dtype=np.float64)
    y = y[np.isfinite(y)]
    if y.size:
        mean, var = float(y.mean()), float(y.var())
        if var > 0.0:
            edges = np.histogram_bin_edges(y, bins="fd")
            nbins = int(min(max(len(edges) - 1, 10), 120))
        else:
            nbins = 1
        ax.hist(y, bins=nbins, density=True, color=_colour(0 if "open" in label.lower() else 1), alpha=0.55,
                edgecolor="white", linewidth=0.3, label=f"histogram ({y.size:,} samples)")
        if var > 0.0:
            std = math.sqrt(var)
            x = np.linspace(min(y.min(), mean - 4 * std), max(y.max(), mean + 4 * std), 400)
            pdf = np.exp(-0.5 * ((x - mean) / std) ** 2) / (std * math.sqrt(2 * math.pi))
            ax.plot(x, pdf, "k-", lw=1.5,
                    label=f"fitted normal: mean {mean:.4g} mm, $\\sigma^2$ = {var:.4g} mm$^2$")
        ax.legend(fontsize=8, loc="upper left", framealpha=0.85)
    else:
        ax.text(0.5, 0.5, "no pointing-error samples", ha="center", va="center", transform=ax.transAxes)
    ax.set_xlabel("Distance (pointing error $y_k$) [mm]")
    ax.set_ylabel("Probability density [1/mm]")
    kind = label[:1].upper() + label[1:]
    if kind.lower().endswith(" loop"):
        kind = kind[: -len(" loop")] + "-loop"
    ax.set_title(f"{kind} output-error displacement (pointing-error histogram)")
    ax.grid(True, alpha=0.3)
    _layout(fig, top_in=0.45)
    return _save(fig, path)


def _title(what: str, results: Sequence[tuple[str, Mapping[str, Any], Any]]) -> str:
    labels = [label for label, _, _ in results]
    if [label.lower() for label in labels] == ["open loop", "closed loop"]:
        return f"Open-loop and closed-loop {what}"
    return f"{what[:1].upper()}{what[1:]} ({', '.join(labels)})"


def _chernoff_outage(m_db: np.ndarray, sigma2: float) -> np.ndarray:
    """The Chernoff form behind eq. (23): P_o ~ exp(-x^2/2)/2, x = (ln m - sigma^2/2)/sigma >= 0."""
    x = (np.log(10.0 ** (m_db / 10.0)) - sigma2 / 2.0) / math.sqrt(sigma2)
    out = 0.5 * np.exp(-0.5 * x**2)
    out[x < 0.0] = np.nan
    return out


def _outage(results: Sequence[tuple[str, Mapping[str, Any], Any]], path: Path) -> Path:
    p_target = float(results[0][1]["outage"]["p_outage"])
    p_floor = min(1e-10, p_target / 10.0)
    fig = _new_figure(12.0, 5.0)
    axes = fig.subplots(1, 2)
    for ax, (route, title) in zip(axes, _ROUTES):
        # Curves only where the analysis could compute the margins (sigma^2 > 0, no overflow).
        sigma2s = [r["outage"][route]["sigma2"] if r["outage"][route]["margin_exact"]["db"] is not None else None
                   for _, r, _ in results]
        valid = [s for s in sigma2s if s is not None and s > 0.0]
        if not valid:
            ax.text(0.5, 0.5, "not available for these bags", ha="center", va="center", transform=ax.transAxes)
        else:
            # Chernoff margin at p_floor in dB, in the log domain (no overflow): the right end of the axis.
            top = max(10.0 / math.log(10.0) * (math.sqrt(-2.0 * s * math.log(2.0 * p_floor)) + s / 2.0)
                      for s in valid)
            grid = np.linspace(0.0, min(1.1 * top + 0.5, 300.0), 600)
            for i, ((label, result, _), s2) in enumerate(zip(results, sigma2s)):
                if s2 is None or not s2 > 0.0:
                    continue
                c = _colour(i)
                exact = metrics.outage_probability(10.0 ** (grid / 10.0), s2)
                ax.semilogy(grid, exact, "-", color=c, lw=1.6, label=f"{label}: exact eq. (22), $\\sigma^2$ = {s2:.4g}")
                ax.semilogy(grid, _chernoff_outage(grid, s2), "--", color=c, lw=1.2,
                            label=f"{label}: Chernoff (eq. (23))")
                mo = result["outage"][route]["margin_exact"]["db"]
                mc = result["outage"][route]["margin_chernoff"]["db"]
                if mo is not None:
                    ax.plot([mo], [p_target], "o", color=c, ms=5)
                    ax.annotate(f"{mo:.2f} dB", (mo, p_target), textcoords="offset points", xytext=(4, 6),
                                fontsize=7, color=c)
                if mc is not None:
                    ax.plot([mc], [p_target], "x", color=c, ms=6)
            ax.axhline(p_target, color="grey", ls=":", lw=0.8, label=f"$P_o$ = {p_target:g}")
            ax.set_ylim(p_floor, 1.0)
            ax.set_xlim(grid[0], grid[-1])
            ax.legend(fontsize=7, loc="lower left")
            sec = ax.secondary_xaxis("top", functions=(lambda x: x + 30.0, lambda x: x - 30.0))
            sec.set_xlabel("paper's 'dBm' (= dB + 30)", fontsize=8)
        ax.set_xlabel("Power margin m [dB]")
        ax.set_ylabel("Outage probability $P_o$")
        ax.set_title(title, fontsize=9)
        ax.grid(True, which="both", alpha=0.3)
    fig.suptitle(_title("outage probability vs power margin", results))
    _layout(fig, top_in=1.05, left_in=0.85)
    return _save(fig, path)


def _irradiance_samples(result: Mapping[str, Any], data: Any) -> np.ndarray | None:
    irr = result.get("irradiance") or {}
    if irr.get("mean") is None:
        return None
    topic = _topic(result, data, "irradiance")
    return None if topic is None else np.asarray(topic.values, dtype=np.float64)


def _ber(results: Sequence[tuple[str, Mapping[str, Any], Any]], path: Path) -> Path:
    targets = [float(t) for t in results[0][1]["ber"]["targets"]]
    needed = [5.0]
    for _, r, _ in results:
        for route, _t in _ROUTES:
            needed += [v for v in r["ber"][route]["snr_db_at_ber"].values() if v is not None]
            needed += [v for v in r["ber"][route].get("snr_db_lognormal_fit_at_ber", {}).values() if v is not None]
    hi = float(min(60.0, max(25.0, max(needed) + 8.0)))
    grid = np.linspace(-5.0, hi, 181)
    awgn = metrics.ber_ook_awgn(grid)
    fig = _new_figure(12.0, 5.0)
    axes = fig.subplots(1, 2)
    for ax, (route, title) in zip(axes, _ROUTES):
        ax.semilogy(grid, awgn, ":", color="k", lw=1.4, label="AWGN, no fading")
        for i, (label, result, data) in enumerate(results):
            c = _colour(i)
            s2 = result["ber"][route]["sigma2"]
            if s2 is not None and s2 > 0.0 and any(v is not None for v in result["ber"][route]["snr_db_at_ber"].values()):
                style = "-" if route == "paper_route" else "--"
                ax.semilogy(grid, metrics.ber_ook_lognormal(grid, s2), style, color=c, lw=1.5,
                            label=f"{label}: lognormal eq. (24) (GH), $\\sigma^2$ = {s2:.4g}")
            if route == "irradiance_route":
                samples = _irradiance_samples(result, data)
                if samples is not None:
                    coarse = grid[::3]
                    ax.semilogy(coarse, metrics.ber_ook_from_samples(coarse, samples), "-", color=c, lw=1.2,
                                marker=".", ms=3, label=f"{label}: empirical, recorded irradiance")
            for t in targets:
                v = result["ber"][route]["snr_db_at_ber"].get(f"{t:.6g}")
                if v is not None:
                    ax.plot([v], [t], "o", color=c, ms=4)
        for t in targets:
            ax.axhline(t, color="grey", ls=":", lw=0.7)
        ax.set_ylim(1e-8, 0.6)
        ax.set_xlim(grid[0], grid[-1])
        ax.set_xlabel("SNR [dB]  (SNR = $(\\eta E[I])^2/N_0$)")
        ax.set_ylabel("BER (OOK)")
        ax.set_title(title, fontsize=9)
        ax.legend(fontsize=7, loc="lower left")
        ax.grid(True, which="both", alpha=0.3)
    fig.suptitle(_title("BER of OOK in lognormal turbulence", results))
    _layout(fig, top_in=0.75, left_in=0.85)
    return _save(fig, path)


def write_plots(results: Sequence[tuple[str, Mapping[str, Any], Any]], out_dir: str | Path) -> list[Path]:
    """Write the figures of one or more analysed bags as PNG files.

    Parameters
    ----------
    results : sequence of (label, result, BagData)
        ``label`` names the loop (``"open loop"``, ``"closed loop"``), ``result`` is the dict of
        :func:`fso_ros.analysis.analyze_bag`/``analyze_data`` for that bag and ``BagData`` the
        bag read by :func:`fso_ros.bag.read_bag` (for the time series and histograms).
    out_dir : str or Path
        Directory for the PNGs (created if missing).

    Returns
    -------
    list of Path
        The files written: 3 time series, one histogram per bag, the outage and the BER figure
        (``5 + len(results)`` files).
    """
    if not results:
        raise ParameterError("write_plots needs at least one (label, result, data) triple")
    out = Path(out_dir)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ParameterError(f"cannot create the plot directory {out}: {exc.strerror or exc}") from None
    files = [
        _time_series(results, "beam_position", r"beam position $\theta_k$ [mm]",
                     "Position of the transmitted optical beam versus time", out / "beam_position.png"),
        _time_series(results, "aperture_position", r"aperture position $\alpha_k$ [mm]",
                     "Position of the receiving aperture versus time", out / "aperture_position.png"),
        _time_series(results, "pointing_error", r"pointing error $y_k$ [mm]", "Pointing error versus time",
                     out / "pointing_error.png", detector_lines=True),
    ]
    seen: set[str] = set()
    for i, (label, result, data) in enumerate(results):
        slug = _slug(label)
        if slug in seen:
            slug = f"{slug}_{i + 1}"
        seen.add(slug)
        files.append(_histogram(label, result, data, out / f"pointing_error_histogram_{slug}.png"))
    files.append(_outage(results, out / "outage_probability.png"))
    files.append(_ber(results, out / "ber_snr.png"))
    return files


def degradation_plot(points: Sequence[Any], path: str | Path, laws: Sequence[str] = ("fixed", "min_epsilon",
                                                                                      "delay_aware")) -> Path:
    """``degradation.png``: var(y) against latency L, one panel per loss probability p, one line per law,
    with the minimum-variance reference (black) and the open loop (grey); log-y (mm^2). Points of a
    law whose loop diverged are left out (marked x on the top axis)."""
    drops = sorted({pt.drop_probability for pt in points})
    fig = _new_figure(4.0 * max(len(drops), 1), 4.2)
    axes = [fig.add_subplot(1, len(drops), i + 1) for i in range(len(drops))]
    for ax, p in zip(axes, drops):
        row = sorted((pt for pt in points if pt.drop_probability == p), key=lambda pt: pt.latency_steps)
        L = [pt.latency_steps for pt in row]
        ax.plot(L, [pt.reference_var for pt in row], "k-", lw=2, label="reference (predictor, K0)")
        ax.plot(L, [pt.open_loop_var for pt in row], color="0.6", ls=":", label="open loop")
        for i, law in enumerate(laws):
            xs = [pt.latency_steps for pt in row if pt.var.get(law) is not None]
            ys = [pt.var[law] for pt in row if pt.var.get(law) is not None]
            ax.plot(xs, ys, "o-", color=_colour(i), label=law)
            bad = [pt.latency_steps for pt in row if pt.var.get(law) is None]
            if bad:
                ax.plot(bad, [ax.get_ylim()[1]] * len(bad), "x", color=_colour(i), clip_on=False)
        ax.set_yscale("log")
        ax.set_xlabel("feedback latency L [samples]")
        ax.set_title(f"drop probability p = {p:g}")
        ax.grid(True, which="both", alpha=0.3)
    axes[0].set_ylabel("pointing-error variance var(y) [mm$^2$]")
    axes[0].legend(fontsize=7, loc="upper left")
    fig.suptitle("Loop degradation with the feedback link (reference simulator; x = diverged)")
    _layout(fig, left_in=0.9, top_in=0.6)
    return _save(fig, Path(path))
