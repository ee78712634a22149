"""Node-graph benchmarks, in one run: lockstep steps/s of the full graph against the bare 4-process Float64
ring with the same executor (goal >= 0.6 x ring and >= 1,500 steps/s), the same with the recorder, and
real-time mode at 1 kHz (goal >= 99.5 % of periods on time, p99 lateness <= 0.5 ms).
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

from _common import REPO, emit, machine
from bench_ring import measure_ring

from fso_ros.config import load_scenario
from fso_ros.launch import LaunchOptions, launch

NODES = ("transmitter_channel", "receiving_aperture", "photodetector_feedback", "hinf_controller")


def lockstep(steps: int, bag: bool, tmp: Path) -> dict[str, object]:
    label = "bag" if bag else "nobag"
    summary = launch(LaunchOptions(params=REPO / "config" / "paper.yaml", mode="lockstep", steps=steps,
                                   bag=tmp / f"lockstep_{label}" if bag else None, run_dir=tmp / f"run_{label}"))
    out: dict[str, object] = {"steps": summary["steps"], "steps_per_s": summary["steps_per_s"]}
    if bag:
        lost = {k: n - (summary["recorded"] or {}).get(k, 0) for k, n in summary["published"].items()}
        out["recorder_messages_per_s"] = sum(summary["published"].values()) / summary["elapsed_s"]
        out["recorder_lost"] = lost
    return out


def realtime(duration: float, tmp: Path) -> dict[str, object]:
    summary = launch(LaunchOptions(params=REPO / "config" / "paper.yaml", mode="realtime", duration=duration,
                                   bag=tmp / "realtime_bag", run_dir=tmp / "run_realtime"))
    nodes = {}
    worst_on_time, worst_p99 = 1.0, 0.0
    for name in NODES:
        r = summary["nodes"][name]
        periods = r["periods_served"] + r["missed_periods"]
        on_time = r["on_time_fraction"]
        nodes[name] = {"periods": periods, "late": r["late_periods"], "missed": r["missed_periods"],
                       "on_time_fraction": on_time, "lateness_p99_ms": r["lateness_p99_ms"],
                       "lateness_max_ms": r["lateness_max_ms"]}
        worst_on_time = min(worst_on_time, on_time)
        worst_p99 = max(worst_p99, r["lateness_p99_ms"])
    lost = {k: n - (summary["recorded"] or {}).get(k, 0) for k, n in summary["published"].items()}
    return {"duration_s": duration, "rate_hz": 1.0 / load_scenario(REPO / "config" / "paper.yaml").dt,
            "worst_on_time_fraction": worst_on_time, "worst_lateness_p99_ms": worst_p99, "nodes": nodes,
            "recorder_lost": lost, "goal_on_time": 0.995, "goal_p99_ms": 0.5}


def run(steps: int = 10000, ring_s: float = 5.0, realtime_s: float = 10.0) -> dict[str, object]:
    executor = load_scenario(REPO / "config" / "paper.yaml").executor
    out: dict[str, object] = {"machine": machine(), "executor": executor}
    ring = measure_ring(n_processes=4, duration_s=ring_s, executor_kind=executor)
    out["ring_cycles_per_s"] = ring["cycles_per_s"]
    with tempfile.TemporaryDirectory() as tmp:
        graph = lockstep(steps, bag=False, tmp=Path(tmp))
        out["lockstep"] = graph
        out["lockstep_ratio_to_ring"] = graph["steps_per_s"] / ring["cycles_per_s"]  # type: ignore[operator]
        out["lockstep_with_recorder"] = lockstep(steps, bag=True, tmp=Path(tmp))
        out["realtime"] = realtime(realtime_s, Path(tmp))
    out["goals"] = {"ratio_to_ring": 0.6, "steps_per_s": 1500}
    return out


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--steps", type=int, default=10000)
    parser.add_argument("--ring-seconds", type=float, default=5.0)
    parser.add_argument("--realtime-seconds", type=float, default=10.0)
    parser.add_argument("--json", action="store_true")
    a = parser.parse_args()
    emit(run(a.steps, a.ring_seconds, a.realtime_seconds), a.json)
