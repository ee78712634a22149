"""The emulated low-bandwidth feedback link from the photodetector to the controller.

Each sample ``k`` of the measured positions enters the link; it is lost with
probability ``q`` (decided by a uniform draw of the link's seeded stream, one
draw per sample, only when ``q > 0``) and otherwise arrives ``L`` samples later.
The controller holds the last sample that arrived (:class:`HeldMeasurement`).
The same class serves the vectorised simulator (arrays over runs) and the
photodetector node (one run).
"""

from __future__ import annotations

import math
from collections import deque
from typing import Any

import numpy as np
from numpy.typing import NDArray

from fso_ros.config import FeedbackParams

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]


class FeedbackLink:
    """Latency of ``latency_steps`` samples and independent losses with ``drop_probability``."""

    def __init__(self, params: FeedbackParams, runs: int = 1) -> None:
        self.params = params
        self.runs = runs
        self._queue: deque[tuple[FloatArray, FloatArray, BoolArray]] = deque()
        self.sent = 0
        self.lost = np.zeros(runs, dtype=np.int64)

    def transmit(self, theta: FloatArray, alpha: FloatArray,
                 uniform: FloatArray | None) -> tuple[BoolArray, FloatArray, FloatArray]:
        """Send sample ``k``; return which runs receive a sample now and its values.

        ``uniform`` is the link stream's draw for this sample (shape ``(runs,)``),
        required when ``drop_probability > 0``.
        """
        theta = np.asarray(theta, dtype=float).reshape(self.runs)
        alpha = np.asarray(alpha, dtype=float).reshape(self.runs)
        if self.params.drop_probability > 0.0:
            if uniform is None:
                raise ValueError("a lossy feedback link needs the link stream's uniform draw")
            lost = np.asarray(uniform).reshape(self.runs) < self.params.drop_probability
        else:
            lost = np.zeros(self.runs, dtype=bool)
        self.lost += lost
        self.sent += 1
        self._queue.append((theta.copy(), alpha.copy(), lost))
        if len(self._queue) <= self.params.latency_steps:
            nothing = np.zeros(self.runs, dtype=bool)
            return nothing, np.full(self.runs, np.nan), np.full(self.runs, np.nan)
        theta_out, alpha_out, lost_out = self._queue.popleft()
        return ~lost_out, theta_out, alpha_out


def link_transmit(k: int, theta: float, alpha: float, lost: bool, L: int, ring_theta: Any, ring_alpha: Any,
                  ring_lost: Any, off: int) -> tuple[bool, float, float]:
    """Sample ``k`` enters a link of latency ``L`` (lost if ``lost``); returns (delivered now, theta,
    alpha) of the sample leaving it, sample ``k - L`` (NaN positions before sample ``L``).

    The one writing of the link's bookkeeping in plain values: :class:`ScalarFeedbackLink` (the
    photodetector node) calls it with lists and the simulator's kernel (:mod:`fso_ros.loop_kernel`)
    compiles it with arrays; the samples in flight are a ring of ``L + 1`` slots (sample ``s`` at
    ``off + s % (L + 1)``).
    """
    ring = L + 1
    slot = off + k % ring
    ring_theta[slot] = theta
    ring_alpha[slot] = alpha
    ring_lost[slot] = lost
    if k < L:
        return False, math.nan, math.nan
    out = off + (k - L) % ring
    return not ring_lost[out], ring_theta[out], ring_alpha[out]


class ScalarFeedbackLink:
    """:class:`FeedbackLink` for one run and one sample at a time, in plain floats (the
    photodetector node; same decisions and values: loss when ``uniform < q``, delivery
    ``latency_steps`` samples later): :func:`link_transmit` on lists, the function the simulator's
    kernel compiles."""

    def __init__(self, params: FeedbackParams) -> None:
        self.params = params
        ring = params.latency_steps + 1
        self._theta = [0.0] * ring
        self._alpha = [0.0] * ring
        self._lost = [False] * ring
        self.sent = 0
        self.lost = 0

    def transmit(self, theta: float, alpha: float, uniform: float | None) -> tuple[bool, float, float]:
        """Send one sample; return (delivered now, theta, alpha) of the sample leaving the link."""
        lost = False
        if self.params.drop_probability > 0.0:
            if uniform is None:
                raise ValueError("a lossy feedback link needs the link stream's uniform draw")
            lost = uniform < self.params.drop_probability
        self.lost += lost
        delivered, theta_out, alpha_out = link_transmit(self.sent, theta, alpha, bool(lost),
                                                        self.params.latency_steps, self._theta, self._alpha,
                                                        self._lost, 0)
        self.sent += 1
        return delivered, theta_out, alpha_out


class HeldMeasurement:
    """Zero-order hold of the last delivered measurement, counting the steps it was held."""

    def __init__(self, theta0: float, alpha0: float, runs: int = 1) -> None:
        self.theta = np.full(runs, float(theta0))
        self.alpha = np.full(runs, float(alpha0))
        self.held = np.zeros(runs, dtype=np.int64)

    def update(self, delivered: BoolArray, theta: FloatArray, alpha: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Take the delivered values where ``delivered``; hold (and count) elsewhere."""
        self.theta = np.where(delivered, theta, self.theta)
        self.alpha = np.where(delivered, alpha, self.alpha)
        self.held += ~delivered
        return self.theta, self.alpha
