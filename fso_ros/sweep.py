r"""``fso sweep``: parameter sweeps of the reference simulator on a Dask (dask.distributed) cluster.

A sweep is the cartesian product of ``--grid NAME=V1,V2,...`` axes and the ``--controller`` axis.
Every point is simulated with the same ``--runs``, ``--steps`` and ``--seed`` (common random
numbers: the points differ by their parameters only), so a row of ``sweep.csv`` equals
``fso simulate --set NAME=VALUE ... --runs M --steps N --seed S`` of that point, bit for bit.

How the work is split, and why the numbers cannot depend on the cluster:

* a point's runs are cut into the fixed chunks of :func:`fso_ros.simulation.run_chunks`, the same
  ones :func:`~fso_ros.simulation.simulate` uses (:data:`~fso_ros.simulation.CHUNK_RUNS` runs,
  independent of workers and cores); each chunk is one Dask task, and run ``j`` draws the streams
  of run index ``j`` in whatever task it runs;
* the control law of each point is designed once, here on the client
  (:func:`fso_ros.design.resolve_law`, cvxpy), and shipped to the workers as its
  :class:`~fso_ros.control_law.LawSpec` (a few floats): a worker never imports cvxpy;
* the chunks' moments are merged (Chan et al.) in chunk-index order by
  :func:`~fso_ros.simulation.merge_chunks`, never in completion order; a task a dying worker took
  with it is run again by Dask on another worker, and gives the same numbers.

Everything is checked before the cluster gets a task: the grid (names, values, ranges, the
cross-parameter rules of every point), the output directory, the scheduler (reachable, has workers
running the same simulator), and every point's design. The outage-margin column is the paper's
route of :mod:`fso_ros.metrics`: the pointing-error variance fed into :math:`\sigma^2` of the
lognormal eq. (1), exact margin (inverse of eq. (22)) at :math:`P_o = 10^{-6}`, in dB.
"""

from __future__ import annotations

import argparse
import csv
import hashlib
import itertools
import logging
import math
import os
import sys
import time
import uuid
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Sequence

from fso_ros.config import PARAMETERS, Scenario
from fso_ros.errors import FsoError, ParameterError, SimulationError

#: ``--controller`` names: the ``control.gain_source`` values, and issue 14's names for them.
CONTROLLER_ALIASES = {"fixed": "fixed", "paper": "fixed", "min_epsilon": "min_epsilon", "optimal": "min_epsilon",
                      "delay_aware": "delay_aware", "delay-aware": "delay_aware"}
#: Parameters that are not grid axes, and why (the message of the refusal).
NOT_AXES = {
    "control.gain_source": "use --controller fixed,min_epsilon,delay_aware",
    "run.seed": "every point uses the same seed (common random numbers); use --seed",
    "run.steps": "use --steps",
    "run.mode": "the node graph's timing; the simulator has none",
    "run.executor": "the node graph's executor; the simulator has none",
    "run.realtime_priority": "the node graph's scheduling; the simulator has none",
    "run.middleware_niceness": "the node graph's scheduling; the simulator has none",
    "run.watchdog_s": "the node graph's stall detection; the simulator has none",
    "run.lockstep_inputs": "the node graph's input handling; the simulator has none",
}
#: Most points of one sweep (every point is designed on the client before the first task).
MAX_POINTS = 10_000
#: Outage probability of the margin column.
P_OUTAGE = 1e-6
MARGIN_COLUMN = "outage_margin_dB_Po1e-6_paper_route_exact_lognormal"
#: Seconds to wait for an external scheduler to answer, and for it to have a worker.
CONNECT_TIMEOUT_S = 5.0
#: Units of the axes whose parameter table gives none.
_AXIS_UNITS = {"feedback.latency_steps": "samples", "synthesis.delay_margin_target": "samples"}


class ClusterError(FsoError):
    """The cluster could not finish the sweep (a task whose workers kept dying, a lost scheduler)."""

    exit_code = 7


@dataclass(frozen=True)
class SweepPoint:
    """One point: its grid values (in axis order), its controller, its scenario."""

    index: int
    values: tuple[tuple[str, Any], ...]
    controller: str
    scenario: Scenario


