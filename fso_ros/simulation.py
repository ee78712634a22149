r"""In-process reference simulator of the pointing loop, vectorised over independent runs.

One sample ``k`` of the loop, in the order the ROS nodes run it:

1. transmitter/channel and aperture give :math:`\theta_k = c^p x^p_k`, :math:`\alpha_k = c^l x^l_k`;
2. the photodetector forms :math:`y_k = d(\theta_k - \alpha_k - \theta^*)` and the received
   irradiance, and sends :math:`(\theta_k, \alpha_k)` over the feedback link;
3. the controller holds the last delivered measurement and sets
   :math:`u_k = u^* - \mathbb{K}\tilde x` (or :math:`u_k = 0` open loop);
4. :math:`x^p_{k+1}` (eq. (2), the configured scheme) and :math:`x^l_{k+1}` (eq. (6)).

Each chunk of runs advances block by block through the compiled loop of :mod:`fso_ros.loop_kernel`,
which performs, run by run, the nodes' own scalar arithmetic (:func:`~fso_ros.models.channel.step_scalar`,
:class:`~fso_ros.control_law.ScalarControlLaw`, the feedback link) on the same seeded streams
(:mod:`fso_ros.noise`), so run ``j`` of a simulation equals a ROS run of run index ``j`` (to the bit
where the nodes exchange doubles; test/test_loop_kernel.py checks the arithmetic).
"""

from __future__ import annotations

import concurrent.futures
import math
import multiprocessing
import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numba import typed
from numpy.typing import NDArray

from fso_ros import noise
from fso_ros.config import Scenario
from fso_ros.errors import ParameterError, SimulationError
from fso_ros import loop_kernel
from fso_ros.control_law import LawSpec
from fso_ros.models.channel import check_positive, newton_failure, stationary_log_moments
from fso_ros.models.plant import AugmentedPlant, augmented_plant
from fso_ros.numerics import chan_merge

FloatArray = NDArray[np.float64]

#: Most sample-steps (steps x runs) of one simulation: about 17 minutes at 10 M sample-steps/s.
MAX_SAMPLE_STEPS = 10**10
#: Most runs of one simulation. A process holds one chunk at a time: 2 blocks of 2048 steps for each of its
#: runs (the noise; 3 with a lossy link, 7 when recording: 32-112 KB a run, 16-56 MB for a chunk of 500 runs;
#: computed) and its runs' generators.
MAX_RUNS = 20_000
#: Most steps x runs kept as traces (record=True): 6 doubles a step, 48 MB; a CSV of about 110 MB (measured
#: 109 bytes a step).
MAX_RECORDED_STEPS = 10**6
TRACE_COLUMNS = ("k", "beam_position", "aperture_position", "pointing_error", "irradiance", "control")
_BLOCK = 2048
#: Sample-steps (runs x steps) of a chunk from which its noise is drawn by the compiled fills
#: (:func:`fso_ros.loop_kernel.fill_normals`, about twice numpy's rate, the same numbers) rather than by
#: numpy: their ``numba.typed.List`` costs about 0.6 s to compile once per process, and ~20 us a generator.
COMPILED_FILLS_MIN_SAMPLE_STEPS = 2_000_000
#: Runs in one chunk of a simulation (:func:`run_chunks`), the unit of work of ``simulate``'s processes and
#: of ``fso sweep``'s tasks. Fixed, so that the statistics do not depend on how many cores or workers share
#: the chunks. The loop is compiled (:mod:`fso_ros.loop_kernel`, no Python work per step), so the width
#: costs only a fixed per-chunk setup (one generator per run and stream, ~10-100 us each); 500 keeps 1000
#: runs on two processes, as before, and a task of 500 runs x 1e4 steps (seconds) far above a Dask task's
#: overhead.
CHUNK_RUNS = 500


