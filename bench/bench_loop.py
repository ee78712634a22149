"""The loop's real-time quality and lockstep speed, in one run (issues 10 and 16).

1. The machine's floor: a bare 1 kHz sleep loop (same timer slack and slot accounting as the nodes).
2. Real time at 1 kHz for ``--duration`` s with the recorder, default law, normal scheduling, ``--repeats``
   times, each next to one lockstep run of the same length and seed: pointing-error std ratio (issue 10's
   goal: <= 2), worst node's on-time fraction against the floor (issue 16: >= floor - 0.5 points), worst
   p99 lateness (<= 0.5 ms), CPU of the graph's processes in cores (<= 0.6), and the freshness figures
   (detector periods whose sample came late, controller periods without a new measurement, waits that hit their deadline).
3. Lockstep steps/s of the graph for each ``run.lockstep_inputs`` (executor, wait, yield), without and with
   the recorder, against the bare 4-process Float64 ring with the EventsExecutor (issue 16's goal: >= 2x).

    .venv/bin/python bench/bench_loop.py [--duration 10] [--repeats 3] [--steps 10000] [--skip-lockstep]

Appends every run to bench/loop_runs.jsonl and prints a summary.
"""

from __future__ import annotations

import argparse
import json
import math
import tempfile
import time
from pathlib import Path
from typing import Any

from _common import REPO
from bench_graph import _steal_jiffies, sleep_loop_floor, wait_for_quiet_host
from bench_ring import measure_ring

from fso_ros.launch import LaunchOptions, launch

PARAMS = REPO / "config" / "paper.yaml"
LOG = REPO / "bench" / "loop_runs.jsonl"
NODES = ("transmitter_channel", "receiving_aperture", "photodetector_feedback", "hinf_controller")


def realtime_row(duration: float, tmp: Path, index: int, lockstep_std: float) -> dict[str, Any]:
    wait_for_quiet_host()
    steal0 = _steal_jiffies()
    real = launch(LaunchOptions(params=PARAMS, mode="realtime", duration=duration, bag=tmp / f"bag{index}",
                                run_dir=tmp / f"real{index}", quiet=True))
    nodes = real["nodes"]
    detector, controller = nodes["photodetector_feedback"], nodes["hinf_controller"]
    served = max(controller["periods_served"], 1)
    std = math.sqrt(real["pointing_error"]["var"])
    return {
        "std_realtime_mm": std, "std_lockstep_mm": lockstep_std, "std_ratio": std / lockstep_std,
        "worst_on_time_fraction": real["worst_on_time_fraction"],
        "worst_lateness_p99_ms": real["worst_lateness_p99_ms"],
        "on_time": {n: nodes[n]["on_time_fraction"] for n in NODES},
        "cpu_cores": real["cpu_cores"], "run_cpu_s": real["run_cpu_s"],
        "detector_late_fraction": detector.get("late_inputs", 0) / max(detector["periods_served"], 1),
            "detector_unpaired_samples": detector.get("unpaired_samples"),
        "detector_wait_timeouts": detector.get("input_timeouts"),
        "controller_held_fraction": controller["held_measurements"] / served,
        "controller_wait_timeouts": controller.get("input_timeouts"),
        "channel_steps_without_control": nodes["transmitter_channel"].get("steps_without_control"),
        "channel_late_controls": nodes["transmitter_channel"].get("late_controls"),
        "recorder_lost": sum((real.get("recorder_lost") or {}).values()),
        "steal_jiffies": _steal_jiffies() - steal0,
    }


def lockstep_rate(steps: int, inputs: str, bag: bool, tmp: Path) -> dict[str, Any]:
    wait_for_quiet_host()
    label = f"{inputs}_{'bag' if bag else 'nobag'}"
    summary = launch(LaunchOptions(params=PARAMS, mode="lockstep", steps=steps,
                                   bag=tmp / f"lock_{label}" if bag else None, run_dir=tmp / f"run_{label}",
                                   overrides={"run.lockstep_inputs": inputs}, quiet=True))
    return {"inputs": inputs, "bag": bag, "steps_per_s": summary["steps_per_s"], "cpu_cores": summary["cpu_cores"]}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=10.0)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--steps", type=int, default=10000, help="lockstep steps per rate measurement")
    parser.add_argument("--skip-lockstep", action="store_true")
    parser.add_argument("--skip-realtime", action="store_true")
    args = parser.parse_args()
    result: dict[str, Any] = {"date": time.strftime("%Y-%m-%d %H:%M:%S")}
    with tempfile.TemporaryDirectory() as tmp_name:
        tmp = Path(tmp_name)
        if not args.skip_realtime:
            result["floor"] = sleep_loop_floor(5.0)
            steps = int(round(args.duration * 1000))
            lock = launch(LaunchOptions(params=PARAMS, mode="lockstep", steps=steps, run_dir=tmp / "lock",
                                        quiet=True))
            lockstep_std = math.sqrt(lock["pointing_error"]["var"])
            result["realtime"] = []
            for i in range(args.repeats):
                row = realtime_row(args.duration, tmp, i, lockstep_std)
                result["realtime"].append(row)
                print(f"[realtime {i}] std {row['std_realtime_mm']:.4g} mm = {row['std_ratio']:.2f} x lockstep; "
                      f"worst on time {100 * row['worst_on_time_fraction']:.2f} % (floor "
                      f"{100 * result['floor']['on_time_fraction']:.2f} %), p99 {row['worst_lateness_p99_ms']:.3f} ms, "
                      f"CPU {row['cpu_cores']:.2f} cores; late detector {100 * row['detector_late_fraction']:.1f} %, "
                      f"held controller {100 * row['controller_held_fraction']:.1f} %, steal {row['steal_jiffies']}",
                      flush=True)
        if not args.skip_lockstep:
            ring = measure_ring(4, 5.0, "events")
            result["ring_events_cycles_per_s"] = ring["cycles_per_s"]
            result["lockstep"] = []
            for inputs in ("executor", "wait", "yield"):
                for bag in (False, True):
                    row = lockstep_rate(args.steps, inputs, bag, tmp)
                    row["ratio_to_ring"] = row["steps_per_s"] / ring["cycles_per_s"]
                    result["lockstep"].append(row)
                    print(f"[lockstep {inputs}{' +bag' if bag else ''}] {row['steps_per_s']:.0f} steps/s = "
                          f"{row['ratio_to_ring']:.2f} x the executor ring ({ring['cycles_per_s']:.0f} cycles/s), "
                          f"CPU {row['cpu_cores']:.2f} cores", flush=True)
    with LOG.open("a", encoding="utf-8") as log:
        log.write(json.dumps(result) + "\n")
    print(f"appended to {LOG}")


if __name__ == "__main__":
    main()