@dataclass
class PointResult:
    """A point's result (None where its loop left the model's domain: ``diverged``)."""

    point: SweepPoint
    result: Any | None
    K: list[float] | None
    diverged: str | None = None


@dataclass
class SweepOutcome:
    """What :func:`run_sweep` returns."""

    rows: list[PointResult]
    runs: int
    steps: int
    seed: int
    time_s: float
    design_s: float
    workers: int
    scheduler: str
    tasks: int
    files: list[Path] = field(default_factory=list)

    @property
    def sample_steps_per_s(self) -> float:
        total = len(self.rows) * self.runs * self.steps
        return total / self.time_s if self.time_s > 0 else math.inf


# ----------------------------------------------------------------------------------------------
# The grid
# ----------------------------------------------------------------------------------------------
def parse_grid(items: Sequence[str]) -> list[tuple[str, list[Any]]]:
    """``--grid NAME=V1,V2,...`` items as ``(name, values)``, each value typed as ``--set`` types it.

    Raises
    ------
    ParameterError
        For an empty grid or axis, an unknown or list-valued parameter, a parameter that is not a
        simulation axis, a repeated name or value, or a value out of its range.
    """
    from fso_ros.config import validate_value
    from fso_ros.paramfile import parse_value_text, shown

    if not items:
        raise ParameterError("--grid: the grid is empty; give at least one --grid NAME=V1,V2,...")
    axes: list[tuple[str, list[Any]]] = []
    for item in items:
        if "=" not in item:
            raise ParameterError(f"--grid {shown(item)}: expected NAME=V1,V2,...")
        name, text = (part.strip() for part in item.split("=", 1))
        spec = PARAMETERS.get(name)
        if spec is None:
            validate_value(name, None)  # raises: unknown parameter, listing the known ones
            raise AssertionError("unreachable")
        if spec.kind == "float_array":
            raise ParameterError(f"--grid {shown(item)}: '{name}' is list-valued ({spec.range_text()}); only scalar "
                                 "parameters are grid axes (set it with --set or in the parameter file)")
        if name in NOT_AXES:
            raise ParameterError(f"--grid {shown(item)}: '{name}' is not a grid axis: {NOT_AXES[name]}")
        if any(name == seen for seen, _ in axes):
            raise ParameterError(f"--grid {shown(item)}: parameter '{name}' has two --grid axes; merge them")
        texts = [t.strip() for t in text.split(",")] if text.strip() else []
        if not texts or any(t == "" for t in texts):
            raise ParameterError(f"--grid {shown(item)}: empty value list; expected {name}=V1,V2,... "
                                 f"({spec.range_text()})")
        values = []
        for t in texts:
            value = parse_value_text(t, f"--grid {name}={shown(t)}")
            try:
                values.append(validate_value(name, value))
            except ParameterError as exc:
                raise ParameterError(f"--grid {name}: {exc}") from None
        if len(set(map(repr, values))) != len(values):
            raise ParameterError(f"--grid {shown(item)}: a value appears twice")
        axes.append((name, values))
    return axes


def parse_controllers(text: str | None, default: str) -> list[str]:
    """``--controller a,b,...`` as ``control.gain_source`` values (default: the scenario's)."""
    if text is None:
        return [default]
    names = [t.strip() for t in text.split(",")]
    out: list[str] = []
    for name in names:
        if name not in CONTROLLER_ALIASES:
            raise ParameterError(f"--controller {name!r} is unknown: expected a comma list of "
                                 f"{', '.join(CONTROLLER_ALIASES)}")
        if CONTROLLER_ALIASES[name] in out:
            raise ParameterError(f"--controller {text!r}: '{CONTROLLER_ALIASES[name]}' appears twice")
        out.append(CONTROLLER_ALIASES[name])
    return out


