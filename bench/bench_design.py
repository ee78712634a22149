"""Design time warm, and in a fresh process uncached and cached, in one run (issue 16).

* warm (Clarabel; SCS and CVXOPT where installed, as ratios): load the parameter file, build the plant (with
  the Lipschitz bound H), solve the joint LMI and run the independent verification, in a process that has
  solved once (imports done, the problem compiled); also `verify()` alone, and the whole `design()` (both
  gains) warm with the design cache off and on;
* fresh process to a verified K (`load_scenario` + `resolve_law`, the controller's start, imports included),
  timed from the parent around the child: uncached (an empty cache directory; the child also times its
  own `import cvxpy`, so its share is measured in the same run) and cached-and-re-verified (the child
  reports whether cvxpy or scipy got imported); the anchors are a bare interpreter and `import numpy`.

The fresh processes read fso_ros's bytecode where it is compiled and current, and otherwise compile the
sources (about 50 ms of the cached start): an installed package has its bytecode, a source tree run with
``PYTHONDONTWRITEBYTECODE=1`` never gets it. ``cached_fso_ros_bytecode`` says how many of the modules the
cached start loaded had current bytecode; ``--bytecode`` compiles the package's first (into its
``__pycache__``, as ``pip install`` does), so that the figure is that of an installed package.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from _common import REPO, emit, machine

from fso_ros.config import load_scenario
from fso_ros.models.plant import augmented_plant
from fso_ros.synthesis import synthesize


def design_time(solver: str, repeats: int) -> dict[str, float]:
    params = REPO / "config" / "paper.yaml"
    times = []
    epsilon = float("nan")
    cpu = []
    for i in range(repeats + 1):
        t0, c0 = time.perf_counter(), time.process_time()
        scenario = load_scenario(params)
        result = synthesize(augmented_plant(scenario), solver, verify_result=(solver == "CLARABEL"))
        elapsed = time.perf_counter() - t0
        epsilon = result.epsilon
        if i:  # the first call builds the cvxpy problem: cold
            times.append(elapsed)
            cpu.append(time.process_time() - c0)
    return {"median_ms": 1e3 * statistics.median(times), "min_ms": 1e3 * min(times),
            "cpu_median_ms": 1e3 * statistics.median(cpu), "epsilon": epsilon}


CHILD = """
import json, sys, time
t0 = time.perf_counter()
if sys.argv[2] == "cvxpy":
    import cvxpy
t1 = time.perf_counter()
from fso_ros.config import load_scenario
from fso_ros.design import resolve_law
law = resolve_law(load_scenario(sys.argv[1]))
t2 = time.perf_counter()
assert law.certificate.verification.scaled_hinf_norm <= 1 + 1e-6
print(json.dumps({"cvxpy_import_s": t1 - t0, "rest_s": t2 - t1, "source": law.source, "K": list(law.spec.K),
                  "heavy": sorted({m.split(".")[0] for m in sys.modules} & {"cvxpy", "scipy"}),
                  "fso_files": [m.__file__ for n, m in list(sys.modules.items())
                                if n.split(".")[0] == "fso_ros" and getattr(m, "__file__", None)]}))
"""


def bytecode_current(files: list[str]) -> int:
    """How many of the source ``files`` have bytecode the interpreter uses: the pyc next to the source
    records the source's mtime and size (the check the import system makes)."""
    import importlib.util
    import struct

    current = 0
    for source in files:
        try:
            with open(importlib.util.cache_from_source(source), "rb") as handle:
                header = handle.read(16)
            info = os.stat(source)
        except OSError:
            continue
        flags, mtime, size = struct.unpack("<III", header[4:16])
        if header[:4] == importlib.util.MAGIC_NUMBER and flags == 0 and mtime == (int(info.st_mtime) & 0xFFFFFFFF) and size == (info.st_size & 0xFFFFFFFF):
            current += 1
    return current


CPU: dict[str, list[float]] = {}