@dataclass
class _Moments:
    """Streaming count, mean, M2, min and max (Chan et al. parallel combination)."""

    n: int = 0
    mean: float = 0.0
    m2: float = 0.0
    min: float = math.inf
    max: float = -math.inf

    def add(self, values: FloatArray) -> None:
        values = np.asarray(values, dtype=float).ravel()
        if values.size == 0:
            return
        nb = values.size
        mb = float(values.mean())
        m2b = float(np.sum((values - mb) ** 2))
        self.mean, self.m2 = chan_merge(float(self.n), self.mean, self.m2, float(nb), mb, m2b)
        self.n += nb
        self.min = min(self.min, float(values.min()))
        self.max = max(self.max, float(values.max()))

    def merge(self, other: _Moments) -> None:
        if other.n == 0:
            return
        if self.n == 0:
            self.n, self.mean, self.m2, self.min, self.max = other.n, other.mean, other.m2, other.min, other.max
            return
        self.mean, self.m2 = chan_merge(float(self.n), self.mean, self.m2, float(other.n), other.mean, other.m2)
        self.n += other.n
        self.min = min(self.min, other.min)
        self.max = max(self.max, other.max)

    def as_dict(self) -> dict[str, float]:
        var = self.m2 / self.n if self.n else math.nan
        return {"mean": self.mean, "var": var, "std": math.sqrt(var), "min": self.min, "max": self.max}


@dataclass(frozen=True)
class SimulationResult:
    """Statistics (over every run and post-warm-up step) and, if recorded, the traces."""

    loop: str
    steps: int
    runs: int
    seed: int
    dt: float
    warmup_steps: int
    pointing_error: dict[str, float]
    channel_log_state: dict[str, float]
    theory: dict[str, float]
    left_region_fraction: float
    dropped_feedback: int
    held_measurements: int
    K: list[float] | None
    time_s: float
    traces: dict[str, FloatArray] | None = field(default=None, repr=False)

    @property
    def sample_steps_per_s(self) -> float:
        return self.steps * self.runs / self.time_s if self.time_s > 0 else math.inf

    def as_dict(self) -> dict[str, Any]:
        return {
            "loop": self.loop, "steps": self.steps, "runs": self.runs, "seed": self.seed, "dt": self.dt,
            "warmup_steps": self.warmup_steps,
            "pointing_error": self.pointing_error, "channel_log_state": self.channel_log_state,
            "theory": self.theory, "left_region_fraction": self.left_region_fraction,
            "dropped_feedback": self.dropped_feedback, "held_measurements": self.held_measurements,
            "K": self.K, "time_s": self.time_s, "sample_steps_per_s": self.sample_steps_per_s,
        }


def resolve_law(scenario: Scenario, plant: AugmentedPlant | None = None) -> LawSpec:
    """The law the closed loop uses (``control.gain_source``; :func:`fso_ros.design.resolve_law`)."""
    from fso_ros.design import resolve_law as resolve

    return resolve(scenario, plant).spec


def _law_from_gain(scenario: Scenario, plant: AugmentedPlant, K: FloatArray | LawSpec) -> LawSpec:
    """A given gain: 2 entries = the fixed law on the held measurement, ``2 + L`` = the predicting law."""
    if isinstance(K, LawSpec):
        return K
    from fso_ros.design import spec_from_gain

    K = np.asarray(K, dtype=float).ravel()
    L = scenario.feedback.latency_steps
    if K.size == 2 + L and (L > 0 or scenario.gain_source != "fixed"):
        return spec_from_gain(scenario, plant, K, predict=True)
    if K.size == 2:
        return spec_from_gain(scenario, plant, K, predict=False)
    raise ParameterError(f"a gain of {K.size} entries does not fit latency {L}: expected 2 or {2 + L}")


