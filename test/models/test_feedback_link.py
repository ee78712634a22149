"""Tests of fso_ros.models.feedback_link: the node's scalar link against the simulator's array link.

Reference: :class:`FeedbackLink` with ``runs=1`` (the vectorised simulator's link, whose
lockstep equivalence with the node graph test_launch.py checks). Both see the same inputs
and the same uniform draws; every output must be identical (exact equality: no arithmetic).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from fso_ros.config import FeedbackParams
from fso_ros.models.feedback_link import FeedbackLink, ScalarFeedbackLink


@pytest.mark.parametrize(("latency", "q"), [(0, 0.0), (0, 0.3), (1, 0.0), (5, 0.5), (3, 0.95)])
def test_scalar_link_equals_array_link(latency: int, q: float) -> None:
    params = FeedbackParams(latency_steps=latency, drop_probability=q)
    array_link, scalar_link = FeedbackLink(params, runs=1), ScalarFeedbackLink(params)
    rng = np.random.default_rng(7)
    delivered_count = 0
    for _ in range(400):
        theta, alpha, u = float(rng.normal(4.0, 0.5)), float(rng.normal(0.0, 0.1)), float(rng.random())
        uniform = u if q > 0.0 else None
        ok, theta_a, alpha_a = array_link.transmit(np.array([theta]), np.array([alpha]),
                                                   None if uniform is None else np.array([uniform]))
        ok_s, theta_s, alpha_s = scalar_link.transmit(theta, alpha, uniform)
        assert ok_s == bool(ok[0])
        if ok_s:
            delivered_count += 1
            assert (theta_s, alpha_s) == (float(theta_a[0]), float(alpha_a[0]))
        elif scalar_link.sent < latency:  # still filling: nothing has left the link yet
            assert math.isnan(theta_s) and math.isnan(alpha_s)
    assert scalar_link.sent == array_link.sent == 400
    assert scalar_link.lost == int(array_link.lost[0])
    # losses happen at rate q (binomial: 400 draws, 5 sigma) and the latency delays, never loses
    assert abs(scalar_link.lost - 400 * q) <= 5 * math.sqrt(400 * q * (1 - q)) + 1e-9
    # what left the link (400 - latency samples) arrived unless lost; the losses still in flight don't count
    # (the samples in flight: the last `latency` sent, in the link's ring of latency + 1 slots)
    lost_in_flight = sum(scalar_link._lost[k % (latency + 1)] for k in range(400 - latency, 400))
    assert delivered_count == (400 - latency) - (scalar_link.lost - lost_in_flight)


def test_lossy_scalar_link_needs_the_draw() -> None:
    with pytest.raises(ValueError, match="uniform draw"):
        ScalarFeedbackLink(FeedbackParams(latency_steps=0, drop_probability=0.1)).transmit(1.0, 0.0, None)