def grid_points(base: Scenario, axes: Sequence[tuple[str, Sequence[Any]]],
                controllers: Sequence[str]) -> list[SweepPoint]:
    """Every point, the last axis varying fastest and the controller fastest of all; each scenario is
    built (and checked against the cross-parameter rules) now."""
    sizes = [len(values) for _, values in axes]
    count = math.prod(sizes) * len(controllers)
    if count > MAX_POINTS:
        raise ParameterError(f"--grid: {' x '.join(map(str, sizes))} x {len(controllers)} controller(s) = {count} "
                             f"points is over the limit of {MAX_POINTS}")
    points: list[SweepPoint] = []
    for combo in itertools.product(*[values for _, values in axes]):
        values = tuple((name, value) for (name, _), value in zip(axes, combo))
        for controller in controllers:
            try:
                scenario = base.with_values(**dict(values), **{"control.gain_source": controller})
            except ParameterError as exc:
                shown = ", ".join(f"{n}={v!r}" for n, v in values)
                raise ParameterError(f"--grid point ({shown}): {exc}") from None
            points.append(SweepPoint(len(points), values, controller, scenario))
    return points


# ----------------------------------------------------------------------------------------------
# The cluster
# ----------------------------------------------------------------------------------------------
def simulator_fingerprint() -> str:
    """SHA-256 of the simulator's source files and numpy's version: a worker with another one would
    compute other numbers (run on the client and on every worker)."""
    import numpy

    root = Path(__file__).resolve().parent
    digest = hashlib.sha256(numpy.__version__.encode())
    for path in sorted([*root.glob("*.py"), *root.glob("models/*.py")]):
        digest.update(path.relative_to(root).as_posix().encode())
        digest.update(path.read_bytes())
    return digest.hexdigest()


def _worker_ready() -> str:
    """Run on every worker before the first task: import the simulator (so that no task pays for the
    import: seconds on a loaded machine), and return its :func:`simulator_fingerprint` (the compiled
    kernel is loaded afterwards, by :class:`fso_ros.sweep_worker.KernelWarmUp`)."""
    import fso_ros.simulation  # noqa: F401

    return simulator_fingerprint()


def _check_scheduler_address(address: str) -> None:
    from urllib.parse import urlsplit

    parts = urlsplit(address)
    try:
        port = parts.port
    except ValueError:
        port = None
    if parts.scheme not in ("tcp", "tls") or not parts.hostname or port is None or parts.path not in ("", "/"):
        raise ParameterError(f"--scheduler {address!r}: expected tcp://HOST:PORT (or tls://HOST:PORT)")


#: Dask configuration of the LocalCluster that :func:`connect` starts (see there).
LOCAL_CLUSTER_CONFIG: dict[str, Any] = {
    "distributed.worker.profile.enabled": False,
    "distributed.scheduler.work-stealing": False,
    "distributed.admin.system-monitor.interval": "5s",
    "distributed.admin.tick.interval": "1s",
}


