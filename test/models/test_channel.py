r"""Tests of fso_ros.models.channel: eq. (2) with eqs. (3)-(4), both drifts, both schemes.

References
----------
* K and r^p: the closed forms of eqs. (4) / (3) of the paper, typed in here again.
* Stationary law: for the Langevin SDE dx = (K/2) (ln p)'(x) dt + sqrt(K) dW the stationary density
  is p. With ln(x/I0) ~ N(mu, s2), (ln p)'(x) = -(ln(x/I0) - mu + s2) / (s2 x); the paper's drift
  -(K/(2 s2 x)) ln(x/I0) is this with mu = +s2, the drift that targets eq. (1) (mu = -s2/2) has
  ln(x/I0) + 3 s2/2 (docs/model.md Sec. 1). ``test_drift_is_the_langevin_drift_of_the_target_law`` checks
  the code's drift against scipy.stats.lognorm's log-density by finite differences.
* Statistical tolerances come from an effective sample size: linearising the drift at its zero
  x* gives the per-step AR(1) coefficient rho = 1 - c / x*^2 (c = dt K / (2 sigma^2)), i.e. an
  autocorrelation time 1/(1 - rho) ~ tau_c / dt = 100 steps; the integrated autocorrelation
  time of ln x is (1 + rho)/(1 - rho) ~ 2 tau_c/dt (~188 steps), that of its squared deviations
  (1 + rho^2)/(1 - rho^2) ~ tau_c/dt (~94). Measured on 100 x 20000-step runs: ~180-196 and
  ~110-122 respectively, so the tolerances below inflate the linear model by 1.5 and allow
  4 standard errors. ``test_lag_autocorrelation_at_tau_c`` checks the lag-1 value of the model.
"""

from __future__ import annotations

import math
import re

import numpy as np
import pytest
from numpy.testing import assert_allclose
from scipy import stats

from fso_ros.config import load_scenario
from fso_ros.errors import SimulationError
from fso_ros.models import channel as ch_mod
from fso_ros.simulation import simulate

PAPER = load_scenario(None)


def _scenario(**overrides: object):
    return PAPER.with_values(**overrides)


# ------------------------------------------------------------------------------------------------
# Closed forms
# ------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("sigma2, tau_c, I0, dt", [
    (0.0380, 0.1, 4.0, 1e-3),    # paper scenario
    (0.0576, 0.1, 4.0, 1e-3),    # the paper's second measured scintillation index (fig-Turbb)
    (0.5, 0.02, 1.0, 2e-4),
])
def test_K_and_r_p_closed_forms(sigma2: float, tau_c: float, I0: float, dt: float) -> None:
    params = _scenario(**{"channel.sigma2": sigma2, "channel.tau_c": tau_c, "channel.I0": I0,
                          "sampling.dt": dt, "synthesis.region_p": 0.5 * I0}).channel
    K = 2.0 * I0**2 * math.exp(sigma2) * (math.exp(sigma2) - 1.0) / tau_c   # eq. (4)
    assert_allclose(params.K, K, rtol=1e-13)
    assert_allclose(params.r_p, math.sqrt(K * dt), rtol=1e-13)               # eq. (3)
    assert_allclose(params.drift_gain, dt * K / (2.0 * sigma2), rtol=1e-13)
    assert_allclose(params.operating_point, I0, rtol=1e-15)


def test_paper_K_by_hand() -> None:
    """sigma^2 = 0.038, tau_c = 0.1 s, I0 = 4 mm: K = 320 e^0.038 (e^0.038 - 1) = 12.87403 mm^2/s.

    e^0.038 = 1 + 0.038 + 0.038^2/2 + 0.038^3/6 + 0.038^4/24 = 1.0387312 (series to 1e-9), so
    K = 320 * 1.0387312 * 0.0387312 = 12.87403 and r^p = sqrt(K * 1e-3) = 0.1134638.
    """
    assert_allclose(PAPER.channel.K, 12.87403, rtol=1e-6)
    assert_allclose(PAPER.channel.r_p, 0.1134638, rtol=1e-6)


@pytest.mark.parametrize("drift", ["paper", "lognormal"])
def test_drift_formula_and_zero(drift: str) -> None:
    """drift_increment = phi(x) dt with phi of eq. (3) (times dt, docs/model.md Sec. 1)."""
    params = _scenario(**{"channel.drift": drift}).channel
    s2, I0, K, dt = params.sigma2, params.I0, params.K, params.dt
    shift = 0.0 if drift == "paper" else 1.5 * s2
    x = np.linspace(0.2, 9.0, 101)
    expected = -(K / (2.0 * s2 * x)) * (np.log(x / I0) + shift) * dt
    assert_allclose(ch_mod.drift_increment(x, params), expected, rtol=1e-12, atol=1e-15)
    x_star = I0 * math.exp(-shift)
    assert_allclose(params.operating_point, x_star, rtol=1e-14)
    assert_allclose(ch_mod.drift_increment(x_star, params), 0.0, atol=1e-15)


