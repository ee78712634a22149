"""ROS 2 plumbing shared by every node of fso_ros: executors, spinning, QoS, graph matching,
environment of child processes and ROS domain ids.

Measured with the PyPI wheels of ROS 2 Jazzy (rclpy 7.1.6, rmw_fastrtps_cpp) on this machine:

* ``rclpy.experimental.EventsExecutor`` hangs in ``spin()``, in ``spin_once()`` *without* a timeout
  and in ``spin_until_future_complete()`` without a timeout when SIGINT or SIGTERM arrives: rclpy's
  signal handler shuts the context down from C++ without waking the executor, and the process has
  to be killed with SIGKILL. ``spin_once(timeout_sec=...)`` returns after the timeout, so a loop of
  timed ``spin_once`` calls is the only safe way to spin it; :func:`spin_until_shutdown` does that.
* With rclpy's own handlers (installed by ``rclpy.init()``), a timed ``spin_once`` loop does stop:
  SIGINT raises ``KeyboardInterrupt`` (from the chained Python handler, i.e. at an arbitrary
  point of Python code, possibly inside a callback) and SIGTERM makes ``spin_once`` raise
  ``ExternalShutdownException``; both shut the rclpy context down.
* :func:`spin_until_shutdown` installs, for the duration of the loop, Python handlers that only
  record the signal; Python runs them when the main thread is back in the interpreter, i.e. at
  the latest when the current ``spin_once(timeout_sec=period_s)`` returns. The loop then ends,
  shuts the context down (as rclpy would) and puts the previous C-level handlers back. Measured
  from the signal to the return of the loop: 7-10 ms with a 100 Hz timer in the node, process
  exit (destroy node, shutdown, interpreter exit) 170-230 ms; no callback is interrupted.
* Swapping handlers must never leave a gap: uninstalling rclpy's handlers with
  ``rclpy.signals.uninstall_signal_handlers()`` and re-installing them around each loop left the
  default action in place for microseconds at each transition, and a SIGTERM sent just as a loop
  started killed the process (exit -15) in 10 of 12 trials or was lost (hang, SIGKILL needed).
  :class:`_SignalGuard` therefore saves and restores the C-level action with libc's
  ``sigaction`` (one atomic swap per step) and never calls rclpy's uninstall/install.
* ``MultiThreadedExecutor`` delivers ~2 messages/s across processes here: not offered.

Everything here raises :class:`~fso_ros.errors.ParameterError` for bad arguments and
:class:`~fso_ros.errors.GraphError` for graph-level failures (no match, no free domain id).
"""

from __future__ import annotations

import errno
import fcntl
import math
import os
import random
import signal
import socket
import tempfile
import threading
import time
from collections.abc import Callable, Iterable, Mapping
from pathlib import Path
from typing import Any

import rclpy  # noqa: F401  (the package's ROS layer: fails early without the ROS wheels)
from rclpy.duration import Infinite
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.task import Future
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy_impl
from rclpy.qos import (
    DurabilityPolicy,
    HistoryPolicy,
    LivelinessPolicy,
    QoSProfile,
    ReliabilityPolicy,
)

from fso_ros.errors import GraphError, ParameterError

_RCLError = _rclpy_impl.RCLError

__all__ = [
    "DOMAIN_ID_MAX",
    "DOMAIN_ID_MIN",
    "DOMAIN_IDS_ENV",
    "EXECUTORS",
    "DomainLease",
    "PolledSubscription",
    "StopRequested",
    "check_fifo_priority",
    "choose_free_domain_id",
    "fso_data_qos",
    "fso_lossless_qos",
    "fso_qos",
    "fso_realtime_qos",
    "fso_recorder_qos",
    "fso_sync_qos",
    "install_stop_handlers",
    "make_executor",
    "parse_domain_ids",
    "precise_sleep_until",
    "qos_to_dict",
    "ros_environment",
    "set_fifo_priority",
    "set_timer_slack",
    "spin_until_shutdown",
    "stop_signal",
    "wait_for_matches",
]

#: Executor kinds accepted by :func:`make_executor` (first one is the default).
EXECUTORS = ("events", "single")

#: Valid ROS_DOMAIN_ID range on Linux with Fast DDS (ports 7400 + 250 * id + ... stay below the
#: ephemeral port range).
DOMAIN_ID_MIN = 0
DOMAIN_ID_MAX = 101

#: Environment variable restricting the ids :class:`DomainLease` may hand out, e.g. ``"60-80"``
#: or ``"61,63,70-75"``. Unset: 1..101 (0 is the default domain of every other ROS user).
DOMAIN_IDS_ENV = "FSO_ROS_DOMAIN_IDS"

_STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)


# --------------------------------------------------------------------------------------------
# Executors and spinning
# --------------------------------------------------------------------------------------------

def _check_executor_kind(kind: object, param: str) -> str:
    if not isinstance(kind, str) or kind not in EXECUTORS:
        allowed = ", ".join(repr(k) for k in EXECUTORS)
        raise ParameterError(f"parameter '{param}' must be one of {allowed}, got {kind!r}")
    return kind


def _is_events(executor: Any) -> bool:
    return not isinstance(executor, SingleThreadedExecutor)


