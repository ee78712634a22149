r"""Tests of fso_ros.simulation and fso_ros.noise: reproducibility, the feedback link and statistics.

References
----------
* Streams: one PCG64 generator per (seed, subsystem, run) (fso_ros.noise); drawing in blocks or
  one value at a time must give the same numbers (the ROS nodes draw one per sample).
* Traces are regenerated here from the streams with the model step functions, and the feedback
  link is re-derived from its definition (feedback_link.py): sample k is lost iff the k-th uniform
  of the run's feedback stream is < q, otherwise it reaches the controller at step k + L; the
  controller holds the last delivered sample and counts every step at which nothing arrives.
* Statistics: numpy on the recorded traces; stationary open-loop variance of y = x^p - x^l - x* is
  Var x^p + Var x^l = I0^2 e^{3 s2}(e^{s2} - 1) + r_l^2/(1 - a_l^2) (ln(x/I0) ~ N(s2, s2), paper drift);
  the closed-loop variance is predicted by the discrete Lyapunov equation of the loop linearised
  at x* (for the drift-implicit step: z~ (1 - g) = (A - BK) x~ + R w in the channel row, g = -c/x*^2).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.linalg
from numpy.testing import assert_allclose

from fso_ros import noise
from fso_ros.config import load_scenario
from fso_ros.errors import ParameterError
from fso_ros.models.aperture import aperture_step
from fso_ros.models.channel import channel_step
from fso_ros.models.plant import augmented_plant
from fso_ros.simulation import TRACE_COLUMNS, _Moments, read_csv, simulate, write_csv
from fso_ros.synthesis import synthesize

PAPER = load_scenario(None)
LOSSY = PAPER.with_values(**{"feedback.latency_steps": 3, "feedback.drop_probability": 0.3})


@pytest.fixture(scope="module")
def K() -> np.ndarray:
    return synthesize(augmented_plant(PAPER)).K


def _photodetector() -> None:
    # simulate(record=True) computes the irradiance column with fso_ros.models.photodetector.
    pytest.importorskip("fso_ros.models.photodetector")


# ------------------------------------------------------------------------------------------------
# Noise streams
# ------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("kind", ["normal", "uniform"])
def test_block_draws_equal_single_draws(kind: str) -> None:
    runs, sizes = 3, (1024, 1000, 1)
    blocked = [noise.stream(5, noise.CHANNEL_STREAM, j) for j in range(runs)]
    blocks = np.vstack([noise.block(blocked, n, kind=kind) for n in sizes])
    single = [noise.stream(5, noise.CHANNEL_STREAM, j) for j in range(runs)]
    draw = (lambda g: g.standard_normal()) if kind == "normal" else (lambda g: g.random())
    one_at_a_time = np.array([[draw(g) for g in single] for _ in range(sum(sizes))])
    assert np.array_equal(blocks, one_at_a_time)


def test_streams_are_distinct() -> None:
    keys = [(5, 0, 0), (5, 1, 0), (5, 2, 0), (5, 0, 1), (6, 0, 0)]
    draws = [noise.stream(*key).standard_normal(8) for key in keys]
    for i in range(len(keys)):
        assert np.array_equal(draws[i], noise.stream(*keys[i]).standard_normal(8))   # reproducible
        for j in range(i + 1, len(keys)):
            assert not np.any(draws[i] == draws[j])


# ------------------------------------------------------------------------------------------------
# Reproducibility
# ------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("scenario", [PAPER, LOSSY], ids=["ideal", "lossy"])
def test_run_j_equals_single_run_with_offset(K: np.ndarray, scenario) -> None:
    _photodetector()
    steps = 1100                                    # crosses the simulator's 1024-step block boundary
    multi = simulate(scenario, steps=steps, runs=4, K=K, record=True, seed=11)
    for j in (0, 3):
        single = simulate(scenario, steps=steps, runs=1, K=K, record=True, seed=11, run_offset=j)
        for name in TRACE_COLUMNS[1:]:
            assert np.array_equal(multi.traces[name][:, j], single.traces[name][:, 0]), (name, j)


def test_traces_regenerated_from_the_streams() -> None:
    """Open loop: x^l and x^p of run j are the model recursions driven by the run's streams."""
    _photodetector()
    seed, steps, runs = 4, 1200, 3
    result = simulate(PAPER, steps=steps, runs=runs, open_loop=True, record=True, seed=seed)
    ch, ap = PAPER.channel, PAPER.aperture
    w_p = np.column_stack([noise.stream(seed, noise.CHANNEL_STREAM, j).standard_normal(steps) for j in range(runs)])
    w_l = np.column_stack([noise.stream(seed, noise.APERTURE_STREAM, j).standard_normal(steps) for j in range(runs)])
    x_p, x_l = np.full(runs, ch.operating_point), np.zeros(runs)
    beam, aperture = np.empty((steps, runs)), np.empty((steps, runs))
    for k in range(steps):
        beam[k], aperture[k] = ch.c_p * x_p, ap.c_l * x_l
        x_p = channel_step(x_p, 0.0, w_p[k], ch)
        x_l = aperture_step(x_l, w_l[k], ap)
    assert np.array_equal(result.traces["beam_position"], beam)
    assert np.array_equal(result.traces["aperture_position"], aperture)
    assert np.array_equal(result.traces["control"], np.zeros((steps, runs)))


