"""Replay timing, independent of ROS: when to publish each recorded message.

A replay at ``rate`` publishes the message logged at ``t`` at wall-clock offset
``(t - t0) / rate`` seconds after the first one (``rate=2`` plays twice as fast).
:func:`merged_order` interleaves several topics by log time, so one loop can
publish a whole bag in recorded order.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from numbers import Real

import numpy as np
from numpy.typing import ArrayLike

from fso_ros.errors import ParameterError


def _check_rate(rate: float) -> float:
    if isinstance(rate, bool) or not isinstance(rate, (Real, np.floating, np.integer)):
        raise ParameterError(f"rate must be a number > 0, got {rate!r}")
    value = float(rate)
    if not math.isfinite(value) or value <= 0.0:
        raise ParameterError(f"rate must be a finite number > 0, got {rate!r}")
    return value


def _times(log_times_ns: ArrayLike, name: str) -> np.ndarray:
    arr = np.asarray(log_times_ns)
    if arr.ndim != 1:
        raise ParameterError(f"{name} must be a 1-D array of ns, got shape {arr.shape}")
    if arr.size and arr.dtype.kind not in "iu":
        raise ParameterError(f"{name} must be integers (ns), got dtype {arr.dtype}")
    arr = arr.astype(np.int64, copy=False)
    if arr.size > 1 and bool((np.diff(arr) < 0).any()):
        raise ParameterError(f"{name} must be sorted by time (non-decreasing)")
    return arr


def replay_schedule(log_times_ns: ArrayLike, rate: float = 1.0) -> np.ndarray:
    """Wall-clock offsets ``(t - t[0]) / 1e9 / rate``, in seconds from the first message, at which to publish.

    ``log_times_ns`` are sorted integer log times (e.g. ``TopicData.log_time_ns`` or
    :attr:`MergedOrder.log_time_ns`); ``rate`` is finite and > 0 (2 = twice as fast). A bad one
    raises :class:`~fso_ros.errors.ParameterError`; no message gives an empty array.
    """
    speed = _check_rate(rate)
    times = _times(log_times_ns, "log_times_ns")
    if times.size == 0:
        return np.empty(0, dtype=np.float64)
    return (times - times[0]).astype(np.float64) / (1e9 * speed)


@dataclass(frozen=True)
class MergedOrder:
    """Messages of several topics in log-time order: per position, the topic (an index into
    ``topics``), the index of the message within that topic's arrays, and its log time."""

    topics: tuple[str, ...]
    topic_index: np.ndarray  # intp
    message_index: np.ndarray  # intp
    log_time_ns: np.ndarray  # int64, non-decreasing

    def __len__(self) -> int:
        return len(self.log_time_ns)


def merged_order(log_times_ns: Mapping[str, ArrayLike]) -> MergedOrder:
    """Interleave topics (sorted log times per topic) by log time.

    Ties are broken by the topics' order in the mapping, then by message index, so the order is
    deterministic and keeps each topic's own order.
    """
    names = tuple(log_times_ns)
    arrays = [_times(log_times_ns[n], f"log_times_ns[{n!r}]") for n in names]
    sizes = [len(a) for a in arrays]
    times = np.concatenate(arrays) if arrays else np.empty(0, np.int64)
    topic = np.repeat(np.arange(len(names), dtype=np.intp), sizes)
    index = np.concatenate([np.arange(s, dtype=np.intp) for s in sizes]) if sizes else np.empty(0, np.intp)
    order = np.lexsort((index, topic, times))
    return MergedOrder(names, topic[order], index[order], times[order])
