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


class ScalarFeedbackLink:
    """:class:`FeedbackLink` for one run and one sample at a time, in plain floats (the
    photodetector node; same decisions and values: loss when ``uniform < q``, delivery
    ``latency_steps`` samples later), about 1 us per sample instead of 7-27 us for the array
    version's per-call array handling."""

    def __init__(self, params: FeedbackParams) -> None:
        self.params = params
        self._queue: deque[tuple[float, float, bool]] = deque()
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
        self.sent += 1
        if self.params.latency_steps == 0:
            return not lost, theta, alpha
        self._queue.append((theta, alpha, lost))
        if len(self._queue) <= self.params.latency_steps:
            return False, math.nan, math.nan
        theta_out, alpha_out, lost_out = self._queue.popleft()
        return not lost_out, theta_out, alpha_out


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