def test_workers_do_not_change_the_statistics(K: np.ndarray) -> None:
    kwargs = dict(steps=1200, runs=8, K=K, seed=3, warmup_steps=100)
    one = simulate(LOSSY, workers=1, **kwargs)
    two = simulate(LOSSY, workers=2, **kwargs)
    for key in ("mean", "var", "std", "min", "max"):
        assert_allclose(two.pointing_error[key], one.pointing_error[key], rtol=1e-12, atol=1e-15)
    for key in ("mean", "var"):
        assert_allclose(two.channel_log_state[key], one.channel_log_state[key], rtol=1e-12, atol=1e-15)
    assert two.left_region_fraction == one.left_region_fraction
    assert (two.dropped_feedback, two.held_measurements) == (one.dropped_feedback, one.held_measurements)


@pytest.mark.parametrize("steps, runs, warm, scheme", [(2500, 3, 300, "implicit"), (4500, 10, 2100, "implicit"),
                                                      (4500, 10, 2100, "explicit")])
def test_statistics_equal_numpy_on_the_traces(K: np.ndarray, steps: int, runs: int, warm: int, scheme: str) -> None:
    """The kernel's moments (per run and block, merged) against numpy on the recorded traces; 10 runs are
    groups of 4, 4 and 2 side by side, and a warm-up of 2100 steps leaves out the first block of 2048
    entirely and part of the second."""
    _photodetector()
    scenario = PAPER.with_values(**{"synthesis.region_p": 0.25,    # narrow: some samples leave the region
                                    "channel.scheme": scheme})
    result = simulate(scenario, steps=steps, runs=runs, K=K, record=True, seed=8, warmup_steps=warm)
    y = result.traces["pointing_error"][warm:]
    assert_allclose(result.pointing_error["mean"], y.mean(), rtol=1e-12, atol=1e-15)
    assert_allclose(result.pointing_error["var"], y.var(), rtol=1e-12)
    assert_allclose(result.pointing_error["std"], y.std(), rtol=1e-12)
    assert result.pointing_error["min"] == y.min() and result.pointing_error["max"] == y.max()
    ch = scenario.channel
    log_state = np.log(result.traces["beam_position"][warm:] / (ch.c_p * ch.I0))
    assert_allclose(result.channel_log_state["mean"], log_state.mean(), rtol=1e-12)
    assert_allclose(result.channel_log_state["var"], log_state.var(), rtol=1e-12)
    outside = ((np.abs(result.traces["beam_position"][warm:] / ch.c_p - ch.operating_point) > scenario.region_p)
               | (np.abs(result.traces["aperture_position"][warm:]) > scenario.region_l))
    assert 0.0 < result.left_region_fraction < 1.0
    assert_allclose(result.left_region_fraction, outside.mean(), rtol=1e-12)
    # y = d (theta - alpha - c_p x*) on every step (the performance output y = C x~)
    expected_y = scenario.d * (result.traces["beam_position"] - result.traces["aperture_position"]
                               - ch.c_p * ch.operating_point)
    assert_allclose(result.traces["pointing_error"], expected_y, rtol=0, atol=1e-15)
    assert np.all(np.isfinite(result.traces["irradiance"])) and np.all(result.traces["irradiance"] >= 0.0)


