"""``fso reproduce``: the paper's Section 5, end to end through the node graph, claim by claim.

Runs the paper scenario (``config/paper.yaml``) through the real graph in
lockstep, open loop, closed loop with the synthesised K and closed loop with the
paper's printed K, records the three bags, analyses them and writes
``DIR/REPRODUCTION.md``, ``DIR/reproduction.json`` and the figures. Every number
in the report is taken from :func:`fso_ros.analysis.analyze_bag` of the recorded
bags, from the synthesis, or from :mod:`fso_ros.metrics` applied to the paper's
own printed values (to check its formulas); each row says which. Verdicts are
computed from stated tolerances, never chosen by hand.
"""

from __future__ import annotations

import argparse
import math
import time
from pathlib import Path
from typing import Any, Callable

import numpy as np

from fso_ros.cliutil import dumps
from fso_ros.errors import ParameterError

#: The paper's quantitative claims (Section 5).
PAPER: dict[str, Any] = {
    "epsilon": 0.32, "K": [0.275, -0.019], "closed_amplitude_mm": 0.2, "detector_radius_mm": 0.5,
    "open_range_mm": [2.0, 7.0], "closed_range_mm": [-3.0, 3.0], "open_var": 0.0380, "closed_var": 0.0231,
    "reduction_pct": 39.0, "open_margin_dbm": 34.3, "closed_margin_dbm": 33.2, "margin_gain_db": 1.5,
    "open_snr_ber1e-1_db": 16.0, "snr_gain_db": 2.0,
}
REL_TOL = 0.10  # relative tolerance of "reproduced" for a scalar
RANGE_TOL_MM = 0.5  # absolute tolerance of each end of a range


def _close(ours: float | None, paper: float, rel: float = REL_TOL) -> bool:
    return ours is not None and math.isfinite(ours) and abs(ours - paper) <= rel * abs(paper)


def _row(claim: str, paper: Any, ours: Any, source: str, reproduced: bool | None, reason: str) -> dict[str, Any]:
    verdict = "not comparable" if reproduced is None else ("reproduced" if reproduced else "not reproduced")
    return {"claim": claim, "paper": paper, "ours": ours, "source": source, "verdict": verdict, "reason": reason}


def _bag_positions(bag: Path) -> dict[str, np.ndarray]:
    from fso_ros.analysis import load_bag, resolve_topics

    data, _ = load_bag(bag)
    names = resolve_topics(list(data.topics))
    return {role: data.topics[topic].values for role, topic in names.items()}


def _region_check(positions: dict[str, np.ndarray], scenario: Any) -> dict[str, Any]:
    from fso_ros.models.plant import augmented_plant, deviation_state, inside_region

    plant = augmented_plant(scenario)
    x_dev, x_l = deviation_state(positions["beam_position"], positions["aperture_position"], scenario)
    inside = inside_region(x_dev, x_l, plant.region)
    return {"region": plant.region.as_dict(), "H": plant.H.ravel().tolist(),
            "samples_outside": int((~inside).sum()), "fraction_outside": float((~inside).mean()),
            "max_abs_x_p_deviation": float(np.abs(x_dev).max()), "max_abs_x_l": float(np.abs(x_l).max())}


