r"""Lognormal weak-turbulence channel state, eq. (2) with eqs. (3)-(4).

The channel state obeys the discretised Langevin equation

.. math::

    x^p_{k+1} = a^p x^p_k + \varphi(x^p_k)\,\Delta t + b^p u_k + r^p w^p_k,
    \qquad \varphi(x) = -\frac{K}{2\sigma^2 x}\left(\ln x - m\right),

with :math:`r^p = \sqrt{K\Delta t}` and :math:`K` of eq. (4). The
paper prints the drift without :math:`\Delta t` (a typo, docs/model.md Sec. 1) and with
:math:`m = \ln I_0`, whose stationary law is :math:`\ln(x/I_0) \sim N(\sigma^2,
\sigma^2)`; the ``lognormal`` drift uses :math:`m = \ln I_0 - 3\sigma^2/2`, whose
stationary law is eq. (1), :math:`\ln(x/I_0) \sim N(-\sigma^2/2, \sigma^2)`.

The noise is additive, so the Milstein correction
:math:`\tfrac12 g g' ((\Delta W)^2 - \Delta t)` vanishes: explicit Milstein is
Euler--Maruyama. The drift-implicit scheme solves one scalar equation per step
by Halley's method (Newton's far from the root), which keeps the state positive.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from fso_ros.config import ChannelParams
from fso_ros.errors import SimulationError

FloatArray = NDArray[np.float64]

# the one writing of the steps (re-exported here, where the nodes and the tests look for them)
from fso_ros.models.channel_step import explicit_step, implicit_step
from fso_ros.models.newton import NEWTON_MAX_ITERATIONS as _NEWTON_MAX_ITERATIONS


def drift_increment(x: FloatArray | float, params: ChannelParams) -> FloatArray:
    r"""The drift over one step, :math:`\varphi(x)\,\Delta t = -c(\ln x - m)/x` (eq. (2), eq. (3))."""
    x = np.asarray(x, dtype=float)
    return -params.drift_gain * (np.log(x) - params.log_center) / x


def stationary_log_moments(params: ChannelParams) -> tuple[float, float]:
    r"""Mean and variance of :math:`\ln(x^p/I_0)` under the stationary law of the drift in use.

    ``paper``: :math:`N(\sigma^2, \sigma^2)`; ``lognormal``: :math:`N(-\sigma^2/2, \sigma^2)` (eq. (1)).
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
    r"""Explicit Milstein (= Euler--Maruyama) step of eq. (2).

    .. math:: x_{k+1} = a^p x_k + \varphi(x_k)\Delta t + b^p u_k + r^p w_k

    Computed element by element with :func:`step_scalar`'s arithmetic (compiled; the simulator's
    own kernel), so an array step, a simulation and a node give the same bits.
    """
    return _compiled_steps(x, u, w, params, implicit=False)


def step_implicit(x: FloatArray, u: FloatArray | float, w: FloatArray | float,
                  params: ChannelParams) -> FloatArray:
    r"""Drift-implicit Milstein step of eq. (2).

    Solves :math:`z - \varphi(z)\Delta t = a^p x_k + b^p u_k + r^p w_k` for
    :math:`z = x_{k+1} > 0` by Halley's method (:func:`step_scalar` describes the iteration).
    Each element is solved
    on its own (:func:`step_scalar`'s iteration, compiled), so a run's result never depends on the
    other runs of a batch.

    Raises
    ------
    SimulationError
        If an element's solve does not converge.
    """
    out = _compiled_steps(x, u, w, params, implicit=True)
    if np.isnan(out).any():
        raise newton_failure(params)
    return out


def newton_failure(params: ChannelParams) -> SimulationError:
    """The error of a drift-implicit solve that did not converge."""
    return SimulationError(
        f"drift-implicit solve did not converge in {_NEWTON_MAX_ITERATIONS} iterations "
        f"(sigma2={params.sigma2:g}, tau_c={params.tau_c:g}, dt={params.dt:g})")


def step_scalar(x: float, u: float, w: float, params: ChannelParams) -> float:
    r""":func:`step_explicit` / :func:`step_implicit` for one run, in plain floats (the ROS node's path).

    Calls :func:`explicit_step` or :func:`implicit_step`, the functions the simulator's kernel
    (:mod:`fso_ros.loop_kernel`) compiles, so a node and the simulator run one writing of the
    step; the compiled code keeps the interpreter's arithmetic (no fast-math, the C library's
    ``log``/``exp``), which test/test_loop_kernel.py checks to the bit.

    The drift-implicit solve finds the root of :math:`G(z) = z + c(\ln z - m)/z - \text{rhs}`,
    equivalently of :math:`F(s) = e^s + c(s - m)e^{-s} - \text{rhs}`, :math:`s = \ln z`, strictly
    increasing under the dt bound the configuration checks. It keeps a pair :math:`(s, e^s)` exact to
    rounding. With :math:`N = e^s F`, :math:`D = e^s F' = z^2 G' > 0` and :math:`k = z^3 G'' = c(2(s - m) - 3)`,
    Halley's step in :math:`z` is :math:`z \leftarrow z(1 - Q)`,

    .. math:: Q = \frac{G/G'}{z\,(1 - G G''/(2 G'^2))} = \frac{2 N D}{2 D^2 - N k}

    (one division an iteration), taken where :math:`|N k| \le D^2` (the correction to Newton's step is
    at most a factor 2):

    * :math:`|Q| \le 10^{-3}`: the step, with :math:`s \leftarrow s + \ln(1 - Q)` by five terms of the
      series (no ``log``); it stops when :math:`|Q| \le \text{tol}` or when twice the asymptotic
      relative error of the new iterate, :math:`2|G''^2/(4G'^2) - G'''/(6G')|\,z^2 |Q|^3` (Halley's
      cubic convergence; :math:`z^4 G''' = c(11 - 6(s - m))`), is at most ``tol``
      (``tol`` :math:`= 10^{-14}\max(1, |s|)`, the original tolerance on :math:`s`);
    * :math:`10^{-3} < |Q| \le 0.5`: the step, then :math:`s = \ln z` (one ``log``);
    * otherwise (far from the root): Newton's step in :math:`s`, :math:`F/F'` clipped to :math:`\pm 2`,
      then :math:`e^s` (one ``exp``).

    From :math:`x` (the first pair is :math:`(\ln x, x)`) the first step lands close to the root,
    because :math:`G` is nearly linear in :math:`z`, and the second meets the tolerance: on the paper
    scenario 99.8 % of the steps take two iterations (Newton's method took three in 85 %), and a step
    costs the ``log`` of :math:`x`, one more ``log``, two divisions and no ``exp``.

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
    """The predefined autocorrelation at lag tau_c, ``exp(-1)``, that eq. (4)'s K aims at."""
    del params
    return math.exp(-1.0)