def simulate(scenario: Scenario, *, steps: int | None = None, runs: int = 1, seed: int | None = None,
             open_loop: bool | None = None, K: FloatArray | None = None, warmup_steps: int = 0,
             record: bool = False, run_offset: int = 0, workers: int | None = None) -> SimulationResult:
    """Simulate ``runs`` independent runs of the loop for ``steps`` samples.

    Parameters
    ----------
    scenario
        Validated scenario; ``steps``, ``seed`` and ``open_loop`` default to its values.
    K
        Gain (2 entries: applied to the held measurement; ``2 + L``: the predicting law on the
        delay-augmented state) or a :class:`~fso_ros.control_law.LawSpec`; default
        :func:`resolve_law` (``control.gain_source``).
    warmup_steps
        Leading steps left out of the statistics (not of the traces).
    record
        Keep per-step traces of every run (memory ``6 * steps * runs`` doubles).
    run_offset
        Index of the first run (run ``j`` uses the streams of run index ``run_offset + j``).
    workers
        Processes sharing the chunks of :data:`CHUNK_RUNS` runs (default: one per core, at most
        2, when there are at least 256 runs). Neither the runs' numbers nor the statistics depend
        on this: the chunks are fixed and merged in chunk-index order (:func:`merge_chunks`).

    Raises
    ------
    SimulationError
        If the channel state leaves ``x^p > 0`` (explicit scheme, too large a dt).
    """
    steps = scenario.steps if steps is None else steps
    seed = scenario.seed if seed is None else seed
    open_loop = scenario.open_loop if open_loop is None else open_loop
    for name, value, low in (("steps", steps, 1), ("runs", runs, 1), ("seed", seed, 0),
                             ("warmup_steps", warmup_steps, 0), ("run_offset", run_offset, 0)):
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < low:
            raise ParameterError(f"'{name}' = {value!r} is invalid: expected an integer >= {low}")
    if warmup_steps >= steps:
        raise ParameterError(f"'warmup_steps' = {warmup_steps} must be smaller than 'steps' = {steps}")
    if runs > MAX_RUNS:
        raise ParameterError(f"'runs' = {runs} is over the limit of {MAX_RUNS} runs (about 41 KB of memory each)")
    if steps * runs > MAX_SAMPLE_STEPS:
        raise ParameterError(f"steps x runs = {steps} x {runs} is over the limit of {MAX_SAMPLE_STEPS:.0e} sample-steps")
    if record and steps * runs > MAX_RECORDED_STEPS:
        raise ParameterError(f"record=True keeps every step: steps x runs = {steps} x {runs} is over the limit of "
                             f"{MAX_RECORDED_STEPS} recorded steps (48 bytes each)")
    plant = augmented_plant(scenario)
    gain: LawSpec | None = None
    if not open_loop:
        gain = resolve_law(scenario, plant) if K is None else _law_from_gain(scenario, plant, K)
    chunks = run_chunks(runs)
    if workers is None:
        workers = min(os.cpu_count() or 1, 2) if runs >= 256 and not record else 1
    workers = max(1, min(int(workers), len(chunks)))
    start = time.perf_counter()
    # A run that leaves the model's domain ends the simulation with the earliest such step over
    # every chunk (not the first failing chunk's): the error names where the trouble starts.
    earliest: SimulationError | None = None
    parts: list[_Partial] = []
    if workers == 1:
        for lo, count in chunks:
            limit = steps if earliest is None or earliest.step is None else earliest.step - 1
            if limit < 1:
                break
            try:
                parts.append(simulate_chunk(scenario, gain, limit, seed, run_offset + lo, count, warmup_steps
                                            if warmup_steps < limit else 0, record))
            except SimulationError as exc:
                if earliest is None or (exc.step or 0) < (earliest.step or 0):
                    earliest = exc
    else:
        # load (or compile) the kernel and the noise fills here once: the forked workers inherit them
        # instead of each loading them from numba's cache
        simulate_chunk(scenario, gain, 1, seed, 0, 1, 0)
        if any(uses_compiled_fills(count, steps) for _, count in chunks):
            warm_compiled_fills()
        context = multiprocessing.get_context("fork")
        with concurrent.futures.ProcessPoolExecutor(max_workers=workers, mp_context=context) as pool:
            futures = [pool.submit(simulate_chunk, scenario, gain, steps, seed, run_offset + lo, count,
                                   warmup_steps, record) for lo, count in chunks]
            # in chunk-index order, whatever order they finish in
            for future in futures:
                try:
                    parts.append(future.result())
                except SimulationError as exc:
                    if earliest is None or (exc.step or 0) < (earliest.step or 0):
                        earliest = exc
    if earliest is not None:
        raise earliest
    elapsed = time.perf_counter() - start
    return merge_chunks(scenario, gain, parts, steps=steps, runs=runs, seed=seed, warmup_steps=warmup_steps,
                        time_s=elapsed)