def connect(scheduler: str | None, workers: int | None) -> tuple[Any, Any, int, float]:
    """A Dask client: on a new LocalCluster of ``workers`` processes (default one per core; one
    thread each, BLAS threads 1), or on the running scheduler at ``scheduler``; its workers warmed.

    Every worker is checked (:func:`simulator_fingerprint`) and then warmed: the client registers
    :class:`fso_ros.sweep_worker.KernelWarmUp`, which loads the compiled kernel on every worker before
    this returns, and on a worker that joins later before its first task. The warm-up is part of
    the cluster's start, not of a sweep's ``time_s``.

    Returns ``(client, cluster or None, number of workers, seconds of the warm-up)``.

    Raises
    ------
    ParameterError
        If the scheduler cannot be reached within :data:`CONNECT_TIMEOUT_S`, has no worker, or a
        worker runs another simulator (source or numpy version).
    """
    from distributed import Client, LocalCluster

    # the client's own warnings (a worker lost, a reconnect) would break the progress line; the
    # errors that matter reach the user as exceptions
    logging.getLogger("distributed").setLevel(logging.ERROR)
    cluster = None
    if scheduler is None:
        n = workers if workers is not None else len(os.sched_getaffinity(0))
        blas_1 = {name: "1" for name in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")}
        # loopback only, no dashboard (the scheduler's HTTP server, which Dask always starts for its health
        # routes, on a free loopback port: on 8787, Dask's default, a second cluster warned that the port
        # was taken); a nanny per worker restarts a worker that dies. On as many workers
        # as cores, every periodic wake-up of the cluster takes from the tasks themselves, so the ones
        # nothing here reads are switched off or slowed (measured: the in-process scheduler and client
        # took 0.10-0.16 CPU-s of a 0.8 s sweep, 0.05-0.12 after): the workers' statistical profiler (the
        # GIL every 10 ms in each worker; only a dashboard shows it), the scheduler's system monitor (every
        # 0.5 s) and its event-loop tick (every 20 ms), and work stealing (the scheduler queues the tasks
        # and hands one to a worker when it is free). The workers receive the configuration from their
        # nannies when they start; an external --scheduler keeps its own.
        import dask.config

        with dask.config.set(LOCAL_CLUSTER_CONFIG):
            cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True, host="127.0.0.1",
                                   scheduler_port=0, dashboard_address=None, silence_logs=logging.ERROR,
                                   env=blas_1, scheduler_kwargs={"dashboard_address": "127.0.0.1:0"})
        client = Client(cluster)
    else:
        _check_scheduler_address(scheduler)
        try:
            client = Client(scheduler, timeout=CONNECT_TIMEOUT_S)
        except (OSError, TimeoutError) as exc:
            raise ParameterError(f"--scheduler {scheduler}: cannot reach the scheduler within "
                                 f"{CONNECT_TIMEOUT_S:g} s ({type(exc).__name__}: {' '.join(str(exc).split())})"
                                 ) from None
        try:
            client.wait_for_workers(1, timeout=CONNECT_TIMEOUT_S)
        except (OSError, TimeoutError):
            client.close()
            raise ParameterError(f"--scheduler {scheduler}: the scheduler has no worker (start some with "
                                 f"'dask worker {scheduler} --nthreads 1')") from None
    try:
        mine = simulator_fingerprint()
        theirs = client.run(_worker_ready)
        other = sorted(addr for addr, value in theirs.items() if value != mine)
        if other:
            raise ParameterError(f"--scheduler {client.scheduler.address}: worker(s) {', '.join(other)} run another "
                                 "fso_ros simulator or numpy than this client; install the same version there")
        from fso_ros.sweep_worker import PLUGIN_NAME, KernelWarmUp

        start = time.perf_counter()
        try:
            client.register_plugin(KernelWarmUp(), name=PLUGIN_NAME)
        except Exception as exc:  # noqa: BLE001 - a worker that cannot run the kernel cannot run a task
            raise ClusterError(f"warming the workers up failed: {type(exc).__name__}: "
                               f"{' '.join(str(exc).split())}") from None
        warm_up_s = time.perf_counter() - start
        count = len(client.scheduler_info(n_workers=-1)["workers"])
    except BaseException:
        client.close()
        if cluster is not None:
            cluster.close()
        raise
    return client, cluster, count, warm_up_s


# ----------------------------------------------------------------------------------------------
# The sweep
# ----------------------------------------------------------------------------------------------
class _Progress:
    """``tasks done / total, rate, ETA`` on stderr: one rewritten line on a terminal, else a line every
    few seconds (and for the first and the last task)."""

    def __init__(self, total: int, enabled: bool) -> None:
        self.total, self.enabled = total, enabled
        self.tty = enabled and sys.stderr.isatty()
        self.start = time.perf_counter()
        self.last = -math.inf
        self.done = 0

    def update(self, done: int) -> None:
        self.done = done
        if not self.enabled:
            return
        now = time.perf_counter()
        if not (self.tty or done in (1, self.total) or now - self.last >= 5.0):
            return
        if self.tty and done != self.total and now - self.last < 0.2:
            return
        self.last = now
        elapsed = now - self.start
        rate = done / elapsed if elapsed > 0 else 0.0
        eta = (self.total - done) / rate if rate > 0 else math.inf
        eta_text = "?" if not math.isfinite(eta) else f"{int(eta) // 60}:{int(eta) % 60:02d}"
        line = (f"[sweep] {done}/{self.total} tasks ({100 * done / self.total:.0f} %), {rate:.2f} tasks/s, "
                f"ETA {eta_text}")
        end = "\n" if not self.tty or done == self.total else ""
        print(("\r" if self.tty else "") + line + ("\033[K" if self.tty else ""), end=end, file=sys.stderr,
              flush=True)

    def close(self) -> None:
        if self.tty and self.done != self.total:
            print(file=sys.stderr, flush=True)


