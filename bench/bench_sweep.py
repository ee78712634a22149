"""``fso sweep`` scaling: 2 local Dask workers against 1 on one sweep, and the per-task overhead, in one run.

    .venv/bin/python bench/bench_sweep.py [--steps 10000] [--runs 200] [--repeats 1] [--json] [--save]

``--save`` writes bench/sweep_results.json, which bench/run.py puts into BENCHMARKS.md ("fso sweep").

The sweep is issue 14's: 8 points (channel.sigma2 x feedback.latency_steps, 4 x 2) x 200 runs x
1e4 steps, the paper's fixed K (no design: the law does not matter for the scaling), timed from
the first submit to the last result (what ``fso sweep --json`` reports as ``time_s``). Each point
is one task (200 runs fit in one chunk of CHUNK_RUNS), so 8 tasks share the workers. Both runs
must give the same rows; the script checks that too.

The timed window does not include the cluster's start (``cluster_start_s``: the LocalCluster, the
workers' simulator check and their warm-up, ``warm_up_s``, which loads the compiled kernel on every
worker; fso_ros.sweep_worker), which ``fso sweep`` does before the first task as well.

What the machine itself allows at that moment (it is shared): the same two tasks run in one process one
after the other, and in two forked processes at once, without Dask (``machine_parallel_speedup``);
Dask's speedup is to be read against it.

With ``--repeats N`` both clusters stay up and the sweeps alternate (1 worker, 2 workers, 1, 2, ...):
each speedup compares two sweeps run back to back, ``speedup`` is the median of the N pairs and
``repeats`` lists them all (the host's speed moves from one second to the next on this VM; a single
pair, or one cluster's sweep a few seconds after the other's, can read high or low).

Per-task overhead, on the 2-worker cluster: the round trip of one no-op task submitted and awaited
alone (median of 30), and the throughput of 400 no-op tasks submitted at once (wall time / tasks).
"""

from __future__ import annotations

import argparse
import datetime
import json
import statistics
import time
from typing import Any

from _common import REPO, emit, machine

from fso_ros.config import load_scenario
from fso_ros.sweep import connect, grid_points, run_sweep


def _noop(i: int) -> int:
    return i


def _timed_chunk(queue: Any, job: tuple[Any, ...]) -> None:
    """Run one task in a forked child and report when its computation started and ended."""
    from fso_ros.simulation import simulate_chunk

    start = time.perf_counter()  # CLOCK_MONOTONIC: comparable between processes
    simulate_chunk(*job)
    queue.put((start, time.perf_counter()))


def _machine_speedup(points: list[Any], runs: int, steps: int) -> float:
    """Two of the sweep's tasks in sequence (one process) against two forked processes at once.

    The parallel time runs from the first child's start of computation to the last one's end: a
    fork of this process (numba, Dask, a few hundred MB to copy on write) costs about as much as a
    task itself, and counting it made the machine read about 1.0 x while Dask's own pair read 1.7-2.0 x.
    """
    import multiprocessing

    from fso_ros.design import spec_from_gain
    from fso_ros.models.plant import augmented_plant
    from fso_ros.simulation import simulate_chunk, warm_compiled_fills

    jobs = []
    for point in points[:2]:
        sc = point.scenario
        jobs.append((sc, spec_from_gain(sc, augmented_plant(sc), sc.fixed_gain, predict=False), steps, 1, 0, runs, 0))
    # untimed: loads the compiled kernel into this process (the forked pair inherits it), so the
    # sequential time is the tasks' alone (it read up to 3.5 x "speedup" on 2 cores with the load inside)
    simulate_chunk(jobs[0][0], jobs[0][1], 1, 1, 0, 1, 0)
    warm_compiled_fills()
    s = time.perf_counter()
    for job in jobs:
        simulate_chunk(*job)
    sequential = time.perf_counter() - s
    context = multiprocessing.get_context("fork")
    queue = context.Queue()
    procs = [context.Process(target=_timed_chunk, args=(queue, job)) for job in jobs]
    for proc in procs:
        proc.start()
    for proc in procs:
        proc.join()
    failed = [proc.exitcode for proc in procs if proc.exitcode != 0]
    if failed:  # its span never arrives: say so rather than wait for it
        raise SystemExit(f"bench_sweep: a task of the machine's own pair failed (exit codes {failed})")
    spans = [queue.get(timeout=30) for _ in procs]
    return sequential / (max(end for _, end in spans) - min(start for start, _ in spans))


