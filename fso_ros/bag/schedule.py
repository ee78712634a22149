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
    """Wall-clock offsets, in seconds from the first message, at which to publish.

    Parameters
    ----------
    log_times_ns : array_like of int
        Log times in ns, sorted (non-decreasing), e.g. ``TopicData.log_time_ns`` or
        :attr:`MergedOrder.log_time_ns`.
    rate : float
        Playback rate, finite and > 0 (1 = real time, 2 = twice as fast).

    Returns
    -------
    numpy.ndarray of float64
        ``(t - t[0]) / 1e9 / rate``; empty for no messages.

    Raises
    ------
    ParameterError
        If ``rate`` is not a finite number > 0 or the times are not sorted integers.
    """
    speed = _check_rate(rate)
    times = _times(log_times_ns, "log_times_ns")
    if times.size == 0:
        return np.empty(0, dtype=np.float64)
    return (times - times[0]).astype(np.float64) / (1e9 * speed)


@dataclass(frozen=True)
class MergedOrder:
    """Messages of several topics in log-time order.

    Attributes
    ----------
    topics : tuple of str
        Topic names; ``topic_index`` refers to this tuple.
    topic_index : numpy.ndarray of intp
        For each position in the merged order, the topic of the message.
    message_index : numpy.ndarray of intp
        Its index within that topic's arrays.
    log_time_ns : numpy.ndarray of int64
        Its log time (non-decreasing).
    """

    topics: tuple[str, ...]
    topic_index: np.ndarray
    message_index: np.ndarray
    log_time_ns: np.ndarray

    def __len__(self) -> int:
        return len(self.log_time_ns)


def merged_order(log_times_ns: Mapping[str, ArrayLike]) -> MergedOrder:
    """Interleave topics by log time.

    Ties are broken by the topics' order in the mapping, then by message index,
    so the order is deterministic and keeps each topic's own order.

    Parameters
    ----------
    log_times_ns : mapping of str to array_like of int
        Sorted log times per topic, e.g. ``{n: t.log_time_ns for n, t in bag.topics.items()}``.

    Returns
    -------
    MergedOrder
        The merged order.
    """
    names = tuple(log_times_ns)
    arrays = [_times(log_times_ns[n], f"log_times_ns[{n!r}]") for n in names]
    sizes = [len(a) for a in arrays]
    times = np.concatenate(arrays) if arrays else np.empty(0, np.int64)
    topic = np.repeat(np.arange(len(names), dtype=np.intp), sizes)
    index = (
        np.concatenate([np.arange(s, dtype=np.intp) for s in sizes]) if sizes else np.empty(0, np.intp)
    )
    order = np.lexsort((index, topic, times))
    return MergedOrder(names, topic[order], index[order], times[order])
