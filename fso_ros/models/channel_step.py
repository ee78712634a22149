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
    r"""One iteration of the drift-implicit solve of :func:`implicit_step` from the pair :math:`(s, e^s)`:
    returns the next pair and whether it is the solution (then only ``e^s`` is updated).

    The one writing of the iteration and of its stopping rule (:func:`fso_ros.models.channel.step_scalar`
    describes both): :func:`implicit_step` loops over it, and the simulator's kernel
    (:mod:`fso_ros.loop_kernel`) runs the same iterations of several independent runs side by side.
    """
    # (s, es = e^s) is exact to rounding at every iteration; with z = e^s:
    es2 = es * es
    sm = s - m
    num = es2 + c * sm - rhs * es  # e^s F(s) = z G(z)
    den = es2 + c * (1.0 - sm)  # e^s F'(s) = z^2 G'(z) > 0
    k = c * (2.0 * sm - 3.0)  # z^3 G''(z)
    t = num * k  # Halley's term G G''/G'^2, times den^2
    if -den * den <= t <= den * den:
        # Halley in z: z - (G/G') / (1 - G G''/(2 G'^2)) = z(1 - Q), one division
        Q = 2.0 * num * den / (2.0 * den * den - t)
        if -1e-3 <= Q <= 1e-3:
            tol = _NEWTON_TOLERANCE * (abs(s) if abs(s) > 1.0 else 1.0)
            # twice the asymptotic relative error of the new iterate, |A| Q^3 with A = (G''/(2G'))^2 z^2 -
            # G'''/(6G') z^2 (z^4 G''' = c(11 - 6(s - m))), compared times den^2 (no division)
            a = abs(0.25 * k * k - c * (11.0 - 6.0 * sm) * den * (1.0 / 6.0))
            done = abs(Q) <= tol or 2.0 * a * abs(Q * Q * Q) <= tol * den * den
            es = es - es * Q
            if done:
                return s, es, True
            # ln(1 - Q) to five terms (remainder Q^6/6 < 2e-19)
            s = s - Q * (1.0 + Q * (0.5 + Q * (1.0 / 3.0 + Q * (0.25 + Q * 0.2))))
            return s, es, False
        if -0.5 <= Q <= 0.5:
            # Halley in z, then the exact logarithm (the first iteration of a usual step)
            es = es - es * Q
            return math.log(es), es, False
    # far from the root (or NaN, which passes through): Newton in s, steps clipped to +-2
    q = num / den
    ds = -2.0 if -2.0 > q else q
    ds = 2.0 if 2.0 < ds else ds
    s = s - ds
    return s, math.exp(s), False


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
