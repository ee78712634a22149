"""Issue 10's goals, measured: the closed loop over a late and lossy feedback link.

1. ``fso simulate`` (reference simulator) over the goal grid L = 0..5, p in {0, 0.2, 0.3, 0.5}: var(y) of the
   default ``delay_aware`` law (and, with --all-laws, of min_epsilon and the paper's fixed K) against the
   minimum-variance reference and the open loop (goal: <= 1.3 x reference, never above the open loop).
2. The designs for L = 0..5: delay_margin_steps of delay_aware (goal >= 1) and of min_epsilon, certified epsilons.
3. Real time at 1 kHz for --duration s (``fso launch --mode realtime``, default law, with the recorder), next to a
   lockstep run of the same length and seed: pointing-error std ratio (goal <= 2) with the freshness figures
   (late detector samples, held / predicted controller measurements) and the host's steal time.

    .venv/bin/python bench/bench_latency.py [--runs 20 --steps 20000] [--realtime-repeats 3] [--json]

Writes bench/latency_results.json and appends each real-time run to bench/latency_realtime_runs.jsonl.
"""

from __future__ import annotations

import argparse
import json
import math
import tempfile
import time
from pathlib import Path
from typing import Any

from _common import REPO, machine

from fso_ros.config import load_scenario
from fso_ros.degradation import GOAL_DROPS, GOAL_LATENCIES, LAWS, degradation

RESULTS = REPO / "bench" / "latency_results.json"
REALTIME_LOG = REPO / "bench" / "latency_realtime_runs.jsonl"
PARAMS = REPO / "config" / "paper.yaml"


def simulator_grid(runs: int, steps: int, laws: tuple[str, ...]) -> dict[str, Any]:
    scenario = load_scenario(PARAMS)
    start = time.perf_counter()
    points = degradation(scenario, GOAL_LATENCIES, GOAL_DROPS, laws=laws, runs=runs, steps=steps,
                         warmup_steps=min(1000, steps // 10), log=print)
    rows = [pt.as_dict() for pt in points]
    aware = [pt.ratio("delay_aware") for pt in points]
    return {"runs": runs, "steps": steps, "points": rows, "time_s": time.perf_counter() - start,
            "worst_delay_aware_ratio": max((r for r in aware if r is not None), default=None),
            "delay_aware_diverged": sum(r is None for r in aware),
            "delay_aware_above_open_loop": sum(1 for pt in points if (pt.var.get("delay_aware") or math.inf)
                                               > pt.open_loop_var),
            "goal_ratio": 1.3}


def designs() -> list[dict[str, Any]]:
    from fso_ros.design import design

    scenario = load_scenario(PARAMS)
    out = []
    for L in GOAL_LATENCIES:
        made = design(scenario.with_values(**{"feedback.latency_steps": L}))
        out.append({"latency_steps": L, "time_s": made.time_s,
                    "delay_aware": {"delay_margin_steps": made.delay_aware.delay_margin_steps,
                                    "epsilon": made.delay_aware.certificate.epsilon,
                                    "predicted_var": made.delay_aware.predicted_var},
                    "min_epsilon": {"delay_margin_steps": made.min_epsilon.delay_margin_steps,
                                    "epsilon": made.min_epsilon.certificate.epsilon,
                                    "predicted_var": made.min_epsilon.predicted_var},
                    "reference_var": made.reference_var})
        print(f"[design] L={L}: delay_aware margin {made.delay_aware.delay_margin_steps}, epsilon "
              f"{made.delay_aware.certificate.epsilon:.4g}; min_epsilon margin {made.min_epsilon.delay_margin_steps}, "
              f"epsilon {made.min_epsilon.certificate.epsilon:.4g} ({made.time_s:.1f} s)")
    return out


def realtime_vs_lockstep(duration: float, tmp: Path, index: int) -> dict[str, Any]:
    from bench_graph import _steal_jiffies, wait_for_quiet_host

    from fso_ros.launch import LaunchOptions, launch

    scenario = load_scenario(PARAMS)
    steps = int(round(duration / scenario.dt))
    lock = launch(LaunchOptions(params=PARAMS, mode="lockstep", steps=steps, run_dir=tmp / f"lock{index}",
                                quiet=True))
    wait_for_quiet_host()
    steal0 = _steal_jiffies()
    real = launch(LaunchOptions(params=PARAMS, mode="realtime", duration=duration, bag=tmp / f"bag{index}",
                                run_dir=tmp / f"real{index}", quiet=True))
    steal = _steal_jiffies() - steal0
    detector, controller = real["nodes"]["photodetector_feedback"], real["nodes"]["hinf_controller"]
    served = max(controller["periods_served"], 1)
    std_real, std_lock = math.sqrt(real["pointing_error"]["var"]), math.sqrt(lock["pointing_error"]["var"])
    row = {"date": time.strftime("%Y-%m-%d %H:%M:%S"), "duration_s": duration, "gain_source": scenario.gain_source,
           "std_realtime_mm": std_real, "std_lockstep_mm": std_lock, "std_ratio": std_real / std_lock,
           "worst_on_time_fraction": real["worst_on_time_fraction"],
           "detector_late_fraction": detector.get("late_inputs", 0) / max(detector["periods_served"], 1),
            "detector_unpaired_samples": detector.get("unpaired_samples"),
           "controller_held_fraction": controller["held_measurements"] / served,
           "controller_predicted_from_older": controller.get("predicted_from_older"),
           "controller_unpaired": controller.get("unpaired_measurements"),
           "steal_jiffies": steal, "goal_std_ratio": 2.0}
    print(f"[realtime] std {std_real:.4g} mm vs lockstep {std_lock:.4g} mm = {row['std_ratio']:.2f} x; "
          f"late detector samples {100 * row['detector_late_fraction']:.1f} %, held controller measurements "
          f"{100 * row['controller_held_fraction']:.1f} %, worst node on time "
          f"{100 * (row['worst_on_time_fraction'] or 0):.2f} %, steal {steal} jiffies")
    with REALTIME_LOG.open("a", encoding="utf-8") as log:
        log.write(json.dumps(row) + "\n")
    return row


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=20)
    parser.add_argument("--steps", type=int, default=20000)
    parser.add_argument("--all-laws", action="store_true", help="also simulate min_epsilon and the paper's K")
    parser.add_argument("--duration", type=float, default=10.0)
    parser.add_argument("--realtime-repeats", type=int, default=3)
    parser.add_argument("--skip-grid", action="store_true")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    result: dict[str, Any] = {"machine": machine(), "date": time.strftime("%Y-%m-%d %H:%M:%S")}
    result["designs"] = designs()
    if not args.skip_grid:
        result["simulator"] = simulator_grid(args.runs, args.steps, LAWS if args.all_laws else ("delay_aware",))
    with tempfile.TemporaryDirectory() as tmp:
        result["realtime"] = [realtime_vs_lockstep(args.duration, Path(tmp), i) for i in range(args.realtime_repeats)]
    RESULTS.write_text(json.dumps(result, indent=1), encoding="utf-8")
    if args.json:
        print(json.dumps(result, indent=1))
    print(f"wrote {RESULTS}")


if __name__ == "__main__":
    main()