def make_executor(kind: str = "events", *, context: Any = None, param: str = "executor") -> Any:
    """Return a new executor of the given kind.

    ``"events"``: ``rclpy.experimental.EventsExecutor`` (fastest here: 3-4x the cycles/s of the
    single-threaded executor in bench/bench_ring.py's 4-process ring, at lower CPU per cycle;
    never call it without a timeout, see the module docstring).
    ``"single"``: ``rclpy.executors.SingleThreadedExecutor``.

    :param context: rclpy context (default: the default context; it must be initialised for
        ``"events"``).
    :param param: name of the user-facing parameter, used in the error message.
    :raises ParameterError: for an unknown kind.
    """
    _check_executor_kind(kind, param)
    if kind == "events":
        from rclpy.experimental import EventsExecutor

        return EventsExecutor(context=context)
    return SingleThreadedExecutor(context=context)


def _check_positive(value: object, param: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not 0 < value < math.inf:
        raise ParameterError(f"parameter '{param}' must be a positive, finite number of seconds, got {value!r}")
    return float(value)


class _SigactionSnapshot:
    """The process's C-level action for one signal, saved and restored as opaque bytes with
    libc's ``sigaction`` (Linux/glibc). This is the only way to put rclpy's C++ handler back:
    it is installed with ``sigaction`` behind Python's ``signal`` module, which can only
    install its own trampoline."""

    _libc: Any = None
    _size = 1024  # >= sizeof(struct sigaction) on every Linux ABI (152 bytes on x86_64)
    signum: int
    buf: Any

    @classmethod
    def _lib(cls) -> Any:
        if cls._libc is None:
            import ctypes

            libc = ctypes.CDLL(None, use_errno=True)
            libc.sigaction.argtypes = [ctypes.c_int, ctypes.c_void_p, ctypes.c_void_p]
            libc.sigaction.restype = ctypes.c_int
            cls._libc = libc
        return cls._libc

    @classmethod
    def take(cls, signum: int) -> _SigactionSnapshot | None:
        try:
            import ctypes

            buf = ctypes.create_string_buffer(cls._size)
            if cls._lib().sigaction(signum, None, buf) != 0:
                return None
        except (OSError, AttributeError, ImportError):
            return None
        snap = cls()
        snap.signum, snap.buf = signum, buf
        return snap

    def restore(self) -> bool:
        return self._lib().sigaction(self.signum, self.buf, None) == 0


class _StopSignal:
    """Process-wide record of the stop signals received while a :func:`spin_until_shutdown`
    loop had its handlers installed."""

    def __init__(self) -> None:
        self.signum: int | None = None
        self.active = 0  # number of loops (guards) currently installed
        self.persistent = False  # install_stop_handlers() was called
        self.forward: dict[int, Any] = {}  # Python-level handlers replaced last


_STOP = _StopSignal()


def _on_stop_signal(signum: int, frame: Any) -> None:
    """Python-level handler of SIGINT/SIGTERM while a loop runs: only records the signal."""
    if _STOP.active or _STOP.persistent:
        _STOP.signum = signum
        return
    # Outside a loop this handler is normally unreachable (the C-level action was restored). If
    # the interpreter still dispatches here, behave as the handler it replaced.
    previous = _STOP.forward.get(signum, signal.SIG_DFL)
    if callable(previous):
        previous(signum, frame)
    elif previous != signal.SIG_IGN:
        signal.signal(signum, signal.SIG_DFL)
        os.kill(os.getpid(), signum)


def stop_signal() -> int | None:
    """The stop signal (SIGINT/SIGTERM) recorded in this process, or None: received during a
    :func:`spin_until_shutdown` loop, or at any time after :func:`install_stop_handlers`.
    Sticky: once set, :func:`spin_until_shutdown` returns at once and :func:`wait_for_matches`
    raises :class:`StopRequested`."""
    return _STOP.signum


def install_stop_handlers() -> None:
    """Route SIGINT and SIGTERM to the stop record (:func:`stop_signal`) for the rest of the
    process's life, instead of only during :func:`spin_until_shutdown` loops.

    Recommended for node processes, right after ``rclpy.init()``: without it, a signal arriving
    *between* two loops (e.g. during :func:`wait_for_matches` or start-up code) gets rclpy's
    handling, and SIGINT then raises ``KeyboardInterrupt`` wherever the main thread is (measured:
    8 of 12 SIGINTs sent right after a loop ended killed the process with a traceback, exit -2).
    With it, every stop signal is only recorded, the next (or current) loop returns cleanly and
    a pending :func:`wait_for_matches` raises :class:`StopRequested`.

    rclpy's C++ handlers are replaced by one atomic swap each. They then no longer shut the
    context down on a signal (:func:`spin_until_shutdown` does that itself when it stops). The
    only window left is inside ``rclpy.shutdown()``, whose handler uninstall briefly restores
    SIGTERM's default action (microseconds, at exit). Idempotent; main thread only.

    :raises RuntimeError: outside the main thread (Python only delivers signals there).
    """
    if threading.current_thread() is not threading.main_thread():
        raise RuntimeError("install_stop_handlers() must be called from the main thread")
    if _STOP.persistent:
        return
    for sig in _STOP_SIGNALS:
        previous = signal.signal(sig, _on_stop_signal)
        if previous is not _on_stop_signal:
            _STOP.forward[sig] = previous
    _STOP.persistent = True


class StopRequested(GraphError):
    """:func:`wait_for_matches` was interrupted by a stop signal or the shutdown of the context.

    A normal way to end a process, hence ``exit_code = 0``; a subclass of
    :class:`~fso_ros.errors.GraphError` so that ``except GraphError`` still catches it."""

    exit_code = 0


class _SignalGuard:
    """Installs :func:`_on_stop_signal` for SIGINT and SIGTERM for the duration of a loop and
    puts back exactly the previous C-level actions (rclpy's C++ handlers included) afterwards.

    Every step is a single atomic ``sigaction`` swap from one valid handler to another, so a
    signal arriving at any moment is handled by someone: an earlier version that uninstalled
    rclpy's handlers (``rclpy.signals.uninstall_signal_handlers``) before installing its own and
    re-installed them afterwards left the default action (or rclpy's handler in its torn-down
    state) in place for microseconds at each transition; a SIGTERM sent right when a loop
    started killed the process (exit -15) in 10 of 12 trials, or was lost (hang).

    Without libc's ``sigaction`` or outside the main thread nothing is installed and rclpy's
    handlers keep working (``KeyboardInterrupt`` / ``ExternalShutdownException``)."""

    def __init__(self, enabled: bool) -> None:
        self.enabled = enabled and threading.current_thread() is threading.main_thread()
        self._saved: list[tuple[int, Any, _SigactionSnapshot]] = []

    def __enter__(self) -> _SignalGuard:
        if not self.enabled or _STOP.persistent:  # persistent: our handler is already in place
            return self
        snaps = {sig: _SigactionSnapshot.take(sig) for sig in _STOP_SIGNALS}
        if any(snap is None for snap in snaps.values()):
            self.enabled = False
            return self
        _STOP.active += 1
        for sig in _STOP_SIGNALS:
            previous = signal.signal(sig, _on_stop_signal)
            if previous is not _on_stop_signal:
                _STOP.forward[sig] = previous
            snap = snaps[sig]
            assert snap is not None  # checked above
            self._saved.append((int(sig), previous, snap))
        return self

    def __exit__(self, *_exc: object) -> None:
        if not self._saved:
            return
        try:
            for sig, previous, snap in reversed(self._saved):
                if callable(previous) and previous is not _on_stop_signal:
                    # Python's table must point at the previous Python handler again (rclpy's
                    # SIGINT handler chains to it); the trampoline is a valid handler meanwhile.
                    signal.signal(sig, previous)
                # For SIG_DFL/SIG_IGN the table keeps _on_stop_signal, which forwards; calling
                # signal.signal(sig, SIG_DFL) here would open a window with the default action.
                snap.restore()
        finally:
            self._saved.clear()
            _STOP.active -= 1


def spin_until_shutdown(
    node: Any,
    executor_kind: str = "events",
    period_s: float = 0.05,
    should_stop: Callable[[], bool] | None = None,
    *,
    executor: Any = None,
    handle_signals: bool = True,
    shutdown_on_signal: bool = True,
) -> None:
    """Spin ``node`` until SIGINT/SIGTERM, ``should_stop()`` or the shutdown of its context.

    The loop calls ``executor.spin_once(timeout_sec=period_s)`` (never an untimed call, which
    hangs the EventsExecutor for good) and, before each call, checks in this order: a stop
    signal, ``context.ok()``, ``should_stop()``.

    Signals (main thread, ``handle_signals`` true): while the loop runs, SIGINT and SIGTERM
    only record the signal (:func:`stop_signal`); the loop notices it when the current
    ``spin_once`` returns, i.e. within ``period_s`` plus the running callback (measured: 1-10 ms
    with traffic, <= ``period_s`` idle). No callback is interrupted by ``KeyboardInterrupt``.
    Then, if ``shutdown_on_signal`` (default), the node's context is shut down, as rclpy's own
    handler would have done, so that ``rclpy.ok()`` loops and later calls see it; otherwise the
    context is left valid and the recorded signal makes later loops return at once. The
    previous C-level handlers (rclpy's included) are put back on return, so a signal arriving
    between two loops gets rclpy's usual treatment (context shut down; SIGINT also raises
    ``KeyboardInterrupt``) unless :func:`install_stop_handlers` was called, which processes
    with several loops or start-up waits should do. Without our handlers (other thread, ``handle_signals=False``)
    rclpy's reactions ``KeyboardInterrupt`` and ``ExternalShutdownException`` also end the loop
    normally.

    On exit (normal or by exception) the node is removed from the executor and, unless the
    executor was passed in by the caller, the executor is shut down. The node itself and the
    rclpy context are left to the caller (``node.destroy_node()``, ``rclpy.try_shutdown()``).
    Exceptions raised by callbacks or by ``should_stop`` propagate.

    :param executor_kind: one of :data:`EXECUTORS`, used when ``executor`` is None.
    :param period_s: timeout of each ``spin_once``; bounds the reaction time to signals and to
        ``should_stop``.
    :param executor: an existing executor to use (owned by the caller: not shut down here).
    :raises ParameterError: for an unknown executor kind or a non-positive period.
    """
    period = _check_positive(period_s, "period_s")
    owned = executor is None
    if owned:
        executor = make_executor(executor_kind, context=node.context, param="executor_kind")
    context = node.context
    # Batched spinning (spin_until_future_complete with a timeout) serves many events per call, but the
    # EventsExecutor then leaves rclpy's own signal handlers changed on return; so it is used only when
    # install_stop_handlers() owns the signals for the whole process (every fso_ros node does that).
    batch = (Future() if _STOP.persistent and _is_events(executor)
             and os.environ.get("FSO_SPIN_BATCH", "1") == "1" else None)
    try:
        executor.add_node(node)
        with _SignalGuard(handle_signals):
            while True:
                if _STOP.signum is not None:
                    if shutdown_on_signal:
                        context.try_shutdown()
                    break
                if not context.ok():
                    break
                if should_stop is not None and should_stop():
                    break
                try:
                    if batch is not None:
                        # Serve every event that arrives during `period` in one call: a timed
                        # spin_once returns after each event, and the Python loop around it
                        # then costs more than the callback itself.
                        executor.spin_until_future_complete(batch, timeout_sec=period)
                    else:
                        executor.spin_once(timeout_sec=period)
                except (ExternalShutdownException, KeyboardInterrupt):
                    break
                except _RCLError:
                    # e.g. "failed to initialize wait set: the given context is not valid": the
                    # context was shut down (rclpy's signal handler runs in its own thread)
                    # between the ok() check and spin_once.
                    if context.ok():
                        raise
                    break
    finally:
        try:
            executor.remove_node(node)
        finally:
            if owned:
                executor.shutdown(timeout_sec=1.0)


# --------------------------------------------------------------------------------------------
# Periodic work without executor callbacks
# --------------------------------------------------------------------------------------------

class PolledSubscription:
    """A subscription of ``node`` that no executor sees: its owner takes the samples itself.

    Measured here (rclpy 7.1.6, EventsExecutor, Float64): handing one message to a subscription
    callback costs 40-100 us of CPU (DDS listener -> executor queue -> wake-up -> Python), a direct
    ``take`` of a waiting serialized message 5-6 us and an empty ``take`` about 1 us. A periodic
    node that only needs the newest inputs once per period therefore takes them at its period
    instead of being woken for each message.

    The endpoint belongs to ``node`` (same node name in the ROS graph, names resolved and remapped
    by rcl as for ``create_subscription``), but it is not in ``node.subscriptions``, so executors
    never dispatch it. :meth:`destroy` must be called before ``node.destroy_node()``.
    """

    def __init__(self, node: Any, msg_type: Any, topic: str, qos_profile: QoSProfile) -> None:
        from rclpy.type_support import check_is_valid_msg_type

        check_is_valid_msg_type(msg_type)  # also imports the type support, as create_subscription does
        self.msg_type = msg_type
        with node.handle:
            self._handle = _rclpy_impl.Subscription(node.handle, msg_type, topic, qos_profile.get_c_qos_profile())
        self.topic_name: str = self._handle.get_topic_name()

    def take_raw(self) -> bytes | None:
        """The oldest waiting message, serialized (CDR), or None if none is waiting."""
        taken = self._handle.take_message(self.msg_type, True)
        return None if taken is None else taken[0]

    def take_raw_with_info(self) -> tuple[bytes, dict[str, Any]] | None:
        """The oldest waiting message, serialized, with its message info (``source_timestamp`` in ns
        of the writer's system clock, ``publication_sequence_number``), or None if none is waiting."""
        taken = self._handle.take_message(self.msg_type, True)
        return None if taken is None else (taken[0], taken[1])

    def get_publisher_count(self) -> int:
        """Matched publishers, reader side (the name of rclpy's ``Subscription`` method)."""
        return int(self._handle.get_publisher_count())

    def destroy(self) -> None:
        self._handle.destroy_when_not_in_use()


class InputWaiter:
    """Block until one of a node's :class:`PolledSubscription` s has a message waiting, or a timeout.

    An rcl wait set over the polled endpoints (the ones no executor sees): the calling thread sleeps
    in the middleware and is woken by the arrival of a message, so a stage that needs the inputs of
    the sample in progress reacts within microseconds of their arrival instead of polling on a
    timer (one wake-up per arriving message, none while nothing arrives).
    """

    def __init__(self, context: Any, subscriptions: Iterable[PolledSubscription]) -> None:
        self._handles = [sub._handle for sub in subscriptions]
        self._wait_set = _rclpy_impl.WaitSet(len(self._handles), 0, 0, 0, 0, 0, context.handle)

    def wait(self, timeout_s: float) -> bool:
        """Wait at most ``timeout_s`` seconds for a message; True if one is waiting."""
        wait_set = self._wait_set
        wait_set.clear_entities()
        for handle in self._handles:
            wait_set.add_subscription(handle)
        wait_set.wait(max(0, int(timeout_s * 1e9)))
        return bool(wait_set.get_ready_entities("subscription"))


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
        if priority > 0:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
        else:
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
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
    if priority <= 0:
        return
    policy = os.sched_getscheduler(0)
    previous = os.sched_getparam(0)
    set_fifo_priority(priority, param)
    os.sched_setscheduler(0, policy, previous)


# --------------------------------------------------------------------------------------------
# QoS
# --------------------------------------------------------------------------------------------

def fso_qos(depth: int = 1000) -> QoSProfile:
    """The QoS profile of every fso_ros topic.

    * RELIABLE: the lockstep between plant, channel and controller cannot lose a sample.
    * TRANSIENT_LOCAL: a subscriber that matched late still receives the samples already
      published (up to ``depth``), so start-up order does not matter.
    * KEEP_LAST ``depth``: bounds the memory the writer keeps for late joiners and for
      retransmissions.

    Liveliness (AUTOMATIC) and the durations (deadline, lifespan, lease: infinite) are spelled
    out instead of left at "system default" so that :func:`qos_to_dict` writes the values in
    effect. They are what Fast DDS uses for the defaults anyway.

    :raises ParameterError: if ``depth`` is not an integer >= 1.
    """
    if isinstance(depth, bool) or not isinstance(depth, int) or depth < 1:
        raise ParameterError(f"parameter 'depth' must be an integer >= 1, got {depth!r}")
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=depth,
        reliability=ReliabilityPolicy.RELIABLE,
        durability=DurabilityPolicy.TRANSIENT_LOCAL,
        liveliness=LivelinessPolicy.AUTOMATIC,
        deadline=Infinite,
        lifespan=Infinite,
        liveliness_lease_duration=Infinite,
    )