def design_laws(points: Sequence[SweepPoint]) -> dict[int, Any]:
    """Each closed-loop point's LawSpec, designed once (cvxpy on the client); open-loop points: None."""
    from fso_ros.design import resolve_law

    laws: dict[int, Any] = {}
    cache: dict[tuple[tuple[str, str], ...], Any] = {}
    for point in points:
        if point.scenario.open_loop:
            laws[point.index] = None
            continue
        # points with equal scenarios (the same grid values) share one design
        key = tuple(sorted((k, repr(v)) for k, v in point.scenario.values.items()))
        if key not in cache:
            cache[key] = resolve_law(point.scenario).spec
        laws[point.index] = cache[key]
    return laws


def run_sweep(points: Sequence[SweepPoint], *, runs: int, steps: int, seed: int, client: Any, workers: int,
              scheduler: str, progress: bool = True, log: Callable[[str], None] | None = None) -> SweepOutcome:
    """Design every point's law, run every point's chunks on the cluster, merge them per point.

    Raises
    ------
    ClusterError
        If a task failed other than by the simulation leaving the model's domain (e.g. its
        workers kept dying: Dask gives up after ``distributed.scheduler.allowed-failures``).
    KeyboardInterrupt
        After cancelling every task.
    """
    from distributed import as_completed

    from fso_ros.simulation import merge_chunks, run_chunks, simulate_chunk

    t0 = time.perf_counter()
    laws = design_laws(points)
    design_s = time.perf_counter() - t0
    chunks = run_chunks(runs)
    token = uuid.uuid4().hex[:12]
    futures: dict[Any, tuple[int, int]] = {}
    bar = _Progress(len(points) * len(chunks), progress)
    start = time.perf_counter()
    try:
        for point in points:
            for c, (lo, count) in enumerate(chunks):
                future = client.submit(simulate_chunk, point.scenario, laws[point.index], steps, seed, lo, count, 0,
                                       False, key=f"fso-sweep-{token}-{point.index}-{c}", pure=False)
                futures[future] = (point.index, c)
        bar.start = start
        parts: dict[tuple[int, int], Any] = {}
        for done, future in enumerate(as_completed(list(futures)), start=1):
            index = futures[future]
            if future.status == "error":
                exc = future.exception()
                if not isinstance(exc, SimulationError):
                    raise ClusterError(f"task {future.key} failed: {type(exc).__name__}: "
                                       f"{' '.join(str(exc).split())}")
                parts[index] = exc  # the point diverged; its other chunks still run (and are ignored)
            elif future.status != "finished":
                raise ClusterError(f"task {future.key} was {future.status} by the cluster (scheduler lost?)")
            else:
                parts[index] = future.result()
            future.release()
            bar.update(done)
        elapsed = time.perf_counter() - start
    except BaseException:
        client.cancel(list(futures), force=True)
        bar.close()
        raise
    rows: list[PointResult] = []
    for point in points:
        got = [parts[(point.index, c)] for c in range(len(chunks))]
        # the first failing chunk in chunk-index order names the failure, as in simulate()
        errors = [p for p in got if isinstance(p, BaseException)]
        law = laws[point.index]
        if errors:
            rows.append(PointResult(point, None, None if law is None else list(law.K), str(errors[0])))
            if log is not None:
                log(f"[sweep] point {point.index} diverged: {str(errors[0]).split(':')[0]}")
            continue
        result = merge_chunks(point.scenario, law, got, steps=steps, runs=runs, seed=seed, warmup_steps=0,
                              time_s=0.0)
        rows.append(PointResult(point, result, result.K))
    return SweepOutcome(rows=rows, runs=runs, steps=steps, seed=seed, time_s=elapsed, design_s=design_s,
                        workers=workers, scheduler=scheduler, tasks=len(futures))


# ----------------------------------------------------------------------------------------------
# Output
# ----------------------------------------------------------------------------------------------
def margin_db(var: float) -> float:
    """The paper-route exact outage margin at :data:`P_OUTAGE`, in dB, of a pointing-error variance."""
    from fso_ros.metrics import outage_margin_exact, ratio_to_db

    if not (math.isfinite(var) and var > 0.0):
        return math.nan
    return float(ratio_to_db(outage_margin_exact(P_OUTAGE, var)))


def csv_columns(axes: Sequence[str]) -> list[str]:
    """The header of ``sweep.csv``."""
    return [*axes, "runs", "steps", "seed", "pointing_error_mean", "pointing_error_var", "pointing_error_std",
            "left_region_fraction", MARGIN_COLUMN, "controller"]