def test_csv_round_trip(tmp_path, K: np.ndarray) -> None:
    _photodetector()
    result = simulate(LOSSY, steps=700, runs=2, K=K, record=True, seed=2)
    path = tmp_path / "trace.csv"
    write_csv(result, path, run=1)
    assert path.read_text().splitlines()[0] == ",".join(TRACE_COLUMNS)
    table = read_csv(path)
    assert np.array_equal(table["k"], np.arange(700))
    for name in TRACE_COLUMNS[1:]:
        assert np.array_equal(table[name], result.traces[name][:, 1]), name
    with pytest.raises(ParameterError):
        write_csv(simulate(PAPER, steps=10, K=K), tmp_path / "none.csv")


# ------------------------------------------------------------------------------------------------
# Feedback link
# ------------------------------------------------------------------------------------------------
def test_lossy_link_counts_and_held_control(K: np.ndarray) -> None:
    r"""dropped = #{k < N : u_k < q}; held = L + #{k < N - L : u_k < q} per run.

    Derivation: every sample k = 0..N-1 is sent, and lost iff its uniform u_k < q. The controller
    receives nothing at steps 0..L-1 (the queue is filling) and, at step k >= L, sample k - L unless
    it was lost; so it holds at L + (losses among samples 0..N-L-1) steps. The control is
    u_k = u* - K x~(held sample), with the initial hold at the operating point (u = u*).
    """
    _photodetector()
    seed, steps, runs = 7, 1500, 3
    L, q = LOSSY.feedback.latency_steps, LOSSY.feedback.drop_probability
    result = simulate(LOSSY, steps=steps, runs=runs, K=K, record=True, seed=seed)
    ch, ap = LOSSY.channel, LOSSY.aperture
    plant = augmented_plant(LOSSY)
    dropped = held = 0
    for j in range(runs):
        lost = noise.stream(seed, noise.FEEDBACK_STREAM, j).random(steps) < q
        dropped += int(lost.sum())
        held += L + int(lost[: steps - L].sum())
        beam, aperture = result.traces["beam_position"][:, j], result.traces["aperture_position"][:, j]
        theta_fb, alpha_fb = ch.c_p * ch.operating_point, 0.0
        expected = np.empty(steps)
        for k in range(steps):
            if k >= L and not lost[k - L]:
                theta_fb, alpha_fb = beam[k - L], aperture[k - L]
            x_dev = np.array([theta_fb / ch.c_p - ch.operating_point, alpha_fb / ap.c_l])
            expected[k] = plant.u_star - float(K[0] @ x_dev)
        assert_allclose(result.traces["control"][:, j], expected, rtol=1e-12, atol=1e-15)
    assert 0 < dropped < steps * runs
    assert result.dropped_feedback == dropped
    assert result.held_measurements == held
    print(f"lossy link: dropped {dropped}, held {held} of {steps * runs} samples")


def test_ideal_fast_path_equals_general_path(K: np.ndarray) -> None:
    """drop_probability = 1e-300 takes the general link path (uniforms drawn) but never drops."""
    _photodetector()
    general = PAPER.with_values(**{"feedback.drop_probability": 1e-300})
    assert PAPER.feedback.ideal and not general.feedback.ideal
    kwargs = dict(steps=1300, runs=3, K=K, record=True, seed=9)
    fast = simulate(PAPER, **kwargs)
    slow = simulate(general, **kwargs)
    assert slow.dropped_feedback == 0 and slow.held_measurements == 0
    for name in TRACE_COLUMNS[1:]:
        assert np.array_equal(fast.traces[name], slow.traces[name]), name