def fso_lossless_qos() -> QoSProfile:
    """QoS of subscriptions that must not lose a sample even when their callbacks fall behind.

    Like :func:`fso_qos` but KEEP_ALL: the DDS reader keeps every sample until the
    application takes it and acknowledges at once, so the writer's keep-last-1000
    history never overwrites a sample this reader has not received. Used by the
    recorder and by the launcher's monitor; the cost is memory while they catch up.
    History is not part of QoS compatibility, so it matches every fso publisher.
    """
    return QoSProfile(
        history=HistoryPolicy.KEEP_ALL,
        reliability=ReliabilityPolicy.RELIABLE,
        durability=DurabilityPolicy.TRANSIENT_LOCAL,
        liveliness=LivelinessPolicy.AUTOMATIC,
        deadline=Infinite,
        lifespan=Infinite,
        liveliness_lease_duration=Infinite,
    )


#: Depth of the real-time data profile: rclpy's ``qos_profile_sensor_data`` depth. The loop nodes
#: take every waiting sample each period and use the newest, so more than a few is never needed.
REALTIME_DEPTH = 5


def fso_realtime_qos(depth: int = REALTIME_DEPTH) -> QoSProfile:
    """QoS of the data topics in real-time mode: a conventional 1 kHz sensor stream.

    * BEST_EFFORT: a sample lost in transport is not resent. In real time a resent sample
      would arrive after the slot that needed it and be worthless (every node holds the
      newest input); best effort also spares the acknowledgement traffic of 8 topics at 1 kHz
      on a 2-core machine. A best-effort *or* reliable subscriber (``ros2 topic echo``'s
      default adapts to the publisher) matches it.
    * VOLATILE: a late subscriber gets no backlog (``ros2 topic echo`` prints live samples,
      not up to a second of history as the lockstep profile made it do).
    * KEEP_LAST ``depth`` (5, as ``qos_profile_sensor_data``).

    The recorder subscribes with :func:`fso_recorder_qos` and counts what it could not get.

    :raises ParameterError: if ``depth`` is not an integer >= 1.
    """
    profile = fso_qos(depth)
    profile.reliability = ReliabilityPolicy.BEST_EFFORT
    profile.durability = DurabilityPolicy.VOLATILE
    return profile


