"""Replay schedule and merged ordering."""

from __future__ import annotations

import numpy as np
import pytest

from fso_ros.bag import merged_order, replay_schedule
from fso_ros.errors import ParameterError


def test_rate_two_halves_the_offsets() -> None:
    times = np.array([1_000_000_000, 1_000_500_000, 1_002_000_000, 1_003_000_000], dtype=np.int64)
    one = replay_schedule(times, 1.0)
    two = replay_schedule(times, 2.0)
    np.testing.assert_allclose(one, [0.0, 0.0005, 0.002, 0.003], rtol=0, atol=1e-15)
    np.testing.assert_allclose(two, one / 2, rtol=0, atol=1e-15)
    np.testing.assert_allclose(replay_schedule(times, 0.5), one * 2, rtol=0, atol=1e-15)


def test_large_epoch_times_keep_precision() -> None:
    t0 = 1_700_000_000_123_456_789
    offsets = replay_schedule(np.array([t0, t0 + 1, t0 + 1_000_000_001]), 1.0)
    np.testing.assert_array_equal(offsets, [0.0, 1e-9, 1.000000001])


def test_empty_schedule() -> None:
    assert replay_schedule(np.array([], dtype=np.int64), 3.0).shape == (0,)


@pytest.mark.parametrize("rate", [0, -1.0, float("nan"), float("inf"), "2", None, True])
def test_invalid_rate(rate) -> None:
    with pytest.raises(ParameterError, match="rate"):
        replay_schedule(np.array([1, 2]), rate)


def test_unsorted_times_rejected() -> None:
    with pytest.raises(ParameterError, match="sorted"):
        replay_schedule(np.array([3, 1, 2]), 1.0)
    with pytest.raises(ParameterError, match="integers"):
        replay_schedule(np.array([0.5, 1.0]), 1.0)


def test_merged_order() -> None:
    order = merged_order({"/a": [10, 20, 30], "/b": [5, 20, 40], "/c": []})
    assert order.topics == ("/a", "/b", "/c")
    np.testing.assert_array_equal(order.log_time_ns, [5, 10, 20, 20, 30, 40])
    np.testing.assert_array_equal(order.topic_index, [1, 0, 0, 1, 0, 1])
    np.testing.assert_array_equal(order.message_index, [0, 0, 1, 1, 2, 2])
    assert len(order) == 6
    offsets = replay_schedule(order.log_time_ns, 2.0)
    np.testing.assert_allclose(offsets, (order.log_time_ns - 5) / 2e9)
