r"""The compiled inner loop of the reference simulator (numba), made of the nodes' own step functions.

One call of :func:`run_block` advances every run of a chunk over a block of steps: per step and
run, the feedback link (:func:`~fso_ros.models.feedback_link.link_transmit`, losses from the link
stream's uniforms), the control law (:func:`~fso_ros.control_law.law_step`), the channel step of
the configured scheme (:func:`~fso_ros.models.channel_step.explicit_step` /
:func:`~fso_ros.models.channel_step.implicit_step`) and the aperture step. Those functions are written
once, in the pure modules, in plain values; the nodes call them through
:func:`~fso_ros.models.channel.step_scalar`, :class:`~fso_ros.control_law.ScalarControlLaw` and
:class:`~fso_ros.models.feedback_link.ScalarFeedbackLink`, and this module compiles the same
functions with ``numba.njit``. The noise is drawn by numpy from the run's own streams before the
call (:mod:`fso_ros.noise`): the kernel only reads it, so the streams are those of the nodes.

Floating-point fidelity: compiled without fast-math (no reassociation, no fused multiply-add), with
the C library's ``math.log``/``math.exp`` as in Python's :mod:`math`, the functions give the
interpreter's bits; test/test_loop_kernel.py checks them against the nodes' scalar paths.

numba's on-disk cache keys a function by its own file only, not by the files of the functions it
calls: :func:`run_block` and :func:`steps` therefore carry a digest of the compiled functions'
sources (a closure variable, part of numba's cache key), so that an edit of the channel, the law or
the link recompiles them instead of loading a stale kernel.

The module is imported by the simulator and by the array channel steps only (not by the nodes):
importing numba and loading the compiled functions from numba's cache costs about a second.
"""

from __future__ import annotations

import hashlib
import inspect
import math
import types
from typing import Any, Callable

import numpy as np
from numba import njit

from fso_ros import control_law as _law
from fso_ros.models import channel_step as _channel
from fso_ros.models import feedback_link as _link
from fso_ros.models import newton as _newton

#: :func:`run_block` status: a run's drift-implicit Newton solve did not converge.
NOT_CONVERGED = -1

_PLAIN = (_channel.explicit_step, _channel.implicit_step, _law.control_at, _law.advance_base, _law.deviation,
          _law.law_output, _law.law_step, _link.link_transmit)


def _digest() -> int:
    """A digest of the compiled plain functions' sources and of the constants they read."""
    h = hashlib.sha256()
    for fn in _PLAIN:
        h.update(inspect.getsource(fn).encode())
    h.update(repr((_newton.NEWTON_MAX_ITERATIONS, _newton.NEWTON_TOLERANCE, _law.EVENT_NONE, _law.EVENT_PREDICTED,
                   _law.EVENT_TOO_OLD)).encode())
    return int.from_bytes(h.digest()[:7], "little")


_DIGEST = _digest()


def _jit(fn: Callable[..., Any], **calls: Any) -> Any:
    """``fn`` compiled (cached under its own file) and inlined where it is called (numba's
    ``inline="always"``: no call, no reference counting of the arrays it receives); ``calls`` name
    the compiled versions of the plain functions it calls (numba cannot call an interpreted one)."""
    if calls:
        scope = dict(fn.__globals__)
        scope.update(calls)
        clone = types.FunctionType(fn.__code__, scope, fn.__name__, fn.__defaults__, fn.__closure__)
        clone.__qualname__, clone.__module__, clone.__doc__ = fn.__qualname__, fn.__module__, fn.__doc__
        fn = clone
    return njit(cache=True, nogil=True, inline="always")(fn)


# the pure modules' functions, compiled
explicit_step = _jit(_channel.explicit_step)
implicit_step = _jit(_channel.implicit_step)
control_at = _jit(_law.control_at)
advance_base = _jit(_law.advance_base, control_at=control_at)
deviation = _jit(_law.deviation)
law_output = _jit(_law.law_output, control_at=control_at)
law_step = _jit(_law.law_step, control_at=control_at, advance_base=advance_base, deviation=deviation,
                law_output=law_output)
