"""Run every benchmark of the issues in one go, print a table and write bench/results.json.

    .venv/bin/python bench/run.py          (or: fso bench)

Each figure that has a peer is a ratio measured in the same run: Clarabel vs SCS/CVXOPT, vectorised simulator
vs plain loop, graph vs bare ring, our bag reading vs rosbags. Takes about 2-3 minutes on 2 cores.
The soak (bench/soak.py) is separate: it takes much longer.
"""

from __future__ import annotations

import argparse
import json
import time
import traceback
from pathlib import Path
from typing import Any, Callable

from _common import REPO, machine

RESULTS = REPO / "bench" / "results.json"


def _suite() -> list[tuple[str, Callable[[], dict[str, Any]]]]:
    import bench_design
    import bench_graph
    import bench_simulator

    suite: list[tuple[str, Callable[[], dict[str, Any]]]] = [
        ("design", bench_design.run),
        ("simulator", bench_simulator.run),
        ("graph", bench_graph.run),
    ]
    import tempfile

    def in_tmp(func: Callable[[Path], dict[str, Any]]) -> Callable[[], dict[str, Any]]:
        def run() -> dict[str, Any]:
            with tempfile.TemporaryDirectory() as tmp:
                return func(Path(tmp))
        return run

    import bench_analysis
    import bench_bag

    suite.append(("bag", in_tmp(lambda d: bench_bag.run(1_000_000, 8, 1024 * 1024, d))))
    suite.append(("analysis", in_tmp(lambda d: bench_analysis.run(125_000, 2, d))))
    return suite