def _rows(outcome: Any) -> list[tuple[float, float, float]]:
    return [(r.result.pointing_error["mean"], r.result.pointing_error["var"], r.result.left_region_fraction)
            for r in outcome.rows]


def run(runs: int = 200, steps: int = 10_000, repeats: int = 1) -> dict[str, Any]:
    base = load_scenario(REPO / "config" / "paper.yaml")
    axes = [("channel.sigma2", [0.02, 0.03, 0.04, 0.05]), ("feedback.latency_steps", [0, 1])]
    points = grid_points(base, axes, ["fixed"])
    out: dict[str, Any] = {"machine": machine(), "points": len(points), "runs": runs, "steps": steps,
                           "goal_speedup": 1.6}
    rows: dict[int, list[Any]] = {}
    clusters: dict[int, tuple[Any, Any, int]] = {}
    try:
        for workers in (1, 2):
            t0 = time.perf_counter()
            client, cluster, n, warm_up = connect(None, workers)
            clusters[workers] = (client, cluster, n)
            out[f"workers_{workers}"] = {"cluster_start_s": time.perf_counter() - t0, "warm_up_s": warm_up}
        # both clusters stay up and the sweeps alternate 1, 2, 1, 2, ...: the host's speed moves from
        # one second to the next on this VM, so each speedup compares two sweeps run back to back
        times: dict[int, list[float]] = {1: [], 2: []}
        for _ in range(repeats):
            for workers in (1, 2):
                client, _cluster, n = clusters[workers]
                outcome = run_sweep(points, runs=runs, steps=steps, seed=1, client=client, workers=n,
                                    scheduler=client.scheduler.address, progress=False)
                found = _rows(outcome)
                if rows.setdefault(workers, found) != found:
                    raise SystemExit(f"bench_sweep: a repeated sweep on {workers} worker(s) gave other rows")
                times[workers].append(outcome.time_s)
                out[f"workers_{workers}"].update({"time_s": outcome.time_s, "tasks": outcome.tasks,
                                                  "msteps_per_s": outcome.sample_steps_per_s / 1e6})
        client = clusters[2][0]
        client.submit(_noop, -1, pure=False).result()  # warm: the function is shipped once
        lat = []
        for i in range(30):
            s = time.perf_counter()
            client.submit(_noop, i, pure=False).result()
            lat.append(time.perf_counter() - s)
        s = time.perf_counter()
        client.gather([client.submit(_noop, i, pure=False) for i in range(400)])
        out["workers_2"]["task_round_trip_ms_median"] = 1e3 * statistics.median(lat)
        out["workers_2"]["task_throughput_overhead_ms"] = 1e3 * (time.perf_counter() - s) / 400
    finally:
        for client, cluster, _n in clusters.values():
            client.close()
            cluster.close()
    speedups = [one / two for one, two in zip(times[1], times[2])]
    out["speedup"] = statistics.median(speedups)
    out["machine_parallel_speedup"] = _machine_speedup(points, runs, steps)
    out["identical_rows"] = rows[1] == rows[2]
    if repeats > 1:
        out["repeats"] = {"count": repeats, "speedup": speedups, "min": min(speedups),
                          "runs_meeting_goal": sum(s >= 1.6 for s in speedups),
                          "time_s_1": times[1], "time_s_2": times[2]}
    return out


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--runs", type=int, default=200)
    parser.add_argument("--steps", type=int, default=10_000)
    parser.add_argument("--repeats", type=int, default=1,
                        help="sweeps per worker count, alternating 1 and 2 workers; speedup = the median pair")
    parser.add_argument("--json", action="store_true")
    parser.add_argument("--save", action="store_true", help="write bench/sweep_results.json (for BENCHMARKS.md)")
    a = parser.parse_args()
    if a.repeats < 1 or a.runs < 1 or a.steps < 1:
        parser.error("--runs, --steps and --repeats must be >= 1")
    result = run(a.runs, a.steps, a.repeats)
    result["date"] = datetime.datetime.now().strftime("%Y-%m-%d %H:%M:%S")
    result["command"] = "bench/bench_sweep.py" + ("" if a.steps == 10_000 else f" --steps {a.steps}") + \
        ("" if a.runs == 200 else f" --runs {a.runs}") + ("" if a.repeats == 1 else f" --repeats {a.repeats}")
    if a.save:
        (REPO / "bench" / "sweep_results.json").write_text(json.dumps(result, indent=1) + "\n", encoding="utf-8")
    emit(result, a.json)
