"""``FsoNode``, the base class of every fso_ros node: scenario parameters, topics with the mode's QoS,
input sanitising, the graph's synchronisation on ``fso/sync``, real-time slots, run reports.

Every node declares the whole scenario schema of :mod:`fso_ros.config` as read-only ROS parameters
(typed descriptors with description, source and range), so one ``--params-file config/paper.yaml``
configures the graph; a bad value or an override of a name no node declares stops the node with
exit code 2 (:mod:`fso_ros.ros.args`). Data topics carry ``std_msgs/msg/Float64`` with the QoS of
the mode (:func:`fso_ros.ros.qos.fso_data_qos`). On ``fso/sync`` (JSON, reliable + transient-local)
every node announces its mode, sample period and epoch source; the epoch source also announces the
epoch, the CLOCK_MONOTONIC instant of sample 0 (:mod:`fso_ros.ros.sync`). Nodes in different modes
or periods stop with exit code 2.

* ``lockstep``: a node computes sample ``k`` once it has every input of sample ``k``; the graph
  is deterministic and equals the reference simulator number for number.
* ``realtime``: one slot per sample at ``1/dt`` on the monotonic clock, zero-order hold on the
  newest inputs, taken from subscriptions no executor dispatches
  (:class:`~fso_ros.ros.subscriptions.PolledSubscription`); late and missed periods counted
  (:class:`~fso_ros.ros.clock.RunClock`). The loops are in :mod:`fso_ros.ros.loops`.
"""

from __future__ import annotations

import array
import json
import math
import os
import time
from pathlib import Path
from typing import Any, Callable, Mapping

import numpy as np
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
from rclpy.clock import Clock, ClockType
from rclpy.duration import Duration
from rclpy.node import Node
from std_msgs.msg import Float64, String

from fso_ros import config
from fso_ros.cdr import CDR_LE_HEADER as _CDR_HEADER  # Float64 in CDR: encapsulation header, then the double
from fso_ros.cdr import FLOAT64 as _CDR_FLOAT64
from fso_ros.errors import FsoError, GraphError, ParameterError
from fso_ros.integrity import SequenceWatch, publisher_of
from fso_ros.models.bounds import signal_ranges
from fso_ros.nodes.node_parameters import COMMON_PARAMETERS, DEFAULT_EPOCH_SOURCE, NodeParameter
from fso_ros.ros.args import check_parameter_overrides, command_line_parameters, node_args
from fso_ros.ros.clock import RunClock
from fso_ros.ros.qos import fso_data_qos, fso_sync_qos
from fso_ros.ros.report import ReportWriter
from fso_ros.ros.subscriptions import InputWaiter, PolledSubscription
from fso_ros.ros.sync import BOOT_ID, START_LEAD_S, announcement
from fso_ros.topology import NODE_TOPICS, SYNC_TOPIC, TOPICS


#: Lateness samples a real-time node keeps for its percentiles (10 minutes at 1 kHz, 4.8 MB); a
#: longer run still counts late and missed periods.
LATENESS_CAPACITY = 600_000

#: Why every scenario parameter is read-only (shown by ``ros2 param describe``).
READ_ONLY_REASON = ("read-only: fixed for the run; every node of the graph uses the same scenario (the "
                    "controller's K is designed for it), restart the graph to change it")


def _descriptor(spec: config.ParameterSpec) -> ParameterDescriptor:
    # No type: rclpy's declare_parameter sets a static descriptor's type from the default's.
    descriptor = ParameterDescriptor(
        name=spec.name, read_only=True,
        description=f"{spec.description} [{spec.unit or '-'}]; source: {spec.source}",
        additional_constraints=f"allowed: {spec.range_text()}; {READ_ONLY_REASON}")
    if spec.low is not None and spec.high is not None:
        if spec.kind == "float":
            descriptor.floating_point_range = [FloatingPointRange(from_value=float(spec.low),
                                                                  to_value=float(spec.high), step=0.0)]
        elif spec.kind == "int" and spec.high < 2**63:
            descriptor.integer_range = [IntegerRange(from_value=int(spec.low), to_value=int(spec.high), step=1)]
    return descriptor


