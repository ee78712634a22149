"""The two run loops a node's main thread serves between executor spins, as strategy objects.

* :data:`REALTIME`: the slots of the shared real-time schedule (:func:`run_periodic`).
* :data:`LOCKSTEP_POLLING`: lockstep with polled inputs (:func:`run_lockstep_polling`).

``run_node`` spins the executor until one of :data:`LOOPS` is pending, runs it, and spins again.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from rclpy.task import Future

from fso_ros.ros.node import FsoNode
from fso_ros.ros.realtime import precise_sleep_until, renice_other_threads, set_fifo_priority, set_timer_slack
from fso_ros.ros.signals import stop_signal
from fso_ros.ros.subscriptions import InputWaiter


#: Real time: the executor (parameter services, the report timer) is served after every this many
#: slots; each serving costs an executor call, and 10 ms is ample for a parameter request.
SERVE_EXECUTOR_EVERY = 10


def run_periodic(node: FsoNode, executor: Any) -> None:
    """The real-time loop of ``node`` (main thread) until its run is done, a stop signal or shutdown.

    Each slot: sleep until its start, serve it (:meth:`FsoNode.serve_period`); every
    :data:`SERVE_EXECUTOR_EVERY` slots, run the executor's ready callbacks without waiting.
    With ``run.realtime_priority`` > 0 the loop runs under SCHED_FIFO; the final report is
    written after the loop, under normal scheduling again, so that a node finishing first does
    not hold a core while the others serve their last slots.
    """
    clock = node.run_clock
    assert clock is not None
    set_timer_slack(1)
    priority, context = node.scenario.realtime_priority, node.context
    ready = Future()  # never completed: spin_until_future_complete(timeout 0) only drains ready work
    executor.add_node(node)
    node.in_periodic_loop = True
    try:
        if priority > 0:
            set_fifo_priority(priority)
        if node.scenario.middleware_niceness > 0:
            renice_other_threads(node.scenario.middleware_niceness)
        while node.periodic_pending and node.fatal is None and stop_signal() is None and context.ok():
            node.serve_period(precise_sleep_until(clock.next_deadline()))
            if clock.served % SERVE_EXECUTOR_EVERY == 0:
                executor.spin_until_future_complete(ready, timeout_sec=0.0)
    finally:
        node.in_periodic_loop = False
        try:
            if priority > 0:
                set_fifo_priority(0)
        finally:
            executor.remove_node(node)
    if node.done:
        node.write_report()
        node.get_logger().info(f"run done: {node.summary_line()}")


#: Lockstep polling: seconds between two servings of the executor (sync, parameters, reports).
LOCKSTEP_SERVE_PERIOD_S = 0.005


def run_lockstep_polling(node: FsoNode, executor: Any) -> None:
    """The lockstep loop of ``node`` with polled inputs, until its run is done, a stop signal or shutdown.

    Every waiting input is taken directly and handed to its callback in the order of its topic (the
    same callbacks, hence the same results, as with executor dispatch); with nothing waiting the loop
    yields the core (``run.lockstep_inputs: yield``: ``sched_yield``, no sleep, so the next sample is
    taken microseconds after it arrives) or blocks in an rcl wait set (``wait``). The executor
    (fso/sync, parameter services, the report timer) is served every
    :data:`LOCKSTEP_SERVE_PERIOD_S`. Once the node's run is done the loop ends and the caller goes
    back to spinning the executor, which costs nothing while idle.
    """
    ready = Future()  # never completed: spin_until_future_complete(timeout 0) only drains ready work
    context = node.context
    waiter = None if node.scenario.lockstep_inputs == "yield" else InputWaiter(context, node.polled_inputs())
    executor.add_node(node)
    next_serve = 0.0
    try:
        while node.polling_pending and node.fatal is None and stop_signal() is None and context.ok():
            took = node.poll_inputs()
            now = time.monotonic()
            if now >= next_serve:
                executor.spin_until_future_complete(ready, timeout_sec=0.0)
                next_serve = now + LOCKSTEP_SERVE_PERIOD_S
            if took:
                continue
            if waiter is None:
                os.sched_yield()
            else:
                waiter.wait(LOCKSTEP_SERVE_PERIOD_S)
    finally:
        executor.remove_node(node)


@dataclass(frozen=True)
class Loop:
    """A run loop: ``pending(node)`` while the node's run needs it, ``run(node, executor)`` serves it
    until done, a stop or an error; ``ends_hand_started_run``: a node not started by the launcher
    ends its process once this loop's run is done."""

    name: str
    pending: Callable[[FsoNode], bool]
    run: Callable[[FsoNode, Any], None]
    ends_hand_started_run: bool


REALTIME = Loop("realtime", lambda node: node.periodic_pending, run_periodic, True)
# in lockstep a node keeps serving its writers' history to slower peers until it is stopped
LOCKSTEP_POLLING = Loop("lockstep polling", lambda node: node.polling_pending, run_lockstep_polling, False)
LOOPS = (LOCKSTEP_POLLING, REALTIME)