#: ``run.mode`` values and the data QoS of each.
_DATA_QOS = {"lockstep": fso_qos, "realtime": fso_realtime_qos}


def fso_data_qos(mode: str) -> QoSProfile:
    """QoS of the fso data topics in ``mode``: :func:`fso_qos` (lossless) in lockstep,
    :func:`fso_realtime_qos` in real time.

    :raises ParameterError: for an unknown mode.
    """
    if mode not in _DATA_QOS:
        raise ParameterError(f"parameter 'run.mode' must be one of {', '.join(map(repr, _DATA_QOS))}, got {mode!r}")
    return _DATA_QOS[mode]()


def fso_recorder_qos(mode: str) -> QoSProfile:
    """QoS of the recorder's subscriptions in ``mode``: KEEP_ALL, so that nothing that reaches
    the reader is overwritten before the recorder takes it; otherwise as the data profile
    (a transient-local reader would not match a volatile writer, a reliable reader not a
    best-effort one). Lockstep: :func:`fso_lossless_qos`."""
    if mode == "lockstep":
        return fso_lossless_qos()
    profile = fso_data_qos(mode)
    profile.history = HistoryPolicy.KEEP_ALL
    return profile


def fso_sync_qos(depth: int = 1) -> QoSProfile:
    """QoS of ``fso/sync`` (graph announcements and the shared epoch), whatever the data QoS.

    RELIABLE + TRANSIENT_LOCAL: a node started later still receives every other node's last
    announcement, among them the epoch. Writers keep their last one (``depth`` 1); readers use
    a larger depth (announcements of many writers arrive together when a node joins).
    """
    return fso_qos(depth)