def _cell(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        # repr round-trips exactly: a row can be compared with fso simulate bit for bit
        return repr(value) if math.isfinite(value) else ""
    return str(value)


def row_values(row: PointResult) -> dict[str, Any]:
    """One row of ``sweep.csv`` as a mapping (NaN where the point diverged)."""
    out: dict[str, Any] = dict(row.point.values)
    r = row.result
    pe = r.pointing_error if r is not None else {}
    out["runs"] = r.runs if r is not None else None
    out["steps"] = r.steps if r is not None else None
    out["seed"] = r.seed if r is not None else None
    out["pointing_error_mean"] = pe.get("mean", math.nan)
    out["pointing_error_var"] = pe.get("var", math.nan)
    out["pointing_error_std"] = pe.get("std", math.nan)
    out["left_region_fraction"] = r.left_region_fraction if r is not None else math.nan
    out[MARGIN_COLUMN] = margin_db(pe.get("var", math.nan))
    out["controller"] = "open_loop" if row.point.scenario.open_loop else row.point.controller
    return out


def write_outputs(outcome: SweepOutcome, axes: Sequence[tuple[str, Sequence[Any]]], out: Path,
                  params: str, controllers: Sequence[str]) -> list[Path]:
    """``sweep.csv``, ``sweep.json`` and ``figures/`` in ``out``."""
    out.mkdir(parents=True, exist_ok=True)
    names = [name for name, _ in axes]
    columns = csv_columns(names)
    csv_path = out / "sweep.csv"
    with csv_path.open("w", newline="", encoding="utf-8") as fh:
        writer = csv.writer(fh)
        writer.writerow(columns)
        for row in outcome.rows:
            values = row_values(row)
            values.update(runs=outcome.runs, steps=outcome.steps, seed=outcome.seed)
            writer.writerow([_cell(values[c]) for c in columns])
    points_json = []
    for row in outcome.rows:
        r = row.result
        points_json.append({
            "index": row.point.index, "parameters": dict(row.point.values), "controller": row_values(row)["controller"],
            "K": row.K, "diverged": row.diverged,
            "pointing_error": None if r is None else r.pointing_error,
            "channel_log_state": None if r is None else r.channel_log_state,
            "left_region_fraction": None if r is None else r.left_region_fraction,
            "dropped_feedback": None if r is None else r.dropped_feedback,
            "held_measurements": None if r is None else r.held_measurements,
            "outage_margin_db": margin_db(r.pointing_error["var"]) if r is not None else None,
        })
    doc = {
        "params": params, "grid": {name: list(values) for name, values in axes}, "controllers": list(controllers),
        "runs": outcome.runs, "steps": outcome.steps, "seed": outcome.seed, "warmup_steps": 0,
        "chunk_runs": _chunk_runs(), "tasks": outcome.tasks, "workers": outcome.workers,
        "scheduler": outcome.scheduler, "time_s": outcome.time_s, "design_s": outcome.design_s,
        "sample_steps_per_s": outcome.sample_steps_per_s,
        "outage_margin": {"column": MARGIN_COLUMN, "p_outage": P_OUTAGE, "unit": "dB",
                          "route": "paper: the pointing-error variance as sigma^2 of the lognormal eq. (1)",
                          "model": "exact inverse of eq. (22) (fso_ros.metrics.outage_margin_exact)"},
        "points": points_json,
    }
    from fso_ros.cliutil import dumps

    json_path = out / "sweep.json"
    json_path.write_text(dumps(doc, indent=1) + "\n", encoding="utf-8")
    return [csv_path, json_path, *write_figures(outcome, axes, out / "figures")]


def _chunk_runs() -> int:
    from fso_ros.simulation import CHUNK_RUNS

    return CHUNK_RUNS


_METRICS = (("pointing_error_var", "pointing-error variance var(y) [mm$^2$]", 1.0),
            ("left_region_fraction", "samples outside the region of H [%]", 100.0),
            (MARGIN_COLUMN, r"outage margin at $P_o=10^{-6}$ [dB] (paper route, exact)", 1.0))


def _axis_label(name: str) -> str:
    unit = PARAMETERS[name].unit or _AXIS_UNITS.get(name, "")
    return f"{name} [{unit}]" if unit else f"{name} [-]"


def write_figures(outcome: SweepOutcome, axes: Sequence[tuple[str, Sequence[Any]]], folder: Path) -> list[Path]:
    """Lines against the axis for a 1-D grid (one per controller), heat maps for a 2-D grid (one per
    controller and metric); a grid of more axes gets no figure (it says so in the returned list: none)."""
    import numpy as np

    from fso_ros.plots import _colour, _layout, _new_figure, _save

    if folder.is_dir():
        # figures of an earlier sweep into the same directory (other axes or controllers) would pass for this one's
        for old in folder.glob("*.png"):
            old.unlink()
    if len(axes) not in (1, 2):
        return []
    folder.mkdir(parents=True, exist_ok=True)
    table = [row_values(row) for row in outcome.rows]
    controllers = list(dict.fromkeys(v["controller"] for v in table))
    title = f"{outcome.runs} runs x {outcome.steps} steps, seed {outcome.seed} (reference simulator)"
    files: list[Path] = []
    if len(axes) == 1:
        name, values = axes[0]
        numeric = all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in values)
        xs = list(values) if numeric else list(range(len(values)))
        for column, label, scale in _METRICS:
            fig = _new_figure(6.4, 4.2)
            ax = fig.add_subplot(1, 1, 1)
            for i, controller in enumerate(controllers):
                ys = [next(scale * v[column] for v in table if v[name] == value and v["controller"] == controller)
                      for value in values]
                ax.plot(xs, ys, "o-", color=_colour(i), label=controller)
            if not numeric or all(isinstance(v, int) for v in values):
                # categories, and integer axes (latency in samples) without fractional ticks
                ax.set_xticks(xs, [str(v) for v in values])
            ax.set_xlabel(_axis_label(name))
            ax.set_ylabel(label)
            ax.grid(True, alpha=0.3)
            ax.legend(fontsize=8, title="controller")
            ax.set_title(title, fontsize=9)
            _layout(fig, left_in=0.9, top_in=0.45)
            files.append(_save(fig, folder / f"{column.split('_Po')[0]}.png"))
        return files
    (name_x, values_x), (name_y, values_y) = axes
    for controller in controllers:
        for column, label, scale in _METRICS:
            grid = np.full((len(values_y), len(values_x)), np.nan)
            for v in table:
                if v["controller"] == controller:
                    grid[values_y.index(v[name_y]), values_x.index(v[name_x])] = scale * v[column]
            fig = _new_figure(6.4, 4.6)
            ax = fig.add_subplot(1, 1, 1)
            image = ax.imshow(grid, origin="lower", aspect="auto", cmap="viridis")
            for (iy, ix), value in np.ndenumerate(grid):
                ax.text(ix, iy, "diverged" if not math.isfinite(value) else f"{value:.3g}", ha="center",
                        va="center", fontsize=7, color="w")
            ax.set_xticks(range(len(values_x)), [str(v) for v in values_x])
            ax.set_yticks(range(len(values_y)), [str(v) for v in values_y])
            ax.set_xlabel(_axis_label(name_x))
            ax.set_ylabel(_axis_label(name_y))
            fig.colorbar(image, ax=ax).set_label(label)
            ax.set_title(f"{controller}: {title}", fontsize=9)
            _layout(fig, left_in=0.9, top_in=0.45, right_in=0.3)
            files.append(_save(fig, folder / f"{column.split('_Po')[0]}_{controller}.png"))
    return files


