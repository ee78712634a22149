"""Tests of the `fso design` / `fso simulate` command-line contract (run as `python -m fso_ros.cli`).

References: the JSON contract of the brief (keys and nesting); the matrices of
``augmented_plant`` for the same parameter file (the CLI must print exactly them); the H = 0
lower bound epsilon >= ||C R|| (test_synthesis.py derivation); numpy statistics of the CSV the
same command wrote; the stationary theory of the paper drift, ln(x/I0) ~ N(sigma^2, sigma^2).
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from numpy.testing import assert_allclose

from fso_ros.config import load_scenario
from fso_ros.models.plant import augmented_plant

REPO = Path(__file__).resolve().parents[1]
PAPER = REPO / "config" / "paper.yaml"

DESIGN_KEYS = {"epsilon", "K", "delta", "status", "solver", "A", "B", "E", "R", "C", "H", "region",
               "verification", "time_s"}
#: Keys the CLI prints besides the brief's contract (reported; a new key must be added here on purpose).
DESIGN_EXTRA = {"operating_point", "latency_steps", "state_order", "delay_margin_steps", "predicted_var",
                "reference_var", "delay_aware", "gain_source", "source"}
DELAY_AWARE_KEYS = {"K", "epsilon", "delta", "status", "solver", "verification", "delay_margin_steps", "predicted_var",
                    "K_x", "lq_rho", "extra_latency_var", "delay_margin_target", "extra_latency_variance_factor",
                    "source"}
VERIFICATION_KEYS = {"lmi_max_eigenvalue", "scaled_hinf_norm", "closed_loop_spectral_radius"}
VERIFICATION_EXTRA = {"closed_loop_hinf_norm"}
SIMULATE_KEYS = {"loop", "steps", "runs", "seed", "dt", "pointing_error", "channel_log_state", "theory",
                 "left_region_fraction", "time_s", "sample_steps_per_s"}
SIMULATE_EXTRA = {"warmup_steps", "dropped_feedback", "held_measurements", "K"}
CSV_COLUMNS = ["k", "beam_position", "aperture_position", "pointing_error", "irradiance", "control"]


def fso(*args: str, timeout: float = 180.0) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "fso_ros.cli", *args], capture_output=True, text=True,
                          timeout=timeout, cwd=REPO)


def _json(proc: subprocess.CompletedProcess[str]) -> dict:
    assert proc.returncode == 0, proc.stderr
    return json.loads(proc.stdout)


@pytest.fixture(scope="module")
def design() -> dict:
    return _json(fso("design", "--params", str(PAPER), "--json"))


def test_design_json_contract(design: dict) -> None:
    assert set(design) == DESIGN_KEYS | DESIGN_EXTRA
    assert set(design["verification"]) == VERIFICATION_KEYS | VERIFICATION_EXTRA
    assert design["status"] == "optimal" and design["solver"] == "CLARABEL"
    assert isinstance(design["K"], list) and len(design["K"]) == 2
    assert all(isinstance(v, float) for v in design["K"])
    plant = augmented_plant(load_scenario(PAPER))
    for name in ("A", "B", "E", "R", "C", "H"):
        assert isinstance(design[name], list) and all(isinstance(row, list) for row in design[name])
        assert_allclose(np.array(design[name]), getattr(plant, name), rtol=1e-15, atol=0, err_msg=name)
    assert design["region"] == {"x_p_deviation_max": 2.0, "x_l_max": 1.0}
    v = design["verification"]
    assert v["lmi_max_eigenvalue"] < 0.0
    assert v["scaled_hinf_norm"] <= 1.0 + 1e-6
    assert v["closed_loop_spectral_radius"] < 1.0
    # H != 0 costs attenuation: epsilon >= the H = 0 optimum ||C R|| (the first Markov parameter).
    assert design["epsilon"] >= float(np.linalg.norm(plant.C @ plant.R)) * (1 - 1e-7)
    assert design["delta"] > 0.0 and design["time_s"] > 0.0


def test_design_cross_check() -> None:
    out = _json(fso("design", "--params", str(PAPER), "--json", "--cross-check"))
    line = out["line_search"]
    assert_allclose(line["epsilon"], out["epsilon"], rtol=1e-5)
    assert_allclose(line["epsilon_relative_difference"], abs(line["epsilon"] - out["epsilon"]) / out["epsilon"],
                    rtol=1e-12)
    assert_allclose(line["K"], out["K"], atol=1e-3)


@pytest.mark.usefixtures("shared_design_cache")  # the simulation's contract, not its design's
def test_simulate_json_and_csv(tmp_path: Path) -> None:
    csv = tmp_path / "run.csv"
    out = _json(fso("simulate", "--params", str(PAPER), "--steps", "1500", "--seed", "3", "--json",
                    "--csv", str(csv)))
    assert set(out) == SIMULATE_KEYS | SIMULATE_EXTRA
    assert set(out["pointing_error"]) == {"mean", "var", "std", "min", "max"}
    assert set(out["channel_log_state"]) == {"mean", "var"}
    assert {"mean", "var"} <= set(out["theory"])
    assert (out["loop"], out["steps"], out["runs"], out["seed"], out["dt"]) == ("closed", 1500, 1, 3, 0.001)
    # Theory of the paper drift: ln(x/I0) ~ N(+sigma^2, sigma^2) (docs/model.md Sec. 1), sigma^2 = 0.038.
    assert_allclose([out["theory"]["mean"], out["theory"]["var"]], [0.038, 0.038], rtol=1e-15)
    assert 0.0 <= out["left_region_fraction"] <= 1.0
    assert_allclose(out["sample_steps_per_s"], out["steps"] * out["runs"] / out["time_s"], rtol=1e-9)
    header = csv.read_text().splitlines()[0]
    assert header.split(",") == CSV_COLUMNS
    data = np.genfromtxt(csv, delimiter=",", names=True)
    assert data.shape == (1500,)
    y = data["pointing_error"]
    pe = out["pointing_error"]
    assert_allclose([pe["mean"], pe["var"], pe["std"]], [y.mean(), y.var(), y.std()], rtol=1e-12)
    assert pe["min"] == y.min() and pe["max"] == y.max()
    log_state = np.log(data["beam_position"] / 4.0)           # c_p = 1, I0 = 4 mm
    assert_allclose([out["channel_log_state"]["mean"], out["channel_log_state"]["var"]],
                    [log_state.mean(), log_state.var()], rtol=1e-12)
    assert_allclose(data["k"], np.arange(1500), rtol=0, atol=0)


def test_simulate_csv_with_two_runs_is_refused(tmp_path: Path) -> None:
    proc = fso("simulate", "--params", str(PAPER), "--steps", "10", "--runs", "2", "--csv", str(tmp_path / "x.csv"))
    assert proc.returncode == 2
    assert "Traceback" not in proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("fso: error: ") and "--runs 2" in lines[0]
    assert not (tmp_path / "x.csv").exists()


def test_simulate_open_loop() -> None:
    out = _json(fso("simulate", "--params", str(PAPER), "--steps", "300", "--runs", "2", "--open-loop", "--json"))
    assert out["loop"] == "open" and out["K"] is None and out["runs"] == 2
    assert math.isfinite(out["pointing_error"]["var"])


def test_design_json_for_a_latency(design: dict) -> None:
    """Issue 10's contract: top level = min-epsilon on the augmented plant, nested delay_aware; L = 0 is the
    earlier design (the module fixture), L = 2 has 4-entry gains in state_order."""
    assert design["latency_steps"] == 0 and design["state_order"] == ["x_p_dev[k]", "x_l[k]"]
    assert set(design["delay_aware"]) == DELAY_AWARE_KEYS
    two = _json(fso("design", "--params", str(PAPER), "--set", "feedback.latency_steps=2", "--json"))
    assert two["state_order"] == ["x_p_dev[k-2]", "x_l[k-2]", "u_dev[k-2]", "u_dev[k-1]"]
    assert len(two["K"]) == 4 and len(two["delay_aware"]["K"]) == 4
    da = two["delay_aware"]
    assert da["delay_margin_steps"] >= 1 and two["delay_margin_steps"] == 0  # min-epsilon: no margin
    assert da["epsilon"] >= two["epsilon"]  # the LMI's optimum is the smallest certifiable epsilon
    assert da["verification"]["scaled_hinf_norm"] <= 1 + 1e-6 and da["verification"]["lmi_max_eigenvalue"] < 0
    assert da["predicted_var"] <= 1.1 * two["reference_var"] < two["predicted_var"]
    assert_allclose(two["reference_var"], 0.0389, atol=6e-5)  # issue 10's table


def test_design_latency_beyond_the_range_is_exit_2() -> None:
    proc = fso("design", "--params", str(PAPER), "--set", "feedback.latency_steps=21")
    assert proc.returncode == 2
    assert "feedback.latency_steps" in proc.stderr and "[0, 20]" in proc.stderr
    assert proc.stderr.count("\n") == 1 and "Traceback" not in proc.stderr


def test_design_without_a_certifiable_gain_is_exit_3_and_no_gain() -> None:
    proc = fso("design", "--params", str(PAPER), "--set", "feedback.latency_steps=2", "--set",
               "synthesis.delay_margin_target=5", "--set", "synthesis.extra_latency_variance_factor=1.0001", "--json")
    assert proc.returncode == 3
    assert proc.stdout == ""  # no K is printed
    assert "delay margin" in proc.stderr.lower() or "delay_margin_target" in proc.stderr
    assert "hint" in proc.stderr and "Traceback" not in proc.stderr
