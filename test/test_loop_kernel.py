r"""Tests of the simulator's compiled loop (fso_ros.loop_kernel) against the nodes' scalar paths.

References
----------
* The nodes' arithmetic, one run and one sample at a time in plain Python floats:
  :func:`~fso_ros.models.channel.step_scalar`, :class:`~fso_ros.control_law.ScalarControlLaw`,
  :class:`~fso_ros.models.feedback_link.ScalarFeedbackLink`, the aperture recursion, each run's
  streams drawn one value per sample (fso_ros.noise). The compiled kernel must give the same bits.
* The drift-implicit solve against the equation's root computed with mpmath at 50 digits, and
  against the solver this project used before (Newton from ln x, stopping at
  |ds| <= 1e-14 max(1, |s|)), written out here.
"""

from __future__ import annotations

import math

import mpmath
import numpy as np
import pytest

from fso_ros import noise
from fso_ros.config import load_scenario
from fso_ros.control_law import ScalarControlLaw
from fso_ros.design import spec_from_gain
from fso_ros.errors import SimulationError
from fso_ros.models import channel as ch_mod
from fso_ros.models.feedback_link import ScalarFeedbackLink
from fso_ros.models.plant import augmented_plant
from fso_ros.simulation import simulate

PAPER = load_scenario(None)

CASES = {
    "ideal-implicit": ({}, [0.8, -0.79], True),
    "ideal-explicit": ({"channel.scheme": "explicit"}, [0.8, -0.79], True),
    "lossy-predicting": ({"feedback.latency_steps": 3, "feedback.drop_probability": 0.3},
                         [0.6, -0.5, 0.3, -0.2, 0.1], True),
    "lossy-fixed": ({"feedback.latency_steps": 2, "feedback.drop_probability": 0.2,
                     "control.gain_source": "fixed"}, [0.275, -0.019], False),
    "open-lossy": ({"feedback.latency_steps": 1, "feedback.drop_probability": 0.1}, None, False),
}


def _scalar_run(scenario, spec, seed: int, j: int, steps: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, int, int]:
    """Run j of the loop of fso_ros.simulation's docstring with the nodes' scalar classes."""
    ch, ap, fb = scenario.channel, scenario.aperture, scenario.feedback
    g_p = noise.stream(seed, noise.CHANNEL_STREAM, j)
    g_l = noise.stream(seed, noise.APERTURE_STREAM, j)
    g_f = noise.stream(seed, noise.FEEDBACK_STREAM, j)
    link = ScalarFeedbackLink(fb)
    law = None if spec is None else ScalarControlLaw(spec, extra_history=0)
    x_p, x_l = ch.operating_point, 0.0
    beam, aperture, control = np.empty(steps), np.empty(steps), np.empty(steps)
    held = 0
    for k in range(steps):
        beam[k], aperture[k] = ch.c_p * x_p, ap.c_l * x_l
        delivered, theta, alpha = link.transmit(ch.c_p * x_p, ap.c_l * x_l,
                                                float(g_f.random()) if fb.drop_probability > 0 else None)
        held += not delivered
        u = 0.0 if law is None else law.step(delivered, theta, alpha)
        control[k] = u
        x_p = ch_mod.step_scalar(x_p, u, float(g_p.standard_normal()), ch)
        x_l = ap.a_l * x_l + ap.r_l * float(g_l.standard_normal())
    return beam, aperture, control, link.lost, held


@pytest.mark.parametrize("case", list(CASES))
def test_simulation_gives_the_bits_of_the_nodes_scalar_paths(case: str) -> None:
    overrides, K, predict = CASES[case]
    scenario = PAPER.with_values(**overrides)
    spec = None if K is None else spec_from_gain(scenario, augmented_plant(scenario), np.array(K), predict=predict)
    steps, runs, seed = 1100, 3, 12                      # crosses the 1024-step block boundary
    result = simulate(scenario, steps=steps, runs=runs, seed=seed, record=True, open_loop=spec is None,
                      K=spec)
    lost = held = 0
    for j in range(runs):
        beam, aperture, control, lost_j, held_j = _scalar_run(scenario, spec, seed, j, steps)
        assert np.array_equal(result.traces["beam_position"][:, j], beam), (case, j)
        assert np.array_equal(result.traces["aperture_position"][:, j], aperture), (case, j)
        assert np.array_equal(result.traces["control"][:, j], control), (case, j)
        lost, held = lost + lost_j, held + held_j
    if not scenario.feedback.ideal:
        assert (result.dropped_feedback, result.held_measurements) == (lost, held)
        assert lost > 0


