"""Tests of ``fso analyze`` (fso_ros.analysis, fso_ros.plots) on bags of the reference simulation.

The bags are written without ROS: the traces of ``simulate(load_scenario(), steps=3000,
seed=5, record=True)``, open and closed loop, go through :class:`fso_ros.bag.BagWriter`
under the graph's ``/fso/...`` topic names, one sample per 1 ms. Every reference value is
computed independently from the simulated traces (numpy) or by calling
:mod:`fso_ros.metrics` directly.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from numpy.testing import assert_allclose

import metrics_oracles as oracles

from fso_ros import metrics
from fso_ros.analysis import analyze_bag, compare
from fso_ros.bag import BagWriter
from fso_ros.config import load_scenario
from fso_ros.simulation import simulate

REPO = Path(__file__).resolve().parents[1]
T0_NS = 1_700_000_000_000_000_000
DT_NS = 1_000_000
STEPS = 3000
SEED = 5
TARGETS = (1e-1, 1e-3)

#: Bag topic -> trace column of the simulation.
TOPICS = {
    "/fso/beam_position": "beam_position",
    "/fso/aperture_position": "aperture_position",
    "/fso/pointing_error": "pointing_error",
    "/fso/irradiance": "irradiance",
    "/fso/control": "control",
    "/fso/feedback/beam_position": "beam_position",  # ideal feedback link: relayed unchanged
    "/fso/feedback/aperture_position": "aperture_position",
}


def write_trace_bag(directory: Path, traces: dict[str, np.ndarray], prefix: str = "", steps: int | None = None) -> Path:
    """Write run 0 of ``traces`` as a bag, message by message in time order, 1 ms apart."""
    n = len(traces["pointing_error"]) if steps is None else steps
    columns = {prefix + topic: traces[col][:n, 0].tolist() for topic, col in TOPICS.items()}
    with BagWriter(directory) as writer:
        for topic in columns:
            writer.add_topic(topic)
        for k in range(n):
            t = T0_NS + k * DT_NS
            for topic, values in columns.items():
                writer.write(topic, values[k], t, t)
    return directory


@pytest.fixture(scope="module")
def sim(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    """Open- and closed-loop traces, their bags and analyze_bag results."""
    scenario = load_scenario()
    root = tmp_path_factory.mktemp("analysis_bags")
    out: dict[str, Any] = {"root": root}
    for loop, open_loop in (("open", True), ("closed", False)):
        traces = simulate(scenario, steps=STEPS, seed=SEED, open_loop=open_loop, record=True).traces
        assert traces is not None
        bag = write_trace_bag(root / f"{loop}_loop", traces)
        analysis = analyze_bag(bag)  # typed; "result" is its JSON form
        out[loop] = {"traces": traces, "bag": bag, "analysis": analysis, "result": analysis.as_dict()}
    return out


def run_cli(*args: str, timeout: float = 120.0) -> subprocess.CompletedProcess[str]:
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST", MPLBACKEND="Agg")
    return subprocess.run([sys.executable, "-m", "fso_ros.cli", "analyze", *args], capture_output=True, text=True,
                          timeout=timeout, cwd=REPO, env=env)


# --------------------------------------------------------------------------------------
# analyze_bag against the simulated traces
# --------------------------------------------------------------------------------------
@pytest.mark.parametrize("loop", ["open", "closed"])
def test_pointing_error_stats_equal_numpy(sim: dict[str, Any], loop: str) -> None:
    """Reference: numpy on the simulated pointing-error trace (population variance)."""
    r = sim[loop]["result"]
    y = sim[loop]["traces"]["pointing_error"][:, 0]
    pe = r["pointing_error"]
    assert_allclose(pe["mean"], np.mean(y), rtol=1e-12)
    assert_allclose(pe["var"], np.var(y, ddof=0), rtol=1e-12)
    assert_allclose(pe["std"], np.std(y, ddof=0), rtol=1e-12)
    assert_allclose(pe["min"], np.min(y), rtol=1e-12)
    assert_allclose(pe["max"], np.max(y), rtol=1e-12)
    assert r["steps"] == STEPS
    assert r["topics"] == {topic: STEPS for topic in TOPICS}
    assert_allclose(r["duration_s"], (STEPS - 1) * DT_NS * 1e-9, rtol=1e-12)


@pytest.mark.parametrize("loop", ["open", "closed"])
def test_paper_route_equals_link_metrics(sim: dict[str, Any], loop: str) -> None:
    """Paper route: sigma^2 := var(y); margins and SNRs are exactly metrics.link_metrics(var)."""
    r = sim[loop]["result"]
    var = r["pointing_error"]["var"]
    lm = metrics.link_metrics(var, 1e-6, TARGETS)
    out = r["outage"]["paper_route"]
    assert out["sigma2"] == var == lm.sigma2
    assert out["margin_exact"] == {"ratio": lm.margin_exact_ratio, "db": lm.margin_exact_db,
                                   "dbm_paper": lm.margin_exact_dbm_paper}
    assert out["margin_chernoff"] == {"ratio": lm.margin_chernoff_ratio, "db": lm.margin_chernoff_db,
                                      "dbm_paper": lm.margin_chernoff_dbm_paper}
    assert "as the paper does" in out["note"]
    assert r["ber"]["paper_route"]["snr_db_at_ber"] == {"0.1": lm.snr_db[0], "0.001": lm.snr_db[1]}
    assert r["outage"]["p_outage"] == 1e-6 and r["ber"]["targets"] == list(TARGETS)
    # The Chernoff margin of eq. (23) bounds the exact one from above.
    assert out["margin_chernoff"]["db"] > out["margin_exact"]["db"] > 0.0


@pytest.mark.parametrize("loop", ["open", "closed"])
def test_irradiance_route_from_recorded_irradiance(sim: dict[str, Any], loop: str) -> None:
    """Irradiance route: sigma^2 = var(ln I) of the trace; SNRs from the empirical BER of the samples."""
    r = sim[loop]["result"]
    irr = sim[loop]["traces"]["irradiance"][:, 0]
    s2 = np.var(np.log(irr))
    assert_allclose(r["outage"]["irradiance_route"]["sigma2"], s2, rtol=1e-12)
    assert_allclose(r["irradiance"]["log_variance"], s2, rtol=1e-12)
    assert_allclose(r["irradiance"]["mean"], irr.mean(), rtol=1e-12)
    assert_allclose(r["irradiance"]["scintillation_index"], irr.var() / irr.mean() ** 2, rtol=1e-12)
    ref = metrics.link_metrics_from_irradiance(irr, 1e-6, TARGETS)
    route = r["outage"]["irradiance_route"]
    assert_allclose(route["margin_exact"]["db"], ref.margin_exact_db, rtol=1e-12)
    assert_allclose(route["margin_chernoff"]["db"], ref.margin_chernoff_db, rtol=1e-12)
    snr = r["ber"]["irradiance_route"]["snr_db_at_ber"]
    assert_allclose([snr["0.1"], snr["0.001"]], ref.snr_db, rtol=1e-9)
    # At the solved SNR the empirical BER of the trace is the target.
    assert_allclose(metrics.ber_ook_from_samples(snr["0.001"], irr), 1e-3, rtol=1e-8)


def test_result_is_strict_json(sim: dict[str, Any]) -> None:
    for loop in ("open", "closed"):
        text = json.dumps(sim[loop]["result"], allow_nan=False)
        assert json.loads(text) == sim[loop]["result"]
    json.dumps(compare(sim["open"]["analysis"], sim["closed"]["analysis"]).as_dict(), allow_nan=False)


def test_compare_reduction_and_gains(sim: dict[str, Any]) -> None:
    """compare(): 100 (1 - var_CL/var_OL) and the dB differences of both routes."""
    o, c = sim["open"]["result"], sim["closed"]["result"]
    cmp = compare(sim["open"]["analysis"], sim["closed"]["analysis"]).as_dict()
    var_o, var_c = o["pointing_error"]["var"], c["pointing_error"]["var"]
    assert cmp["pointing_error"]["variance_reduction_pct"] == 100.0 * (1.0 - var_c / var_o)
    for route in ("paper_route", "irradiance_route"):
        g = cmp[route]
        for kind in ("exact", "chernoff"):
            assert g[f"margin_gain_{kind}_db"] == (o["outage"][route][f"margin_{kind}"]["db"]
                                                   - c["outage"][route][f"margin_{kind}"]["db"])
        for key in ("0.1", "0.001"):
            assert g["snr_gain_db_at_ber"][key] == (o["ber"][route]["snr_db_at_ber"][key]
                                                    - c["ber"][route]["snr_db_at_ber"][key])
    # Same numbers as oracles.compare_link_metrics on the paper route.
    ref = oracles.compare_link_metrics(metrics.link_metrics(var_o), metrics.link_metrics(var_c))
    assert_allclose(cmp["paper_route"]["sigma2_reduction_pct"], ref["variance_reduction_pct"], rtol=1e-12)
    assert_allclose(cmp["paper_route"]["margin_gain_exact_db"], ref["margin_gain_exact_db"], rtol=1e-12)
    assert_allclose(cmp["paper_route"]["snr_gain_db_at_ber"]["0.001"], ref["snr_gain_db_at_ber_0.001"], rtol=1e-12)
    # The closed loop of the reference scenario reduces the variance and needs less margin.
    assert cmp["pointing_error"]["variance_reduction_pct"] > 0.0
    assert cmp["paper_route"]["margin_gain_exact_db"] > 0.0


def test_compare_refuses_different_targets(sim: dict[str, Any]) -> None:
    from fso_ros.errors import ParameterError

    other = analyze_bag(sim["closed"]["bag"], p_outage=1e-3)
    with pytest.raises(ParameterError, match="p_outage"):
        compare(sim["open"]["analysis"], other)


def _record_bag(directory: Path, pointing_error: Any, irradiance: Any = None) -> Path:
    """A bag of a pointing-error record (and an irradiance record of the same length), 1 ms apart."""
    columns = {"/fso/pointing_error": np.asarray(pointing_error, dtype=float)}
    if irradiance is not None:
        columns["/fso/irradiance"] = np.asarray(irradiance, dtype=float)
    with BagWriter(directory) as writer:
        for topic in columns:
            writer.add_topic(topic)
        for k in range(len(columns["/fso/pointing_error"])):
            for topic, values in columns.items():
                writer.write(topic, float(values[k]), T0_NS + k * DT_NS, T0_NS + k * DT_NS)
    return directory


def test_degenerate_records_give_none_and_say_why(tmp_path: Path) -> None:
    """What cannot be computed is None with the reason; what still can be equals fso_ros.metrics directly."""
    rng = np.random.default_rng(3)
    y, irr = rng.normal(0.0, 0.5, 200), np.exp(rng.normal(0.0, 0.2, 200))
    none_margin = {"ratio": None, "db": None, "dbm_paper": None}
    # constant pointing error: the paper route has no sigma^2, the irradiance route is intact
    r = analyze_bag(_record_bag(tmp_path / "const_pe", np.full(50, 0.25), irr[:50])).as_dict()
    paper = r["outage"]["paper_route"]
    assert paper["sigma2"] == 0.0 and paper["margin_exact"] == none_margin == paper["margin_chernoff"]
    assert "variance is 0" in paper["unavailable"] and r["ber"]["paper_route"]["unavailable"] == paper["unavailable"]
    assert r["ber"]["paper_route"]["snr_db_at_ber"] == {"0.1": None, "0.001": None}
    ref = metrics.link_metrics_from_irradiance(irr[:50])
    assert r["outage"]["irradiance_route"]["margin_chernoff"]["db"] == pytest.approx(ref.margin_chernoff_db, rel=1e-12)
    assert "unavailable" not in r["outage"]["irradiance_route"]
    # a quarter of zero samples: no lognormal fit, BER floor 0.5 * 50/200; a target above it is still solved
    zeros = np.where(np.arange(200) % 4 == 0, 0.0, irr)
    r = analyze_bag(_record_bag(tmp_path / "zeros", y, zeros), ber_targets=(0.2, 0.01)).as_dict()
    ber = r["ber"]["irradiance_route"]
    assert ber["ber_floor"] == 0.125 and "zero samples" in ber["unavailable"]
    assert ber["snr_db_at_ber"]["0.2"] == pytest.approx(metrics.snr_for_ber(0.2, samples=zeros), rel=1e-12)
    assert ber["snr_db_at_ber"]["0.01"] is None and ber["snr_db_lognormal_fit_at_ber"] == {"0.2": None, "0.01": None}
    assert r["irradiance"]["zero_samples"] == 50 and r["irradiance"]["log_variance"] is None
    assert r["outage"]["irradiance_route"]["margin_exact"] == none_margin
    # constant irradiance: no fading, so the empirical SNR is the AWGN one
    r = analyze_bag(_record_bag(tmp_path / "const_irr", y, np.ones(200))).as_dict()
    assert "constant" in r["outage"]["irradiance_route"]["unavailable"]
    assert r["ber"]["irradiance_route"]["snr_db_at_ber"]["0.001"] == pytest.approx(
        r["ber"]["awgn_snr_db_at_ber"]["0.001"], rel=1e-9)
    # no irradiance topic
    r = analyze_bag(_record_bag(tmp_path / "no_irr", y)).as_dict()
    assert r["irradiance"] == {"topic": None, "unavailable": "the bag has no /fso/irradiance topic"}
    assert r["ber"]["irradiance_route"]["unavailable"] == "the bag has no /fso/irradiance topic"
    # a variance whose margins overflow: None, "partly unavailable" with the first failure
    r = analyze_bag(_record_bag(tmp_path / "huge", np.r_[1e150, -1e150, np.zeros(10)], irr[:12])).as_dict()
    paper = r["outage"]["paper_route"]
    assert paper["margin_exact"] == none_margin and paper["unavailable"] == "partly unavailable: math range error"
    assert paper["sigma2"] == pytest.approx(np.var(np.r_[1e150, -1e150, np.zeros(10)]), rel=1e-12)


def test_namespaced_topics_match_by_suffix(sim: dict[str, Any], tmp_path: Path) -> None:
    bag = write_trace_bag(tmp_path / "ns", sim["open"]["traces"], prefix="/rig1", steps=500)
    r = analyze_bag(bag).as_dict()
    assert r["topic_roles"]["pointing_error"] == "/rig1/fso/pointing_error"
    assert r["steps"] == 500
    y = sim["open"]["traces"]["pointing_error"][:500, 0]
    assert_allclose(r["pointing_error"]["var"], np.var(y), rtol=1e-12)


def test_progress_callback_reaches_total(sim: dict[str, Any]) -> None:
    calls: list[tuple[int, int]] = []
    analyze_bag(sim["open"]["bag"], progress=lambda done, total: calls.append((done, total)))
    assert calls and calls[-1] == (7 * STEPS, 7 * STEPS)


# --------------------------------------------------------------------------------------
# Command line
# --------------------------------------------------------------------------------------
def test_cli_one_bag_json(sim: dict[str, Any]) -> None:
    proc = run_cli(str(sim["open"]["bag"]), "--json")
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)
    assert {"steps", "topics", "pointing_error", "outage", "ber"} <= set(out)
    assert {"paper_route", "irradiance_route"} <= set(out["outage"]) and {"paper_route", "irradiance_route"} <= set(
        out["ber"])
    assert out["pointing_error"] == sim["open"]["result"]["pointing_error"]
    assert out["outage"] == sim["open"]["result"]["outage"]
    assert proc.stderr == ""  # no progress when stderr is not a terminal and --progress is not given


def test_cli_two_bags_json_and_plots(sim: dict[str, Any], tmp_path: Path) -> None:
    plots = tmp_path / "plots"
    proc = run_cli(str(sim["open"]["bag"]), str(sim["closed"]["bag"]), "--json", "--plots", str(plots))
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)
    assert {"open", "closed", "comparison"} <= set(out)
    assert out["comparison"] == compare(sim["open"]["analysis"], sim["closed"]["analysis"]).as_dict()
    files = sorted(plots.glob("*.png"))
    # beam, aperture, pointing error vs time; two histograms; outage; BER.
    assert len(files) == 7, [f.name for f in files]
    assert {f.name for f in files} == {
        "beam_position.png", "aperture_position.png", "pointing_error.png",
        "pointing_error_histogram_open_loop.png", "pointing_error_histogram_closed_loop.png",
        "outage_probability.png", "ber_snr.png",
    }
    for f in files:
        data = f.read_bytes()
        assert len(data) > 1024 and data[:8] == b"\x89PNG\r\n\x1a\n", f
    assert sorted(out["plots"]) == sorted(str(f) for f in files)


def test_cli_human_table_and_progress(sim: dict[str, Any]) -> None:
    proc = run_cli(str(sim["open"]["bag"]), str(sim["closed"]["bag"]), "--progress", "--p-outage", "1e-6")
    assert proc.returncode == 0, proc.stderr
    assert "pointing error var [mm^2]" in proc.stdout and "closed loop" in proc.stdout
    assert "margin exact" in proc.stdout and "SNR" in proc.stdout
    assert "100 %" in proc.stderr and "Traceback" not in proc.stderr


def _garbage_bag(root: Path) -> Path:
    bag = root / "garbage"
    bag.mkdir()
    (bag / "metadata.yaml").write_text("rosbag2_bagfile_information: [this, is: not {valid\n")
    return bag


def _no_pointing_error(root: Path) -> Path:
    with BagWriter(root / "no_pe") as writer:
        writer.add_topic("/fso/irradiance")
        writer.write("/fso/irradiance", 0.03, T0_NS, T0_NS)
    return root / "no_pe"


def _empty_pointing_error(root: Path) -> Path:
    with BagWriter(root / "empty_pe") as writer:
        writer.add_topic("/fso/pointing_error")
        writer.add_topic("/fso/irradiance")
        writer.write("/fso/irradiance", 0.03, T0_NS, T0_NS)
    return root / "empty_pe"


def _plain_dir(root: Path) -> Path:
    (root / "plain").mkdir()
    (root / "plain" / "notes.txt").write_text("not a bag")
    return root / "plain"


BAD_BAGS = {
    "missing": lambda root: root / "does_not_exist",
    "plain_dir": _plain_dir,
    "garbage_metadata": _garbage_bag,
    "no_pointing_error": _no_pointing_error,
    "empty_pointing_error": _empty_pointing_error,
}


@pytest.mark.parametrize("case", sorted(BAD_BAGS))
def test_bag_errors_exit_5_one_line(tmp_path: Path, case: str, capsys: pytest.CaptureFixture[str]) -> None:
    """In process: fso_ros.cli.main returns 5 with one line on stderr (no exception escapes)."""
    from fso_ros.cli import main

    bag = BAD_BAGS[case](tmp_path)
    assert main(["analyze", str(bag), "--json"]) == 5
    captured = capsys.readouterr()
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("fso: error: "), captured.err
    assert captured.out == ""


@pytest.mark.parametrize("case", ["missing", "garbage_metadata"])
def test_cli_bag_errors_subprocess(tmp_path: Path, case: str) -> None:
    """The same through a real process: exit code 5, one line, no traceback."""
    bag = BAD_BAGS[case](tmp_path)
    proc = run_cli(str(bag), "--json")
    assert proc.returncode == 5, (proc.stdout, proc.stderr)
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("fso: error: "), proc.stderr
    assert "Traceback" not in proc.stderr and proc.stdout == ""
