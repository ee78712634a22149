r"""The channel steps of eq. (2) for one run in plain floats: the one writing of the explicit and the
drift-implicit step.

:func:`fso_ros.models.channel.step_scalar` (the transmitter/channel node) calls them, and the
simulator's kernel (:mod:`fso_ros.loop_kernel`) compiles these same functions with numba; they are
written for both (plain floats, no numpy, comparisons that let a NaN through). They live apart from
:mod:`fso_ros.models.channel` because the kernel, which the channel's array steps call, imports them.
"""

from __future__ import annotations

import math

from fso_ros.models.newton import NEWTON_MAX_ITERATIONS as _NEWTON_MAX_ITERATIONS
from fso_ros.models.newton import NEWTON_TOLERANCE as _NEWTON_TOLERANCE


def explicit_step(x: float, u: float, w: float, a_p: float, b_p: float, r_p: float, c: float,
                  m: float) -> float:
    r"""Explicit Milstein (Euler--Maruyama) step of eq. (2) for one run, in plain floats.

    .. math:: x_{k+1} = a^p x_k - c(\ln x_k - m)/x_k + b^p u_k + r^p w_k

    The one writing of the step: :func:`fso_ros.models.channel.step_scalar` (the nodes) calls it, and
    :mod:`fso_ros.loop_kernel` compiles this same function for the simulator. ``c`` is the drift
    gain, ``m`` the log centre (:class:`~fso_ros.config.ChannelParams`).
    """
    drift = c * (math.log(x) - m) / x
    return a_p * x - drift + b_p * u + r_p * w


def implicit_start(x: float, u: float, w: float, a_p: float, b_p: float, r_p: float) -> tuple[float, float, float]:
    r"""The start of the drift-implicit solve of :func:`implicit_step`: ``(rhs, s, e^s)`` with
    :math:`\text{rhs} = a^p x + b^p u + r^p w` and the first pair :math:`(\ln x, x)` (``x`` floored at
    1e-300; a NaN passes through)."""
    rhs = a_p * x + b_p * u + r_p * w
    es = 1e-300 if 1e-300 > x else x
    return rhs, math.log(es), es


def implicit_iteration(s: float, es: float, rhs: float, c: float, m: float) -> tuple[float, float, bool]:
    r"""One Newton iteration of the drift-implicit solve of :func:`implicit_step` from the pair
    :math:`(s, e^s)`: returns the next pair and whether it is the solution (then only ``e^s`` is updated).

    The one writing of the iteration and of its stopping rule (:func:`fso_ros.models.channel.step_scalar`
    describes both): :func:`implicit_step` loops over it, and the simulator's kernel
    (:mod:`fso_ros.loop_kernel`) runs the same iterations of several independent runs side by side.
    """
    # (s, es = e^s) is exact to rounding at every iteration
    es2 = es * es
    den = es2 + c * (1.0 - (s - m))  # e^s F'(s), = z^2 G'(z) at z = e^s
    q = (es2 + c * (s - m) - rhs * es) / den  # F(s)/F'(s), = G(z)/(z G'(z))
    if -1e-3 <= q <= 1e-3:
        # Newton in z: z - G/G' = z(1 - q); ln(1 - q) to five terms (remainder q^6/6 < 2e-19)
        tol = _NEWTON_TOLERANCE * (abs(s) if abs(s) > 1.0 else 1.0)
        # |G''/G'| dz^2 / z: twice the asymptotic relative error of the new iterate
        done = abs(q) <= tol or c * abs(2.0 * (s - m) - 3.0) * q * q <= tol * den
        es = es - es * q
        if done:
            return s, es, True
        s = s - q * (1.0 + q * (0.5 + q * (1.0 / 3.0 + q * (0.25 + q * 0.2))))
    elif -0.5 <= q <= 0.5:
        # Newton in z, then the exact logarithm (the first iteration of a usual step)
        es = es - es * q
        s = math.log(es)
    else:
        # far from the root (or NaN, which passes through): Newton in s, steps clipped to +-2
        ds = -2.0 if -2.0 > q else q
        ds = 2.0 if 2.0 < ds else ds
        s = s - ds
        es = math.exp(s)
    return s, es, False


def implicit_step(x: float, u: float, w: float, a_p: float, b_p: float, r_p: float, c: float,
                  m: float) -> float:
    r"""Drift-implicit Milstein step of eq. (2) for one run, in plain floats; NaN if the solve failed.

    The one writing of the solve (see :func:`fso_ros.models.channel.step_scalar` for the iteration and its
    stopping rules): :func:`implicit_start`, then at most ``NEWTON_MAX_ITERATIONS`` of
    :func:`implicit_iteration`. ``step_scalar`` calls it and raises on NaN, and
    :mod:`fso_ros.loop_kernel` compiles these same functions. They are written for both
    interpreters: plain floats, and comparisons that let a NaN pass through (``1e-300 if 1e-300 > x
    else x`` rather than ``max``), so that a NaN state ends as a failed solve in both.
    """
    rhs, s, es = implicit_start(x, u, w, a_p, b_p, r_p)
    for _ in range(_NEWTON_MAX_ITERATIONS):
        s, es, done = implicit_iteration(s, es, rhs, c, m)
        if done:
            return es
    return math.nan
