"""Real-time scheduling of the calling thread (Linux): timer slack, precise sleeps, SCHED_FIFO,
niceness of the other threads. No rclpy import."""

from __future__ import annotations

import os
import threading
import time

from fso_ros.errors import ParameterError


#: prctl(2) option of Linux; the default timer slack of a thread is 50 us.
_PR_SET_TIMERSLACK = 29


def set_timer_slack(nanoseconds: int = 1) -> bool:
    """Set the calling thread's timer slack (Linux): how late the kernel may end a sleep to batch
    wake-ups. The default 50 us shows up one for one in the lateness of a 1 kHz loop. Returns
    False where prctl is not available."""
    try:
        import ctypes

        libc = ctypes.CDLL(None, use_errno=True)
        return bool(libc.prctl(_PR_SET_TIMERSLACK, int(nanoseconds), 0, 0, 0) == 0)
    except (OSError, AttributeError):
        return False


def precise_sleep_until(deadline: float) -> float:
    """Sleep until ``time.monotonic() >= deadline``; return the time of waking (monotonic).

    ``time.sleep`` uses ``clock_nanosleep`` on the monotonic clock; with the timer slack set by
    :func:`set_timer_slack` it wakes a few microseconds after the deadline on an idle machine. It
    never returns early (a wake-up before the deadline sleeps again).
    """
    now = time.monotonic()
    while now < deadline:
        time.sleep(deadline - now)
        now = time.monotonic()
    return now


def set_fifo_priority(priority: int, param: str = "run.realtime_priority") -> None:
    """Run the calling thread under SCHED_FIFO at ``priority`` (1-98), or back under SCHED_OTHER
    for ``priority == 0``.

    Only the calling thread changes (Linux applies ``sched_setscheduler(0, ...)`` to the thread),
    so the middleware's threads keep normal scheduling. The kernel's real-time throttling
    (``sched_rt_runtime_us``) still bounds a FIFO thread that would never sleep.

    :raises ParameterError: if the process may not use that priority (no CAP_SYS_NICE and
        RLIMIT_RTPRIO below it), naming the parameter, or if the platform has no SCHED_FIFO.
    """
    if not hasattr(os, "sched_setscheduler"):
        raise ParameterError(f"parameter '{param}' = {priority}: this platform has no SCHED_FIFO; use 0")
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO if priority > 0 else os.SCHED_OTHER, os.sched_param(max(priority, 0)))
    except PermissionError:
        import resource

        soft, _hard = resource.getrlimit(resource.RLIMIT_RTPRIO)
        raise ParameterError(
            f"parameter '{param}' = {priority} is not permitted for this user (no CAP_SYS_NICE, "
            f"RLIMIT_RTPRIO = {soft}): allow it (e.g. 'ulimit -r {priority}' via limits.conf, or "
            f"setcap cap_sys_nice) or use 0 (normal scheduling)") from None
    except OSError as exc:
        raise ParameterError(f"parameter '{param}' = {priority}: SCHED_FIFO refused: {exc}") from None


def check_fifo_priority(priority: int, param: str = "run.realtime_priority") -> None:
    """Raise :class:`ParameterError` now if ``priority`` could not be used (tried on the calling
    thread, which is put back under its previous policy at once)."""
    if priority > 0:
        policy, previous = os.sched_getscheduler(0), os.sched_getparam(0)
        set_fifo_priority(priority, param)
        os.sched_setscheduler(0, policy, previous)


def renice_other_threads(niceness: int) -> int:
    """Raise the niceness of every thread of this process but the calling one (Linux; unprivileged).

    In real time the calling thread is the periodic loop; the others are the middleware's (DDS
    receive and event threads) and the report writer. Measured (BENCHMARKS.md): with them at
    niceness 10 a waking loop preempts them at once, so more slots start on time, at the price of
    inputs that arrive a little later (more stale/held samples). Returns the number of threads
    changed; a niceness cannot be lowered again without privileges, which the run does not need.
    """
    me = threading.get_native_id()
    changed = 0
    try:
        tids = [int(t) for t in os.listdir("/proc/self/task")]
    except OSError:
        return 0
    for tid in (t for t in tids if t != me):
        try:
            os.setpriority(os.PRIO_PROCESS, tid, max(os.getpriority(os.PRIO_PROCESS, tid), niceness))
            changed += 1
        except OSError:  # the thread ended meanwhile
            pass
    return changed