def _duration_dict(duration: Any) -> dict[str, int]:
    ns = int(duration.nanoseconds)
    return {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}


def _policy_name(policy: Any) -> str:
    return str(policy.name).lower()


def qos_to_dict(profile: QoSProfile) -> dict[str, Any]:
    """A plain dict of ``profile`` in the layout of rosbag2 metadata version 9
    (``offered_qos_profiles`` entries): policies as lower-case names (``keep_last``,
    ``reliable``, ``transient_local``, ``automatic``, ...), durations as ``{sec, nsec}``
    (infinite = ``{sec: 9223372036, nsec: 854775807}``, as rosbag2 writes it).

    Use the same dict for ``metadata.yaml`` and for the MCAP channel metadata: readers such as
    ``rosbags`` silently yield no message when the two disagree.
    """
    return {
        "history": _policy_name(profile.history),
        "depth": int(profile.depth),
        "reliability": _policy_name(profile.reliability),
        "durability": _policy_name(profile.durability),
        "deadline": _duration_dict(profile.deadline),
        "lifespan": _duration_dict(profile.lifespan),
        "liveliness": _policy_name(profile.liveliness),
        "liveliness_lease_duration": _duration_dict(profile.liveliness_lease_duration),
        "avoid_ros_namespace_conventions": bool(profile.avoid_ros_namespace_conventions),
    }


