"""Executors, spinning until a stop, and waiting for matched endpoints.

``MultiThreadedExecutor`` delivers ~2 messages/s across processes with the PyPI wheels here, so
only the EventsExecutor and the single-threaded one are offered. Bad arguments raise
:class:`~fso_ros.errors.ParameterError`, graph failures :class:`~fso_ros.errors.GraphError`.
"""

from __future__ import annotations

import math
import os
import signal
import time
from collections.abc import Callable, Iterable, Mapping
from typing import Any

from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy_impl
from rclpy.task import Future

from fso_ros.errors import GraphError, ParameterError
from fso_ros.ros.signals import SignalGuard, StopRequested, handlers_persistent, stop_signal

RCLError = _rclpy_impl.RCLError

#: Executor kinds accepted by :func:`make_executor` (first one is the default).
EXECUTORS = ("events", "single")


def make_executor(kind: str = "events", *, context: Any = None, param: str = "executor") -> Any:
    """Return a new executor of the given kind.

    ``"events"``: ``rclpy.experimental.EventsExecutor`` (fastest here: 3-4x the cycles/s of the
    single-threaded executor in bench/bench_ring.py's 4-process ring, at lower CPU per cycle;
    never call it without a timeout, see :mod:`fso_ros.ros.signals`).
    ``"single"``: ``rclpy.executors.SingleThreadedExecutor``.

    :param context: rclpy context (default: the default one; it must be initialised for ``"events"``).
    :param param: name of the user-facing parameter, used in the error message.
    :raises ParameterError: for an unknown kind.
    """
    if not isinstance(kind, str) or kind not in EXECUTORS:
        raise ParameterError(f"parameter '{param}' must be one of {', '.join(map(repr, EXECUTORS))}, got {kind!r}")
    if kind == "events":
        from rclpy.experimental import EventsExecutor

        return EventsExecutor(context=context)
    return SingleThreadedExecutor(context=context)


def _check_positive(value: object, param: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not 0 < value < math.inf:
        raise ParameterError(f"parameter '{param}' must be a positive, finite number of seconds, got {value!r}")
    return float(value)


def spin_until_shutdown(node: Any, executor_kind: str = "events", period_s: float = 0.05,
                        should_stop: Callable[[], bool] | None = None, *, executor: Any = None,
                        handle_signals: bool = True, shutdown_on_signal: bool = True) -> None:
    """Spin ``node`` until SIGINT/SIGTERM, ``should_stop()`` or the shutdown of its context.

    The loop calls ``executor.spin_once(timeout_sec=period_s)`` (never an untimed call, which
    hangs the EventsExecutor for good) and, before each call, checks in this order: a stop
    signal, ``context.ok()``, ``should_stop()``.

    Signals (main thread, ``handle_signals`` true): while the loop runs, SIGINT and SIGTERM only
    record the signal (:class:`~.signals.SignalGuard`); the loop ends when the current ``spin_once``
    returns (1-10 ms with traffic, <= ``period_s`` idle) and, if ``shutdown_on_signal``, shuts the
    node's context down as rclpy's handler would. Otherwise rclpy's ``KeyboardInterrupt`` /
    ``ExternalShutdownException`` end the loop.

    On exit (normal or by exception) the node is removed from the executor and, unless the
    executor was passed in by the caller (``executor``; else a new one of ``executor_kind``, one
    of :data:`EXECUTORS`), the executor is shut down. The node itself and the rclpy context are
    left to the caller (``node.destroy_node()``, ``rclpy.try_shutdown()``). Exceptions raised by
    callbacks or by ``should_stop`` propagate. ``period_s`` (the timeout of each ``spin_once``)
    bounds the reaction time to signals and to ``should_stop``.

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
    batch = (Future() if handlers_persistent() and not isinstance(executor, SingleThreadedExecutor)
             and os.environ.get("FSO_SPIN_BATCH", "1") == "1" else None)
    try:
        executor.add_node(node)
        with SignalGuard(handle_signals):
            while True:
                if stop_signal() is not None:
                    if shutdown_on_signal:
                        context.try_shutdown()
                    break
                if not context.ok() or (should_stop is not None and should_stop()):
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
                except RCLError:
                    # e.g. "failed to initialize wait set: the given context is not valid": the context was
                    # shut down (rclpy's signal handler runs in its own thread) between ok() and spin_once.
                    if context.ok():
                        raise
                    break
    finally:
        try:
            executor.remove_node(node)
        finally:
            if owned:
                executor.shutdown(timeout_sec=1.0)


def _required(endpoint: Any, min_count: int | Mapping[Any, int]) -> int:
    value: Any = min_count
    if isinstance(min_count, Mapping):
        value = 1
        for key in (endpoint, endpoint.topic_name):
            try:
                if key in min_count:
                    value = min_count[key]
                    break
            except TypeError:  # unhashable key type in a user mapping
                continue
    if isinstance(value, bool) or not isinstance(value, int) or value < 0:
        raise ParameterError(f"parameter 'min_count' must be an integer >= 0, got {value!r}")
    return value


def wait_for_matches(node: Any, publishers: Iterable[Any] = (), subscriptions: Iterable[Any] = (),
                     min_count: int | Mapping[Any, int] = 1, timeout_s: float = 10.0, executor: Any = None, *,
                     poll_s: float = 0.01) -> None:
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
    checks = [("publisher", pub, pub.get_subscription_count, _required(pub, min_count)) for pub in publishers]
    checks += [("subscription", sub, sub.get_publisher_count, _required(sub, min_count)) for sub in subscriptions]
    added = executor is not None and node not in executor.get_nodes()
    if added:
        executor.add_node(node)
    deadline = time.monotonic() + timeout
    name = node.get_fully_qualified_name()
    try:
        while True:
            signum = stop_signal()
            if not node.context.ok() or signum is not None:
                raise StopRequested(f"node '{name}': " + ("the ROS context was shut down" if signum is None else
                                                          f"stop signal {signal.Signals(signum).name} received")
                                    + " while waiting for matching endpoints")
            try:
                short = [(kind, ep, seen, need) for kind, ep, count, need in checks if (seen := count()) < need]
            except RCLError:
                if node.context.ok():
                    raise
                continue  # context shut down meanwhile: reported by the check above
            if not short:
                return
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                details = "; ".join(f"{kind} '{ep.topic_name}' has {seen} matched "
                                    f"{'subscription' if kind == 'publisher' else 'publisher'}(s), needs {need}"
                                    for kind, ep, seen, need in short)
                topics = ", ".join(sorted({ep.topic_name for _, ep, _, _ in short}))
                raise GraphError(f"node '{name}': topics not matched within {timeout:g} s: {topics} ({details}). "
                                 f"Is the peer running, on the same ROS_DOMAIN_ID "
                                 f"({os.environ.get('ROS_DOMAIN_ID', 'unset')}), with compatible QoS?")
            step = min(poll, remaining)
            if executor is None:
                time.sleep(step)
                continue
            try:
                executor.spin_once(timeout_sec=step)
            except (ExternalShutdownException, RCLError):
                if node.context.ok():
                    raise  # else: reported by the context check above
    finally:
        if added:
            executor.remove_node(node)