def _rows(results: dict[str, Any]) -> list[tuple[str, str, str]]:
    rows: list[tuple[str, str, str]] = []

    def get(*keys: str) -> Any:
        value: Any = results
        for key in keys:
            if not isinstance(value, dict) or key not in value:
                return None
            value = value[key]
        return value

    def fmt(value: Any, spec: str = ".3g") -> str:
        return "n/a" if value is None else format(value, spec)

    rows.append(("fso design warm (Clarabel)", f"{fmt(get('design', 'CLARABEL', 'median_ms'))} ms", "<= 10 ms"))
    rows.append(("  verify() warm", f"{fmt(get('design', 'warm', 'verify_ms'))} ms", ""))
    rows.append(("  design() both gains warm: cache off / cached",
                 f"{fmt(get('design', 'warm', 'design_both_cache_off_ms'))} / "
                 f"{fmt(get('design', 'warm', 'design_both_cache_cached_ms'))} ms", ""))
    rows.append(("fresh process to a verified K, cached + re-verified",
                 f"{fmt(get('design', 'fresh_process', 'cached_ms'))} ms (imported: "
                 f"{get('design', 'fresh_process', 'cached_imported')}; bare python "
                 f"{fmt(get('design', 'fresh_process', 'python_ms'))} ms, import numpy "
                 f"{fmt(get('design', 'fresh_process', 'numpy_ms'))} ms)", "<= 300 ms"))
    rows.append(("fresh process to a verified K, uncached",
                 f"{fmt(get('design', 'fresh_process', 'uncached_ms'))} ms (import cvxpy "
                 f"{fmt(get('design', 'fresh_process', 'uncached_cvxpy_import_ms'))} ms = "
                 f"{fmt(100 * (get('design', 'fresh_process', 'uncached_cvxpy_import_share') or float('nan')), '.0f')}"
                 " %)", "reported"))
    for solver in ("SCS", "CVXOPT"):
        if get("design", solver):
            rows.append((f"  {solver} / Clarabel", f"{fmt(get('design', solver, 'ratio_to_clarabel'))} x", ""))
    for scheme in ("explicit", "implicit"):
        rows.append((f"simulator 1000x10000, {scheme}",
                     f"{fmt(get('simulator', scheme, 'vectorised_msteps_per_s'))} M sample-steps/s", ">= 20"))
        rows.append((f"  vectorised / plain loop ({scheme})", f"{fmt(get('simulator', scheme, 'ratio'))} x", ">= 50"))
    ring_runs = get("graph", "ring_all_cycles_per_s") or []
    rows.append(("bare 4-process ring (median of 3 runs)",
                 f"{fmt(get('graph', 'ring_cycles_per_s'), '.0f')} cycles/s (runs: "
                 f"{', '.join(f'{r:.0f}' for r in ring_runs)}; steal {get('graph', 'ring_all_steal_jiffies')} jiffies)",
                 ""))
    runs = get("graph", "lockstep", "all_steps_per_s") or []
    lockstep_value = (f"{fmt(get('graph', 'lockstep', 'steps_per_s'), '.0f')} steps/s (runs: "
                      f"{', '.join(f'{r:.0f}' for r in runs)}; steal {get('graph', 'lockstep', 'all_steal_jiffies')} "
                      "jiffies)")
    rows.append(("graph lockstep (median of 3 runs)", lockstep_value, ">= 1500"))
    rows.append(("  graph / ring", f"{fmt(get('graph', 'lockstep_ratio_to_ring'))} x", ">= 0.6"))
    rows.append(("graph lockstep + recorder",
                 f"{fmt(get('graph', 'lockstep_with_recorder', 'steps_per_s'), '.0f')} steps/s", ""))
    rows.append(("  recorder", f"{fmt(get('graph', 'lockstep_with_recorder', 'recorder_messages_per_s'), '.0f')} "
                 "msgs/s", "no loss"))

    def pct(value: Any) -> str:
        return f"{100 * value:.2f} %" if isinstance(value, (int, float)) else "n/a"

    floor = get("graph", "realtime_floor") or {}
    floor_value = (f"{pct(floor.get('on_time_fraction'))} on time, p99 {fmt(floor.get('lateness_p99_ms'))} ms, "
                   f"steal {floor.get('steal_jiffies')} jiffies")
    rows.append(("real time: bare sleep loop 1 kHz (floor, no ROS)", floor_value, ""))
    for key, label in (("realtime", "real time 1 kHz + recorder, normal scheduling"),
                       ("realtime_fifo", "real time 1 kHz + recorder, SCHED_FIFO loops")):
        rt = get("graph", key) or {}
        if "skipped" in rt:
            rows.append((label, "skipped: " + rt["skipped"], ""))
            continue
        rows.append((label + ": worst node on time", pct(rt.get("worst_on_time_fraction")), ">= 99.5 %"))
        rows.append(("  worst p99 lateness", f"{fmt(rt.get('worst_lateness_p99_ms'))} ms", "<= 0.5 ms"))
        # runs before the detector paired positions by slot counted held (stale) positions instead
        late = rt.get("detector_late_fraction", rt.get("detector_stale_fraction"))
        rows.append(("  late (before pairing: stale) detector samples / held controller measurements",
                     f"{pct(late)} / {pct(rt.get('controller_held_fraction'))}", ""))
        rows.append(("  hypervisor steal during the run", f"{rt.get('steal_jiffies')} jiffies", ""))
    rows.append(("bag write (1e6 Float64, 64 KiB chunks)", f"{fmt(get('bag', 'write_msgs_per_s'), '.3g')} msgs/s", ""))
    rows.append(("  bag write / the recorder's 8 topics x 1 kHz",
                 f"{fmt(get('bag', 'write_msgs_per_s_over_required'))} x "
                 f"({fmt(get('bag', 'write_msgs_per_s_cpu_over_required'))} x on CPU time)", ">= 5"))
    rows.append(("  mcap.Writer.add_message / the same (not used: bench_bag.py)",
                 f"{fmt(get('bag', 'mcap_writer_msgs_per_s_over_required'))} x "
                 f"({fmt(get('bag', 'mcap_writer_msgs_per_s_cpu_over_required'))} x on CPU time)", ""))
    rows.append(("bag read_bag", f"{fmt(get('bag', 'read_bag_msgs_per_s'), '.3g')} msgs/s", ""))
    ratio = (get("bag", "read_bag_msgs_per_s") / get("bag", "rosbags_msgs_per_s")
             if get("bag", "read_bag_msgs_per_s") and get("bag", "rosbags_msgs_per_s") else None)
    rows.append(("  read_bag / rosbags (deserialising)", f"{fmt(ratio)} x", ""))
    rows.append(("fso analyze of 1e6 messages", f"{fmt(get('analysis', 'analyze_bag_s'))} s", "well under 5 s"))
    rows.append(("  rosbags read time / our analysis time",
                 f"{fmt(get('analysis', 'ratio_rosbags_over_analyze_bag'))} x", ""))
    return rows


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--only", nargs="+", help="run only these benchmarks")
    parser.add_argument("--out", default=str(RESULTS))
    parser.add_argument("--markdown", help="also write the table to this file (e.g. BENCHMARKS.md)")
    a = parser.parse_args()
    results: dict[str, Any] = {"machine": machine(), "date": time.strftime("%Y-%m-%d %H:%M:%S"),
                               "command": "bench/run.py"}
    if a.only and Path(a.out).is_file():
        # a partial run updates its benchmarks in the last full results and keeps the others
        previous = json.loads(Path(a.out).read_text(encoding="utf-8"))
        results = {**previous, **results, "command": f"bench/run.py --only {' '.join(a.only)}",
                   "others_from": previous.get("others_from", previous.get("date"))}
    t0 = time.perf_counter()
    for name, bench in _suite():
        if a.only and name not in a.only:
            continue
        started = time.perf_counter()
        print(f"[bench] {name} ...", flush=True)
        try:
            results[name] = bench()
        except Exception as exc:  # a failing benchmark is reported, the others still run
            results[name] = {"error": f"{type(exc).__name__}: {exc}", "traceback": traceback.format_exc()}
        results[name]["bench_time_s"] = time.perf_counter() - started
    results["total_time_s"] = time.perf_counter() - t0
    Path(a.out).write_text(json.dumps(results, indent=1, default=str), encoding="utf-8")
    width = max(len(r[0]) for r in _rows(results))
    for label, value, goal in _rows(results):
        print(f"{label:<{width}}  {value:<28} {goal}")
    print(f"total {results['total_time_s']:.0f} s; wrote {a.out}")
    if a.markdown:
        write_markdown(Path(a.markdown), results)
    return 0


