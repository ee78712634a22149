r"""The compiled inner loop of the reference simulator (numba), and the channel steps it is made of.

One call of :func:`run_block` advances every run of a chunk over a block of steps: per step and
run, the feedback link (latency ring, losses from the link stream's uniforms), the control law
in the form the simulator needs it (every measurement arrives exactly ``L`` samples late or not at
all), the channel step of the configured scheme and the aperture step. The noise is drawn by numpy
from the run's own streams before the call (:mod:`fso_ros.noise`): the kernel only reads it, so the
streams are those of the nodes and of any earlier version.

Floating-point fidelity: the kernel performs, per run, the operations of the scalar paths the
nodes run (:func:`fso_ros.models.channel.step_scalar`, :class:`fso_ros.control_law.ScalarControlLaw`,
:class:`fso_ros.models.feedback_link.ScalarFeedbackLink`) in the same order, without fast-math
(no reassociation, no fused multiply-add), and ``math.log``/``math.exp`` are the C library's, as
in Python's :mod:`math`. test/test_loop_kernel.py checks the bits against those scalar paths.

The module is imported by the simulator and by the array channel steps only (not by the nodes):
importing numba and loading the compiled functions from numba's cache costs about a second.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from fso_ros.models.newton import NEWTON_MAX_ITERATIONS as _NEWTON_MAX_ITERATIONS
from fso_ros.models.newton import NEWTON_TOLERANCE as _NEWTON_TOLERANCE

#: :func:`run_block` status: a run's drift-implicit Newton solve did not converge.
NOT_CONVERGED = -1


@njit(cache=True, nogil=True)
def explicit_step(x: float, u: float, w: float, a_p: float, b_p: float, r_p: float, c: float,
                  m: float) -> float:  # pragma: no cover - compiled
    """Explicit Milstein (Euler--Maruyama) step of eq-1 for one run (``step_scalar``'s arithmetic)."""
    drift = c * (math.log(x) - m) / x
    return a_p * x - drift + b_p * u + r_p * w


@njit(cache=True, nogil=True)
def implicit_step(x: float, u: float, w: float, a_p: float, b_p: float, r_p: float, c: float,
                  m: float) -> float:  # pragma: no cover - compiled
    """Drift-implicit Milstein step of eq-1 for one run: :func:`~fso_ros.models.channel.step_scalar`'s
    Newton solve (predictor, clip, stopping rules) in the same order; NaN if it did not converge."""
    rhs = a_p * x + b_p * u + r_p * w
    # max(x, 1e-300), min(max(q, -2), 2) and max(1, |s|) as Python evaluates them (a NaN passes through)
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


@njit(cache=True, nogil=True)
def steps(x: np.ndarray, u: np.ndarray, w: np.ndarray, implicit: bool, a_p: float, b_p: float, r_p: float,
          c: float, m: float) -> np.ndarray:  # pragma: no cover - compiled
    """The channel step of every element of the (equal-length, 1-D) arrays."""
    out = np.empty(x.size)
    for j in range(x.size):
        if implicit:
            out[j] = implicit_step(x[j], u[j], w[j], a_p, b_p, r_p, c, m)
        else:
            out[j] = explicit_step(x[j], u[j], w[j], a_p, b_p, r_p, c, m)
    return out


@njit(cache=True, nogil=True)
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
        ``(link_latency + 1, runs)`` ring of the samples in flight (slot ``k % (L + 1)``).
    lost, held
        Counts of lost samples and of steps without a delivery (int64).
    closed, predict, law_latency, law, K_u
        The law: ``law = (k_p, k_l, a11, a12, a21, a22, b1, b2, x_star, u_star, c_p, c_l)``,
        ``K_u`` the gains of the past controls (``law_latency`` entries).
    base_p, base_l, base_sample, base_at, history
        The law's state (:class:`~fso_ros.control_law.ControlLaw`; ``history`` is
        ``(law_latency + 1, runs)``, slot ``k % (L + 1)``).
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
    a_p, b_p, r_p, c, m, c_p = channel[0], channel[1], channel[2], channel[3], channel[4], channel[5]
    a_l, r_l, c_l = aperture[0], aperture[1], aperture[2]
    k_p, k_l, a11, a12, a21, a22, b1, b2 = law[0], law[1], law[2], law[3], law[4], law[5], law[6], law[7]
    x_star, u_star, law_c_p, law_c_l = law[8], law[9], law[10], law[11]
    d, theta_star, x_op, region_p, region_l = output[0], output[1], output[2], output[3], output[4]
    unit_p, unit_l, law_unit_p, law_unit_l = c_p == 1.0, c_l == 1.0, law_c_p == 1.0, law_c_l == 1.0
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
                # FeedbackLink.transmit / HeldMeasurement.update for run j
                dropped = lossy and drops[j, i] < q
                if dropped:
                    lost[j] += 1
                slot = k % ring
                queue_theta[slot, j] = theta
                queue_alpha[slot, j] = alpha
                queue_lost[slot, j] = dropped
                if k < link_latency:
                    delivered = False
                else:
                    out = (k - link_latency) % ring
                    delivered = not queue_lost[out, j]
                    theta = queue_theta[out, j]
                    alpha = queue_alpha[out, j]
                if not delivered:
                    held[j] += 1
            u = 0.0
            if closed:
                # ControlLaw.step(delivered, theta, alpha) for run j (sample k - L or nothing)
                if delivered:
                    bp = (theta if law_unit_p else theta / law_c_p) - x_star
                    bl = alpha if law_unit_l else alpha / law_c_l
                    if predict:
                        base_sample[j] = k - law_latency
                        base_at[j] = k - law_latency
                elif predict:
                    target = k - law_latency
                    if base_at[j] < target:
                        before = target - 1
                        hu = 0.0 if before < 0 else history[before % size, j]
                        p = a11 * bp + a12 * bl + b1 * hu
                        bl = a21 * bp + a22 * bl + b2 * hu
                        bp = p
                        base_at[j] = target
                u_dev = -(k_p * bp + k_l * bl)
                for jj in range(law_latency):
                    sample = k - law_latency + jj
                    hu = 0.0 if sample < 0 else history[sample % size, j]
                    u_dev = u_dev - K_u[jj] * hu
                history[k % size, j] = u_dev
                u = u_star + u_dev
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
    return 0 if fail == n else fail + 1