def reproduce(out_dir: Path, params: Path | None = None, steps: int | None = None, seed: int | None = None,
              log: Callable[[str], None] = print, degradation_runs: int = 20, degradation_steps: int = 5000,
              degradation_latencies: tuple[int, ...] = (0, 1, 2, 3, 5),
              degradation_drops: tuple[float, ...] = (0.0, 0.3, 0.5)) -> dict[str, Any]:
    """Run everything and write the report; return the JSON document."""
    from fso_ros import metrics
    from fso_ros.analysis import analyze_bag, compare
    from fso_ros.config import default_params_file, load_scenario
    from fso_ros.launch import LaunchOptions, launch
    from fso_ros.models.plant import augmented_plant
    from fso_ros.design import design_delay_aware, min_epsilon_gain

    start = time.perf_counter()
    params = params or default_params_file()
    out_dir = Path(out_dir)
    if out_dir.exists() and any(out_dir.iterdir()):
        raise ParameterError(f"--out {out_dir}: directory exists and is not empty")
    out_dir.mkdir(parents=True, exist_ok=True)
    scenario = load_scenario(params)
    steps = steps or scenario.steps
    seed = scenario.seed if seed is None else seed
    plant = augmented_plant(scenario)
    design = min_epsilon_gain(plant, 0, scenario.solver).certificate  # the paper's plant (L = 0); design cache first
    log(f"[reproduce] design: epsilon = {design.epsilon:.6g}, K = {design.K.ravel().tolist()}")
    aware, aware_gain = design_delay_aware(scenario, plant)
    log(f"[reproduce] delay_aware: epsilon = {aware.certificate.epsilon:.6g}, K = {aware.K.ravel().tolist()}")

    runs: dict[str, dict[str, Any]] = {}
    variants: dict[str, dict[str, Any]] = {
        "open": {"open_loop": True, "overrides": {}},
        # the paper's rows use Theorem 1's optimum, as the paper does
        "closed": {"open_loop": False, "overrides": {"control.gain_source": "min_epsilon"}},
        "closed_paper_gain": {"open_loop": False, "overrides": {"control.gain_source": "fixed"}},
        "closed_delay_aware": {"open_loop": False, "overrides": {"control.gain_source": "delay_aware"}},
    }
    typed: dict[str, Any] = {}  # label -> analysis.BagAnalysis
    for label, variant in variants.items():
        bag = out_dir / "bags" / label
        log(f"[reproduce] {label}: {steps} lockstep steps through the node graph -> {bag}")
        summary = launch(LaunchOptions(params=Path(params), mode="lockstep", steps=steps, seed=seed,
                                       open_loop=bool(variant["open_loop"]), bag=bag,
                                       run_dir=out_dir / "runs" / label, overrides=dict(variant["overrides"])))
        typed[label] = analyze_bag(bag)
        analysis = typed[label].as_dict()  # the report's JSON form
        positions = _bag_positions(bag)
        run_scenario = scenario.with_values(**variant["overrides"])
        absolute = scenario.d * (positions["beam_position"] - positions["aperture_position"])
        runs[label] = {
            "bag": str(bag), "steps_per_s": summary["steps_per_s"], "K": summary["K"], "epsilon": summary["epsilon"],
            "analysis": analysis, "region_check": _region_check(positions, run_scenario),
            "absolute_displacement_mm": {"min": float(absolute.min()), "max": float(absolute.max())},
            "max_abs_pointing_error_mm": float(np.abs(positions["pointing_error"]).max()),
        }
        log(f"[reproduce] {label}: {summary['steps_per_s']:.0f} steps/s, pointing-error variance "
            f"{analysis['pointing_error']['var']:.6g} mm^2")
    comparison = compare(typed["open"], typed["closed"]).as_dict()
    comparison_paper_gain = compare(typed["open"], typed["closed_paper_gain"]).as_dict()
    paper_formulas = {"open": metrics.link_metrics(PAPER["open_var"]).as_dict(),
                      "closed": metrics.link_metrics(PAPER["closed_var"]).as_dict()}
    rows = _rows(design, plant, scenario, runs, comparison, comparison_paper_gain, paper_formulas)
    from fso_ros.link_budget import reproduce_row  # issue 15: margin gain under h = h_a h_p

    rows.append(_row(**reproduce_row(_bag_positions(Path(runs["open"]["bag"]))["pointing_error"],
                                     _bag_positions(Path(runs["closed"]["bag"]))["pointing_error"],
                                     scenario.detector_radius, scenario.detector_waist)))

    from fso_ros.degradation import degradation

    log(f"[reproduce] degradation with the feedback link: {degradation_runs} runs x {degradation_steps} steps per "
        "law and point (reference simulator)")
    points = degradation(scenario, degradation_latencies, degradation_drops, runs=degradation_runs,
                         steps=degradation_steps, warmup_steps=min(500, degradation_steps // 10), seed=seed, log=log)

    figures: list[str] = []
    try:
        from fso_ros.analysis import load_bag
        from fso_ros.plots import write_plots

        inputs = [(name, runs[key]["analysis"], load_bag(Path(runs[key]["bag"]))[0])
                  for name, key in (("open loop", "open"), ("closed loop", "closed"),
                                    ("closed loop, paper's K", "closed_paper_gain"))]
        figures = [str(p) for p in write_plots(inputs, out_dir / "figures")]
        from fso_ros.plots import degradation_plot

        figures.append(str(degradation_plot(points, out_dir / "figures" / "degradation.png")))
    except ImportError as exc:  # plotting is optional; the numbers are not
        log(f"[reproduce] figures skipped: {exc}")

    document = {
        "scenario": {"params": str(params), "steps": steps, "seed": seed, "dt": scenario.dt,
                     "values": scenario.values},
        "design": {"epsilon": design.epsilon, "K": design.K.ravel().tolist(), "delta": design.delta,
                   "H": plant.H.ravel().tolist(), "region": plant.region.as_dict(),
                   "verification": design.verification.as_dict(),
                   "h0_lower_bound": float(np.linalg.norm(plant.C @ plant.R))},
        "delay_aware": {"K": aware.K.ravel().tolist(), "epsilon": aware.certificate.epsilon,
                        "verification": aware.certificate.verification.as_dict(),
                        "delay_margin_steps": aware.delay_margin_steps, "predicted_var": aware.predicted_var,
                        "lq_rho": aware_gain.rho, "latency_steps": scenario.feedback.latency_steps},
        "degradation": {"runs": degradation_runs, "steps": degradation_steps,
                        "points": [pt.as_dict() for pt in points]},
        "runs": runs, "comparison": comparison, "comparison_paper_gain": comparison_paper_gain,
        "paper_formulas_at_paper_sigma2": paper_formulas, "rows": rows, "figures": figures,
        "tolerances": {"relative": REL_TOL, "range_mm": RANGE_TOL_MM}, "time_s": time.perf_counter() - start,
    }
    (out_dir / "reproduction.json").write_text(dumps(document, indent=1),
                                               encoding="utf-8")
    (out_dir / "REPRODUCTION.md").write_text(render_markdown(document), encoding="utf-8")
    log(f"[reproduce] wrote {out_dir / 'REPRODUCTION.md'} in {document['time_s']:.1f} s")
    return document


def _rows(design: Any, plant: Any, scenario: Any, runs: dict[str, Any], comparison: dict[str, Any],
          comparison_paper_gain: dict[str, Any], paper_formulas: dict[str, Any]) -> list[dict[str, Any]]:
    o, c, cp = (runs[k]["analysis"] for k in ("open", "closed", "closed_paper_gain"))
    rows = []
    K = design.K.ravel()
    rows.append(_row(
        "attenuation epsilon", PAPER["epsilon"], round(design.epsilon, 6),
        "fso design: corrected joint LMI of Theorem 1 (global optimum), solver " + design.solver,
        _close(design.epsilon, PAPER["epsilon"]),
        f"epsilon is driven by the noise gains: for H = 0 the optimum is |d|*||C R|| = "
        f"{np.linalg.norm(plant.C @ plant.R):.4g}, set by r^p = sqrt(K dt), i.e. by I0, tau_c and dt, which the "
        "paper does not give; the nonlinearity's sector bound adds little (H = "
        f"{plant.H.ravel()[0]:.4g})"))
    rows.append(_row(
        "gain K", PAPER["K"], [round(float(v), 6) for v in K], "same synthesis",
        bool(np.max(np.abs(K - np.array(PAPER["K"]))) <= 0.01),
        "the optimum is near dead-beat on x^p (k1 ~ 1/b^p) with k2 ~ -a^l c^l/c^p: the controller cancels the "
        "integrating channel and tracks the aperture; the paper's K is not the optimum of any consistent "
        "parameter set found (docs/model.md Sec. 4)"))
    amp = runs["closed"]["max_abs_pointing_error_mm"]
    rows.append(_row(
        "closed-loop error amplitude < 0.2 mm (40 % of the 0.5 mm detector)", "< 0.2 mm", round(amp, 4),
        "max |y| on /fso/pointing_error of the closed-loop bag", amp < PAPER["closed_amplitude_mm"],
        f"{100 * amp / 0.5:.0f} % of 0.5 mm; the closed-loop error is the one-step noise d(c^p r^p w^p - c^l r^l "
        "w^l), std ~ epsilon, so its amplitude over a run is several r^p"))
    a = runs["open"]["absolute_displacement_mm"]
    rows.append(_row(
        "open-loop error range +2 ... +7 mm", PAPER["open_range_mm"], [round(a["min"], 3), round(a["max"], 3)],
        "d(theta - alpha) in absolute coordinates, open-loop bag",
        abs(a["min"] - 2.0) <= RANGE_TOL_MM and abs(a["max"] - 7.0) <= 2 * RANGE_TOL_MM,
        "not independent: I0 = 4 mm was chosen to put this range near +2..+7 mm (the paper gives no I0); in the "
        "deviation coordinates used for control the open-loop error is "
        f"[{o['pointing_error']['min']:.3g}, {o['pointing_error']['max']:.3g}] mm"))
    pe = c["pointing_error"]
    rows.append(_row(
        "closed-loop error range -3 ... +3 mm", PAPER["closed_range_mm"], [round(pe["min"], 3), round(pe["max"], 3)],
        "min/max of /fso/pointing_error, closed-loop bag",
        abs(pe["min"] + 3.0) <= RANGE_TOL_MM and abs(pe["max"] - 3.0) <= RANGE_TOL_MM,
        "the paper contradicts itself (+-0.2 mm above, -3..+3 mm here); ours is centred as claimed"))
    rows.append(_row(
        "open-loop pointing-error variance 0.0380", PAPER["open_var"], round(o["pointing_error"]["var"], 6),
        "variance of /fso/pointing_error, open-loop bag (mm^2)", _close(o["pointing_error"]["var"], PAPER["open_var"]),
        "the paper's value equals the scintillation index sigma^2 = 0.0380 exactly, which suggests it is not a "
        "pointing-error variance; here the open-loop channel (a^p = 1, mean reversion ~ tau_c) wanders by "
        "about I0*sigma"))
    rows.append(_row(
        "closed-loop pointing-error variance 0.0231", PAPER["closed_var"], round(pe["var"], 6),
        "variance of /fso/pointing_error, closed-loop bag (mm^2)", _close(pe["var"], PAPER["closed_var"]),
        f"with the paper's own K through the same graph the variance is {cp['pointing_error']['var']:.4g} mm^2 "
        f"({100 * (cp['pointing_error']['var'] / PAPER['closed_var'] - 1):+.0f} % against 0.0231): closer to the "
        "paper's figure than the optimal K, but not equal"))
    red = comparison["pointing_error"]["variance_reduction_pct"]
    red_pk = comparison_paper_gain["pointing_error"]["variance_reduction_pct"]
    rows.append(_row(
        "variance reduction 39 %", PAPER["reduction_pct"], None if red is None else round(red, 2),
        "100 (1 - var_closed / var_open) of the two bags", _close(red, PAPER["reduction_pct"]),
        f"with the paper's K: {red_pk:.2f} %. The paper's 39 % is 1 - 0.0231/0.0380 of its two printed "
        "variances, so it inherits their problem (open-loop row)"))
    def variant(key: str) -> str:
        f = paper_formulas[key.split("_")[0]]
        if _close(f["margin_exact_dbm_paper"], PAPER[key], 0.005):
            return "exact"
        return "chernoff" if _close(f["margin_chernoff_dbm_paper"], PAPER[key], 0.005) else "neither"

    same_variant = variant("open_margin_dbm") == variant("closed_margin_dbm")
    for _loop, paper_key, formula_key, label in (("open", "open_margin_dbm", "open", "open-loop"),
                                                 ("closed", "closed_margin_dbm", "closed", "closed-loop")):
        f = paper_formulas[formula_key]
        exact, chern = f["margin_exact_dbm_paper"], f["margin_chernoff_dbm_paper"]
        rows.append(_row(
            f"{label} outage margin at P_o = 1e-6, {PAPER[paper_key]} 'dBm' (formula check at the paper's sigma^2)",
            PAPER[paper_key], {"exact": round(exact, 3), "chernoff": round(chern, 3)},
            "eq. (22) (exact) and eq. (23) (Chernoff) at the paper's sigma^2, m in dB + 30",
            _close(exact, PAPER[paper_key], 0.005) or _close(chern, PAPER[paper_key], 0.005),
            "matches " + ("the exact formula" if _close(exact, PAPER[paper_key], 0.005) else
                          "only the Chernoff bound" if _close(chern, PAPER[paper_key], 0.005) else "neither formula")
            + f" within 0.5 % (exact {100 * (exact / PAPER[paper_key] - 1):+.2f} %, Chernoff "
            f"{100 * (chern / PAPER[paper_key] - 1):+.2f} %); "
            + ("both of the paper's figures match the same variant" if same_variant else
               "the paper's open- and closed-loop figures do not match the same variant")
            + "; 'dBm' is the paper's unit for a power ratio (dB + 30)"))
    for loop, a_ in (("open", o), ("closed", c)):
        rows.append(_row(
            f"{loop}-loop outage margin at P_o = 1e-6 from our run (paper route)",
            PAPER[f"{loop}_margin_dbm"], round(a_["outage"]["paper_route"]["margin_exact"]["dbm_paper"], 3),
            "eq. (22) exact with sigma^2 := our pointing-error variance (the paper's route), dB + 30", None,
            "not comparable: our variances differ from the paper's (rows above), and the paper's route feeds a "
            "pointing variance into a scintillation formula"))
    g = paper_formulas["open"]["margin_exact_db"] - paper_formulas["closed"]["margin_exact_db"]
    gc = paper_formulas["open"]["margin_chernoff_db"] - paper_formulas["closed"]["margin_chernoff_db"]
    rows.append(_row(
        "margin reduction 1.5 dB (open -> closed)", PAPER["margin_gain_db"], {"exact": round(g, 3),
                                                                               "chernoff": round(gc, 3)},
        "difference of the two margins at the paper's sigma^2 values", _close(g, 1.5) or _close(gc, 1.5),
        "the paper's own 34.3 - 33.2 = 1.1 dB is not 1.5 dB either"))
    snr_open = paper_formulas["open"].get("snr_db_at_ber_0.1")
    rows.append(_row(
        "SNR for BER 1e-1 open loop ~ 16 dB", PAPER["open_snr_ber1e-1_db"], None if snr_open is None else
        round(snr_open, 3), "eq. (24) by Gauss-Hermite at sigma^2 = 0.0380, SNR = (eta E[I])^2/N0",
        _close(snr_open, 16.0),
        "even without fading OOK needs 5.2 dB for BER 1e-1 under this SNR definition; no 3 dB or 6 dB "
        "convention reaches 16 dB"))
    s_c = paper_formulas["closed"].get("snr_db_at_ber_0.1")
    gain = None if snr_open is None or s_c is None else snr_open - s_c
    rows.append(_row(
        "SNR gained > 2 dB at BER 1e-1", "> 2", None if gain is None else round(gain, 3),
        "difference of the two SNRs at the paper's sigma^2 values", gain is not None and gain > 2.0,
        "a sigma^2 change from 0.038 to 0.0231 moves a BER-1e-1 point by about 0.1 dB"))
    inside = runs["closed"]["region_check"]
    rows.append(_row(
        "closed loop stays in the region where H holds", "assumed",
        {"fraction_outside": inside["fraction_outside"], "max_abs_x_p_deviation": inside["max_abs_x_p_deviation"]},
        f"beam/aperture positions of the closed-loop bag against |x^p - x*| <= {inside['region']['x_p_deviation_max']}"
        f" mm, |x^l| <= {inside['region']['x_l_max']} mm", inside["samples_outside"] == 0,
        "the sector bound H (and so the H-infinity guarantee) is valid on the region only"))
    return rows


def _fmt(value: Any) -> str:
    if isinstance(value, float):
        return f"{value:.4g}"
    if isinstance(value, dict):
        return ", ".join(f"{k} {_fmt(v)}" for k, v in value.items())
    if isinstance(value, list):
        return "[" + ", ".join(_fmt(v) for v in value) + "]"
    return str(value)


def render_markdown(doc: dict[str, Any]) -> str:
    """REPRODUCTION.md from the JSON document (nothing in it that is not in the JSON)."""
    d = doc["design"]
    lines = [
        "# Reproduction of the paper's Section 5",
        "",
        f"Scenario `{doc['scenario']['params']}`, {doc['scenario']['steps']} lockstep steps per run "
        f"(dt = {doc['scenario']['dt']} s), seed {doc['scenario']['seed']}, through the node graph "
        "(four processes + recorder); every 'ours' value below comes from the recorded bags, the synthesis, or the "
        "paper's formulas applied to the paper's printed sigma^2 (the 'source' column says which). "
        f"Verdict tolerance: {100 * doc['tolerances']['relative']:.0f} % relative, "
        f"{doc['tolerances']['range_mm']} mm on range ends unless the row says otherwise.",
        "",
        f"Design: epsilon = {d['epsilon']:.6g}, K = {_fmt(d['K'])}, delta = {d['delta']:.4g}, H = {_fmt(d['H'])} on "
        f"{_fmt(d['region'])}; verified: scaled H-inf norm {d['verification']['scaled_hinf_norm']:.6f} <= 1, "
        f"rho(A-BK) = {d['verification']['closed_loop_spectral_radius']:.4f}, max eig(LMI (20)) = "
        f"{d['verification']['lmi_max_eigenvalue']:.3g}.",
        "",
        "| claim | paper | ours | source | verdict | reason |",
        "|---|---|---|---|---|---|",
    ]
    for row in doc["rows"]:
        lines.append(f"| {row['claim']} | {_fmt(row['paper'])} | {_fmt(row['ours'])} | {row['source']} | "
                     f"**{row['verdict']}** | {row['reason']} |")
    lines += ["", "## Runs", "", "| run | steps/s | K | pointing-error var (mm^2) | range (mm) | outside region |",
              "|---|---|---|---|---|---|"]
    for label, run in doc["runs"].items():
        pe = run["analysis"]["pointing_error"]
        lines.append(f"| {label} | {run['steps_per_s']:.0f} | {_fmt(run['K'])} | {pe['var']:.6g} | "
                     f"[{pe['min']:.4g}, {pe['max']:.4g}] | {run['region_check']['fraction_outside']:.4g} |")
    lines += ["", "## Pointing-loss view (not in the paper)", "",
              "Received irradiance = turbulence fading x^p/I0 times the fraction of the Gaussian beam collected by "
              "the 0.5 mm detector, as recorded on /fso/irradiance; outage and BER from that irradiance "
              "(irradiance route).", "",
              "| run | mean irradiance | scintillation index | var ln I | margin at 1e-6 (dB, exact) | "
              "SNR for BER 1e-3 (dB, empirical) |", "|---|---|---|---|---|---|"]
    for label, run in doc["runs"].items():
        irr = run["analysis"].get("irradiance", {})
        out = run["analysis"]["outage"]["irradiance_route"]["margin_exact"]["db"]
        snr = run["analysis"]["ber"]["irradiance_route"]["snr_db_at_ber"].get("0.001")
        lines.append(f"| {label} | {_fmt(irr.get('mean'))} | {_fmt(irr.get('scintillation_index'))} | "
                     f"{_fmt(irr.get('log_variance'))} | {_fmt(out)} | {_fmt(snr)} |")
    da = doc["delay_aware"]
    deg = doc["degradation"]
    lines += ["", "## Feedback latency and loss (not in the paper)", "",
              f"The `delay_aware` law (default of the nodes): K = {_fmt(da['K'])}, certified by Theorem 1 at epsilon = "
              f"{da['epsilon']:.4g} (scaled H-inf norm {da['verification']['scaled_hinf_norm']:.6f} <= 1), delay margin "
              f"{da['delay_margin_steps']} sample(s), predicted var(y) {da['predicted_var']:.4g} mm^2 for latency "
              f"{da['latency_steps']}. Below, var(y) in mm^2 (ratio to the minimum-variance reference) from the "
              f"reference simulator, {deg['runs']} runs x {deg['steps']} steps per law and point, the same seeds for "
              "every law; each law is designed for the point's latency L; 'fixed' is the paper's K on the held "
              "measurement. The reference is the predictor with the dead-beat gain K0 = (CB)^-1 CA, "
              "sum_a P(a) C (sum_{j<=a} A^j R R' A^j') C'.", "",
              "| L | p | reference | fixed | min_epsilon | delay_aware | open loop |", "|---|---|---|---|---|---|---|"]
    for pt in deg["points"]:
        cells = []
        for law in ("fixed", "min_epsilon", "delay_aware"):
            value = pt["var"].get(law)
            cells.append("diverged" if value is None else f"{value:.4g} ({value / pt['reference_var']:.2f}x)")
        lines.append(f"| {pt['latency_steps']} | {pt['drop_probability']:g} | {pt['reference_var']:.4g} | "
                     + " | ".join(cells) + f" | {pt['open_loop_var']:.4g} |")
    if doc["figures"]:
        lines += ["", "## Figures", ""] + [f"- `{Path(f).name}`" for f in doc["figures"]]
    lines += ["", f"Total time {doc['time_s']:.1f} s.", ""]
    return "\n".join(lines)


def cmd_reproduce(args: argparse.Namespace) -> int:
    import sys

    from fso_ros.argcheck import check_integer, check_output_dir
    from fso_ros.config import MAX_LATENCY_STEPS, PARAMETERS

    check_output_dir(args.out, "--out", must_be_empty=True)
    if args.steps is not None:
        check_integer(args.steps, "--steps", 1, int(PARAMETERS["run.steps"].high or 1))
    if args.seed is not None:
        check_integer(args.seed, "--seed", 0, int(PARAMETERS["run.seed"].high or 0))
    check_integer(args.degradation_runs, "--degradation-runs", 1, 10_000)
    check_integer(args.degradation_steps, "--degradation-steps", 20, 10**7)
    try:
        latencies = tuple(int(v) for v in args.degradation_latencies.split(","))
        drops = tuple(float(v) for v in args.degradation_drops.split(","))
    except ValueError:
        raise ParameterError(f"--degradation-latencies {args.degradation_latencies!r} / --degradation-drops "
                             f"{args.degradation_drops!r}: expected comma-separated integers / numbers") from None
    if not all(0 <= v <= MAX_LATENCY_STEPS for v in latencies) or not all(0.0 <= v < 1.0 for v in drops):
        raise ParameterError(f"--degradation-latencies must lie in [0, {MAX_LATENCY_STEPS}] and "
                             "--degradation-drops in [0, 1)")
    reproduce(Path(args.out), Path(args.params) if args.params else None, args.steps, args.seed,
              log=lambda m: print(m, file=sys.stderr), degradation_runs=args.degradation_runs,
              degradation_steps=args.degradation_steps, degradation_latencies=latencies, degradation_drops=drops)
    print((Path(args.out) / "REPRODUCTION.md").read_text(encoding="utf-8"))
    return 0


def register(sub: Any) -> None:
    p = sub.add_parser("reproduce", help="run the paper's Section 5 through the graph and write the report")
    p.add_argument("--out", default="out/reproduction", help="output directory (must be new or empty)")
    p.add_argument("--params")
    p.add_argument("--steps", type=int, help="steps per run (default run.steps of the scenario)")
    p.add_argument("--seed", type=int)
    p.add_argument("--degradation-runs", type=int, default=20, help="runs per law and (L, p) of the degradation "
                   "table (reference simulator; default 20)")
    p.add_argument("--degradation-steps", type=int, default=5000, help="steps per run of the degradation table")
    p.add_argument("--degradation-latencies", default="0,1,2,3,5", help="latencies L of the table (comma list)")
    p.add_argument("--degradation-drops", default="0,0.3,0.5", help="drop probabilities p of the table")
    p.set_defaults(func=cmd_reproduce)
