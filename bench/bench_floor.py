"""The reference simulator against its physical floor, both measured in the same run (issue 14, item 3).

    .venv/bin/python bench/bench_floor.py [--runs 1000] [--steps 10000] [--repeats 1] [--json]

Floor: a sample-step needs two standard normals (channel and aperture streams of its run). Two floors,
each on every core at once (one forked process per core, each drawing its share), in sample-steps/s:
``floor`` is issue 14's, numpy's raw rate (one PCG64 generator drawing 2 x 1e6 normals a call);
``block_floor`` draws them with numpy one stream per run and subsystem (``fso_ros.noise.block``, 1024
steps a block, written column by column), which the streams' definition imposes as long as run ``j``
must draw exactly the numbers of its own stream. The simulator itself now draws the same numbers with
compiled code (``fso_ros.loop_kernel.fill_normals``: numba's implementation of numpy's
``Generator.standard_normal``, about twice numpy's rate), so its CPU per step can fall below the sum of
numpy's floor and its kernel. The simulator runs the same runs x
steps with ``simulate`` on all cores (default workers), for the explicit and the implicit scheme,
with the scenario's default law (delay_aware, designed before the clock starts), after an untimed
one-step simulation that loads the compiled kernel (fso_ros.loop_kernel) from numba's cache and a
compilation of the noise fills' typed list (``warm_compiled_fills``, once per process).

``--repeats N`` repeats the whole measurement (floor, both schemes, floor) N times in one run and adds
``repeats``: every repetition's CPU fractions, and their median and minimum per scheme. On this VM a
scheme's CPU per step moves by up to 50 % from one repetition to the next (more than the floor does),
so one repetition does not tell where the scheme stands.

The machine is shared, so wall-clock rates move with the load of other processes; the floor is
measured before and after the two simulations and each fraction uses their mean. The CPU-time
fractions (``cpu_fraction_of_floor``: CPU seconds a sample-step of the floor over those of the
simulator, every process counted) do not depend on how much of the cores the run got.
"""

from __future__ import annotations

import argparse
import multiprocessing
import os
import resource
import statistics
import time
from typing import Any

from _common import REPO, emit, machine

from fso_ros import noise
from fso_ros.config import load_scenario
from fso_ros.simulation import resolve_law, simulate, warm_compiled_fills


def _draw(runs: int, steps: int, offset: int) -> None:
    channel = [noise.stream(1, noise.CHANNEL_STREAM, offset + j) for j in range(runs)]
    aperture = [noise.stream(1, noise.APERTURE_STREAM, offset + j) for j in range(runs)]
    for start in range(0, steps, 1024):
        n = min(1024, steps - start)
        noise.block(channel, n)
        noise.block(aperture, n)


def _draw_raw(runs: int, steps: int, offset: int) -> None:
    generator = noise.stream(1, noise.CHANNEL_STREAM, offset)
    total = 2 * runs * steps
    for start in range(0, total, 1_000_000):
        generator.standard_normal(min(1_000_000, total - start))


def _cpu() -> float:
    """CPU seconds of this process and of its waited-for children."""
    own, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + kids.ru_utime + kids.ru_stime


def floor(runs: int, steps: int, target: Any = _draw, cpu: list[float] | None = None) -> float:
    """Sample-steps/s of drawing the normals alone, one process per core (``cpu`` receives the
    CPU seconds per sample-step)."""
    c0 = _cpu()
    cores = len(os.sched_getaffinity(0))
    share = [runs // cores + (1 if i < runs % cores else 0) for i in range(cores)]
    context = multiprocessing.get_context("fork")
    t0 = time.perf_counter()
    procs = [context.Process(target=target, args=(n, steps, sum(share[:i]))) for i, n in enumerate(share)]
    for proc in procs:
        proc.start()
    for proc in procs:
        proc.join()
    elapsed = time.perf_counter() - t0
    if cpu is not None:
        cpu.append((_cpu() - c0) / (runs * steps))
    return runs * steps / elapsed


def run(runs: int = 1000, steps: int = 10_000) -> dict[str, Any]:
    out: dict[str, Any] = {"machine": machine(), "runs": runs, "steps": steps, "goal_fraction_of_floor": 1 / 3}
    base = load_scenario(REPO / "config" / "paper.yaml")
    out["load_average_before"] = os.getloadavg()
    floor_cpu: list[float] = []
    out["floor_before_msteps_per_s"] = floor(runs, steps, _draw_raw, floor_cpu) / 1e6
    out["block_floor_msteps_per_s"] = floor(runs, steps) / 1e6
    sims: dict[str, Any] = {}
    for scheme in ("explicit", "implicit"):
        scenario = base.with_values(**{"channel.scheme": scheme})
        law = resolve_law(scenario)
        simulate(scenario, steps=1, runs=1, K=law)  # untimed: loads the compiled kernel
        warm_compiled_fills()  # untimed: compiles the noise fills' typed list, once per process
        c0 = _cpu()
        result = simulate(scenario, steps=steps, runs=runs, K=law)
        sims[scheme] = (result, (_cpu() - c0) / (runs * steps))
    # the machine is shared: the load may change during the run
    out["floor_after_msteps_per_s"] = floor(runs, steps, _draw_raw, floor_cpu) / 1e6
    out["load_average_after"] = os.getloadavg()
    out["floor_msteps_per_s"] = (out["floor_before_msteps_per_s"] + out["floor_after_msteps_per_s"]) / 2
    out["floor_cpu_ns_per_sample_step"] = 1e9 * sum(floor_cpu) / len(floor_cpu)
    for scheme, (result, cpu) in sims.items():
        rate = result.sample_steps_per_s / 1e6
        out[scheme] = {"msteps_per_s": rate, "time_s": result.time_s,
                       "fraction_of_floor": rate / out["floor_msteps_per_s"],
                       "fraction_of_block_floor": rate / out["block_floor_msteps_per_s"],
                       "cpu_ns_per_sample_step": 1e9 * cpu,
                       "cpu_fraction_of_floor": out["floor_cpu_ns_per_sample_step"] / (1e9 * cpu)}
    return out


def repeated(runs: int, steps: int, repeats: int) -> dict[str, Any]:
    """:func:`run` ``repeats`` times: the last run's figures, plus every repetition's CPU fractions."""
    results = [run(runs, steps) for _ in range(repeats)]
    out = results[-1]
    if repeats > 1:
        summary: dict[str, Any] = {"count": repeats}
        for scheme in ("explicit", "implicit"):
            fractions = [r[scheme]["cpu_fraction_of_floor"] for r in results]
            summary[scheme] = {"cpu_fraction_of_floor": fractions, "median": statistics.median(fractions),
                               "min": min(fractions),
                               "cpu_ns_per_sample_step": [r[scheme]["cpu_ns_per_sample_step"] for r in results],
                               "runs_meeting_goal": sum(f >= 1 / 3 for f in fractions)}
        summary["floor_cpu_ns_per_sample_step"] = [r["floor_cpu_ns_per_sample_step"] for r in results]
        out["repeats"] = summary
    return out


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--runs", type=int, default=1000)
    parser.add_argument("--steps", type=int, default=10_000)
    parser.add_argument("--repeats", type=int, default=1, help="repetitions of the whole measurement (>= 1)")
    parser.add_argument("--json", action="store_true")
    a = parser.parse_args()
    if a.repeats < 1 or a.runs < 1 or a.steps < 1:
        parser.error("--runs, --steps and --repeats must be >= 1")
    emit(repeated(a.runs, a.steps, a.repeats), a.json)