@pytest.mark.parametrize("drift, mu", [("paper", 0.038), ("lognormal", -0.019)])
def test_drift_is_the_langevin_drift_of_the_target_law(drift: str, mu: float) -> None:
    """phi(x) = (K/2) d/dx ln p(x) for p = lognormal with ln(x/I0) ~ N(mu, sigma^2) (finite differences)."""
    params = _scenario(**{"channel.drift": drift}).channel
    law = stats.lognorm(s=math.sqrt(params.sigma2), scale=params.I0 * math.exp(mu))
    x = np.linspace(2.0, 7.0, 41)
    h = 1e-5
    dlogp = (law.logpdf(x + h) - law.logpdf(x - h)) / (2.0 * h)
    # atol: the central difference has error ~h^2 (ln p)''' ~ 1e-10 where the drift vanishes (x = x*)
    assert_allclose(ch_mod.drift_increment(x, params) / params.dt, 0.5 * params.K * dlogp, rtol=1e-6, atol=1e-6)
    assert ch_mod.stationary_log_moments(params) == pytest.approx((mu, params.sigma2), rel=1e-15)


def test_explicit_step_formula() -> None:
    """x_{k+1} = a^p x + phi(x) dt + b^p u + r^p w (eq. (2) with the dt of docs/model.md Sec. 1)."""
    params = _scenario(**{"channel.a_p": 0.97, "channel.b_p": 1.5, "channel.scheme": "explicit"}).channel
    rng = np.random.default_rng(11)
    x, u, w = rng.uniform(1.0, 8.0, 50), rng.normal(0, 0.1, 50), rng.standard_normal(50)
    phi = -(params.K / (2 * params.sigma2 * x)) * np.log(x / params.I0)
    expected = 0.97 * x + phi * params.dt + 1.5 * u + math.sqrt(params.K * params.dt) * w
    assert_allclose(ch_mod.step_explicit(x, u, w, params), expected, rtol=1e-13)
    assert_allclose(ch_mod.channel_step(x, u, w, params), expected, rtol=1e-13)


# ------------------------------------------------------------------------------------------------
# Drift-implicit step
# ------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("drift", ["paper", "lognormal"])
@pytest.mark.parametrize("dt", [1e-3, 5e-2, 0.5])
def test_implicit_step_solves_its_equation(drift: str, dt: float) -> None:
    """z - phi(z) dt = a^p x + b^p u + r^p w, for right-hand sides of both signs (z stays > 0)."""
    params = _scenario(**{"channel.drift": drift, "sampling.dt": dt, "synthesis.region_p": 1.0}).channel
    rng = np.random.default_rng(7)
    n = 20000
    x = rng.uniform(0.01, 10.0, n)
    w = 3.0 * rng.standard_normal(n)
    target = rng.uniform(-30.0, 30.0, n)           # the right-hand side we want, negative for half
    u = (target - params.a_p * x - params.r_p * w) / params.b_p
    rhs = params.a_p * x + params.b_p * u + params.r_p * w
    assert np.count_nonzero(rhs <= 0.0) > n // 3
    z = ch_mod.step_implicit(x, u, w, params)
    assert np.all(z > 0.0) and np.all(np.isfinite(z))
    drift_term = ch_mod.drift_increment(z, params)
    residual = z - drift_term - rhs
    scale = np.maximum.reduce([np.abs(rhs), np.abs(z), np.abs(drift_term), np.ones(n)])
    assert_allclose(residual / scale, 0.0, atol=1e-12)
    assert_allclose(ch_mod.channel_step(x, u, w, _scenario(**{
        "channel.drift": drift, "sampling.dt": dt, "synthesis.region_p": 1.0,
        "channel.scheme": "implicit"}).channel), z, rtol=0, atol=0)