@pytest.mark.parametrize("case", ["ideal-implicit", "ideal-explicit", "lossy-predicting"])
def test_runs_side_by_side_give_the_bits_of_the_nodes_scalar_paths(case: str) -> None:
    """The kernel advances LANES runs side by side (interleaved Newton iterations): 9 runs are two full
    groups of 4 and a group of 1; every run must still be the nodes' scalar run of its index."""
    from fso_ros.loop_kernel import LANES

    overrides, K, predict = CASES[case]
    scenario = PAPER.with_values(**overrides)
    spec = spec_from_gain(scenario, augmented_plant(scenario), np.array(K), predict=predict)
    steps, runs, seed, offset = 300, 2 * LANES + 1, 4, 5
    result = simulate(scenario, steps=steps, runs=runs, seed=seed, record=True, K=spec, run_offset=offset)
    for j in range(runs):
        beam, aperture, control, _, _ = _scalar_run(scenario, spec, seed, offset + j, steps)
        assert np.array_equal(result.traces["beam_position"][:, j], beam), (case, j)
        assert np.array_equal(result.traces["aperture_position"][:, j], aperture), (case, j)
        assert np.array_equal(result.traces["control"][:, j], control), (case, j)


def test_the_earliest_failing_step_over_the_runs_is_reported() -> None:
    """Explicit scheme at dt = 0.1 s, open loop, 9 runs (side by side in groups of LANES): the error names
    the earliest step at which some run's x^p is not > 0, and the value of the lowest such run, as the
    nodes' scalar steps on each run's own stream find them."""
    scenario = PAPER.with_values(**{"sampling.dt": 0.1, "channel.scheme": "explicit"})
    ch, runs, seed, limit = scenario.channel, 9, 3, 3000
    first_bad: list[tuple[int, int, float]] = []
    for j in range(runs):
        g_p = noise.stream(seed, noise.CHANNEL_STREAM, j)
        x = ch.operating_point
        for k in range(limit):
            x = ch_mod.step_scalar(x, 0.0, float(g_p.standard_normal()), ch)
            if not x > 0.0:
                first_bad.append((k + 1, j, x))
                break
    assert len(first_bad) >= 2                        # several runs fail: the earliest must be chosen
    step, _, value = min(first_bad)
    with pytest.raises(SimulationError) as info:
        simulate(scenario, steps=limit, runs=runs, seed=seed, open_loop=True, workers=1)
    assert f"x^p = {value:.6g} <= 0" in str(info.value) and f"at step {step} " in str(info.value), \
        (str(info.value), sorted(first_bad)[:3])


@pytest.mark.parametrize("scheme", ["explicit", "implicit"])
@pytest.mark.parametrize("drift, dt", [("paper", 1e-3), ("lognormal", 1e-3), ("paper", 5e-2), ("lognormal", 0.5)])
def test_array_steps_give_the_bits_of_step_scalar(scheme: str, drift: str, dt: float) -> None:
    params = PAPER.with_values(**{"channel.scheme": scheme, "channel.drift": drift, "sampling.dt": dt,
                                  "synthesis.region_p": 1.0}).channel
    rng = np.random.default_rng(3)
    n = 3000
    x = rng.uniform(0.05, 10.0, n)
    u = rng.normal(0.0, 0.5, n)
    w = rng.standard_normal(n)
    z = ch_mod.channel_step(x, u, w, params)
    expected = np.array([ch_mod.step_scalar(float(a), float(b), float(c), params) for a, b, c in zip(x, u, w)])
    assert np.array_equal(z, expected)


def _old_newton(x: float, rhs: float, c: float, m: float) -> float:
    """The solver before issue 14: Newton from ln x, stop at |ds| <= 1e-14 max(1, |s|)."""
    s = math.log(max(x, 1e-300))
    for _ in range(60):
        es = math.exp(s)
        ems = 1.0 / es
        ds = min(max((es + c * (s - m) * ems - rhs) / (es + c * ems * (1.0 - (s - m))), -2.0), 2.0)
        s -= ds
        if abs(ds) <= 1e-14 * max(1.0, abs(s)):
            return s
    raise AssertionError("no convergence")


@pytest.mark.parametrize("drift, dt", [("paper", 1e-3), ("lognormal", 1e-2), ("paper", 0.5)])
def test_implicit_solve_keeps_the_tolerance(drift: str, dt: float) -> None:
    """|ln z - s*| <= 1e-14 max(1, |s*|) (+ the rounding of exp) for the root s* at 50 digits, and
    the old solver's result to the same tolerance, over states, controls and noises of the loop."""
    params = PAPER.with_values(**{"channel.scheme": "implicit", "channel.drift": drift, "sampling.dt": dt,
                                  "synthesis.region_p": 1.0}).channel
    c, m = params.drift_gain, params.log_center
    rng = np.random.default_rng(17)
    mpmath.mp.dps = 50
    worst = 0.0
    for _ in range(300):
        x = float(params.operating_point * math.exp(rng.normal(0.0, 0.6)))
        u, w = float(rng.normal(0.0, 0.3)), float(3.0 * rng.standard_normal())
        rhs = params.a_p * x + params.b_p * u + params.r_p * w
        z = ch_mod.step_scalar(x, u, w, params)
        root = mpmath.findroot(lambda s: mpmath.exp(s) + c * (s - m) * mpmath.exp(-s) - mpmath.mpf(rhs),
                               mpmath.mpf(_old_newton(x, rhs, c, m)))
        tol = 1e-14 * max(1.0, abs(float(root)))
        err = abs(float(mpmath.log(z) - root))
        assert err <= tol + 4e-16 * max(1.0, abs(float(root))), (x, u, w, err)
        assert abs(math.log(z) - _old_newton(x, rhs, c, m)) <= 2 * tol, (x, u, w)
        worst = max(worst, err / tol)
    print(f"{drift}, dt={dt}: worst error {worst:.3g} x tolerance")


