"""Node-graph benchmarks, in one run: lockstep steps/s of the full graph against the bare 4-process Float64
ring with the same executor (goal >= 0.6 x ring and >= 1,500 steps/s), the same with the recorder, and
real-time mode at 1 kHz with the recorder (goal >= 99.5 % of periods on time, p99 lateness <= 0.5 ms):
normal scheduling, then SCHED_FIFO loops if permitted, each next to the machine's floor (a bare sleep
loop) and the hypervisor's steal time during the run.
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

from _common import REPO, emit, machine
from bench_ring import measure_ring

from fso_ros.config import load_scenario
from fso_ros.errors import FsoError
from fso_ros.launch import LaunchOptions, launch

#: SCHED_FIFO priority of the second real-time run (low: above normal tasks, below kernel threads).
FIFO_PRIORITY = 10
PAPER_SCENARIO = load_scenario(REPO / "config" / "paper.yaml")
NODES = ("transmitter_channel", "receiving_aperture", "photodetector_feedback", "hinf_controller")


def lockstep(steps: int, bag: bool, tmp: Path, repeats: int = 1) -> dict[str, object]:
    """Lockstep steps/s of the full graph; with ``repeats`` > 1 the median run is reported (each run's
    rate and the hypervisor's steal time during it are kept: single runs vary 2x with the host's load)."""
    label = "bag" if bag else "nobag"
    runs = []
    for i in range(repeats):
        wait_for_quiet_host()
        steal0 = _steal_jiffies()
        summary = launch(LaunchOptions(params=REPO / "config" / "paper.yaml", mode="lockstep", steps=steps,
                                       bag=tmp / f"lockstep_{label}_{i}" if bag else None,
                                       run_dir=tmp / f"run_{label}_{i}", quiet=True))
        runs.append((summary["steps_per_s"], _steal_jiffies() - steal0, summary))
    runs.sort(key=lambda run: run[0])
    rate, steal, summary = runs[len(runs) // 2]
    out: dict[str, object] = {"steps": summary["steps"], "steps_per_s": rate, "steal_jiffies": steal,
                              "all_steps_per_s": [r[0] for r in runs], "all_steal_jiffies": [r[1] for r in runs]}
    if bag:
        lost = {k: n - (summary["recorded"] or {}).get(k, 0) for k, n in summary["published"].items()}
        out["recorder_messages_per_s"] = sum(summary["published"].values()) / summary["elapsed_s"]
        out["recorder_lost"] = lost
    return out


def _steal_jiffies() -> int:
    """CPU time the hypervisor gave to others while this VM's vCPUs wanted to run (/proc/stat 'steal')."""
    try:
        fields = Path("/proc/stat").read_text().splitlines()[0].split()
        return int(fields[8])
    except (OSError, IndexError, ValueError):
        return -1


def wait_for_quiet_host(max_s: float = 30.0, window_s: float = 1.0) -> float:
    """Idle until a ``window_s`` window passes with at most 1 jiffy of steal (or ``max_s``); return the
    seconds waited. Seen here: right after the machine was saturated for a while (the ring, the
    simulator) the hypervisor takes back time for seconds (600+ jiffies during the next 5 s run), so a
    measurement started then measures the host's throttling rather than the code."""
    import time

    t0 = time.monotonic()
    while time.monotonic() - t0 < max_s:
        before = _steal_jiffies()
        time.sleep(window_s)
        if _steal_jiffies() - before <= 1:
            break
    return time.monotonic() - t0


def sleep_loop_floor(duration: float, dt: float = 1e-3) -> dict[str, object]:
    """The machine's floor: a bare Python loop sleeping to 1 kHz slots (no ROS, no other work),
    with the same timer slack and the same slot accounting (RunClock) as the nodes' loops."""
    import time

    from fso_ros.ros.clock import RunClock
    from fso_ros.ros.realtime import precise_sleep_until, set_timer_slack

    set_timer_slack(1)
    wait_for_quiet_host()
    slots = round(duration / dt)
    clock = RunClock(dt, slots, time.monotonic() + 0.01)
    steal0 = _steal_jiffies()
    while clock.served + clock.missed < slots:
        clock.tick(precise_sleep_until(clock.next_deadline()))
    r = clock.report()
    return {"on_time_fraction": r["on_time_fraction"], "lateness_p99_ms": r["lateness_p99_ms"],
            "missed": r["missed_periods"], "late": r["late_periods"], "steal_jiffies": _steal_jiffies() - steal0}