def write_markdown(path: Path, results: dict[str, Any]) -> None:
    """BENCHMARKS.md: the table of this run, the machine and the command, and the latest soak if any."""
    m = results["machine"]
    others = (f" The other benchmarks are from the full run of {results['others_from']}."
              if results.get("others_from") else "")
    lines = ["# Benchmarks", "",
             f"Latest run: {results['date']}, command `.venv/bin/python {results.get('command', 'bench/run.py')} "
             f"--markdown BENCHMARKS.md` ({results['total_time_s']:.0f} s).{others} Machine: {m['cpu']}, "
             f"{m['cores']} cores, Python {m['python']}, {m['platform']}. Raw figures: `bench/results.json`.", "",
             "| benchmark | measured | goal |", "|---|---|---|"]
    lines += [f"| {label.strip()} | {value} | {goal} |" for label, value, goal in _rows(results)]
    history = REPO / "bench" / "realtime_runs.jsonl"
    if history.is_file():
        lines += ["", "## Every real-time benchmark run", "",
                  "Appended by `bench/bench_graph.py` at each run (`bench/realtime_runs.jsonl`): on this VM the "
                  "real-time figures follow the host's load, which the hypervisor's steal time during the run and "
                  "the bare sleep loop measured just before (floor, no ROS) show.", "",
                  "| date | loop scheduling | other threads' niceness | worst node on time | worst p99 lateness (ms) "
                  "| late (earlier rows: stale) / held | steal (jiffies) | floor on time |", "|---|---|---|---|---|---|---|---|"]
        for line in history.read_text(encoding="utf-8").splitlines():
            r = json.loads(line)
            sched = f"SCHED_FIFO {r['realtime_priority']}" if r.get("realtime_priority") else "normal"
            nice = r.get("middleware_niceness", 0)  # rows before the option existed ran without it
            lines.append(f"| {r['date']} | {sched} | {nice} | {100 * r['worst_on_time_fraction']:.2f} % | "
                         f"{r['worst_lateness_p99_ms']:.3f} | {100 * r.get('detector_late_fraction', r.get('detector_stale_fraction', 0.0)):.1f} % / "
                         f"{100 * r['controller_held_fraction']:.1f} % | {r['steal_jiffies']} | "
                         f"{100 * r['floor_on_time_fraction']:.2f} % |")
    sweep = REPO / "bench" / "sweep_results.json"
    if sweep.is_file():
        lines += sweep_markdown(json.loads(sweep.read_text(encoding="utf-8")))
    soak = REPO / "bench" / "soak_results.json"
    if soak.is_file():
        s = json.loads(soak.read_text())
        growth = s.get("rss_growth_fraction", {})
        lines += ["", "## Soak", "",
                  f"Command `.venv/bin/python bench/soak.py --json > bench/soak_results.json`: {s.get('steps')} "
                  f"lockstep steps with recording in {s.get('wall_s', 0):.0f} s ({s.get('steps_per_s', 0):.0f} "
                  "steps/s).", "",
                  "| node | RSS start (MB) | RSS end (MB) | growth |", "|---|---|---|---|"]
        for name, start in s.get("rss_start_mb", {}).items():
            end = s.get("rss_end_mb", {}).get(name)
            g = growth.get(name)
            lines.append(f"| {name} | {start:.1f} | {end:.1f} | {100 * g:+.2f} % |" if g is not None and end else
                         f"| {name} | {start:.1f} | n/a | n/a |")
        rates = [r for _, r in s.get("steps_per_s_over_time", [])]
        if rates:
            third = max(1, len(rates) // 3)
            lines += ["", f"Steps/s over time: first third mean {sum(rates[:third]) / third:.0f}, last third mean "
                      f"{sum(rates[-third:]) / third:.0f} (min {min(rates):.0f}, max {max(rates):.0f}).",
                      f"Bag: {s.get('bag_counts')}; missing against published: {s.get('missing')}."]
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")


def sweep_markdown(r: dict[str, Any]) -> list[str]:
    """The "fso sweep" section of BENCHMARKS.md from bench/sweep_results.json (bench/bench_sweep.py --save)."""
    one, two = r["workers_1"], r["workers_2"]
    return ["", "## fso sweep (Dask)", "",
            f"Command `.venv/bin/python {r['command']} --save` on {r['date']}: {r['points']} points x {r['runs']} runs x "
            f"{r['steps']} steps (one task a point), local cluster, timed from the first submit to the last result. "
            "The timed window does not include the cluster's start, which `fso sweep` also does before the first "
            "task: the LocalCluster, the workers' simulator check and, where the results report it, the workers' "
            "warm-up (a Dask worker plugin loads the compiled kernel on every worker; docs/sweep.md). "
            "The machine is shared: its own speedup of two forked processes running two of the tasks at once, "
            "without Dask, was measured in the same run.", "",
            "| figure | measured | goal |", "|---|---|---|",
            f"| 1 worker | {one['time_s']:.2f} s ({one['msteps_per_s']:.3g} M sample-steps/s) |  |",
            f"| 2 workers | {two['time_s']:.2f} s ({two['msteps_per_s']:.3g} M sample-steps/s) |  |",
            f"| speedup 2 workers / 1 | {r['speedup']:.2f} x | >= {r['goal_speedup']} |",
            f"| machine's own 2-process speedup (no Dask) | {r['machine_parallel_speedup']:.2f} x |  |",
            f"| rows identical, 1 and 2 workers | {r['identical_rows']} | True |",
            f"| per-task overhead: round trip of one no-op task | {two['task_round_trip_ms_median']:.1f} ms |  |",
            f"| per-task overhead: 400 no-op tasks at once, per task | {two['task_throughput_overhead_ms']:.2f} ms |  |",
            f"| local cluster start (2 workers) | {two['cluster_start_s']:.2f} s |  |"] + (
            [f"| of which the workers' warm-up (2 workers) | {two['warm_up_s']:.2f} s |  |"] if "warm_up_s" in two else [])


if __name__ == "__main__":
    raise SystemExit(main())