# --------------------------------------------------------------------------------------------
# Graph matching
# --------------------------------------------------------------------------------------------

def _required(endpoint: Any, min_count: int | Mapping[Any, int]) -> int:
    if isinstance(min_count, Mapping):
        for key in (endpoint, endpoint.topic_name):
            try:
                if key in min_count:
                    value = min_count[key]
                    break
            except TypeError:  # unhashable key type in a user mapping
                continue
        else:
            value = 1
    else:
        value = min_count
    if isinstance(value, bool) or not isinstance(value, int) or value < 0:
        raise ParameterError(f"parameter 'min_count' must be an integer >= 0, got {value!r}")
    return value


def wait_for_matches(
    node: Any,
    publishers: Iterable[Any] = (),
    subscriptions: Iterable[Any] = (),
    min_count: int | Mapping[Any, int] = 1,
    timeout_s: float = 10.0,
    executor: Any = None,
    *,
    poll_s: float = 0.01,
) -> None:
    """Wait until every publisher has at least n matched subscriptions and every subscription
    at least n matched publishers.

    ``min_count`` is one n for all endpoints, or a mapping from endpoint object or topic name
    (as in ``endpoint.topic_name``, e.g. ``"/ring/1"``) to n; endpoints not in the mapping need 1.

    Matching is done by the middleware's discovery threads, so the counts progress without
    spinning. If ``executor`` is given, the loop spins it with ``spin_once(timeout_sec=poll_s)``
    so that callbacks (e.g. samples of a transient-local publisher arriving early) are served
    while waiting; the node is added to it if needed and removed again afterwards in that case.
    Without an executor the loop sleeps ``poll_s`` between checks: it never adds ``node`` to a
    temporary executor, because rclpy would silently take the node away from the executor it
    belongs to.

    :raises GraphError: on timeout, naming every endpoint short of its count with the count seen.
    :raises StopRequested: (a GraphError with exit code 0) if the rclpy context is shut down
        or a stop signal is recorded (:func:`stop_signal`) while waiting.
    :raises ParameterError: for a negative count or a non-positive timeout.
    """
    timeout = _check_positive(timeout_s, "timeout_s")
    poll = _check_positive(poll_s, "poll_s")
    checks: list[tuple[str, Any, Callable[[], int], int]] = []
    for pub in publishers:
        checks.append(("publisher", pub, pub.get_subscription_count, _required(pub, min_count)))
    for sub in subscriptions:
        checks.append(("subscription", sub, sub.get_publisher_count, _required(sub, min_count)))

    added = False
    if executor is not None and node not in executor.get_nodes():
        executor.add_node(node)
        added = True
    deadline = time.monotonic() + timeout
    try:
        while True:
            if not node.context.ok() or _STOP.signum is not None:
                raise StopRequested(
                    f"node '{node.get_fully_qualified_name()}': "
                    + ("the ROS context was shut down" if _STOP.signum is None
                       else f"stop signal {signal.Signals(_STOP.signum).name} received")
                    + " while waiting for matching endpoints"
                )
            try:
                short = [(kind, ep, count(), need) for kind, ep, count, need in checks]
            except _RCLError:
                if node.context.ok():
                    raise
                continue  # context shut down meanwhile: reported by the check above
            short = [item for item in short if item[2] < item[3]]
            if not short:
                return
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                details = "; ".join(
                    f"{kind} '{ep.topic_name}' has {seen} matched "
                    f"{'subscription' if kind == 'publisher' else 'publisher'}(s), needs {need}"
                    for kind, ep, seen, need in short
                )
                topics = ", ".join(sorted({ep.topic_name for _, ep, _, _ in short}))
                raise GraphError(
                    f"node '{node.get_fully_qualified_name()}': topics not matched within "
                    f"{timeout:g} s: {topics} ({details}). Is the peer running, on the same "
                    f"ROS_DOMAIN_ID ({os.environ.get('ROS_DOMAIN_ID', 'unset')}), with compatible QoS?"
                )
            step = min(poll, remaining)
            if executor is not None:
                try:
                    executor.spin_once(timeout_sec=step)
                except (ExternalShutdownException, _RCLError):
                    if node.context.ok():
                        raise
                    continue  # reported by the context check above
            else:
                time.sleep(step)
    finally:
        if added:
            executor.remove_node(node)


