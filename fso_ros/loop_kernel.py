r"""The compiled inner loop of the reference simulator (numba), made of the nodes' own step functions.

One call of :func:`run_block` advances every run of a chunk over a block of steps: per step and
run, the feedback link (:func:`~fso_ros.models.feedback_link.link_transmit`, losses from the link
stream's uniforms), the control law (:func:`~fso_ros.control_law.law_step`), the channel step of
the configured scheme (:func:`~fso_ros.models.channel_step.explicit_step` /
:func:`~fso_ros.models.channel_step.implicit_step`) and the aperture step. Those functions are written
once, in the pure modules, in plain values; the nodes call them through
:func:`~fso_ros.models.channel.step_scalar`, :class:`~fso_ros.control_law.ScalarControlLaw` and
:class:`~fso_ros.models.feedback_link.ScalarFeedbackLink`, and this module compiles the same
functions with ``numba.njit``. The noise is drawn from the run's own streams (:mod:`fso_ros.noise`)
before the call, by :func:`fill_normals` / :func:`fill_uniforms` (numba's implementation of numpy's
``Generator`` methods on the same bit generators: numpy's numbers, at about twice numpy's rate); the
kernel only reads it, so the streams are those of the nodes.

Speed: a step of one run waits on the last (the channel step's ``log`` and divisions form a chain of
latencies), so the kernel advances :data:`LANES` runs side by side: their channel steps are written
one after the other, and the drift-implicit solves run their iterations interleaved
(:func:`~fso_ros.models.channel_step.implicit_start`, then iteration ``t`` of each run in turn,
:func:`~fso_ros.models.channel_step.implicit_iteration`, the functions
:func:`~fso_ros.models.channel_step.implicit_step` is made of), so that the processor overlaps
independent runs. Each run still performs its own operations in its own order: the lanes change
the bits of nothing. The moments of the pointing error and of :math:`\ln x^p` are taken in the kernel
as well, per run and block (two passes over the block, then Chan et al.'s merge,
:func:`fso_ros.numerics.chan_merge`), so that no block of states is written unless it is recorded.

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
from fso_ros import numerics as _numerics
from fso_ros.models import channel_step as _channel
from fso_ros.models import feedback_link as _link
from fso_ros.models import newton as _newton
from fso_ros.models.newton import NEWTON_MAX_ITERATIONS

#: :func:`run_block` status: a run's drift-implicit solve did not converge.
NOT_CONVERGED = -1

_PLAIN = (_channel.explicit_step, _channel.implicit_start, _channel.implicit_iteration, _channel.implicit_step,
          _law.control_at, _law.advance_base, _law.deviation,
          _law.law_output, _law.law_step, _link.link_transmit, _numerics.chan_merge)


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
implicit_start = _jit(_channel.implicit_start)
implicit_iteration = _jit(_channel.implicit_iteration)
implicit_step = _jit(_channel.implicit_step, implicit_start=implicit_start, implicit_iteration=implicit_iteration)
control_at = _jit(_law.control_at)
advance_base = _jit(_law.advance_base, control_at=control_at)
deviation = _jit(_law.deviation)
law_output = _jit(_law.law_output, control_at=control_at)
law_step = _jit(_law.law_step, control_at=control_at, advance_base=advance_base, deviation=deviation,
                law_output=law_output)
link_transmit = _jit(_link.link_transmit)
chan_merge = _jit(_numerics.chan_merge)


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


#: Runs one call of :func:`run_block` advances side by side (lanes): their channel steps are written
#: out one after the other in straight-line code, so that the processor overlaps the ``log`` and the
#: divisions of independent runs instead of waiting on one run's chain (each step needs the last).
LANES = 4


def _run_block(digest: int) -> Callable[..., Any]:
    def run_block(n: int, k0: int, x_p: np.ndarray, x_l: np.ndarray, w_p: np.ndarray, w_l: np.ndarray,
                  drops: np.ndarray, channel: np.ndarray, implicit: bool, aperture: np.ndarray,
                  ideal: bool, link_latency: int, q: float, queue_theta: np.ndarray, queue_alpha: np.ndarray,
                  queue_lost: np.ndarray, lost: np.ndarray, held: np.ndarray,
                  closed: bool, predict: bool, law_latency: int, law: np.ndarray, K_u: np.ndarray,
                  base_p: np.ndarray, base_l: np.ndarray, base_sample: np.ndarray, base_at: np.ndarray,
                  history: np.ndarray, output: np.ndarray, first: int, outside: np.ndarray, bad_value: np.ndarray,
                  moments: np.ndarray, record: bool, xp_out: np.ndarray, xl_out: np.ndarray, u_out: np.ndarray,
                  y_out: np.ndarray) -> int:  # pragma: no cover - compiled
        """Advance every run over steps ``k0 .. k0 + n - 1``; the state arrays are updated in place.

        Parameters (arrays over runs unless stated)
        -------------------------------------------
        x_p, x_l
            Channel and aperture states at step ``k0`` (in: the block's first state; out: the next).
        w_p, w_l, drops
            ``(runs, >= n)``: row ``j`` holds the next normals of run ``j``'s channel and aperture
            streams and uniforms of its link stream (``drops`` is read only when ``q > 0``).
        channel
            ``(a_p, b_p, r_p, drift_gain, log_center, c_p, ln I0)``; ``aperture``: ``(a_l, r_l, c_l)``.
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
            :math:`y = d(c^p x^p - c^l x^l - \\theta^*)`; the steps of rows ``first ..`` are counted:
            ``outside[0]`` counts those outside the region where H holds (deviation state recovered
            from the positions as :func:`~fso_ros.models.plant.deviation_state`), and
        moments
            ``(2, 5)``: ``(n, mean, M2, min, max)`` of :math:`y` (row 0) and of
            :math:`\\ln x^p - \\ln I_0` (row 1) over the counted steps, merged into in place run by run.
        bad_value
            ``bad_value[0]`` receives the offending ``x^p`` when the block stops early.
        record, xp_out, xl_out, u_out, y_out
            If ``record``, ``(runs, >= n)``: columns ``0 .. n - 1`` of row ``j`` receive run ``j``'s
            states at each step, the control applied at it and its pointing error (else unused).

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
        log_i0 = channel[6]
        a_l, r_l, c_l = aperture[0], aperture[1], aperture[2]
        # by value: the compiler keeps them in registers across the stores to the state arrays
        law_t = (law[0], law[1], law[2], law[3], law[4], law[5], law[6], law[7], law[8], law[9], law[10], law[11])
        d, theta_star, x_op, region_p, region_l = output[0], output[1], output[2], output[3], output[4]
        unit_p, unit_l = c_p == 1.0, c_l == 1.0
        ring = link_latency + 1
        size = law_latency + 1
        lossy = q > 0.0
        fail = n  # the earliest step (in the block) after which some x^p is not > 0
        # per lane: the control of the step, the next channel state (on the failure path)
        u_lane = np.zeros(LANES)
        z_lane = np.zeros(LANES)
        # per lane, the counted steps' y and ln x^p - ln I0 of the block (their moments are taken after it)
        y_lane = np.empty((LANES, n))
        lx_lane = np.empty((LANES, n))
        for j0 in range(0, runs, LANES):
            # runs j0 .. j0 + lanes - 1 side by side (runs are independent: only the first failing step
            # couples them); a group of fewer runs repeats run j0 in its empty lanes and discards them
            lanes = min(LANES, runs - j0)
            ja, jb = j0, j0 + (1 if lanes > 1 else 0)
            jc, jd = j0 + (2 if lanes > 2 else 0), j0 + (3 if lanes > 3 else 0)
            stop = False
            for i in range(min(n, fail)):
                k = k0 + i
                for g in range(lanes):
                    j = j0 + g
                    xp = x_p[j]
                    xl = x_l[j]
                    theta = c_p * xp
                    alpha = c_l * xl
                    y = d * (theta - alpha - theta_star)
                    if record:
                        xp_out[j, i] = xp
                        xl_out[j, i] = xl
                        y_out[j, i] = y
                    x_l[j] = a_l * xl + r_l * w_l[j, i]
                    if i >= first:
                        # x / 1.0 is x exactly: the division is skipped for the paper's unit gains
                        dev_p = (theta if unit_p else theta / c_p) - x_op
                        dev_l = alpha if unit_l else alpha / c_l
                        if not (abs(dev_p) <= region_p and abs(dev_l) <= region_l):
                            outside[0] += 1
                        y_lane[g, i] = y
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
                                base_sample[j] = k - law_latency
                                base_at[j] = k - law_latency
                        elif predict:
                            bp, bl, ba = advance_base(k, law_latency, base_p[j], base_l[j], base_at[j], history,
                                                      off, size, law_t)
                            base_at[j] = ba
                        else:
                            bp, bl = base_p[j], base_l[j]
                        base_p[j] = bp
                        base_l[j] = bl
                        u = law_output(k, law_latency, bp, bl, history, off, size, law_t, K_u)
                    if record:
                        u_out[j, i] = u
                    u_lane[g] = u
                # the lanes' channel steps in straight-line code (each computes ln x^p first: the
                # compiler shares that log with the moments' ln x^p below)
                xa, xb, xc, xd = x_p[ja], x_p[jb], x_p[jc], x_p[jd]
                if implicit:
                    # implicit_step of each lane, its iterations interleaved: iteration t of
                    # the four runs one after the other (the same operations per run as implicit_step)
                    rhs_a, sa, za = implicit_start(xa, u_lane[0], w_p[ja, i], a_p, b_p, r_p)
                    rhs_b, sb, zb = implicit_start(xb, u_lane[1], w_p[jb, i], a_p, b_p, r_p)
                    rhs_c, sc, zc = implicit_start(xc, u_lane[2], w_p[jc, i], a_p, b_p, r_p)
                    rhs_d, sd, zd = implicit_start(xd, u_lane[3], w_p[jd, i], a_p, b_p, r_p)
                    la, lb, lc, ld = sa, sb, sc, sd  # ln x^p (the start's floor of 1e-300 aside)
                    done_a = done_b = done_c = done_d = False
                    for _ in range(NEWTON_MAX_ITERATIONS):
                        if not done_a:
                            sa, za, done_a = implicit_iteration(sa, za, rhs_a, c, m)
                        if not done_b:
                            sb, zb, done_b = implicit_iteration(sb, zb, rhs_b, c, m)
                        if not done_c:
                            sc, zc, done_c = implicit_iteration(sc, zc, rhs_c, c, m)
                        if not done_d:
                            sd, zd, done_d = implicit_iteration(sd, zd, rhs_d, c, m)
                        if done_a and done_b and done_c and done_d:
                            break
                    za = za if done_a else math.nan
                    zb = zb if done_b else math.nan
                    zc = zc if done_c else math.nan
                    zd = zd if done_d else math.nan
                else:
                    la, lb, lc, ld = math.log(xa), math.log(xb), math.log(xc), math.log(xd)
                    za = explicit_step(xa, u_lane[0], w_p[ja, i], a_p, b_p, r_p, c, m)
                    zb = explicit_step(xb, u_lane[1], w_p[jb, i], a_p, b_p, r_p, c, m)
                    zc = explicit_step(xc, u_lane[2], w_p[jc, i], a_p, b_p, r_p, c, m)
                    zd = explicit_step(xd, u_lane[3], w_p[jd, i], a_p, b_p, r_p, c, m)
                if i >= first:
                    # (ln x^p itself below the solver's floor of 1e-300: never on a loop in its domain)
                    lx_lane[0, i] = (la if xa >= 1e-300 else math.log(xa)) - log_i0
                    lx_lane[1, i] = (lb if xb >= 1e-300 else math.log(xb)) - log_i0
                    lx_lane[2, i] = (lc if xc >= 1e-300 else math.log(xc)) - log_i0
                    lx_lane[3, i] = (ld if xd >= 1e-300 else math.log(xd)) - log_i0
                if za > 0.0 and zb > 0.0 and zc > 0.0 and zd > 0.0:
                    # the next states (an empty lane's index is j0's: lane a is stored last)
                    x_p[jd] = zd
                    x_p[jc] = zc
                    x_p[jb] = zb
                    x_p[ja] = za
                else:
                    z_lane[0], z_lane[1], z_lane[2], z_lane[3] = za, zb, zc, zd
                    for g in range(lanes):
                        z = z_lane[g]
                        if implicit and math.isnan(z):
                            return NOT_CONVERGED
                        x_p[j0 + g] = z
                        if not z > 0.0:
                            # earliest failing step; at a tie the lowest run (processed first) names the value
                            fail = i
                            bad_value[0] = z
                            stop = True
                            break
                    if stop:
                        break
            if not stop and first < n:
                # each run's block into moments[row] = (n, mean, M2, min, max), run by run: its mean,
                # then M2 about it (two passes, as numpy; four partial sums, which the processor
                # adds in parallel), then merged
                count = float(n - first)
                for g in range(lanes):
                    for row in range(2):
                        values = y_lane if row == 0 else lx_lane
                        s0 = s1 = s2 = s3 = 0.0
                        low = high = values[g, first]
                        i = first
                        while i + 4 <= n:
                            v0, v1, v2, v3 = values[g, i], values[g, i + 1], values[g, i + 2], values[g, i + 3]
                            s0, s1, s2, s3 = s0 + v0, s1 + v1, s2 + v2, s3 + v3
                            low = min(low, min(min(v0, v1), min(v2, v3)))
                            high = max(high, max(max(v0, v1), max(v2, v3)))
                            i += 4
                        while i < n:
                            s0 += values[g, i]
                            low = min(low, values[g, i])
                            high = max(high, values[g, i])
                            i += 1
                        mean_b = ((s0 + s1) + (s2 + s3)) / count
                        s0 = s1 = s2 = s3 = 0.0
                        i = first
                        while i + 4 <= n:
                            v0, v1 = values[g, i] - mean_b, values[g, i + 1] - mean_b
                            v2, v3 = values[g, i + 2] - mean_b, values[g, i + 3] - mean_b
                            s0, s1, s2, s3 = s0 + v0 * v0, s1 + v1 * v1, s2 + v2 * v2, s3 + v3 * v3
                            i += 4
                        while i < n:
                            v0 = values[g, i] - mean_b
                            s0 += v0 * v0
                            i += 1
                        m2_b = (s0 + s1) + (s2 + s3)
                        if moments[row, 0] == 0.0:
                            moments[row, 1], moments[row, 2], moments[row, 3], moments[row, 4] = mean_b, m2_b, low, high
                        else:
                            moments[row, 1], moments[row, 2] = chan_merge(moments[row, 0], moments[row, 1],
                                                                          moments[row, 2], count, mean_b, m2_b)
                            moments[row, 3] = min(moments[row, 3], low)
                            moments[row, 4] = max(moments[row, 4], high)
                        moments[row, 0] += count
        return 0 if fail == n else fail + 1

    return run_block


run_block = njit(cache=True, nogil=True)(_run_block(_DIGEST))


@njit(cache=True, nogil=True)
def fill_normals(generators: Any, out: np.ndarray, n: int) -> None:  # pragma: no cover - compiled
    """Row ``j`` of ``out``, columns ``0 .. n - 1``: the next ``n`` standard normals of ``generators[j]``.

    ``generators`` is a ``numba.typed.List`` of :class:`numpy.random.Generator`. numba's
    ``Generator.standard_normal`` advances the generator's own bit generator with numpy's ziggurat
    algorithm, so the numbers, and the generator's state afterwards, are those of
    ``generators[j].standard_normal(n)`` (test/test_loop_kernel.py checks it, tails included). It
    draws about twice as fast as numpy's own call (measured 5-8 ns against 12-14 ns a normal on this
    project's 2-core machine, BENCHMARKS.md); the ``typed.List`` costs ~30 us a generator to build.
    """
    for j in range(len(generators)):
        generator = generators[j]
        for i in range(n):
            out[j, i] = generator.standard_normal()


@njit(cache=True, nogil=True)
def fill_uniforms(generators: Any, out: np.ndarray, n: int) -> None:  # pragma: no cover - compiled
    """As :func:`fill_normals`, with ``generators[j].random(n)`` (uniforms in [0, 1))."""
    for j in range(len(generators)):
        generator = generators[j]
        for i in range(n):
            out[j, i] = generator.random()