# ----------------------------------------------------------------------------------------------
# Command line
# ----------------------------------------------------------------------------------------------
def cmd_sweep(args: argparse.Namespace) -> int:
    from fso_ros.argcheck import check_integer, check_output_dir
    from fso_ros.cliutil import params_path, parse_set, print_json
    from fso_ros.config import load_scenario
    from fso_ros.simulation import MAX_RUNS, MAX_SAMPLE_STEPS

    base = load_scenario(params_path(args), overrides=parse_set(args.set or []))
    axes = parse_grid(args.grid or [])
    controllers = parse_controllers(args.controller, base.gain_source)
    steps = base.steps if args.steps is None else args.steps
    seed = base.seed if args.seed is None else args.seed
    check_integer(steps, "--steps", int(PARAMETERS["run.steps"].low or 1), int(PARAMETERS["run.steps"].high or 1))
    check_integer(seed, "--seed", int(PARAMETERS["run.seed"].low or 0), int(PARAMETERS["run.seed"].high or 0))
    check_integer(args.runs, "--runs", 1, MAX_RUNS)
    if steps * args.runs > MAX_SAMPLE_STEPS:
        raise ParameterError(f"--steps {steps} x --runs {args.runs} = {steps * args.runs:.3g} sample-steps a point is "
                             f"over the limit of {MAX_SAMPLE_STEPS:.0e}")
    if args.workers is not None:
        if args.scheduler is not None:
            raise ParameterError("--workers and --scheduler exclude each other (an external cluster has its workers)")
        check_integer(args.workers, "--workers", 1, 256)
    out = check_output_dir(args.out, "--out")
    points = grid_points(base, axes, controllers)
    log = None if args.json else (lambda line: print(line, file=sys.stderr, flush=True))
    start = time.perf_counter()
    client, cluster, workers, warm_up_s = connect(args.scheduler, args.workers)
    cluster_start_s = time.perf_counter() - start
    try:
        address = client.scheduler.address
        if log is not None:
            log(f"[sweep] {len(points)} point(s) x {args.runs} run(s) x {steps} steps on {workers} worker(s) at "
                f"{address}" + (" (local cluster)" if cluster is not None else "") +
                f", ready in {cluster_start_s:.2f} s (warming the workers up: {warm_up_s:.2f} s)")
        outcome = run_sweep(points, runs=args.runs, steps=steps, seed=seed, client=client, workers=workers,
                            scheduler=address, progress=not args.json, log=log)
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
    outcome.files = write_outputs(outcome, axes, out, str(params_path(args)), controllers)
    summary = {"points": len(points), "runs": outcome.runs, "steps": outcome.steps, "time_s": outcome.time_s,
               "workers": outcome.workers, "scheduler": outcome.scheduler,
               "sample_steps_per_s": outcome.sample_steps_per_s, "cluster_start_s": cluster_start_s,
               "warm_up_s": warm_up_s, "out": str(out)}
    if args.json:
        print_json(summary)
    else:
        print(f"sweep: {len(points)} point(s) x {outcome.runs} run(s) x {outcome.steps} steps in {outcome.time_s:.2f} s "
              f"on {outcome.workers} worker(s) ({outcome.sample_steps_per_s / 1e6:.2f} M sample-steps/s; design "
              f"{outcome.design_s:.2f} s before)")
        print(f"  wrote {out / 'sweep.csv'}, {out / 'sweep.json'}, {len(outcome.files) - 2} figure(s) in "
              f"{out / 'figures'}")
    return 0