# --------------------------------------------------------------------------------------------
# Environment and domain ids
# --------------------------------------------------------------------------------------------

def _check_domain_id(domain_id: object, param: str = "domain_id") -> int:
    if isinstance(domain_id, bool) or not isinstance(domain_id, int) or not (
        DOMAIN_ID_MIN <= domain_id <= DOMAIN_ID_MAX
    ):
        raise ParameterError(
            f"parameter '{param}' must be an integer in {DOMAIN_ID_MIN}..{DOMAIN_ID_MAX}, got {domain_id!r}"
        )
    return domain_id


def ros_environment(domain_id: int, base: Mapping[str, str] | None = None) -> dict[str, str]:
    """Environment for a child process of the ROS graph: a copy of ``base`` (default
    ``os.environ``) with discovery restricted to this machine
    (``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``), ``ROS_DOMAIN_ID``, Fast DDS as RMW and
    unbuffered Python output. The deprecated ``ROS_LOCALHOST_ONLY`` is removed so that it cannot
    override the discovery range.

    :raises ParameterError: if ``domain_id`` is not an integer in 0..101.
    """
    _check_domain_id(domain_id)
    env = dict(os.environ if base is None else base)
    env.pop("ROS_LOCALHOST_ONLY", None)
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env["ROS_DOMAIN_ID"] = str(domain_id)
    env["RMW_IMPLEMENTATION"] = "rmw_fastrtps_cpp"
    env["PYTHONUNBUFFERED"] = "1"
    return env


def parse_domain_ids(spec: str) -> list[int]:
    """Parse ``"60-80"``, ``"61,63,70-75"`` or ``"7"`` into a sorted list of distinct domain ids.

    :raises ParameterError: for malformed text or ids outside 0..101.
    """
    ids: set[int] = set()
    for part in str(spec).split(","):
        part = part.strip()
        if not part:
            continue
        try:
            if "-" in part:
                lo_text, hi_text = part.split("-", 1)
                lo, hi = int(lo_text), int(hi_text)
            else:
                lo = hi = int(part)
        except ValueError:
            raise ParameterError(
                f"domain id list {spec!r}: {part!r} is neither an integer nor a range 'a-b'"
            ) from None
        if lo > hi:
            raise ParameterError(f"domain id list {spec!r}: empty range {part!r}")
        for value in (lo, hi):
            _check_domain_id(value, param="domain id list")
        ids.update(range(lo, hi + 1))
    if not ids:
        raise ParameterError(f"domain id list {spec!r} is empty")
    return sorted(ids)


def _default_lock_dir() -> Path:
    return Path(tempfile.gettempdir()) / "fso_ros-domain-locks"


def _domain_in_use(domain_id: int, participants: int = 8) -> bool:
    """True if a DDS participant on this machine already holds one of the first unicast
    metatraffic ports of ``domain_id`` (RTPS port mapping: 7400 + 250*d + 10 + 2*p). Catches
    ROS processes of the domain that did not take a :class:`DomainLease`."""
    base = 7400 + 250 * domain_id + 10
    for p in range(participants):
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
            try:
                sock.bind(("0.0.0.0", base + 2 * p))
            except OSError as exc:
                if exc.errno == errno.EADDRINUSE:
                    return True
                return False  # cannot tell (e.g. no IPv4): rely on the lock alone
    return False