def uses_compiled_fills(runs: int, steps: int) -> bool:
    """Whether a chunk of ``runs`` x ``steps`` draws its noise with the compiled fills
    (:data:`COMPILED_FILLS_MIN_SAMPLE_STEPS`)."""
    return runs * steps >= COMPILED_FILLS_MIN_SAMPLE_STEPS


def warm_compiled_fills() -> None:
    """Compile (once per process) what a chunk drawn by the compiled fills needs: the ``numba.typed.List``
    of generators and both fills, on a throw-away generator."""
    generators = typed.List([np.random.Generator(np.random.PCG64(0))])
    out = np.empty((1, 1))
    loop_kernel.fill_normals(generators, out, 1)
    loop_kernel.fill_uniforms(generators, out, 1)


def run_chunks(runs: int) -> list[tuple[int, int]]:
    """The chunks ``(first run, number of runs)`` that ``runs`` runs are simulated in.

    Every chunk but the last has :data:`CHUNK_RUNS` runs. The split depends on ``runs`` only (not
    on cores or workers), so :func:`simulate`, ``fso sweep`` and any cluster compute the same
    chunks and, merged in chunk-index order by :func:`merge_chunks`, the same numbers.
    """
    return [(lo, min(CHUNK_RUNS, runs - lo)) for lo in range(0, runs, CHUNK_RUNS)]


def merge_chunks(scenario: Scenario, gain: LawSpec | None, parts: list[_Partial], *, steps: int, runs: int,
                 seed: int, warmup_steps: int, time_s: float) -> SimulationResult:
    """The result of a simulation from its chunks' partial results, given in chunk-index order.

    The moments are combined (Chan et al.) left to right in the order given: floating-point
    addition is not associative, so a caller that received the chunks in completion order must
    sort them first or the last bits of the statistics depend on timing.
    """
    y_moments, log_moments = _Moments(), _Moments()
    for part in parts:
        y_moments.merge(part.y_moments)
        log_moments.merge(part.log_moments)
    counted = sum(part.counted for part in parts)
    traces = None
    if parts and all(part.traces is not None for part in parts):
        traces = {name: np.concatenate([p.traces[name] for p in parts if p.traces is not None], axis=1)
                  for name in TRACE_COLUMNS[1:]}
    ch = scenario.channel
    theory_mean, theory_var = stationary_log_moments(ch)
    log_stats = log_moments.as_dict()
    return SimulationResult(
        loop="open" if gain is None else "closed", steps=steps, runs=runs, seed=seed, dt=scenario.dt,
        warmup_steps=warmup_steps, pointing_error=y_moments.as_dict(),
        channel_log_state={"mean": log_stats["mean"], "var": log_stats["var"]},
        theory={"mean": theory_mean, "var": theory_var, "drift": ch.drift},  # type: ignore[dict-item]
        left_region_fraction=sum(p.outside for p in parts) / counted if counted else 0.0,
        dropped_feedback=sum(p.dropped for p in parts), held_measurements=sum(p.held for p in parts),
        K=None if gain is None else list(gain.K),
        time_s=time_s, traces=traces,
    )


@dataclass
class _Partial:
    """What one chunk of runs returns (small and picklable: it crosses process and host boundaries)."""

    y_moments: _Moments
    log_moments: _Moments
    outside: int
    counted: int
    dropped: int
    held: int
    traces: dict[str, FloatArray] | None