def let_readers_hear(publisher: Any, readers: int, timeout_s: float) -> None:
    """Wait, for at most ``timeout_s`` in all, until ``publisher`` has matched ``readers`` subscriptions
    and they have acknowledged what it published (a transient-local writer: a reader that matches late
    still receives it). Before a process stops on an error about a peer, so that the peer hears it."""
    deadline = time.monotonic() + timeout_s
    while publisher.get_subscription_count() < readers and time.monotonic() < deadline:
        time.sleep(0.01)
    remaining = max(0.0, deadline - time.monotonic())
    publisher.wait_for_all_acked(Duration(nanoseconds=int(remaining * 1e9)))


def _steady_clock() -> Clock:
    return Clock(clock_type=ClockType.STEADY_TIME)


class FsoNode(Node):
    """Base class: scenario parameters, publishers/subscriptions with the mode's QoS, the graph's
    synchronisation on ``fso/sync``, reports."""

    #: Seconds between progress reports to ``stats_file`` (None: the node writes its own). The
    #: launcher's watchdog (``run.watchdog_s``, at least 0.5 s) takes a report file that stands still
    #: for longer than that as a stalled node, so this stays well below it.
    progress_period_s: float | None = 0.25
    #: Node-level parameters of the subclass (declared read-only with the common ones).
    node_parameters: tuple[NodeParameter, ...] = ()
    #: Read-only *output* parameters the subclass declares once known (:meth:`declare_outputs`), as
    #: (name, description): listed by ``--help``; an override of one is refused.
    output_parameters: tuple[tuple[str, str], ...] = ()
    #: Whether the node serves real-time slots of the shared schedule (False: it joins the graph's
    #: synchronisation but runs on its own timing, e.g. the replay).
    periodic = True
    #: Where in the sample period this node's real-time slots start, as a fraction of dt (each
    #: node class sets its own): the sources (channel, aperture) at 0 and each later stage after
    #: the one it reads, so it reads what that one published in the same period and at most two
    #: nodes compete for the two cores at once. The channel applies u_k at the next period's step.
    period_phase = 0.0
    #: Real time, for the stages that consume the sample in progress (photodetector, controller): the
    #: phase of the sample (fraction of dt) until which a slot waits for its inputs of that sample
    #: (:meth:`inputs_complete`); None: the slot runs on what has arrived at its start.
    input_deadline_phase: float | None = None

    def __init__(self, node_name: str) -> None:
        super().__init__(node_name)
        # Unknown overrides first: a misspelled name must stop the node before anything runs.
        check_parameter_overrides(type(self), self.get_name(), self._parameter_overrides, node_args())
        self._declare_scenario()
        self.qos = fso_data_qos(self.scenario.mode)
        self._ranges = signal_ranges(self.scenario)
        for param in COMMON_PARAMETERS + self.node_parameters:
            try:
                self.declare_parameter(param.name, param.default, ParameterDescriptor(
                    name=param.name, description=param.description,
                    additional_constraints=READ_ONLY_REASON, read_only=True))
            except Exception as exc:
                raise ParameterError(f"parameter '{param.name}': {exc}") from None
        self.run_index = self.node_param("run_index")
        self.epoch_source = str(self.node_param("sync.epoch_source"))
        if not self.epoch_source:
            raise ParameterError("parameter 'sync.epoch_source' is empty: expected the name of the node that "
                                 f"announces the epoch (default '{DEFAULT_EPOCH_SOURCE}')")
        self.is_epoch_source = self.get_name() == self.epoch_source
        #: Started by the launcher (which sets wait_for_start and stops the nodes itself). Real time:
        #: every node but the epoch source waits for the shared epoch; lockstep needs no epoch, a node
        #: waits only when the launcher asks it to (the start of a timed run).
        self.launched = bool(self.node_param("wait_for_start"))
        self.wait_for_start = self.launched or (self.scenario.mode == "realtime" and not self.is_epoch_source)
        self.stats_file = self.node_param("stats_file")
        self._expected_subscribers = _parse_expected(self.node_param("expected_subscribers"))
        self._pending: list[tuple[str, float]] = []
        self._all_matched = not self._expected_subscribers
        if self.run_index < 0:
            raise ParameterError(f"parameter 'run_index' = {self.run_index} is invalid: expected an integer >= 0")
        self.published: dict[str, int] = {}
        self.received: dict[str, int] = {}
        self.rejected: dict[str, int] = {}
        self._rejecting: set[str] = set()
        self._last_valid: dict[str, float] = {}
        self._fso_publishers: dict[str, Any] = {}
        self._polled: list[tuple[PolledSubscription, Callable[..., None], bool]] = []
        #: Publication sequence numbers of the inputs taken with their message info (foreign writers).
        self.sequences = SequenceWatch()
        #: (topic key, subscription) of every input.
        self._keyed_inputs: list[tuple[str, Any]] = []
        self.done = self.started = self.ready = self.in_periodic_loop = False
        #: Set by run_node for the report written at shutdown: the launcher checks every node wrote one.
        self.final = False
        self.done_at: float | None = None
        self.run_clock: RunClock | None = None
        self.start_margin_ms: float | None = None
        self.period_now = 0.0
        #: real time: slots that waited for their inputs, and those whose wait ended at the deadline
        self.input_waits = self.input_timeouts = 0
        self._input_waiter: InputWaiter | None = None
        #: process CPU time (s) when the run began and when it was done (None: not yet)
        self.cpu_at_begin: float | None = None
        self.cpu_at_done: float | None = None
        self.extra_report: dict[str, Any] = {}
        self._report_writer: ReportWriter | None = None
        #: An error found by a callback (e.g. a peer in another mode): run_node stops and raises it.
        self.fatal: FsoError | None = None
        #: The error this node is stopping on, once run_node has begun to stop (reported: the watchdog
        #: disarms, the node is not stalled).
        self.stopping_on_error: str | None = None
        self.epoch: float | None = None
        self.epochs_followed = 0
        self.heard_source = self.is_epoch_source
        self.peers: dict[str, dict[str, Any]] = {}
        self._sync_pub = self.create_publisher(String, SYNC_TOPIC, fso_sync_qos())
        self._sync_sub = self.create_subscription(String, SYNC_TOPIC, self._on_sync, fso_sync_qos(depth=32))
        self._announce()
        if self.wait_for_start:
            # Ready (reported at once) when this node heard the epoch source and its own side of every
            # connection has matched: the ROS graph can list an endpoint well before the reader accepts
            # the writer's samples (measured: a start message arriving 0.43 s after it was sent).
            self._ready_timer = self.create_timer(0.005, self._check_ready, clock=_steady_clock())
        # Every 0.5 s (an executor timer, never per sample): a second writer matched to an input stops the
        # node with exit 6 naming the publishers (fso_ros.graph_watch.InputWriterWatch).
        from fso_ros.graph_watch import WRITER_CHECK_PERIOD_S

        self._writer_watch: Any = None
        self.create_timer(WRITER_CHECK_PERIOD_S, self._check_writers, clock=_steady_clock())
        if self.stats_file and self.progress_period_s is not None:
            # progress for the launcher (stall detection, soak monitoring): one small file write a second
            self.create_timer(self.progress_period_s, lambda: self.write_report(progress=True), clock=_steady_clock())

    # ----- parameters -------------------------------------------------------------------
    def _declare_scenario(self) -> None:
        values = {}
        for spec in config.PARAMETERS.values():
            try:
                value = self.declare_parameter(spec.name, spec.default, _descriptor(spec)).value
            except Exception as exc:  # rclpy raises several types for a bad override
                raise ParameterError(f"parameter '{spec.name}': {exc}; expected {spec.range_text()}") from None
            values[spec.name] = list(value) if spec.kind == "float_array" else value
        self.scenario = config.scenario_from_values(values)
        self.steps_bounded = self.scenario.mode == "lockstep" or "run.steps" in command_line_parameters(node_args())
        if not self.steps_bounded:
            # Real time without -p run.steps (a node started by hand, `ros2 run`): run until stopped.
            # The launcher always passes run.steps; the value of a parameters file bounds lockstep only.
            self.scenario = self.scenario.with_values(**{"run.steps": int(config.PARAMETERS["run.steps"].high or 0)})

    def node_param(self, name: str) -> Any:
        """Value of a node-level parameter (declared from :data:`COMMON_PARAMETERS` or
        :attr:`node_parameters`)."""
        value = self.get_parameter(name).value
        return list(value) if isinstance(value, (list, tuple, array.array)) else value

    def declare_outputs(self, values: Mapping[str, Any]) -> None:
        """Expose results of the node's start-up as read-only parameters (e.g. the controller's
        ``control.gain``), readable with ``ros2 param get``; ``None`` values are not declared.
        Overrides are ignored (and refused at start-up by :func:`check_parameter_overrides`). Each
        name should be listed, with its description, in :attr:`output_parameters`.
        """
        descriptions = dict(self.output_parameters)
        for name, value in values.items():
            if value is None:
                continue
            if isinstance(value, (np.ndarray, list, tuple)):
                value = [float(v) for v in np.ravel(value)]
            elif isinstance(value, (np.floating, np.integer)):
                value = value.item()
            self.declare_parameter(name, value, ParameterDescriptor(
                name=name, description=descriptions.get(name, "output of the node's start-up"),
                additional_constraints="read-only output, set by the node at start-up", read_only=True),
                ignore_override=True)

    # ----- topics -----------------------------------------------------------------------
    def publisher(self, key: str) -> Any:
        pub = self.create_publisher(Float64, TOPICS[key], self.qos)
        self._fso_publishers[key] = pub
        self.published[key] = 0
        return pub

    def publish(self, key: str, value: float) -> None:
        if not self._all_matched:
            self._pending.append((key, value))
            if len(self._pending) == 1:
                self._match_timer = self.create_timer(0.002, self._flush_when_matched)
            return
        # Serialized CDR straight from the double: cheaper than filling a Float64 for rclpy to convert.
        self._fso_publishers[key].publish(_CDR_FLOAT64.pack(_CDR_HEADER, value))
        self.published[key] += 1

    def _outputs_matched(self) -> bool:
        """Every publisher has its expected matched subscriptions (writer side)."""
        return all(self._fso_publishers[key].get_subscription_count() >= need
                   for key, need in self._expected_subscribers.items() if key in self._fso_publishers)

    def _flush_when_matched(self) -> None:
        """Publish the held samples, in order, once every publisher has its expected subscriptions."""
        if not self._outputs_matched():
            return
        self._all_matched = True
        self.destroy_timer(self._match_timer)
        pending, self._pending = self._pending, []
        for key, value in pending:
            self.publish(key, value)

    def track_input(self, key: str, initial: float = 0.0) -> None:
        """Count the samples of input ``key`` (``received``, ``rejected``) and hold ``initial`` as its
        last valid value until :meth:`sanitize` passes one; :meth:`subscribe` does this itself."""
        self.received[key] = 0
        self.rejected[key] = 0
        self._last_valid[key] = initial

    def polled_inputs(self) -> list[PolledSubscription]:
        """The inputs no executor dispatches (taken by :meth:`poll_inputs`)."""
        return [polled for polled, _, _ in self._polled]

    def subscribe(self, key: str, callback: Callable[..., None], initial: float = 0.0,
                  with_info: bool = False) -> Any:
        """Subscribe ``fso/<key>``; ``callback(value)``, or ``callback(value, info)`` with ``with_info``
        (real time: rmw's message info — source timestamp, publication sequence number; lockstep:
        None, since rclpy's callbacks do not get it under the EventsExecutor)."""
        self.track_input(key, initial)
        unpack = _CDR_FLOAT64.unpack
        observe = self.sequences.observe

        def on_message(raw: bytes, info: dict[str, Any] | None = None) -> None:
            self.received[key] += 1
            if info is not None:
                observe(key, info.get("publication_sequence_number"))
            value = self.sanitize(key, unpack(raw)[1])
            if with_info:
                callback(value, info)
            else:
                callback(value)

        if self.scenario.mode == "realtime" or self.scenario.lockstep_inputs != "executor":
            # Taken by poll_inputs() (once per period in real time, in a polling loop in lockstep): no
            # executor wake-up per message.
            sub: Any = PolledSubscription(self, Float64, TOPICS[key], self.qos)
            self._polled.append((sub, on_message, with_info))
        else:
            sub = self.create_subscription(Float64, TOPICS[key], on_message, self.qos, raw=True)
        self._keyed_inputs.append((key, sub))
        return sub

    def writer_watch_inputs(self) -> list[tuple[str, Any]]:
        """(topic key, subscription) of every input whose writers :meth:`_check_writers` watches."""
        return list(self._keyed_inputs)

    def _check_writers(self) -> None:
        if self.fatal is not None:
            return
        if self._writer_watch is None:
            from fso_ros.graph_watch import InputWriterWatch

            inputs = self.writer_watch_inputs()
            self._writer_watch = InputWriterWatch(self, inputs, {k: publisher_of(NODE_TOPICS, k) for k, _ in inputs})
        error = self._writer_watch.check()
        if error is not None:
            self.fail(error)

    def poll_inputs(self) -> int:
        """Hand every waiting input sample, in order, to its callback; return how many were taken."""
        taken_count = 0
        for polled, on_message, with_info in self._polled:
            take = polled.take_raw_with_info if with_info else polled.take_raw
            while (taken := take()) is not None:
                if with_info:
                    on_message(*taken)
                else:
                    on_message(taken)
                taken_count += 1
        return taken_count

    @property
    def polling_pending(self) -> bool:
        """True while a lockstep run with polled inputs has started and is not done: served by
        :func:`fso_ros.ros.loops.run_lockstep_polling`."""
        return (self.scenario.mode == "lockstep" and self.started and not self.done and bool(self._polled))

    def sanitize(self, key: str, value: float) -> float:
        """A finite input within its physical range passes (:mod:`fso_ros.models.bounds`); NaN, inf or a
        value out of range is counted, logged once per burst, and the last valid value held."""
        bounds = self._ranges.for_topic(key)
        if math.isfinite(value) and (bounds is None or bounds[0] <= value <= bounds[1]):
            if key in self._rejecting:
                self._rejecting.discard(key)
                self.get_logger().warning(f"{TOPICS[key]}: finite values again after a burst of rejected ones "
                                          f"({self.rejected[key]} rejected so far)")
            self._last_valid[key] = value
            return value
        self.rejected[key] += 1
        if key not in self._rejecting:
            self._rejecting.add(key)
            why = "non-finite value" if not math.isfinite(value) else (
                f"value outside the physical range [{bounds[0]:.6g}, {bounds[1]:.6g}]" if bounds else "value")
            self.get_logger().error(f"{TOPICS[key]}: rejected {why} {value!r}; holding the last valid "
                                    f"value {self._last_valid[key]!r}")
        return self._last_valid[key]

    # ----- start, timing, reports -------------------------------------------------------
    def connections_matched(self) -> bool:
        """Every input has a matched publisher and every output its expected matched subscriptions."""
        return all(sub.get_publisher_count() >= 1 for _, sub in self._keyed_inputs) and self._outputs_matched()

    def _check_ready(self) -> None:
        if not self.ready and self.heard_source and self.connections_matched():
            self.ready = True
            self.destroy_timer(self._ready_timer)
            self.write_report()  # the launcher announces the epoch once every node reported ready

    def _announce(self) -> None:
        """Publish this node's announcement on fso/sync (with the epoch once it is the source's)."""
        self._sync_pub.publish(String(data=announcement(
            self.get_name(), self.scenario.mode, self.scenario.dt, self.epoch_source,
            self.epoch if self.is_epoch_source else None, namespace=self.get_namespace())))

    def fail(self, error: FsoError) -> None:
        """Record ``error`` as the node's fatal error (the first one wins) and log it: run_node stops with it."""
        if self.fatal is None:
            self.fatal = error
            self.get_logger().error(str(error))

    def let_peers_hear(self, timeout_s: float = 2.0) -> None:
        """Before stopping on an error about a peer: give every peer's reader of fso/sync the time to
        match this node's writer and acknowledge its announcement, so that the peer finds the
        disagreement too (a peer that matches only after this node has gone would not)."""
        let_readers_hear(self._sync_pub, len(self.peers), timeout_s)

    def _on_sync(self, msg: String) -> None:
        """An announcement of a peer: check it agrees with this node; take the source's epoch."""
        try:
            info = json.loads(msg.data)
            peer = str(info["node"])
        except (ValueError, KeyError, TypeError):
            self.get_logger().warning(f"{SYNC_TOPIC}: ignored a message that is not an fso_ros announcement")
            return
        if info.get("pid") == os.getpid() and peer == self.get_name():
            return  # this node's own announcement
        self.peers[peer] = info
        me, mode, dt, source = self.get_name(), self.scenario.mode, self.scenario.dt, self.epoch_source
        for disagrees, text in (
                (info.get("mode") != mode, f"runs in run.mode '{info.get('mode')}' but this node '{me}' in "
                 f"'{mode}': start every node of the graph with the same run.mode"),
                (info.get("dt") != dt, f"samples with sampling.dt = {info.get('dt')!r} s but this node '{me}' with "
                 f"{dt!r} s: every node of the graph needs the same sample period"),
                (info.get("epoch_source") != source, f"takes its epoch from '{info.get('epoch_source')}' but this "
                 f"node '{me}' from '{source}': set the same sync.epoch_source on every node")):
            if disagrees:
                self.fail(ParameterError(f"node '{peer}' {text}"))
                return
        if peer != self.epoch_source or self.is_epoch_source:
            return
        self.heard_source = True
        epoch = info.get("epoch")
        if not isinstance(epoch, (int, float)) or isinstance(epoch, bool):
            return  # the source is up but has not started its schedule yet
        if info.get("boot_id") != BOOT_ID:
            self.fail(GraphError(
                f"node '{peer}' announced an epoch of another host's CLOCK_MONOTONIC (boot id "
                f"{info.get('boot_id')!r}, this host {BOOT_ID!r}): the nodes of a real-time graph must run on "
                "one host"))
            return
        epoch = float(epoch)
        if not self.started:
            if self.wait_for_start:
                self.begin(epoch=epoch)
        elif self.run_clock is not None and epoch != self.epoch and not self.done:
            # The source restarted with a new schedule: follow it from its next slot.
            self.epoch = epoch
            self.epochs_followed += 1
            self.run_clock.rebase(epoch + self.period_phase * self.scenario.dt, time.monotonic())
            self.get_logger().info(f"new epoch from '{peer}': continuing at slot {self.run_clock.next_slot}")

    def begin(self, epoch: float | None = None) -> None:
        """Start the run (first sample of a source node, the periodic loop in real-time mode).

        ``epoch`` is the ``time.monotonic()`` instant (system-wide on Linux) at which sample 0 of the
        real-time schedule starts, as announced by the epoch source on ``fso/sync``; None on the
        epoch source itself, which then sets it :data:`START_LEAD_S` from now and announces it. The
        node's slots start at ``epoch + period_phase * dt``; a node joining a schedule that is
        already running starts at its next slot.
        """
        self.mark_started()
        now = time.monotonic()
        if epoch is None:
            epoch = now + (START_LEAD_S if self.scenario.mode == "realtime" else 0.0)
        self.epoch = epoch
        if self.scenario.mode == "realtime" and self.periodic:
            dt = self.scenario.dt
            t0 = epoch + self.period_phase * dt
            self.run_clock = RunClock(dt, min(self.scenario.steps, LATENESS_CAPACITY), t0,
                                      first_slot=RunClock.next_slot_after(t0, dt, now))
            self.start_margin_ms = (t0 - now) * 1e3  # < 0: the epoch arrived after this node's first slot
        if self.is_epoch_source:
            self._announce()
        self.on_begin()

    def mark_started(self) -> None:
        """Account the start of the run (its CPU time counts from here); :meth:`begin` calls it."""
        self.started = True
        self.cpu_at_begin = time.process_time()

    def on_begin(self) -> None:
        """Hook: called when the run starts."""

    def sample_slot(self, info: dict[str, Any] | None) -> int | None:
        """Real time: the sample slot in which a message was published, from its source timestamp.

        Slot ``n`` of the shared schedule starts at ``epoch + n dt`` (CLOCK_MONOTONIC); the writer
        stamps with the system clock, whose offset to the monotonic one is read now (both are
        system-wide on one host). The sources publish at phase 0 of their slot, so the slot is
        ``floor((t_source - epoch) / dt)``. None without a run clock or a timestamp.
        """
        if self.run_clock is None or not info or not info.get("source_timestamp"):
            return None
        offset_ns = time.time_ns() - time.monotonic_ns()
        return self.sample_in_progress((int(info["source_timestamp"]) - offset_ns) * 1e-9)

    @property
    def periodic_pending(self) -> bool:
        """True while a real-time run has started and is not done: :func:`fso_ros.ros.loops.run_periodic` serves it."""
        return self.run_clock is not None and not self.done

    def serve_period(self, now: float) -> None:
        """One real-time slot: account it, take the newest inputs, run :meth:`on_period`.

        A stage with an :attr:`input_deadline_phase` whose inputs for the sample in progress have
        not all arrived (:meth:`inputs_complete`) waits for them, woken by each arriving message,
        until that phase of the sample; then it runs on what it has (a held or older input).
        """
        clock = self.run_clock
        assert clock is not None
        clock.tick(now)
        self.period_now = now
        self.poll_inputs()
        if self.input_deadline_phase is not None:
            sample = self.sample_in_progress(now)
            if not self.inputs_complete(sample):
                self.input_waits += 1
                deadline = clock.t0 + (sample + self.input_deadline_phase - self.period_phase) * clock.dt
                if self._input_waiter is None:
                    self._input_waiter = InputWaiter(self.context, self.polled_inputs())
                while True:
                    left = deadline - time.monotonic()
                    if left <= 0.0:
                        self.input_timeouts += 1
                        break
                    if self._input_waiter.wait(left):
                        self.poll_inputs()
                        if self.inputs_complete(sample):
                            break
                self.period_now = time.monotonic()
        self.on_period()

    def inputs_complete(self, sample: int) -> bool:
        """Hook (real time): whether the inputs the slot of ``sample`` needs have arrived."""
        del sample
        return True

    def sample_in_progress(self, now: float) -> int:
        """Real time: the sample (slot of the shared schedule, phase 0) in progress at ``now``."""
        assert self.run_clock is not None
        epoch = self.run_clock.t0 - self.period_phase * self.run_clock.dt
        return int(math.floor((now - epoch) / self.run_clock.dt))

    def on_period(self) -> None:
        """Hook: one real-time period (zero-order hold on the latest inputs)."""

    def destroy_node(self) -> None:
        for polled, _, _ in self._polled:
            polled.destroy()
        self._polled.clear()
        super().destroy_node()

    def finish(self) -> None:
        """Mark the run done and write the report (in real time: :func:`fso_ros.ros.loops.run_periodic` writes it)."""
        if not self.done:
            self.done = True
            self.done_at = time.monotonic()
            self.cpu_at_done = time.process_time()
            if not self.in_periodic_loop:
                self.write_report()
                self.get_logger().info(f"run done: {self.summary_line()}")

    def report(self, progress: bool = False) -> dict[str, Any]:
        """The run report; ``progress``: a cheap one, written every second while the run goes on."""
        out: dict[str, Any] = {
            "node": self.get_name(), "pid": os.getpid(), "ready": self.ready, "started": self.started,
            "done": self.done, "final": self.final, "mode": self.scenario.mode,
            "done_at_monotonic": self.done_at, "epoch_source": self.epoch_source, "epoch": self.epoch,
            "epochs_followed": self.epochs_followed, "steps_bounded": self.steps_bounded,
            "published": dict(self.published), "received": dict(self.received),
            "rejected_nonfinite": dict(self.rejected), **self.sequences.report(),
            "stopping_on_error": self.stopping_on_error,
            # how often this file is rewritten while the process runs (the launcher's watchdog)
            "report_period_s": self.report_period_s,
        }
        if self.cpu_at_begin is not None:
            # CPU of the whole process (every thread: the middleware's too) from the start of the run
            # to its end (or to now): what the run costs the machine, whatever the load around it
            end = self.cpu_at_done if self.cpu_at_done is not None else time.process_time()
            out["run_cpu_s"] = end - self.cpu_at_begin
        if self.run_clock is not None:
            out.update(self.run_clock.report(percentiles=not progress))
            out["start_margin_ms"] = self.start_margin_ms
            if self.input_deadline_phase is not None:
                out["input_waits"] = self.input_waits
                out["input_timeouts"] = self.input_timeouts
        out.update(self.report_extras())
        return out

    @property
    def report_period_s(self) -> float | None:
        """Seconds between rewrites of the report file while the process runs."""
        return self.progress_period_s

    def report_extras(self) -> dict[str, Any]:
        """Hook: node-specific report fields (default: ``extra_report``), computed when a report is made."""
        return self.extra_report

    def summary_line(self) -> str:
        r = self.report()
        parts = [f"published {r['published']}", f"received {r['received']}"]
        if any(r["rejected_nonfinite"].values()):
            parts.append(f"rejected (non-finite or out of physical range) {r['rejected_nonfinite']}")
        if self.run_clock is not None:
            parts.append(f"late periods {r['late_periods']}, missed periods {r['missed_periods']}")
        parts.extend(f"{k} {v}" for k, v in self.report_extras().items())
        return "; ".join(parts)

    def write_report(self, progress: bool = False) -> None:
        """Write the report to ``stats_file`` (atomically: the launcher never reads half a file).

        Progress reports go to disk from a background thread (the file system calls release the
        GIL), so that a real-time loop does not wait about a millisecond for them each second;
        final reports are written before this returns.
        """
        if not self.stats_file:
            return
        if self._report_writer is None:
            self._report_writer = ReportWriter(Path(self.stats_file))
        text = json.dumps(self.report(progress=progress), indent=1)
        if progress:
            self._report_writer.submit(text)
        else:
            self._report_writer.write(text)


def _parse_expected(entries: list[str]) -> dict[str, int]:
    out: dict[str, int] = {}
    for entry in filter(None, entries):
        key, _, count = entry.partition("=")
        if key not in TOPICS or not count.isdigit():
            raise ParameterError(f"parameter 'expected_subscribers': entry {entry!r} is invalid: expected "
                                 f"'key=count' with key one of {', '.join(TOPICS)}")
        out[key] = int(count)
    return out