# ------------------------------------------------------------------------------------------------
# Closed loop vs open loop
# ------------------------------------------------------------------------------------------------
def test_closed_loop_reduces_the_pointing_error_variance(K: np.ndarray) -> None:
    ch, ap = PAPER.channel, PAPER.aperture
    runs, steps, warm = 100, 4000, 1000
    open_ = simulate(PAPER, steps=steps, runs=runs, open_loop=True, warmup_steps=warm, seed=21)
    closed = simulate(PAPER, steps=steps, runs=runs, K=K, warmup_steps=warm, seed=21)
    s2 = ch.sigma2
    open_var = ch.I0**2 * math.exp(3 * s2) * math.expm1(s2) + ap.r_l**2 / (1 - ap.a_l**2)   # 0.7046
    open_mean = ch.I0 * math.expm1(1.5 * s2)                                                 # E x^p - x*
    # Tolerances: n_eff = runs (steps - warm) / tau with tau = 200 steps (2 tau_c / dt, the x^p series);
    # the lognormal kurtosis (e^{4s}+2e^{3s}+3e^{2s}-3 = 3.66) gives Var(sample var) = 2.66 var^2 / n_eff.
    n_eff = runs * (steps - warm) / 200.0
    assert_allclose(open_.pointing_error["var"], open_var, rtol=4 * math.sqrt(2.66 / n_eff))
    assert_allclose(open_.pointing_error["mean"], open_mean, atol=4 * math.sqrt(open_var / n_eff))
    # Closed loop: discrete Lyapunov equation of the loop linearised at x* (drift-implicit step).
    plant = augmented_plant(PAPER)
    g = -ch.drift_gain / ch.operating_point**2
    M_inv = np.linalg.inv(np.eye(2) - plant.E @ np.array([[g, 0.0]]))
    A_lin, R_lin = M_inv @ (plant.A - plant.B @ K), M_inv @ plant.R
    sigma = scipy.linalg.solve_discrete_lyapunov(A_lin, R_lin @ R_lin.T)
    closed_var = float((plant.C @ sigma @ plant.C.T)[0, 0])                                 # 0.01271
    print(f"pointing error variance: open {open_.pointing_error['var']:.5f} (theory {open_var:.5f}), "
          f"closed {closed.pointing_error['var']:.6f} (linearised {closed_var:.6f})")
    # y is nearly white in closed loop (n_eff ~ 3e5, relative SE 0.3 %); 2 % leaves room for the
    # second-order terms of the non-linearity.
    assert_allclose(closed.pointing_error["var"], closed_var, rtol=0.02)
    assert closed.pointing_error["var"] < open_.pointing_error["var"] / 20
    # Mean 0 in closed loop (u = u* - K x~); SE with an integrated autocorrelation time of <= 10 steps (y is
    # nearly white: the slow aperture mode is cancelled by the near-dead-beat gain).
    assert abs(closed.pointing_error["mean"]) < 4 * math.sqrt(closed_var * 10 / (runs * (steps - warm)))
    assert closed.loop == "closed" and open_.loop == "open"


# ------------------------------------------------------------------------------------------------
# Streaming moments
# ------------------------------------------------------------------------------------------------
def test_moments_merge_equals_numpy() -> None:
    rng = np.random.default_rng(31)
    chunks = [rng.normal(3.0, 2.0, n) for n in (0, 1, 7, 1000, 3, 0, 250)]
    total = _Moments()
    for start in range(0, len(chunks), 2):
        part = _Moments()
        for chunk in chunks[start:start + 2]:
            part.add(chunk)
        total.merge(part)
    total.merge(_Moments())                                # merging an empty part changes nothing
    data = np.concatenate(chunks)
    stats = total.as_dict()
    assert total.n == data.size
    assert_allclose(stats["mean"], data.mean(), rtol=1e-13)
    assert_allclose(stats["var"], data.var(), rtol=1e-12)
    assert_allclose(stats["std"], data.std(), rtol=1e-12)
    assert stats["min"] == data.min() and stats["max"] == data.max()
    empty_first = _Moments()
    empty_first.merge(total)
    assert empty_first.as_dict() == stats


def test_simulate_refuses_bad_arguments() -> None:
    for kwargs in (dict(steps=0), dict(runs=0), dict(steps=10, warmup_steps=10), dict(seed=-1),
                   dict(steps=10.0), dict(runs=True)):
        with pytest.raises(ParameterError):
            simulate(PAPER, open_loop=True, **kwargs)