def test_strong_convergence_explicit_vs_implicit() -> None:
    """Both schemes driven by the same Brownian path differ by O(dt) at a fixed time.

    With additive noise both are strong order 1: their difference at T = 0.2 s (2 tau_c) must
    halve when dt halves. The coarse increments are sums of fine ones (dt_fine = 1.25e-4 s),
    standardised as w = Delta W / sqrt(dt) because r^p = sqrt(K dt).
    """
    T, dt_fine, paths = 0.2, 1.25e-4, 200
    n_fine = int(round(T / dt_fine))
    dW = np.random.default_rng(2024).standard_normal((n_fine, paths)) * math.sqrt(dt_fine)
    differences = []
    for dt in (4e-3, 2e-3, 1e-3, 5e-4):
        m = int(round(dt / dt_fine))
        params = _scenario(**{"sampling.dt": dt}).channel
        w = dW.reshape(n_fine // m, m, paths).sum(axis=1) / math.sqrt(dt)
        xe = np.full(paths, params.operating_point)
        xi = xe.copy()
        for k in range(w.shape[0]):
            xe = ch_mod.step_explicit(xe, 0.0, w[k], params)
            xi = ch_mod.step_implicit(xi, 0.0, w[k], params)
        differences.append(float(np.mean(np.abs(xe - xi))))
    ratios = np.array(differences[:-1]) / np.array(differences[1:])
    print(f"mean |explicit - implicit| at T: {differences}, halving ratios {ratios}")
    assert differences[0] < 0.05                    # 1 % of x* at dt = 4 ms
    assert_allclose(ratios, 2.0, rtol=0.15)         # first order: ratio 2 for dt halving


# ------------------------------------------------------------------------------------------------
# Positivity
# ------------------------------------------------------------------------------------------------
def test_check_positive_names_the_step() -> None:
    params = _scenario(**{"channel.scheme": "explicit"}).channel
    x = ch_mod.step_explicit(np.array([4.0, 4.0]), 0.0, np.array([0.0, -1e3]), params)
    assert x[1] < 0.0
    with pytest.raises(SimulationError) as info:
        ch_mod.check_positive(x, 17, params)
    assert info.value.exit_code == 4
    assert "step 17" in str(info.value) and "explicit" in str(info.value)
    assert f"{x[1]:.6g}" in str(info.value)
    with pytest.raises(SimulationError, match="step 3"):
        ch_mod.check_positive(np.array([1.0, np.nan]), 3, params)
    ch_mod.check_positive(np.array([1e-300, 4.0]), 1, params)   # positive: no error


def test_explicit_scheme_at_large_dt_is_refused_at_the_right_step() -> None:
    """dt = 0.05 s (docs/model.md Sec. 1): the explicit scheme reaches x <= 0; the error names the first such step.

    The step k reported must be the first bad one: simulating k - 1 steps (same seed) succeeds.
    The drift-implicit scheme driven by the same noise stays positive through step k.
    """
    scenario = _scenario(**{"sampling.dt": 0.05, "channel.scheme": "explicit"})
    runs = 4000   # many runs reach x <= 0 early (step ~1200), which keeps this test short
    # workers=1: with several worker processes the error is the first one of the first worker's share
    # of runs, which need not be the earliest step over all runs.
    with pytest.raises(SimulationError) as info:
        simulate(scenario, steps=40000, runs=runs, open_loop=True, workers=1)
    assert info.value.exit_code == 4
    step = int(re.search(r"at step (\d+) with scheme 'explicit', dt = 0.05 s", str(info.value))[1])
    print(f"explicit scheme, dt = 0.05 s, {runs} runs: first x <= 0 at step {step}")
    simulate(scenario, steps=step - 1, runs=runs, open_loop=True, workers=1)
    implicit = simulate(scenario.with_values(**{"channel.scheme": "implicit"}), steps=step, runs=runs,
                        open_loop=True)
    assert math.isfinite(implicit.channel_log_state["var"])


# ------------------------------------------------------------------------------------------------
# Stationary statistics
# ------------------------------------------------------------------------------------------------
RUNS, STEPS, WARMUP = 400, 4000, 1000
INFLATION = 1.5   # measured integrated autocorrelation times exceed the linear model by up to ~1.3


def _linear_rho(params) -> float:
    """Per-step AR(1) coefficient of the drift linearised at x*: 1 - c / x*^2."""
    return 1.0 - params.drift_gain / params.operating_point**2


@pytest.mark.parametrize("scheme", ["explicit", "implicit"])
@pytest.mark.parametrize("drift", ["paper", "lognormal"])
def test_stationary_log_moments(drift: str, scheme: str) -> None:
    """Mean and variance of ln(x^p/I0) over 400 runs x 3000 post-warm-up steps vs the stationary law."""
    scenario = _scenario(**{"channel.drift": drift, "channel.scheme": scheme})
    params = scenario.channel
    result = simulate(scenario, steps=STEPS, runs=RUNS, open_loop=True, warmup_steps=WARMUP)
    mean_theory = params.sigma2 if drift == "paper" else -0.5 * params.sigma2
    var_theory = params.sigma2
    rho = _linear_rho(params)
    samples = RUNS * (STEPS - WARMUP)
    tau_mean = INFLATION * (1 + rho) / (1 - rho)          # ~280 steps (paper drift)
    tau_var = INFLATION * (1 + rho**2) / (1 - rho**2)     # ~140 steps
    se_mean = math.sqrt(var_theory * tau_mean / samples)               # ~0.0031
    se_var = var_theory * math.sqrt(2.0 * tau_var / samples)           # ~5.8e-4 (Gaussian 4th moment)
    measured = result.channel_log_state
    print(f"{drift}/{scheme}: ln(x/I0) mean {measured['mean']:.5f} (theory {mean_theory:.5f}, "
          f"4 SE {4 * se_mean:.4f}), var {measured['var']:.5f} (theory {var_theory:.5f}, 4 SE {4 * se_var:.5f})")
    assert result.theory["mean"] == pytest.approx(mean_theory, rel=1e-15)
    assert result.theory["var"] == pytest.approx(var_theory, rel=1e-15)
    # The test can tell the two drifts apart: their means differ by 1.5 sigma^2 = 0.057.
    assert 4 * se_mean < 0.5 * 1.5 * params.sigma2
    assert_allclose(measured["mean"], mean_theory, atol=4 * se_mean, rtol=0)
    assert_allclose(measured["var"], var_theory, atol=4 * se_var, rtol=0)


@pytest.mark.parametrize("drift", ["paper", "lognormal"])
def test_lag_autocorrelation_at_tau_c(drift: str) -> None:
    """The lag-tau_c autocorrelation of open-loop x^p is near e^-1, but not exactly (docs/model.md Sec. 1).

    Also: ``lag_autocorrelation`` equals a direct numpy computation, and the lag-1 autocorrelation
    of ln x equals the linearised rho = 1 - c/x*^2 used for the effective sample sizes above
    (within 0.002: standard error ~2e-4 plus the non-linearity).
    """
    pytest.importorskip("fso_ros.models.photodetector")  # simulate(record=True) computes the irradiance
    scenario = _scenario(**{"channel.drift": drift})
    params = scenario.channel
    warm = 1000
    result = simulate(scenario, steps=5000, runs=40, open_loop=True, record=True, seed=5)
    x = result.traces["beam_position"][warm:] / params.c_p
    lag = int(round(params.tau_c / params.dt))
    measured = ch_mod.lag_autocorrelation(x, lag)
    centred = x - x.mean(axis=0)            # per-run centring, pooled over runs
    n, runs = x.shape
    covariance = np.einsum("ij,ij->", centred[lag:], centred[:-lag]) / ((n - lag) * runs)
    direct = covariance / (np.einsum("ij,ij->", centred, centred) / (n * runs))
    assert_allclose(measured, direct, rtol=1e-12)
    print(f"{drift}: lag-tau_c autocorrelation of x^p = {measured:.4f} (e^-1 = {math.exp(-1):.4f})")
    assert abs(measured - math.exp(-1.0)) < 0.15
    assert ch_mod.expected_lag_autocorrelation(params) == pytest.approx(math.exp(-1.0), rel=1e-15)
    lag1 = ch_mod.lag_autocorrelation(np.log(x), 1)
    assert_allclose(lag1, _linear_rho(params), atol=2e-3)


def test_lag_autocorrelation_rejects_bad_lag() -> None:
    with pytest.raises(ValueError):
        ch_mod.lag_autocorrelation(np.arange(10.0), 10)
    assert_allclose(ch_mod.lag_autocorrelation(np.array([1.0, -1.0] * 50), 1), -1.0, rtol=1e-12)


def test_implicit_solve_takes_two_iterations_on_the_paper_loop() -> None:
    """Halley's step (fso_ros.models.channel_step.implicit_iteration) from x lands within ~1e-7 of the
    root, and the second meets the tolerance: on the closed paper loop, at least 99 % of the steps
    end after two iterations (the Newton iteration it replaced needed three in ~85 %), none after
    more than three. The states, controls and noises are those of a recorded simulation."""
    from fso_ros import noise
    from fso_ros.models import channel_step

    steps = 5000
    result = simulate(PAPER, steps=steps, runs=1, record=True)
    ch = PAPER.channel
    x = result.traces["beam_position"][:, 0] / ch.c_p
    u = result.traces["control"][:, 0]
    w = noise.stream(PAPER.seed, noise.CHANNEL_STREAM, 0).standard_normal(steps)
    counts = np.zeros(5, dtype=int)
    for k in range(steps - 1):
        rhs, s, es = channel_step.implicit_start(x[k], u[k], w[k], ch.a_p, ch.b_p, ch.r_p)
        for iterations in range(1, 5):
            s, es, done = channel_step.implicit_iteration(s, es, rhs, ch.drift_gain, ch.log_center)
            if done:
                break
        assert done and es == x[k + 1], k  # the loop's own next state, to the bit
        counts[iterations] += 1
    assert counts[2] >= 0.99 * (steps - 1) and counts[4] == 0, counts