def test_a_solve_that_does_not_converge_is_an_error() -> None:
    params = PAPER.with_values(**{"channel.scheme": "implicit"}).channel
    with pytest.raises(SimulationError, match="did not converge"):
        ch_mod.step_implicit(np.array([4.0, math.nan]), 0.0, np.zeros(2), params)
    with pytest.raises(SimulationError, match="did not converge"):
        ch_mod.step_scalar(math.nan, 0.0, 0.0, params)


@pytest.mark.parametrize("seed", [1, 2**40 + 7])
def test_compiled_noise_fills_draw_numpys_numbers(seed: int) -> None:
    """loop_kernel.fill_normals / fill_uniforms (numba's Generator methods) against numpy's own
    Generator.standard_normal / random on the project's streams: the same doubles, block after block,
    and the generators left in the same state (numpy's next draw after them agrees). 2e5 normals a
    stream reach the ziggurat's rare paths (rejection about 1 % of draws, the tail beyond 3.65 about
    1 in 4000)."""
    from numba import typed

    from fso_ros import loop_kernel

    runs, n = 4, 50_000
    for stream, fill, draw in ((noise.CHANNEL_STREAM, loop_kernel.fill_normals, "standard_normal"),
                               (noise.FEEDBACK_STREAM, loop_kernel.fill_uniforms, "random")):
        compiled = typed.List([noise.stream(seed, stream, j) for j in range(runs)])
        reference = [noise.stream(seed, stream, j) for j in range(runs)]
        out = np.empty((runs, n))
        for _ in range(4):
            fill(compiled, out, n)
            expected = np.stack([getattr(g, draw)(n) for g in reference])
            assert np.array_equal(out, expected), (stream, seed)
        if draw == "standard_normal":
            assert np.abs(out).max() > 3.65  # a tail draw was among the last block's
        assert [getattr(g, draw)() for g in compiled] == [getattr(g, draw)() for g in reference]


@pytest.mark.parametrize("lossy", [False, True])
def test_compiled_and_numpy_noise_give_the_same_simulation(lossy: bool, monkeypatch: pytest.MonkeyPatch) -> None:
    """A chunk draws its noise with the compiled fills from COMPILED_FILLS_MIN_SAMPLE_STEPS sample-steps
    on, with numpy below: the two paths must give the same simulation, to the bit."""
    import fso_ros.simulation as sim

    scenario = PAPER.with_values(**({"feedback.drop_probability": 0.3, "feedback.latency_steps": 2} if lossy else {}))
    results = []
    for threshold in (0, 10**12):
        monkeypatch.setattr(sim, "COMPILED_FILLS_MIN_SAMPLE_STEPS", threshold)
        results.append(simulate(scenario, steps=3000, runs=7, record=True, workers=1))
    compiled, numpy_drawn = results
    assert compiled.pointing_error == numpy_drawn.pointing_error
    assert compiled.dropped_feedback == numpy_drawn.dropped_feedback
    assert compiled.traces is not None and numpy_drawn.traces is not None
    for name in compiled.traces:
        assert np.array_equal(compiled.traces[name], numpy_drawn.traces[name]), name


def test_the_kernels_cache_key_covers_every_function_it_compiles() -> None:
    """numba keys a cached function by its own file only: run_block and steps carry a digest of the
    sources of the pure modules' functions they compile (loop_kernel._PLAIN). Every compiled function
    of the module must be in it (or be written in loop_kernel.py itself and call none of them), and the
    digest must follow an edit of any of them."""
    import inspect

    from numba.core.registry import CPUDispatcher

    from fso_ros import loop_kernel

    compiled = {name: f for name, f in vars(loop_kernel).items() if isinstance(f, CPUDispatcher)}
    plain = {f.__code__ for f in loop_kernel._PLAIN}
    for name, dispatcher in compiled.items():
        code = dispatcher.py_func.__code__
        if name in ("run_block", "steps"):
            assert dispatcher.py_func.__closure__ is not None
            assert [c.cell_contents for c in dispatcher.py_func.__closure__] == [loop_kernel._DIGEST], name
        elif code.co_filename == loop_kernel.__file__:
            # written in this file and calling none of the pure modules' functions (the noise fills):
            # numba's own key, this file, covers it
            assert not set(code.co_names) & {f.__name__ for f in loop_kernel._PLAIN}, name
        else:
            assert code in plain, name
    real = inspect.getsource
    try:
        inspect.getsource = lambda fn: real(fn) + ("#" if fn is ch_mod.implicit_step else "")  # type: ignore[assignment]
        assert loop_kernel._digest() != loop_kernel._DIGEST
    finally:
        inspect.getsource = real
    assert loop_kernel._digest() == loop_kernel._DIGEST