def register(sub: Any) -> None:
    p = sub.add_parser("sweep", help="parameter sweep of the reference simulator on a Dask cluster")
    p.add_argument("--params", help="ROS 2 parameters file of the base scenario (default config/paper.yaml)")
    p.add_argument("--set", action="append", default=[], metavar="NAME=VALUE",
                   help="override a base-scenario parameter (as fso simulate --set)")
    p.add_argument("--grid", action="append", default=[], metavar="NAME=V1,V2,...",
                   help="a grid axis: a scalar parameter and its values (repeat for more axes)")
    p.add_argument("--controller", metavar="LAW,...", help="a grid axis of control laws: fixed (paper), "
                   "min_epsilon (optimal), delay_aware (default: the scenario's control.gain_source)")
    p.add_argument("--runs", type=int, default=100, help="runs per point (default 100)")
    p.add_argument("--steps", type=int, help="steps per run (default run.steps)")
    p.add_argument("--seed", type=int, help="seed of every point (default run.seed)")
    p.add_argument("--out", required=True, help="output directory (sweep.csv, sweep.json, figures/)")
    p.add_argument("--workers", type=int, help="worker processes of the local cluster (default: one per core)")
    p.add_argument("--scheduler", metavar="tcp://HOST:PORT", help="use this running Dask scheduler instead")
    p.add_argument("--json", action="store_true", help="print one JSON summary (no progress line)")
    p.set_defaults(func=cmd_sweep)