def simulate_chunk(scenario: Scenario, gain: LawSpec | None, steps: int, seed: int, run_offset: int, runs: int,
                   warmup_steps: int, record: bool = False) -> _Partial:
    """Simulate runs ``run_offset .. run_offset + runs - 1`` (one chunk, in one process).

    Run ``j`` draws the streams of run index ``j`` whatever chunk it is in. ``gain`` is the law
    itself (None: open loop), so a worker that runs a chunk never designs one (nor imports cvxpy).
    """
    ch, ap = scenario.channel, scenario.aperture
    run_ids = range(run_offset, run_offset + runs)
    channel_rngs: Any = [noise.stream(seed, noise.CHANNEL_STREAM, j) for j in run_ids]
    aperture_rngs: Any = [noise.stream(seed, noise.APERTURE_STREAM, j) for j in run_ids]
    lossy = scenario.feedback.drop_probability > 0.0
    link_rngs: Any = [noise.stream(seed, noise.FEEDBACK_STREAM, j) for j in run_ids] if lossy else []
    compiled_fills = uses_compiled_fills(runs, steps)
    if compiled_fills:
        # numba.typed lists, which the compiled fills (loop_kernel.fill_normals) draw from
        channel_rngs, aperture_rngs = typed.List(channel_rngs), typed.List(aperture_rngs)
        link_rngs = typed.List(link_rngs) if lossy else None

    x_p = np.full(runs, ch.operating_point)
    x_l = np.zeros(runs)
    theta_star = ch.c_p * ch.operating_point
    fb = scenario.feedback
    ring = fb.latency_steps + 1
    # the link's samples in flight and counts (link_transmit, one ring per run) and the law's state
    # (ScalarControlLaw with extra_history=0: every measurement arrives exactly L samples late or not at all)
    queue_theta, queue_alpha = np.zeros(ring * runs), np.zeros(ring * runs)
    queue_lost = np.zeros(ring * runs, dtype=np.bool_)
    lost, held = np.zeros(runs, dtype=np.int64), np.zeros(runs, dtype=np.int64)
    predict = gain is not None and gain.predict
    law_latency = gain.latency_steps if gain is not None and gain.predict else 0
    if gain is None:
        law_params, K_u = np.zeros(12), np.zeros(0)
    else:
        (a11, a12), (a21, a22) = gain.A
        law_params = np.array([gain.K[0], gain.K[1], a11, a12, a21, a22, gain.B[0], gain.B[1], gain.x_star,
                               gain.u_star, gain.c_p, gain.c_l], dtype=float)
        K_u = np.array(gain.K[2:], dtype=float)
    base_p, base_l = np.zeros(runs), np.zeros(runs)
    base_sample = np.full(runs, -1, dtype=np.int64)
    base_at = np.full(runs, -1 - law_latency, dtype=np.int64)
    history = np.zeros((law_latency + 1) * runs)
    channel = np.array([ch.a_p, ch.b_p, ch.r_p, ch.drift_gain, ch.log_center, ch.c_p, math.log(ch.I0)], dtype=float)
    aperture = np.array([ap.a_l, ap.r_l, ap.c_l], dtype=float)
    w_p, w_l = np.empty((runs, _BLOCK)), np.empty((runs, _BLOCK))
    drops = np.empty((runs, _BLOCK)) if lossy else np.empty((0, 0))
    output = np.array([scenario.d, theta_star, ch.operating_point, scenario.region_p, scenario.region_l])
    outside_count = np.zeros(1, dtype=np.int64)
    # (n, mean, M2, min, max) of y and of ln(x^p / I0), merged run by run by the kernel
    moments = np.zeros((2, 5))

    traces = {name: np.empty((steps, runs)) for name in TRACE_COLUMNS[1:]} if record else None
    # blocks are (runs, steps): each run's row is contiguous for the kernel; written only when recording
    xp_block, xl_block, u_block, y_block = (np.empty((runs, _BLOCK) if record else (0, 0)) for _ in range(4))
    bad_value = np.zeros(1)
    c_p, c_l = ch.c_p, ap.c_l

    for block_start in range(0, steps, _BLOCK):
        n = min(_BLOCK, steps - block_start)
        # each run's draws go to its own contiguous row: the same numbers as noise.block (which writes
        # them column by column) and as the nodes' one-at-a-time draws, by compiled code or by numpy
        if compiled_fills:
            loop_kernel.fill_normals(channel_rngs, w_p, n)
            loop_kernel.fill_normals(aperture_rngs, w_l, n)
            if lossy:
                loop_kernel.fill_uniforms(link_rngs, drops, n)
        else:
            for j in range(runs):
                channel_rngs[j].standard_normal(n, out=w_p[j, :n])
                aperture_rngs[j].standard_normal(n, out=w_l[j, :n])
                if lossy:
                    link_rngs[j].random(n, out=drops[j, :n])
        first = max(0, warmup_steps - block_start)
        # the loop of the module docstring, compiled (fso_ros.loop_kernel; the nodes' scalar arithmetic)
        status = loop_kernel.run_block(
            n, block_start, x_p, x_l, w_p, w_l, drops, channel, ch.scheme == "implicit", aperture,
            fb.ideal, fb.latency_steps, fb.drop_probability, queue_theta, queue_alpha, queue_lost, lost, held,
            gain is not None, predict, law_latency, law_params, K_u, base_p, base_l, base_sample, base_at,
            history, output, first, outside_count, bad_value, moments, record, xp_block, xl_block, u_block,
            y_block)
        if status == loop_kernel.NOT_CONVERGED:
            raise newton_failure(ch)
        if status > 0:
            check_positive(bad_value, block_start + status, ch)
        check_positive(x_p, block_start + n, ch)
        if traces is not None:
            rows = slice(block_start, block_start + n)
            traces["beam_position"][rows] = c_p * xp_block[:, :n].T
            traces["aperture_position"][rows] = c_l * xl_block[:, :n].T
            traces["pointing_error"][rows] = y_block[:, :n].T
            traces["control"][rows] = u_block[:, :n].T
    y_moments, log_moments = (_Moments(int(row[0]), float(row[1]), float(row[2]), float(row[3]), float(row[4]))
                              if row[0] > 0 else _Moments() for row in moments)
    counted = y_moments.n
    if traces is not None:
        from fso_ros.models.photodetector import received_irradiance

        traces["irradiance"] = received_irradiance(traces["beam_position"] / (c_p * ch.I0),
                                                   np.abs(traces["pointing_error"]), scenario.detector_radius,
                                                   scenario.detector_waist)
    return _Partial(y_moments=y_moments, log_moments=log_moments, outside=int(outside_count[0]), counted=counted,
                    dropped=int(lost.sum()), held=int(held.sum()), traces=traces)


