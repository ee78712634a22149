"""A shortened `fso reproduce`: the report's structure, and every number equals the analysis of its bags."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
from fso_testutil import PAPER, REPO

from fso_ros.analysis import analyze_bag, compare
from fso_ros.cliutil import jsonable as _jsonable

# The graphs launched here need the controller's certified gain, not a test of its design: the session's
# design cache (conftest.py).
pytestmark = pytest.mark.usefixtures("shared_design_cache")

VERDICTS = {"reproduced", "not reproduced", "not comparable"}


def test_reproduce_report_matches_its_bags(no_leftovers: Path) -> None:
    out = no_leftovers / "repro"
    proc = subprocess.run([sys.executable, "-m", "fso_ros.cli", "reproduce", "--params", str(PAPER), "--out",
                           str(out), "--steps", "400", "--degradation-runs", "2", "--degradation-steps", "300",
                           "--degradation-latencies", "0,2", "--degradation-drops", "0,0.5"],
                          cwd=REPO, capture_output=True, text=True, timeout=400)
    assert proc.returncode == 0, proc.stderr
    doc = json.loads((out / "reproduction.json").read_text())
    markdown = (out / "REPRODUCTION.md").read_text()
    assert doc["rows"], "no claims"
    # the degradation table: every law at every (L, p), the reference of issue 10's formula
    points = doc["degradation"]["points"]
    assert [(pt["latency_steps"], pt["drop_probability"]) for pt in points] == [(0, 0.0), (0, 0.5), (2, 0.0), (2, 0.5)]
    assert abs(points[2]["reference_var"] - 0.0389) < 6e-5  # issue 10's table, L = 2, p = 0
    for pt in points:
        assert set(pt["var"]) == {"fixed", "min_epsilon", "delay_aware"}
        assert pt["var"]["delay_aware"] is not None and pt["var"]["delay_aware"] < pt["open_loop_var"]
    assert "## Feedback latency and loss" in markdown and "degradation.png" in " ".join(doc["figures"])
    assert doc["runs"]["closed_delay_aware"]["K"] == doc["delay_aware"]["K"]
    for row in doc["rows"]:
        assert set(row) == {"claim", "paper", "ours", "source", "verdict", "reason"}
        assert row["verdict"] in VERDICTS
        assert row["claim"] in markdown and row["reason"] in markdown
    # every analysis in the report is exactly what analysing the recorded bag gives now
    fresh = {}
    for label, run in doc["runs"].items():
        fresh[label] = analyze_bag(run["bag"])
        assert json.loads(json.dumps(_jsonable(fresh[label]))) == run["analysis"], label
        assert fresh[label].steps == 400
    assert json.loads(json.dumps(_jsonable(compare(fresh["open"], fresh["closed"])))) == doc["comparison"]
    rows = {row["claim"]: row for row in doc["rows"]}
    assert rows["open-loop pointing-error variance 0.0380"]["ours"] == round(fresh["open"].pointing_error.var, 6)
    assert rows["closed-loop pointing-error variance 0.0231"]["ours"] == round(
        fresh["closed"].pointing_error.var, 6)
    assert rows["variance reduction 39 %"]["ours"] == round(
        compare(fresh["open"], fresh["closed"]).as_dict()["pointing_error"]["variance_reduction_pct"], 2)
    assert rows["gain K"]["ours"] == [round(v, 6) for v in doc["design"]["K"]]
    assert len(doc["figures"]) >= 7 and all(Path(f).stat().st_size > 1000 for f in doc["figures"])
