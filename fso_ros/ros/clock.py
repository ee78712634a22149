"""Accounting of a run that needs no ROS: the slots of a real-time loop (:class:`RunClock`) and
running statistics of a stream (:class:`RunningStats`). No rclpy import."""

from __future__ import annotations

import math
from typing import Any

import numpy as np


class RunningStats:
    """Mean, population variance (Welford), min and max of a stream of floats."""

    def __init__(self) -> None:
        self.n, self.mean, self.m2, self.min, self.max = 0, 0.0, 0.0, math.inf, -math.inf

    def add(self, value: float) -> None:
        self.n += 1
        delta = value - self.mean
        self.mean += delta / self.n
        self.m2 += delta * (value - self.mean)
        self.min = min(self.min, value)
        self.max = max(self.max, value)

    def as_dict(self) -> dict[str, float | int | None]:
        if not self.n:
            return {"n": 0, **dict.fromkeys(("mean", "var", "std", "min", "max"))}
        var = self.m2 / self.n
        return {"n": self.n, "mean": self.mean, "var": var, "std": math.sqrt(var), "min": self.min, "max": self.max}


class RunClock:
    """Slot accounting of a real-time loop: late and missed periods, lateness samples.

    Slot ``n`` starts at ``t0 + n dt``. The loop sleeps until the next slot's start and serves
    the slot it wakes in: a wake-up at time ``t`` serves slot ``max(next, floor((t - t0) / dt))``,
    the slots jumped over are *missed* (not caught up: a late real-time sample is worthless), a
    slot served more than ``dt / 2`` after its start is *late*. Lateness is measured from the
    start of the slot served, so it lies in ``[0, dt)``.

    ``first_slot``: a node that joins a schedule already running starts at the next slot, not at
    0 (the slots before it joined are neither served nor missed).
    """

    MAX_GAPS = 20

    def __init__(self, dt: float, capacity: int, t0: float, first_slot: int = 0) -> None:
        self.dt, self.t0, self.first_slot, self.next_slot = dt, t0, first_slot, first_slot
        self.late = self.missed = self.served = 0
        #: (first missed slot, slots missed) of the first MAX_GAPS gaps: where the time went.
        self.gaps: list[tuple[int, int]] = []
        self.lateness = np.empty(max(capacity, 1))

    def next_deadline(self) -> float:
        """Start of the next slot to serve (monotonic seconds)."""
        return self.t0 + self.next_slot * self.dt

    @staticmethod
    def next_slot_after(t0: float, dt: float, now: float) -> int:
        """The first slot of the schedule ``t0 + n dt`` that starts at or after ``now`` (0 before t0)."""
        return max(0, math.ceil((now - t0) / dt))

    def rebase(self, t0: float, now: float) -> None:
        """Follow a new schedule (the epoch source restarted): serve its next slot from now on."""
        self.t0 = t0
        self.next_slot = self.next_slot_after(t0, self.dt, now)

    def tick(self, now: float) -> int:
        """Account one period served at ``now`` (monotonic); return the slots it advances (1 + missed)."""
        slot = max(int((now - self.t0) / self.dt), self.next_slot)
        advanced = slot - self.next_slot + 1
        if advanced > 1:
            self.missed += advanced - 1
            if len(self.gaps) < self.MAX_GAPS:
                self.gaps.append((self.next_slot, advanced - 1))
        self.next_slot = slot + 1
        lateness = now - (self.t0 + slot * self.dt)
        if lateness > 0.5 * self.dt:
            self.late += 1
        if self.served < self.lateness.size:
            self.lateness[self.served] = max(lateness, 0.0)
        self.served += 1
        return advanced

    def report(self, percentiles: bool = True) -> dict[str, Any]:
        """Counts, and unless ``percentiles`` is false (progress reports during a run: the
        percentiles of 10,000 samples cost about a millisecond, a missed slot) the lateness
        percentiles."""
        slots = self.served + self.missed
        counts: dict[str, Any] = {
            "first_slot": self.first_slot, "periods_served": self.served, "late_periods": self.late,
            "missed_periods": self.missed, "on_time_fraction": (self.served - self.late) / slots if slots else None,
            "missed_gaps": [list(gap) for gap in self.gaps]}
        if percentiles:
            samples = self.lateness[: min(self.served, self.lateness.size)]
            ms = [float(v * 1e3) for v in (*np.percentile(samples, [50, 99]), samples.max())] if samples.size else [None] * 3
            counts.update(zip(("lateness_p50_ms", "lateness_p99_ms", "lateness_max_ms"), ms))
        return counts
