"""Tests of fso_ros.ros.clock.RunClock: slot accounting of the real-time loop.

Reference values are worked by hand from the definitions in RunClock's docstring
(slot n starts at t0 + n dt; a wake-up at t serves max(next, floor((t - t0)/dt));
late means more than dt/2 after the served slot's start).
"""

from __future__ import annotations

import pytest
from numpy.testing import assert_allclose

pytest.importorskip("rclpy")

from fso_ros.ros.clock import RunClock  # noqa: E402


def test_on_time_late_and_missed_slots() -> None:
    clock = RunClock(dt=1.0, capacity=10, t0=100.0)
    assert clock.next_deadline() == 100.0
    assert clock.tick(100.1) == 1          # slot 0, 0.1 late: on time
    assert clock.next_deadline() == 101.0
    assert clock.tick(101.7) == 1          # slot 1, 0.7 late: late
    assert clock.tick(104.2) == 3          # slots 2, 3 missed; serves slot 4, 0.2 late
    assert clock.tick(104.9) == 1          # woke before slot 5 (impossible from the loop): served as slot 5
    report = clock.report()
    assert (report["periods_served"], report["late_periods"], report["missed_periods"]) == (4, 1, 2)
    assert report["missed_gaps"] == [[2, 2]]
    # on time = served and not late, over every slot that passed (served + missed)
    assert_allclose(report["on_time_fraction"], 3 / 6, rtol=1e-15)
    assert_allclose(report["lateness_max_ms"], 700.0, rtol=1e-12)
    assert_allclose(report["lateness_p50_ms"], 150.0, rtol=1e-12)  # median of 100, 700, 200, 0


def test_progress_report_skips_percentiles_and_gaps_are_capped() -> None:
    clock = RunClock(dt=1.0, capacity=100, t0=0.0)
    t = 0.0
    for _ in range(RunClock.MAX_GAPS + 5):
        t += 3.0  # every wake-up jumps over 2 slots (the first one over 3: slots 0-2)
        clock.tick(t)
    progress = clock.report(percentiles=False)
    assert "lateness_p99_ms" not in progress
    assert progress["missed_periods"] == 3 + 2 * (RunClock.MAX_GAPS + 4)
    assert len(progress["missed_gaps"]) == RunClock.MAX_GAPS


def test_a_node_joining_a_running_schedule_starts_at_its_next_slot() -> None:
    # epoch source's schedule: slot n at 100 + n; a node that begins at t = 103.4 joins at slot 4
    first = RunClock.next_slot_after(100.0, 1.0, 103.4)
    assert first == 4 and RunClock.next_slot_after(100.0, 1.0, 99.0) == 0
    assert RunClock.next_slot_after(100.0, 1.0, 103.0) == 3  # exactly at a slot's start: that slot
    clock = RunClock(dt=1.0, capacity=10, t0=100.0, first_slot=first)
    assert clock.next_deadline() == 104.0
    assert clock.tick(104.1) == 1
    report = clock.report()
    # the slots before it joined are neither served nor missed
    assert (report["first_slot"], report["periods_served"], report["missed_periods"]) == (4, 1, 0)
    assert report["on_time_fraction"] == 1.0
    # the source restarted: schedule 200 + n; at t = 202.5 the node continues at that schedule's slot 3
    clock.rebase(200.0, 202.5)
    assert clock.next_deadline() == 203.0
    assert clock.tick(203.0) == 1 and clock.missed == 0