link_transmit = _jit(_link.link_transmit)


def _steps(digest: int) -> Callable[..., Any]:
    def steps(x: np.ndarray, u: np.ndarray, w: np.ndarray, implicit: bool, a_p: float, b_p: float, r_p: float,
              c: float, m: float) -> np.ndarray:  # pragma: no cover - compiled
        """The channel step of every element of the (equal-length, 1-D) arrays."""
        out = np.empty(x.size)
        if digest < 0:  # never: keeps the sources' digest in numba's cache key
            return out
        for j in range(x.size):
            if implicit:
                out[j] = implicit_step(x[j], u[j], w[j], a_p, b_p, r_p, c, m)
            else:
                out[j] = explicit_step(x[j], u[j], w[j], a_p, b_p, r_p, c, m)
        return out

    return steps


steps = njit(cache=True, nogil=True)(_steps(_DIGEST))


def _run_block(digest: int) -> Callable[..., Any]:
    def run_block(n: int, k0: int, x_p: np.ndarray, x_l: np.ndarray, w_p: np.ndarray, w_l: np.ndarray,
                  drops: np.ndarray, channel: np.ndarray, implicit: bool, aperture: np.ndarray,
                  ideal: bool, link_latency: int, q: float, queue_theta: np.ndarray, queue_alpha: np.ndarray,
                  queue_lost: np.ndarray, lost: np.ndarray, held: np.ndarray,
                  closed: bool, predict: bool, law_latency: int, law: np.ndarray, K_u: np.ndarray,
                  base_p: np.ndarray, base_l: np.ndarray, base_sample: np.ndarray, base_at: np.ndarray,
                  history: np.ndarray, output: np.ndarray, first: int, outside: np.ndarray, bad_value: np.ndarray,
                  xp_out: np.ndarray, xl_out: np.ndarray, u_out: np.ndarray, y_out: np.ndarray) -> int:  # pragma: no cover - compiled
        """Advance every run over steps ``k0 .. k0 + n - 1``; the state arrays are updated in place.

        Parameters (arrays over runs unless stated)
        -------------------------------------------
        x_p, x_l
            Channel and aperture states at step ``k0`` (in: the block's first state; out: the next).
        w_p, w_l, drops
            ``(runs, >= n)``: row ``j`` holds the next normals of run ``j``'s channel and aperture
            streams and uniforms of its link stream (``drops`` is read only when ``q > 0``).
        channel
            ``(a_p, b_p, r_p, drift_gain, log_center, c_p)``; ``aperture``: ``(a_l, r_l, c_l)``.
        ideal, link_latency, q
            The feedback link (ideal: the controller sees sample ``k`` at ``k``, no bookkeeping).
        queue_theta, queue_alpha, queue_lost
            ``(runs * (link_latency + 1),)``: run ``j``'s ring of the samples in flight
            (:func:`~fso_ros.models.feedback_link.link_transmit`, offset ``j * (link_latency + 1)``).
        lost, held
            Counts of lost samples and of steps without a delivery (int64).
        closed, predict, law_latency, law, K_u
            The law: ``law = (k_p, k_l, a11, a12, a21, a22, b1, b2, x_star, u_star, c_p, c_l)``,
            ``K_u`` the gains of the past controls (``law_latency`` entries).
        base_p, base_l, base_sample, base_at, history
            The law's state (:func:`~fso_ros.control_law.law_step`; ``history`` is
            ``(runs * (law_latency + 1),)``, run ``j``'s ring at offset ``j * (law_latency + 1)``).
        output, first, outside
            ``output = (d, theta_star, x_star, region_p, region_l)``: the pointing error
            :math:`y = d(c^p x^p - c^l x^l - \\theta^*)` of every step goes to ``y_out``, and
            ``outside[0]`` counts the samples of rows ``first ..`` outside the region where H holds
            (deviation state recovered from the positions as :func:`~fso_ros.models.plant.deviation_state`).
        bad_value
            ``bad_value[0]`` receives the offending ``x^p`` when the block stops early.
        xp_out, xl_out, u_out, y_out
            ``(runs, >= n)``: columns ``0 .. n - 1`` of row ``j`` receive run ``j``'s states at each
            step, the control applied at it and its pointing error.

        Returns
        -------
        int
            0, or ``i + 1`` if some ``x^p`` is not ``> 0`` after step ``k0 + i`` (the earliest such
            step over the runs; the runs stop there, their states are then meaningless), or
            :data:`NOT_CONVERGED`.
        """
        runs = x_p.size
        if digest < 0:  # never: keeps the sources' digest in numba's cache key
            return NOT_CONVERGED
        a_p, b_p, r_p, c, m, c_p = channel[0], channel[1], channel[2], channel[3], channel[4], channel[5]
        a_l, r_l, c_l = aperture[0], aperture[1], aperture[2]
        # by value: the compiler keeps them in registers across the stores to the state arrays
        law_t = (law[0], law[1], law[2], law[3], law[4], law[5], law[6], law[7], law[8], law[9], law[10], law[11])
        d, theta_star, x_op, region_p, region_l = output[0], output[1], output[2], output[3], output[4]
        unit_p, unit_l = c_p == 1.0, c_l == 1.0
        ring = link_latency + 1
        size = law_latency + 1
        lossy = q > 0.0
        fail = n  # the earliest step (in the block) after which some x^p is not > 0
        for j in range(runs):
            # run j over the block (runs are independent: only the first failing step couples them)
            xp = x_p[j]
            xl = x_l[j]
            bp = base_p[j]
            bl = base_l[j]
            bs = base_sample[j]
            ba = base_at[j]
            for i in range(min(n, fail)):
                k = k0 + i
                xp_out[j, i] = xp
                xl_out[j, i] = xl
                theta = c_p * xp
                alpha = c_l * xl
                y_out[j, i] = d * (theta - alpha - theta_star)
                if i >= first:
                    # x / 1.0 is x exactly: the division is skipped for the paper's unit gains
                    dev_p = (theta if unit_p else theta / c_p) - x_op
                    dev_l = alpha if unit_l else alpha / c_l
                    if not (abs(dev_p) <= region_p and abs(dev_l) <= region_l):
                        outside[0] += 1
                delivered = True
                if not ideal:
                    # ScalarFeedbackLink.transmit for run j
                    dropped = lossy and drops[j, i] < q
                    if dropped:
                        lost[j] += 1
                    delivered, theta, alpha = link_transmit(k, theta, alpha, dropped, link_latency, queue_theta,
                                                            queue_alpha, queue_lost, j * ring)
                    if not delivered:
                        held[j] += 1
                u = 0.0
                if closed:
                    # ScalarControlLaw.step(delivered, theta, alpha) for run j: law_step's case of a
                    # measurement of sample k - L or none (its own functions; law_step's branches for
                    # the ages of real time compile to slower code)
                    off = j * size
                    if delivered:
                        bp, bl = deviation(theta, alpha, law_t)
                        if predict:
                            bs = k - law_latency
                            ba = k - law_latency
                    elif predict:
                        bp, bl, ba = advance_base(k, law_latency, bp, bl, ba, history, off, size, law_t)
                    u = law_output(k, law_latency, bp, bl, history, off, size, law_t, K_u)
                u_out[j, i] = u
                if implicit:
                    z = implicit_step(xp, u, w_p[j, i], a_p, b_p, r_p, c, m)
                    if math.isnan(z):
                        return NOT_CONVERGED
                else:
                    z = explicit_step(xp, u, w_p[j, i], a_p, b_p, r_p, c, m)
                xp = z
                xl = a_l * xl + r_l * w_l[j, i]
                if not z > 0.0:
                    # earliest failing step; at a tie the lowest run (processed first) names the value
                    fail = i
                    bad_value[0] = z
                    break
            x_p[j] = xp
            x_l[j] = xl
            base_p[j] = bp
            base_l[j] = bl
            base_sample[j] = bs
            base_at[j] = ba
        return 0 if fail == n else fail + 1

    return run_block


run_block = njit(cache=True, nogil=True)(_run_block(_DIGEST))
