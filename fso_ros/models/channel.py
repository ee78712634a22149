r"""Lognormal weak-turbulence channel state, eq-1 with autocorrelation-eq-2/3.

The channel state obeys the discretised Langevin equation

.. math::

    x^p_{k+1} = a^p x^p_k + \varphi(x^p_k)\,\Delta t + b^p u_k + r^p w^p_k,
    \qquad \varphi(x) = -\frac{K}{2\sigma^2 x}\left(\ln x - m\right),

with :math:`r^p = \sqrt{K\Delta t}` and :math:`K` of autocorrelation-eq-3. The
paper prints the drift without :math:`\Delta t` (a typo, docs/model.md Sec. 1) and with
:math:`m = \ln I_0`, whose stationary law is :math:`\ln(x/I_0) \sim N(\sigma^2,
\sigma^2)`; the ``lognormal`` drift uses :math:`m = \ln I_0 - 3\sigma^2/2`, whose
stationary law is eq-aa, :math:`\ln(x/I_0) \sim N(-\sigma^2/2, \sigma^2)`.

The noise is additive, so the Milstein correction
:math:`\tfrac12 g g' ((\Delta W)^2 - \Delta t)` vanishes: explicit Milstein is
Euler--Maruyama. The drift-implicit scheme solves one scalar equation per step
by Newton's method in :math:`s = \ln x`, which keeps the state positive.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from fso_ros.config import ChannelParams
from fso_ros.errors import SimulationError

FloatArray = NDArray[np.float64]

from fso_ros.models.newton import NEWTON_MAX_ITERATIONS as _NEWTON_MAX_ITERATIONS
from fso_ros.models.newton import NEWTON_TOLERANCE as _NEWTON_TOLERANCE


def drift_increment(x: FloatArray | float, params: ChannelParams) -> FloatArray:
    r"""The drift over one step, :math:`\varphi(x)\,\Delta t = -c(\ln x - m)/x` (eq-1, eq-2)."""
    x = np.asarray(x, dtype=float)
    return -params.drift_gain * (np.log(x) - params.log_center) / x


def stationary_log_moments(params: ChannelParams) -> tuple[float, float]:
    r"""Mean and variance of :math:`\ln(x^p/I_0)` under the stationary law of the drift in use.

    ``paper``: :math:`N(\sigma^2, \sigma^2)`; ``lognormal``: :math:`N(-\sigma^2/2, \sigma^2)` (eq-aa).
    Both hold for the continuous-time SDE with :math:`a^p = 1`, :math:`u = 0`.
    """
    mean = params.sigma2 if params.drift == "paper" else -0.5 * params.sigma2
    return mean, params.sigma2


def _compiled_steps(x: FloatArray, u: FloatArray | float, w: FloatArray | float, params: ChannelParams,
                    implicit: bool) -> FloatArray:
    """Every element's step by the simulator's compiled kernel (:mod:`fso_ros.loop_kernel`)."""
    from fso_ros import loop_kernel  # numba: imported by the array paths only, never by the nodes

    xb, ub, wb = np.broadcast_arrays(np.asarray(x, dtype=float), np.asarray(u, dtype=float),
                                     np.asarray(w, dtype=float))
    flat = [np.ascontiguousarray(v).ravel() for v in (xb, ub, wb)]
    out = loop_kernel.steps(flat[0], flat[1], flat[2], implicit, params.a_p, params.b_p, params.r_p,
                            params.drift_gain, params.log_center)
    return out.reshape(xb.shape)


def step_explicit(x: FloatArray, u: FloatArray | float, w: FloatArray | float,
                  params: ChannelParams) -> FloatArray:
    r"""Explicit Milstein (= Euler--Maruyama) step of eq-1.

    .. math:: x_{k+1} = a^p x_k + \varphi(x_k)\Delta t + b^p u_k + r^p w_k

    Computed element by element with :func:`step_scalar`'s arithmetic (compiled; the simulator's
    own kernel), so an array step, a simulation and a node give the same bits.
    """
    return _compiled_steps(x, u, w, params, implicit=False)


def step_implicit(x: FloatArray, u: FloatArray | float, w: FloatArray | float,
                  params: ChannelParams) -> FloatArray:
    r"""Drift-implicit Milstein step of eq-1.

    Solves :math:`z - \varphi(z)\Delta t = a^p x_k + b^p u_k + r^p w_k` for
    :math:`z = x_{k+1} > 0` by Newton's method on
    :math:`F(s) = e^s + c(s - m)e^{-s} - \text{rhs}`, :math:`s = \ln z`, which is
    strictly increasing under the dt bound checked by the configuration. Each element is solved
    on its own (:func:`step_scalar`'s iteration, compiled), so a run's result never depends on the
    other runs of a batch.

    Raises
    ------
    SimulationError
        If an element's Newton solve does not converge.
    """
    out = _compiled_steps(x, u, w, params, implicit=True)
    if np.isnan(out).any():
        raise newton_failure(params)
    return out


def newton_failure(params: ChannelParams) -> SimulationError:
    """The error of a drift-implicit Newton solve that did not converge."""
    return SimulationError(
        f"drift-implicit Newton solve did not converge in {_NEWTON_MAX_ITERATIONS} iterations "
        f"(sigma2={params.sigma2:g}, tau_c={params.tau_c:g}, dt={params.dt:g})")


def explicit_step(x: float, u: float, w: float, a_p: float, b_p: float, r_p: float, c: float,
                  m: float) -> float:
    r"""Explicit Milstein (Euler--Maruyama) step of eq-1 for one run, in plain floats.

    .. math:: x_{k+1} = a^p x_k - c(\ln x_k - m)/x_k + b^p u_k + r^p w_k

    The one writing of the step: :func:`step_scalar` (the nodes) calls it, and
    :mod:`fso_ros.loop_kernel` compiles this same function for the simulator. ``c`` is the drift
    gain, ``m`` the log centre (:class:`~fso_ros.config.ChannelParams`).
    """
    drift = c * (math.log(x) - m) / x
    return a_p * x - drift + b_p * u + r_p * w


def implicit_step(x: float, u: float, w: float, a_p: float, b_p: float, r_p: float, c: float,
                  m: float) -> float:
    r"""Drift-implicit Milstein step of eq-1 for one run, in plain floats; NaN if the solve failed.

    The one writing of the solve (see :func:`step_scalar` for the iteration and its stopping
    rules): :func:`step_scalar` calls it and raises on NaN, and :mod:`fso_ros.loop_kernel`
    compiles this same function. It is written for both interpreters: plain floats, and
    comparisons that let a NaN pass through (``1e-300 if 1e-300 > x else x`` rather than
    ``max``), so that a NaN state ends as a failed solve in both.
    """
    rhs = a_p * x + b_p * u + r_p * w
    xs = 1e-300 if 1e-300 > x else x
    s = math.log(xs)
    es = xs
    d = (rhs - c * (s - m) / xs - xs) / xs
    if abs(d) < 0.1:
        s = s + d * (1.0 - d * (0.5 - d * (1.0 / 3.0 - d * 0.25)))
        es = xs + xs * d
    exact = False
    for _ in range(_NEWTON_MAX_ITERATIONS):
        if exact:
            es = math.exp(s)
        ems = 1.0 / es
        f = es + c * (s - m) * ems - rhs
        fprime = es + c * ems * (1.0 - (s - m))
        q = f / fprime
        ds = -2.0 if -2.0 > q else q
        ds = 2.0 if 2.0 < ds else ds
        s_old = s
        s = s - ds
        if exact:
            tol = _NEWTON_TOLERANCE * (abs(s) if abs(s) > 1.0 else 1.0)
            done = abs(ds) <= tol
            if not done and abs(ds) <= 1e-3:
                fsecond = es - c * ems * (2.0 - (s_old - m))
                done = abs(fsecond) * ds * ds <= tol * abs(fprime)
            if done:
                # e^s = e^{s_old} e^{-ds}: for |ds| <= 2e-6 three terms of the series are exact to
                # rounding (the remainder ds^3/6 is below 2e-18), which saves an exp
                return es * (1.0 - ds * (1.0 - 0.5 * ds)) if abs(ds) <= 2e-6 else math.exp(s)
        exact = True
    return math.nan


def step_scalar(x: float, u: float, w: float, params: ChannelParams) -> float:
    r""":func:`step_explicit` / :func:`step_implicit` for one run, in plain floats (the ROS node's path).

    Calls :func:`explicit_step` or :func:`implicit_step`, the functions the simulator's kernel
    (:mod:`fso_ros.loop_kernel`) compiles, so a node and the simulator run one writing of the
    step; the compiled code keeps the interpreter's arithmetic (no fast-math, the C library's
    ``log``/``exp``), which test/test_loop_kernel.py checks to the bit.

    The drift-implicit solve (Newton in :math:`s = \ln z` on :math:`F(s) = e^s + c(s - m)e^{-s} -
    \text{rhs}`, steps clipped to :math:`\pm 2`):

    * starts from the explicit-Euler predictor :math:`z_0 = \text{rhs} + \varphi(x)\Delta t = x(1 + d)`,
      :math:`s_0 = \ln x + \ln(1 + d)` with four terms of the series when :math:`|d| < 0.1`
      (else :math:`s_0 = \ln x`), and takes :math:`z_0` (or :math:`x`) for :math:`e^{s_0}` in its
      first iteration, which therefore needs no ``exp`` and never ends the solve;
    * stops when the step of an exact iteration satisfies :math:`|\Delta s| \le \text{tol}`
      (``tol`` :math:`= 10^{-14}\max(1, |s|)`, the original rule), or when the quadratic
      convergence bound of Newton's method, :math:`|F''/F'|\,\Delta s^2` (twice the asymptotic
      error :math:`\tfrac12|F''/F'|\Delta s^2` of the new iterate), is at most ``tol`` with
      :math:`|\Delta s| \le 10^{-3}`: the same tolerance on the solution, usually one iteration
      earlier (2.2 iterations a step instead of 4.2 on the paper scenario, one of them without
      ``exp``);
    * returns :math:`z = e^{s_\text{old}}(1 - \Delta s + \Delta s^2/2)` when
      :math:`|\Delta s| \le 2\cdot 10^{-6}` (the series' remainder is below :math:`2\cdot 10^{-18}`
      relative), else :math:`e^s`.

    Raises
    ------
    SimulationError
        If the drift-implicit solve does not converge.
    """
    if params.scheme == "explicit":
        return explicit_step(x, u, w, params.a_p, params.b_p, params.r_p, params.drift_gain, params.log_center)
    z = implicit_step(x, u, w, params.a_p, params.b_p, params.r_p, params.drift_gain, params.log_center)
    if math.isnan(z):
        raise newton_failure(params)
    return z


def channel_step(x: FloatArray, u: FloatArray | float, w: FloatArray | float,
                 params: ChannelParams) -> FloatArray:
    """One step of the scheme selected by ``params.scheme`` (``explicit`` or ``implicit``)."""
    if params.scheme == "implicit":
        return step_implicit(x, u, w, params)
    return step_explicit(x, u, w, params)


def check_positive(x_next: FloatArray, step: int, params: ChannelParams) -> None:
    """Refuse a state that left the domain ``x^p > 0`` of the drift (or became non-finite).

    Raises
    ------
    SimulationError
        Naming the step and the parameters, with the likely remedy.
    """
    x_next = np.asarray(x_next)
    if np.all(x_next > 0.0) and np.all(np.isfinite(x_next)):
        return
    bad = x_next[~((x_next > 0.0) & np.isfinite(x_next))]
    value = float(bad.flat[0])
    raise SimulationError(
        f"channel state x^p = {value:.6g} <= 0 (or non-finite) at step {step} with scheme "
        f"'{params.scheme}', dt = {params.dt:g} s, tau_c = {params.tau_c:g} s, sigma2 = {params.sigma2:g}, "
        f"I0 = {params.I0:g}: the drift ln(x)/x is undefined there; reduce sampling.dt or use "
        "channel.scheme: implicit", step=step)


def lag_autocorrelation(x: FloatArray, lag: int) -> float:
    """Sample autocorrelation of a 1-D (or per-column 2-D) series at ``lag`` samples."""
    x = np.asarray(x, dtype=float)
    if x.ndim == 1:
        x = x[:, None]
    if not 0 < lag < x.shape[0]:
        raise ValueError(f"lag must be in (0, {x.shape[0]}), got {lag}")
    centred = x - x.mean(axis=0)
    num = np.mean(centred[lag:] * centred[:-lag])
    den = np.mean(centred * centred)
    return float(num / den)


def expected_lag_autocorrelation(params: ChannelParams) -> float:
    """The predefined autocorrelation at lag tau_c, ``exp(-1)``, that eq-3's K aims at."""
    del params
    return math.exp(-1.0)
