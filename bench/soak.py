"""Soak: 1,000,000 lockstep steps with recording. Reports every node's resident memory at start and end
(goal: growth < 5 %), steps/s over time (no degradation) and the bag's message counts (nothing missing).
Not part of the test suite (it takes ~15-30 min); its figures go into BENCHMARKS.md.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import psutil
from _common import REPO, emit, machine

from fso_ros.bag import read_bag
from fso_ros.launch import LaunchOptions, launch


def run(steps: int, keep: Path | None) -> dict[str, object]:
    samples: list[tuple[float, int, dict[str, int]]] = []
    last = [0.0]

    def progress(count: int, elapsed: float, pids: dict[str, int]) -> None:
        if elapsed - last[0] < 5.0 and count < steps:
            return
        last[0] = elapsed
        rss = {}
        for name, pid in pids.items():
            try:
                rss[name] = psutil.Process(pid).memory_info().rss
            except psutil.Error:
                rss[name] = -1
        samples.append((elapsed, count, rss))

    tmp = Path(tempfile.mkdtemp(prefix="fso_soak_")) if keep is None else keep
    bag = tmp / "bag"
    t0 = time.perf_counter()
    summary = launch(LaunchOptions(params=REPO / "config" / "paper.yaml", mode="lockstep", steps=steps, bag=bag,
                                   run_dir=tmp / "run", progress=progress, stall_timeout_s=120.0))
    wall = time.perf_counter() - t0
    data = read_bag(bag)
    counts = {t: int(d.values.size) for t, d in data.topics.items()}
    # memory: first sample after warm-up (>= 20 s or the 2nd sample) vs the last
    first = next((s for s in samples if s[0] >= 20.0), samples[min(1, len(samples) - 1)])
    lastsample = samples[-1]
    growth = {name: (lastsample[2][name] - first[2][name]) / first[2][name] for name in first[2]
              if first[2][name] > 0 and lastsample[2].get(name, -1) > 0}
    rates = []
    for (ta, ca, _), (tb, cb, _) in zip(samples, samples[1:]):
        if tb > ta:
            rates.append((round(tb, 1), (cb - ca) / (tb - ta)))
    return {
        "machine": machine(), "steps": summary["steps"], "wall_s": wall, "steps_per_s": summary["steps_per_s"],
        "rss_start_mb": {k: v / 2**20 for k, v in first[2].items()}, "rss_end_mb": {k: v / 2**20 for k, v in
                                                                                    lastsample[2].items()},
        "rss_growth_fraction": growth, "goal_growth": 0.05,
        "steps_per_s_over_time": rates,
        "bag_counts": counts, "published": summary["published"],
        "missing": {k: n - counts.get("/fso/" + k.replace("feedback_", "feedback/"), 0)
                    for k, n in summary["published"].items()},
        "bag": str(bag),
    }


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--steps", type=int, default=1_000_000)
    parser.add_argument("--keep", help="directory for the run and the bag (default: a temporary one)")
    parser.add_argument("--json", action="store_true")
    a = parser.parse_args()
    emit(run(a.steps, Path(a.keep) if a.keep else None), a.json)
