"""The graph as a ROS 2 user starts it: the four loop nodes one by one in real time, no launcher.

Goal (issue 11): a best-effort subscriber on /fso/pointing_error receives >= 8,000 samples per 10 s
and their std is <= 2.5 x lockstep's (lockstep = the reference simulator, which the lockstep graph
equals step for step). The nodes are started in a shuffled order with random delays, with
``-p run.mode:=realtime`` and nothing else: the channel announces the epoch, the others join it.

Reports numbers; it asserts nothing (real-time figures on a shared 2-core VM follow the host's load:
the load average and the steal time during the run are reported with them).

    python bench/bench_node_by_node.py [--seconds 10] [--seed 3] [--installed DIR] [--json]

Every run is appended to bench/node_by_node_runs.jsonl (with its date and the host's load).
"""

from __future__ import annotations

import argparse
import json
import os
import random
import sys
import tempfile
import time
from pathlib import Path

from _common import REPO, emit, machine

sys.path.insert(0, str(REPO / "test"))

from node_by_node import LOOP_NODES, Listener, NodeByNodeGraph  # noqa: E402

from fso_ros.config import load_scenario  # noqa: E402
from fso_ros.simulation import simulate  # noqa: E402

PAPER = REPO / "config" / "paper.yaml"
RUNS = REPO / "bench" / "node_by_node_runs.jsonl"


def _steal_jiffies() -> int:
    fields = Path("/proc/stat").read_text().splitlines()[0].split()
    return int(fields[8]) if len(fields) > 8 else 0


def lockstep_std(steps: int, seed: int) -> float:
    """Pointing-error std of the lockstep loop (reference simulator, same scenario and seed)."""
    scenario = load_scenario(PAPER, overrides={"run.seed": seed})
    traces = simulate(scenario, steps=steps, seed=seed, record=True).traces
    return float(traces["pointing_error"][:, 0].std())


def run(seconds: float = 10.0, seed: int = 3, installed: Path | None = None) -> dict[str, object]:
    rng = random.Random(seed)
    order = list(LOOP_NODES)
    rng.shuffle(order)
    delays = [round(rng.uniform(0.2, 1.5), 3) for _ in order]
    with tempfile.TemporaryDirectory(prefix="fso_nbn_") as tmp:
        lib = params = None
        env = None
        if installed is not None:
            lib = installed / "fso_ros" / "lib" / "fso_ros"
            params = installed / "fso_ros" / "share" / "fso_ros" / "config" / "paper.yaml"
            site = next((installed / "fso_ros" / "lib").glob("python3*/site-packages"))
            env = dict(os.environ, PYTHONPATH=str(site), AMENT_PREFIX_PATH=str(installed / "fso_ros"))
        graph = NodeByNodeGraph(Path(tmp), params or PAPER, lib_dir=lib, env=env)
        listener = None
        try:
            listener = Listener(graph.domain_id)
            for node, delay in zip(order, delays):
                graph.start(node, "run.mode:=realtime")
                listener.spin_for(delay, graph)
            graph.wait_started(LOOP_NODES, timeout_s=120)
            listener.spin_for(1.0, graph)
            load0, steal0, t0 = os.getloadavg()[0], _steal_jiffies(), time.monotonic()
            measured = listener.measure(seconds, graph)
            steal = (_steal_jiffies() - steal0) / (time.monotonic() - t0)
        finally:
            if listener is not None:
                listener.close()
            codes = graph.close()
        reports = {n: graph.report(n) or {} for n in LOOP_NODES}
    reference = lockstep_std(10000, 1)
    per_10s = measured["samples"] * 10.0 / measured["seconds"]
    return {
        "date": time.strftime("%Y-%m-%d %H:%M:%S"), "machine": machine(), "order": order, "delays_s": delays,
        "exit_codes": codes,
        "samples_per_10s": round(per_10s), "goal_samples_per_10s": 8000,
        "std_mm": measured["std"], "lockstep_std_mm": reference,
        "std_ratio": measured["std"] / reference, "goal_std_ratio": 2.5,
        "max_abs_mm": measured["max_abs"], "load_average_1min_at_start": load0,
        "steal_jiffies_per_s": round(steal, 1),
        "same_epoch": len({r.get("epoch") for r in reports.values()}) == 1,
        "nodes": {n: {k: r.get(k) for k in ("first_slot", "periods_served", "missed_periods", "late_periods",
                                             "on_time_fraction", "lateness_p99_ms", "late_inputs", "unpaired_samples",
                                             "held_measurements")} for n, r in reports.items()},
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seconds", type=float, default=10.0)
    parser.add_argument("--seed", type=int, default=3, help="start order and delays")
    parser.add_argument("--installed", type=Path, help="a colcon install/ directory (default: this checkout)")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    result = run(args.seconds, args.seed, args.installed)
    with RUNS.open("a", encoding="utf-8") as runs:
        runs.write(json.dumps({k: v for k, v in result.items() if k != "machine"}) + "\n")
    emit(result, args.json)


if __name__ == "__main__":
    main()