class DomainLease:
    """Exclusive use of a ROS domain id among the processes of this machine that use leases.

    On construction the lease picks, in random order, an id from ``candidates`` (default: the
    ids of ``$FSO_ROS_DOMAIN_IDS``, else 1..101) minus ``exclude``, such that

    * an exclusive, non-blocking ``fcntl.flock`` on ``<lock_dir>/domain-<id>.lock`` succeeds
      (flock locks are per open file: they also exclude other leases of the same process), and
    * unless ``probe_ports`` is false, no DDS participant already listens on that domain's
      unicast discovery ports (catches ROS processes that did not take a lease).

    The lock is held until :meth:`release` (or the end of the ``with`` block, or garbage
    collection): keep the object for the lifetime of the run. Child processes do not inherit
    it (``subprocess`` closes descriptors), so the parent must hold it.

    :raises GraphError: if every candidate is taken.
    :raises ParameterError: for invalid candidates or exclusions.
    """

    def __init__(
        self,
        exclude: Iterable[int] = (),
        *,
        candidates: Iterable[int] | None = None,
        lock_dir: str | os.PathLike[str] | None = None,
        probe_ports: bool = True,
    ) -> None:
        excluded = {_check_domain_id(i, param="exclude") for i in exclude}
        if candidates is None:
            spec = os.environ.get(DOMAIN_IDS_ENV)
            pool = parse_domain_ids(spec) if spec else list(range(1, DOMAIN_ID_MAX + 1))
        else:
            pool = sorted({_check_domain_id(i, param="candidates") for i in candidates})
        pool = [i for i in pool if i not in excluded]
        random.SystemRandom().shuffle(pool)
        self.lock_dir = Path(lock_dir) if lock_dir is not None else _default_lock_dir()
        self._fd: int | None = None
        self.domain_id: int = -1
        self.lock_path: Path | None = None

        self._make_lock_dir()
        busy: list[int] = []
        for domain_id in pool:
            path = self.lock_dir / f"domain-{domain_id}.lock"
            fd = self._open(path)
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError as exc:
                os.close(fd)
                if exc.errno in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
                    busy.append(domain_id)
                    continue
                raise
            if probe_ports and _domain_in_use(domain_id):
                fcntl.flock(fd, fcntl.LOCK_UN)
                os.close(fd)
                busy.append(domain_id)
                continue
            self._fd, self.domain_id, self.lock_path = fd, domain_id, path
            try:
                os.ftruncate(fd, 0)
                os.write(fd, f"{os.getpid()}\n".encode())
            except OSError:  # read-only lock file of another user: the lock alone matters
                pass
            return
        raise GraphError(
            f"no free ROS domain id: all {len(pool)} candidate(s) are leased or in use"
            + (f" (e.g. {sorted(busy)[:10]})" if busy else "")
            + f"; set {DOMAIN_IDS_ENV} to another range or end the runs holding them"
        )

    def _make_lock_dir(self) -> None:
        try:
            self.lock_dir.mkdir(mode=0o777, exist_ok=True)
            if self.lock_dir.stat().st_uid == os.getuid():
                os.chmod(self.lock_dir, 0o1777)  # shared between users, like /tmp
        except OSError as exc:
            raise GraphError(f"cannot create the domain lock directory {self.lock_dir}: {exc}") from exc

    @staticmethod
    def _open(path: Path) -> int:
        try:
            fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o666)
        except PermissionError:
            fd = os.open(path, os.O_RDONLY | os.O_CLOEXEC)
        return fd

    @property
    def held(self) -> bool:
        """True until :meth:`release`."""
        return self._fd is not None

    def release(self) -> None:
        """Give the id back (idempotent)."""
        fd, self._fd = self._fd, None
        if fd is not None:
            try:
                fcntl.flock(fd, fcntl.LOCK_UN)
            finally:
                os.close(fd)

    def environment(self, base: Mapping[str, str] | None = None) -> dict[str, str]:
        """:func:`ros_environment` for this lease's domain id."""
        return ros_environment(self.domain_id, base)

    def __int__(self) -> int:
        return self.domain_id

    __index__ = __int__

    def __enter__(self) -> DomainLease:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.release()

    def __del__(self) -> None:
        try:
            self.release()
        except Exception:
            pass

    def __repr__(self) -> str:
        state = "held" if self.held else "released"
        return f"DomainLease(domain_id={self.domain_id}, {state})"


def choose_free_domain_id(exclude: Iterable[int] = (), **kwargs: Any) -> DomainLease:
    """Lease a domain id unlikely to be used by a concurrent run; see :class:`DomainLease`.

    Returns the lease, not a bare int: the id is only reserved while the lease is held. Use
    ``lease.domain_id`` (or ``int(lease)``) and keep ``lease`` alive for the whole run::

        with choose_free_domain_id() as lease:
            env = ros_environment(lease.domain_id)
            ...
    """
    return DomainLease(exclude, **kwargs)


def _lock_holder(path: Path) -> str:
    """The pid a lease wrote into its lock file, as text ('' if unknown)."""
    try:
        text = path.read_text(encoding="ascii", errors="replace").strip()
    except OSError:
        return ""
    return text if text.isdigit() else ""


def lease_domain_id(domain_id: int, *, lock_dir: str | os.PathLike[str] | None = None,
                    param: str = "--domain-id") -> DomainLease:
    """Lease exactly ``domain_id`` (an id the user chose) as :class:`DomainLease` does.

    :raises GraphError: with a one-line reason if the id is leased by another fso graph (naming the
        pid in its lock file) or a DDS participant of this machine already uses it.
    :raises ParameterError: if the id is not in 0..101.
    """
    _check_domain_id(domain_id, param=param)
    try:
        return DomainLease(candidates=[domain_id], lock_dir=lock_dir)
    except GraphError:
        pass
    path = (Path(lock_dir) if lock_dir is not None else _default_lock_dir()) / f"domain-{domain_id}.lock"
    holder = _lock_holder(path)
    locked = False
    try:
        fd = DomainLease._open(path)
    except OSError:
        fd = None
    if fd is not None:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            fcntl.flock(fd, fcntl.LOCK_UN)
        except OSError:
            locked = True
        finally:
            os.close(fd)
    if locked:
        who = f"another fso graph (pid {holder}, lock {path})" if holder else f"another fso graph (lock {path})"
    else:
        who = "another ROS 2 process of this machine (a DDS participant holds its discovery ports)"
    raise GraphError(f"{param} {domain_id} is already used by {who}: two graphs on one domain mix each other's "
                     "messages; choose another id, omit --domain-id to lease a free one, or pass --force-domain")