def _child(args: list[str], env: dict[str, str], label: str = "") -> tuple[float, dict[str, Any]]:
    """Wall time of a fresh interpreter running ``args``; its CPU time (user + system, all threads) is kept in
    ``CPU[label]``: on a shared host the CPU time is the steadier figure."""
    import resource

    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    done = subprocess.run([sys.executable, *args], env=env, check=True, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if label:
        CPU.setdefault(label, []).append(after.ru_utime + after.ru_stime - before.ru_utime - before.ru_stime)
    lines = done.stdout.strip().splitlines()
    return wall, (json.loads(lines[-1]) if lines and lines[-1].startswith("{") else {})


def fresh_process(repeats: int) -> dict[str, Any]:
    """Fresh-process times (ms, medians of ``repeats``) with their anchors, all in this run."""
    params = str(REPO / "config" / "paper.yaml")
    out: dict[str, Any] = {}
    with tempfile.TemporaryDirectory() as tmp:
        cached_dir = Path(tmp) / "warm-cache"
        env = {**os.environ, "FSO_ROS_DESIGN_CACHE": str(cached_dir)}
        _child(["-c", CHILD, params, "-"], env)  # populates the cache
        walls: dict[str, list[float]] = {"python": [], "numpy": [], "uncached": [], "cached": []}
        cvxpy_s: list[float] = []
        heavy: set[str] = set()
        sources: set[str] = set()
        files: set[str] = set()
        for i in range(repeats):
            walls["python"].append(_child(["-c", "pass"], env, "python")[0])
            walls["numpy"].append(_child(["-c", "import numpy"], env, "numpy")[0])
            empty = {**env, "FSO_ROS_DESIGN_CACHE": str(Path(tmp) / f"empty-{i}")}
            wall, report = _child(["-c", CHILD, params, "cvxpy"], empty, "uncached")
            walls["uncached"].append(wall)
            cvxpy_s.append(report["cvxpy_import_s"])
            sources.add("uncached:" + report["source"])
            wall, report = _child(["-c", CHILD, params, "-"], env, "cached")
            walls["cached"].append(wall)
            heavy |= set(report["heavy"])
            files |= set(report["fso_files"])
            sources.add("cached:" + report["source"])
    for name, values in walls.items():
        out[f"{name}_ms"] = 1e3 * statistics.median(values)
        out[f"{name}_cpu_ms"] = 1e3 * statistics.median(CPU[name])
    out["cached_cpu_over_import_numpy_cpu"] = out["cached_cpu_ms"] / out["numpy_cpu_ms"]
    out["uncached_cpu_over_cached_cpu"] = out["uncached_cpu_ms"] / out["cached_cpu_ms"]
    out["uncached_cvxpy_import_ms"] = 1e3 * statistics.median(cvxpy_s)
    out["uncached_cvxpy_import_share"] = statistics.median(c / w for c, w in zip(cvxpy_s, walls["uncached"]))
    out["uncached_over_cached"] = out["uncached_ms"] / out["cached_ms"]
    out["cached_over_import_numpy"] = out["cached_ms"] / out["numpy_ms"]
    out["cached_imported"] = sorted(heavy)
    out["cached_fso_ros_bytecode"] = f"{bytecode_current(sorted(files))} of {len(files)} modules current"
    out["sources"] = sorted(sources)
    out["cached_goal_ms"] = 300.0
    out["cached_goal_met"] = out["cached_ms"] <= 300.0
    return out


def warm_design(repeats: int) -> dict[str, Any]:
    """``design()`` (both gains) and ``verify()`` warm, cache off and on (ms, medians)."""
    from fso_ros.design import design
    from fso_ros.synthesis import verify

    scenario = load_scenario(REPO / "config" / "paper.yaml")
    out: dict[str, Any] = {}
    saved = os.environ.get("FSO_ROS_DESIGN_CACHE")
    try:
        with tempfile.TemporaryDirectory() as tmp:
            for label, value in (("off", "off"), ("cached", tmp)):
                os.environ["FSO_ROS_DESIGN_CACHE"] = value
                made = design(scenario)
                times, cpu = [], []
                for _ in range(repeats):
                    t0, c0 = time.perf_counter(), time.process_time()
                    made = design(scenario)
                    times.append(time.perf_counter() - t0)
                    cpu.append(time.process_time() - c0)
                assert made.min_epsilon.source == ("solver" if label == "off" else "cache")
                out[f"design_both_cache_{label}_ms"] = 1e3 * statistics.median(times)
                out[f"design_both_cache_{label}_cpu_ms"] = 1e3 * statistics.median(cpu)
    finally:
        if saved is None:
            os.environ.pop("FSO_ROS_DESIGN_CACHE", None)
        else:
            os.environ["FSO_ROS_DESIGN_CACHE"] = saved
    r = made.min_epsilon.certificate
    times, cpu = [], []
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        verify(made.plant_z, r.K, r.epsilon, r.delta, r.Y)
        times.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    out["verify_ms"] = 1e3 * statistics.median(times)
    out["verify_cpu_ms"] = 1e3 * statistics.median(cpu)
    return out


def compile_bytecode() -> None:
    """Compile the bytecode of the fso_ros the children import (what ``pip install`` does for a package)."""
    import compileall

    import fso_ros

    compileall.compile_dir(str(Path(fso_ros.__file__).parent), quiet=1)


def run(repeats: int = 20, fresh_repeats: int = 5, bytecode: bool = False) -> dict[str, object]:
    import cvxpy as cp

    if bytecode:
        compile_bytecode()
    out: dict[str, object] = {"machine": machine(), "goal_ms": 10.0}
    base = design_time("CLARABEL", repeats)
    base["goal_met"] = base["median_ms"] <= 10.0
    out["CLARABEL"] = base
    out["warm"] = warm_design(max(3, repeats // 2))
    out["fresh_process"] = fresh_process(fresh_repeats)
    for solver in ("SCS", "CVXOPT"):
        if solver in cp.installed_solvers():
            r = design_time(solver, max(3, repeats // 4))
            r["ratio_to_clarabel"] = r["median_ms"] / base["median_ms"]
            r["epsilon_rel_diff"] = abs(r["epsilon"] - base["epsilon"]) / base["epsilon"]
            out[solver] = r
    return out


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--repeats", type=int, default=20)
    parser.add_argument("--fresh-repeats", type=int, default=5, help="fresh processes of each kind")
    parser.add_argument("--bytecode", action="store_true",
                        help="compile fso_ros's bytecode before the fresh processes (as an installed package has it)")
    parser.add_argument("--json", action="store_true")
    a = parser.parse_args()
    emit(run(a.repeats, a.fresh_repeats, a.bytecode), a.json)