def write_csv(result: SimulationResult, path: str | Path, run: int = 0) -> None:
    """Per-step columns ``k,beam_position,aperture_position,pointing_error,irradiance,control`` of one run.

    Values are written with 17 significant digits so they round-trip exactly.
    """
    if result.traces is None:
        raise ParameterError("the simulation was not recorded (record=False); cannot write a CSV")
    table = np.column_stack([np.arange(result.steps)] + [result.traces[c][:, run] for c in TRACE_COLUMNS[1:]])
    fmt = ["%d"] + ["%.17g"] * (len(TRACE_COLUMNS) - 1)
    try:
        np.savetxt(path, table, delimiter=",", header=",".join(TRACE_COLUMNS), comments="", fmt=fmt)
    except OSError as exc:
        # a full disk or a vanished directory: no half-written CSV is left to be mistaken for a run
        Path(path).unlink(missing_ok=True)
        raise ParameterError(f"cannot write the CSV '{path}': {exc.strerror or exc}") from None


def read_csv(path: str | Path) -> dict[str, FloatArray]:
    """Read a CSV written by :func:`write_csv` into columns."""
    data = np.genfromtxt(path, delimiter=",", names=True)
    return {name: np.asarray(data[name], dtype=float) for name in TRACE_COLUMNS}