def realtime(duration: float, tmp: Path, priority: int = 0) -> dict[str, object]:
    label = f"prio{priority}"
    wait_for_quiet_host()
    steal0 = _steal_jiffies()
    summary = launch(LaunchOptions(params=REPO / "config" / "paper.yaml", mode="realtime", duration=duration,
                                   bag=tmp / f"realtime_bag_{label}", run_dir=tmp / f"run_realtime_{label}",
                                   overrides={"run.realtime_priority": priority}, quiet=True))
    steal = _steal_jiffies() - steal0
    nodes = {}
    for name in NODES:
        r = summary["nodes"][name]
        nodes[name] = {"periods": r["periods_served"] + r["missed_periods"], "late": r["late_periods"],
                       "missed": r["missed_periods"], "on_time_fraction": r["on_time_fraction"],
                       "lateness_p99_ms": r["lateness_p99_ms"], "lateness_max_ms": r["lateness_max_ms"],
                       "missed_gaps": r["missed_gaps"]}
    lost = {k: n - (summary["recorded"] or {}).get(k, 0) for k, n in summary["published"].items()}
    detector, controller = summary["nodes"]["photodetector_feedback"], summary["nodes"]["hinf_controller"]
    return {"duration_s": duration, "rate_hz": 1.0 / PAPER_SCENARIO.dt,
            "realtime_priority": priority,
            "middleware_niceness": PAPER_SCENARIO.middleware_niceness,
            "worst_on_time_fraction": summary["worst_on_time_fraction"],
            "worst_lateness_p99_ms": summary["worst_lateness_p99_ms"], "nodes": nodes,
            # freshness: periods in which the detector's or the controller's input had not arrived yet
            "detector_late_fraction": detector.get("late_inputs", 0) / max(detector["periods_served"], 1),
            "detector_unpaired_samples": detector.get("unpaired_samples"),
            "controller_held_fraction": controller["held_measurements"] / max(controller["periods_served"], 1),
            "pointing_error_var": summary["pointing_error"]["var"],
            "steal_jiffies": steal, "recorder_lost": lost, "goal_on_time": 0.995, "goal_p99_ms": 0.5}


REALTIME_LOG = REPO / "bench" / "realtime_runs.jsonl"


def _log_realtime(result: dict[str, object], floor: dict[str, object]) -> None:
    """Append one real-time run to bench/realtime_runs.jsonl (BENCHMARKS.md lists them all)."""
    import json
    import time

    keys = ("realtime_priority", "middleware_niceness", "duration_s", "worst_on_time_fraction", "worst_lateness_p99_ms",
            "detector_late_fraction", "controller_held_fraction", "steal_jiffies", "pointing_error_var")
    row = {"date": time.strftime("%Y-%m-%d %H:%M:%S"), **{k: result[k] for k in keys},
           "floor_on_time_fraction": floor["on_time_fraction"], "floor_steal_jiffies": floor["steal_jiffies"]}
    with REALTIME_LOG.open("a", encoding="utf-8") as handle:
        handle.write(json.dumps(row) + "\n")


def run(steps: int = 10000, ring_s: float = 5.0, realtime_s: float = 10.0) -> dict[str, object]:
    executor = PAPER_SCENARIO.executor
    out: dict[str, object] = {"machine": machine(), "executor": executor}
    # median of 3, as for the graph: one run of either can fall into a burst of the host's load
    rings = []
    waited = []
    for _ in range(3):
        waited.append(wait_for_quiet_host())
        steal0 = _steal_jiffies()
        rate = measure_ring(n_processes=4, duration_s=ring_s, executor_kind=executor)["cycles_per_s"]
        rings.append((rate, _steal_jiffies() - steal0))
    rings.sort()
    ring = {"cycles_per_s": rings[1][0]}
    out["ring_cycles_per_s"] = ring["cycles_per_s"]
    out["ring_all_cycles_per_s"] = [r[0] for r in rings]
    out["ring_all_steal_jiffies"] = [r[1] for r in rings]
    out["quiet_wait_before_ring_s"] = waited
    with tempfile.TemporaryDirectory() as tmp:
        graph = lockstep(steps, bag=False, tmp=Path(tmp), repeats=3)
        out["lockstep"] = graph
        out["lockstep_ratio_to_ring"] = graph["steps_per_s"] / ring["cycles_per_s"]  # type: ignore[operator]
        out["lockstep_with_recorder"] = lockstep(steps, bag=True, tmp=Path(tmp))
        # Real time on a shared VM depends on the host: the bare sleep loop right before measures the
        # floor (no ROS), and the run is repeated with SCHED_FIFO loops when this user may use them.
        out["realtime_floor"] = floor = sleep_loop_floor(realtime_s)
        out["realtime"] = realtime(realtime_s, Path(tmp))
        _log_realtime(out["realtime"], floor)
        try:
            from fso_ros.ros.realtime import check_fifo_priority

            check_fifo_priority(FIFO_PRIORITY)
        except FsoError as exc:
            out["realtime_fifo"] = {"skipped": str(exc)}
        else:
            out["realtime_fifo"] = realtime(realtime_s, Path(tmp), priority=FIFO_PRIORITY)
            _log_realtime(out["realtime_fifo"], floor)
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
