"""What every fso_ros node shares: scenario parameters, QoS, input sanitising, timing, run reports.

Every node declares the whole scenario schema of :mod:`fso_ros.config` as ROS
parameters (typed descriptors with the description, source and range), so one
``--params-file config/paper.yaml`` configures the graph. Values are validated at
start-up (a bad file stops the node with exit code 2 and one line naming the
parameter) and on every ``set_parameters`` (rejected with the reason; the node
keeps running).

Data topics carry ``std_msgs/msg/Float64`` with the QoS of the mode
(:func:`fso_ros.rosutil.fso_data_qos`): in lockstep reliable, transient-local,
keep-last 1000 (lockstep cannot lose a sample, a late subscriber still gets what
was published); in real time best-effort, volatile, keep-last 5 (a conventional
1 kHz sensor stream: no backlog, no resends of samples whose slot has passed).

Every parameter is read-only at run time: the scenario is shared by every node of
the graph (the controller's K is designed for it), so a change on one node would
not be seen by the others. Overrides of names no node declares stop the node with
exit code 2, naming the nearest valid name. ``<node> --help`` prints the node's
parameters and topics without starting ROS.

Synchronisation (``fso/sync``, std_msgs/msg/String holding JSON, reliable +
transient-local whatever the data QoS): every node announces its mode, sample
period and epoch source; the epoch source (``sync.epoch_source``, the channel by
default, the launcher in ``fso launch`` runs) also announces the epoch, the
CLOCK_MONOTONIC instant of sample 0. A node started later gets the announcements
from the transient-local history and starts at the next slot of that schedule;
nodes started in different modes (or sample periods) stop with exit code 2
naming each other.

Modes (``run.mode``):

* ``lockstep``: a node computes sample ``k`` only when it has every input of
  sample ``k`` (reliable topics keep order, so the ``k``-th message of a topic
  is sample ``k``); the graph is then deterministic and equals the reference
  simulator number for number.
* ``realtime``: a periodic loop at ``1/dt`` on the monotonic clock, one slot
  per sample, with zero-order hold on the latest inputs; each node counts late and
  missed periods. The loop is the node's main thread: it sleeps until the slot
  (timer slack 1 us), takes the newest inputs from subscriptions no executor
  dispatches (:class:`~fso_ros.rosutil.PolledSubscription`), computes and
  publishes, and serves the executor (parameters, reports) between slots. Measured:
  one callback of the EventsExecutor costs 40-100 us of CPU, a direct take 5-6 us,
  so four nodes at 1 kHz with callbacks and rclpy timers used 1.4 of the 2 cores.
"""

from __future__ import annotations

import array
import gc
import json
import math
import os
import sys
import threading
import time
from pathlib import Path
from typing import Any, Callable, Iterable, Mapping

import numpy as np
import rclpy
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor, ParameterType, \
    SetParametersResult
from rclpy.clock import Clock, ClockType
from rclpy.duration import Duration
from rclpy.executors import ExternalShutdownException
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy_impl
from rclpy.node import Node
from rclpy.task import Future
from std_msgs.msg import Float64, String

from fso_ros import config
from fso_ros import cdr
from fso_ros.errors import FsoError, GraphError, ParameterError
from fso_ros.integrity import SequenceWatch, publisher_of
from fso_ros.models.bounds import signal_ranges
from fso_ros.nodes.node_parameters import RECORDER_PARAMETERS, REPLAY_PARAMETERS, NodeParameter
from fso_ros.rosutil import InputWaiter, PolledSubscription, fso_data_qos, fso_sync_qos, install_stop_handlers, \
    make_executor, precise_sleep_until, qos_to_dict, set_fifo_priority, set_timer_slack, spin_until_shutdown, \
    stop_signal
# the graph's topology lives in fso_ros.topology (re-exported here: TOPICS, SYNC_TOPIC, NODE_TOPICS)
from fso_ros.topology import NODE_TOPICS, SYNC_TOPIC, TOPICS  # noqa: F401

_RCLError = _rclpy_impl.RCLError

#: The node that announces the epoch unless ``sync.epoch_source`` names another.
DEFAULT_EPOCH_SOURCE = "transmitter_channel"

#: Real time: sample 0 of a new schedule starts this long after its epoch is announced (delivery
#: and the switch of every listening node into its periodic loop take a few milliseconds).
START_LEAD_S = 0.25

#: Lateness samples a real-time node keeps for its percentiles (10 minutes at 1 kHz, 4.8 MB); a
#: longer run still counts late and missed periods.
LATENESS_CAPACITY = 600_000

#: Parameters rclpy declares on every node itself (Jazzy), and the prefix of QoS overrides.
ROS_OWN_PARAMETERS = ("use_sim_time", "start_type_description_service")
QOS_OVERRIDES_PREFIX = "qos_overrides."

_BOOT_ID_PATH = Path("/proc/sys/kernel/random/boot_id")


def _boot_id() -> str:
    """This boot of this host: CLOCK_MONOTONIC instants are comparable only within one."""
    try:
        return _BOOT_ID_PATH.read_text(encoding="ascii").strip()
    except OSError:
        return ""


BOOT_ID = _boot_id()

#: std_msgs/msg/Float64 in CDR: little-endian encapsulation header, then the double (12 bytes).
_CDR_HEADER = cdr.CDR_LE_HEADER
_CDR_FLOAT64 = cdr.FLOAT64

_ROS_TYPES = {
    "float": ParameterType.PARAMETER_DOUBLE,
    "int": ParameterType.PARAMETER_INTEGER,
    "bool": ParameterType.PARAMETER_BOOL,
    "str": ParameterType.PARAMETER_STRING,
    "float_array": ParameterType.PARAMETER_DOUBLE_ARRAY,
}


#: Why every scenario parameter is read-only (shown by ``ros2 param describe``).
READ_ONLY_REASON = ("read-only: fixed for the run; every node of the graph uses the same scenario (the "
                    "controller's K is designed for it), restart the graph to change it")


#: Parameters every fso_ros node declares besides the scenario.
COMMON_PARAMETERS = (
    NodeParameter("run_index", 0, "index of the run whose noise streams this node draws (simulation run j)"),
    NodeParameter("wait_for_start", False, "lockstep: hold the first sample until the epoch source announces "
                  "the start on fso/sync (the launcher sets it); a real-time node always waits for the epoch "
                  "unless it is the epoch source"),
    NodeParameter("stats_file", "", "write the run report (JSON) to this file when the run is done and at "
                  "shutdown"),
    NodeParameter("expected_subscribers", [""], "publish only once each topic has this many matched "
                  "subscriptions, as 'key=count' entries (e.g. 'beam_position=2'); until then samples are held "
                  "in order (the launcher sets it so that a late-matching recorder cannot miss the first samples)"),
    NodeParameter("sync.epoch_source", DEFAULT_EPOCH_SOURCE, "name of the node that announces the shared "
                  "sample epoch on fso/sync (every node of a graph must name the same one; the launcher names "
                  "itself)"),
)


def _descriptor(spec: config.ParameterSpec) -> ParameterDescriptor:
    descriptor = ParameterDescriptor(
        name=spec.name, type=_ROS_TYPES[spec.kind],
        description=f"{spec.description} [{spec.unit or '-'}]; source: {spec.source}",
        additional_constraints=f"allowed: {spec.range_text()}; {READ_ONLY_REASON}",
        read_only=True,
    )
    if spec.low is not None and spec.high is not None:
        if spec.kind == "float":
            descriptor.floating_point_range = [FloatingPointRange(from_value=float(spec.low),
                                                                  to_value=float(spec.high), step=0.0)]
        elif spec.kind == "int" and spec.high < 2**63:
            descriptor.integer_range = [IntegerRange(from_value=int(spec.low), to_value=int(spec.high), step=1)]
    return descriptor


class RunningStats:
    """Mean, population variance (Welford), min and max of a stream of floats."""

    def __init__(self) -> None:
        self.n = 0
        self.mean = 0.0
        self.m2 = 0.0
        self.min = math.inf
        self.max = -math.inf

    def add(self, value: float) -> None:
        self.n += 1
        delta = value - self.mean
        self.mean += delta / self.n
        self.m2 += delta * (value - self.mean)
        self.min = min(self.min, value)
        self.max = max(self.max, value)

    def as_dict(self) -> dict[str, float | int | None]:
        if not self.n:
            return {"n": 0, "mean": None, "var": None, "std": None, "min": None, "max": None}
        var = self.m2 / self.n
        return {"n": self.n, "mean": self.mean, "var": var, "std": math.sqrt(var), "min": self.min,
                "max": self.max}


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
        self.dt = dt
        self.t0 = t0
        self.first_slot = first_slot
        self.next_slot = first_slot
        self.late = 0
        self.missed = 0
        self.served = 0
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
            "first_slot": self.first_slot,
            "periods_served": self.served, "late_periods": self.late, "missed_periods": self.missed,
            "on_time_fraction": (self.served - self.late) / slots if slots else None,
            "missed_gaps": [list(gap) for gap in self.gaps],
        }
        if not percentiles:
            return counts
        samples = self.lateness[: min(self.served, self.lateness.size)]
        return {
            **counts,
            "lateness_p50_ms": float(np.percentile(samples, 50) * 1e3) if samples.size else None,
            "lateness_p99_ms": float(np.percentile(samples, 99) * 1e3) if samples.size else None,
            "lateness_max_ms": float(samples.max() * 1e3) if samples.size else None,
        }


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

    def __init__(self, node_name: str) -> None:
        super().__init__(node_name)
        # Unknown overrides first: a misspelled name must stop the node before anything runs.
        check_parameter_overrides(type(self), self.get_name(), self._parameter_overrides, _node_args())
        self._declare_scenario()
        self.qos = fso_data_qos(self.scenario.mode)
        self._ranges = signal_ranges(self.scenario)
        for param in COMMON_PARAMETERS + self.node_parameters:
            self._declare_node_parameter(param)
        self.run_index = self.node_param("run_index")
        self.epoch_source = str(self.node_param("sync.epoch_source"))
        if not self.epoch_source:
            raise ParameterError("parameter 'sync.epoch_source' is empty: expected the name of the node that "
                                 f"announces the epoch (default '{DEFAULT_EPOCH_SOURCE}')")
        self.is_epoch_source = self.get_name() == self.epoch_source
        # Real time: every node but the epoch source waits for the shared epoch; lockstep needs no
        # epoch, a node waits only when the launcher asks it to (the start of a timed run).
        #: Started by the launcher (which sets wait_for_start and stops the nodes itself).
        self.launched = bool(self.node_param("wait_for_start"))
        self.wait_for_start = self.launched or (self.scenario.mode == "realtime" and not self.is_epoch_source)
        self.stats_file = self.node_param("stats_file")
        self._expected_subscribers = _parse_expected(self.node_param("expected_subscribers"))
        self._pending: list[tuple[str, float]] = []
        self._all_matched = not self._expected_subscribers
        if self.run_index < 0:
            raise ParameterError(f"parameter 'run_index' = {self.run_index} is invalid: expected an integer >= 0")
        # Every parameter is read-only, so rclpy refuses a change before this callback runs; it stays as
        # the one place where a parameter made writable later is validated (on_scenario_change decides).
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self.published: dict[str, int] = {}
        self.received: dict[str, int] = {}
        self.rejected: dict[str, int] = {}
        self._rejecting: set[str] = set()
        self._last_valid: dict[str, float] = {}
        self._fso_publishers: dict[str, Any] = {}
        self._polled: list[tuple[PolledSubscription, Callable[..., None], bool]] = []
        #: Publication sequence numbers of the inputs taken with their message info (foreign writers).
        self.sequences = SequenceWatch()
        self._keyed_inputs: list[tuple[str, Any]] = []
        self.done = False
        #: Set by run_node for the report written at shutdown: the launcher checks every node wrote one.
        self.final = False
        self.done_at: float | None = None
        self.started = False
        self.run_clock: RunClock | None = None
        self.start_margin_ms: float | None = None
        self.in_periodic_loop = False
        self.period_now = 0.0
        #: real time: slots that waited for their inputs, and those whose wait ended at the deadline
        self.input_waits = 0
        self.input_timeouts = 0
        self._input_waiter: InputWaiter | None = None
        #: process CPU time (s) when the run began and when it was done (None: not yet)
        self.cpu_at_begin: float | None = None
        self.cpu_at_done: float | None = None
        self.extra_report: dict[str, Any] = {}
        self._report_writer: _ReportWriter | None = None
        self._inputs: list[Any] = []
        self.ready = False
        #: An error found by a callback (e.g. a peer in another mode): run_node stops and raises it.
        self.fatal: FsoError | None = None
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
            self._ready_timer = self.create_timer(0.005, self._check_ready,
                                                  clock=Clock(clock_type=ClockType.STEADY_TIME))
        self._start_writer_watch()
        if self.stats_file and self.progress_period_s is not None:
            # progress for the launcher (stall detection, soak monitoring): one small file write a second
            self.create_timer(self.progress_period_s, lambda: self.write_report(progress=True),
                              clock=Clock(clock_type=ClockType.STEADY_TIME))

    # ----- parameters -------------------------------------------------------------------
    def _declare_scenario(self) -> None:
        values = {}
        for spec in config.PARAMETERS.values():
            try:
                param = self.declare_parameter(spec.name, spec.default, _descriptor(spec))
            except Exception as exc:  # rclpy raises several types for a bad override
                raise ParameterError(f"parameter '{spec.name}': {exc}; expected {spec.range_text()}") from None
            value = param.value
            if spec.kind == "float_array":
                value = list(value)
            values[spec.name] = value
        self.scenario = config.scenario_from_values(values)
        self.steps_bounded = self.scenario.mode == "lockstep" or "run.steps" in command_line_parameters(_node_args())
        if not self.steps_bounded:
            # Real time without -p run.steps (a node started by hand, `ros2 run`): run until stopped.
            # The launcher always passes run.steps; the value of a parameters file bounds lockstep only.
            self.scenario = self.scenario.with_values(**{"run.steps": int(config.PARAMETERS["run.steps"].high or 0)})

    def _declare_node_parameter(self, param: NodeParameter) -> None:
        try:
            self.declare_parameter(param.name, param.default, ParameterDescriptor(
                name=param.name, type=param.ros_type, description=param.description,
                additional_constraints=READ_ONLY_REASON, read_only=True))
        except Exception as exc:
            raise ParameterError(f"parameter '{param.name}': {exc}") from None

    def node_param(self, name: str) -> Any:
        """Value of a node-level parameter (declared from :data:`COMMON_PARAMETERS` or
        :attr:`node_parameters`)."""
        value = self.get_parameter(name).value
        return list(value) if isinstance(value, (list, tuple, array.array)) else value

    def declare_outputs(self, values: Mapping[str, Any]) -> None:
        """Expose results of the node's start-up as read-only parameters (e.g. the controller's
        ``control.gain``), readable with ``ros2 param get``. Overrides are ignored (and refused at
        start-up by :func:`check_parameter_overrides`); ``None`` values are not declared.

        Each name should be listed in :attr:`output_parameters` (its description there).
        """
        descriptions = dict(self.output_parameters)
        for name, value in values.items():
            if value is None:
                continue
            if isinstance(value, np.ndarray):
                value = value.ravel().tolist()
            if isinstance(value, (list, tuple)):
                value = [float(v) for v in value]
            elif isinstance(value, (np.floating, np.integer)):
                value = value.item()
            self.declare_parameter(name, value, ParameterDescriptor(
                name=name, description=descriptions.get(name, "output of the node's start-up"),
                additional_constraints="read-only output, set by the node at start-up", read_only=True),
                ignore_override=True)

    def _on_set_parameters(self, params: list[Any]) -> SetParametersResult:
        if not any(param.name in config.PARAMETERS for param in params):
            return SetParametersResult(successful=True)  # declarations of node and output parameters
        values = dict(self.scenario.values)
        for param in params:
            if param.name not in config.PARAMETERS:
                continue
            value = param.value
            if config.PARAMETERS[param.name].kind == "float_array" and value is not None:
                value = list(value)
            try:
                values[param.name] = config.validate_value(param.name, value)
            except ParameterError as exc:
                return SetParametersResult(successful=False, reason=str(exc))
        try:
            scenario = config.scenario_from_values(values)
        except ParameterError as exc:
            return SetParametersResult(successful=False, reason=str(exc))
        reason = self.on_scenario_change(scenario)
        if reason:
            return SetParametersResult(successful=False, reason=reason)
        self.scenario = scenario
        self._ranges = signal_ranges(scenario)
        return SetParametersResult(successful=True)

    def on_scenario_change(self, scenario: config.Scenario) -> str | None:
        """Hook: return a reason to refuse a valid scenario change at run time (default: accept)."""
        del scenario
        return None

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
        for key, need in self._expected_subscribers.items():
            pub = self._fso_publishers.get(key)
            if pub is not None and pub.get_subscription_count() < need:
                return False
        return True

    def _flush_when_matched(self) -> None:
        """Publish the held samples, in order, once every publisher has its expected subscriptions."""
        if not self._outputs_matched():
            return
        self._all_matched = True
        self.destroy_timer(self._match_timer)
        pending, self._pending = self._pending, []
        for key, value in pending:
            self.publish(key, value)

    def subscribe(self, key: str, callback: Callable[..., None], initial: float = 0.0,
                  with_info: bool = False) -> Any:
        """Subscribe ``fso/<key>``; ``callback(value)``, or ``callback(value, info)`` with ``with_info``
        (real time: rmw's message info — source timestamp, publication sequence number; lockstep:
        None, since rclpy's callbacks do not get it under the EventsExecutor)."""
        self.received[key] = 0
        self.rejected[key] = 0
        self._last_valid[key] = initial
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
            polled = PolledSubscription(self, Float64, TOPICS[key], self.qos)
            self._polled.append((polled, on_message, with_info))
            self._inputs.append(polled)
            self._keyed_inputs.append((key, polled))
            return polled
        sub = self.create_subscription(Float64, TOPICS[key], on_message, self.qos, raw=True)
        self._inputs.append(sub)
        self._keyed_inputs.append((key, sub))
        return sub

    def writer_watch_inputs(self) -> list[tuple[str, Any]]:
        """(topic key, subscription) of every input whose writers :meth:`_check_writers` watches."""
        return list(self._keyed_inputs)

    def _start_writer_watch(self) -> None:
        """Every 0.5 s (an executor timer, never per sample): a second writer matched to an input stops the
        node with exit 6 naming the publishers (:class:`fso_ros.graph_watch.InputWriterWatch`)."""
        from fso_ros.graph_watch import WRITER_CHECK_PERIOD_S

        self._writer_watch: Any = None
        self.create_timer(WRITER_CHECK_PERIOD_S, self._check_writers, clock=Clock(clock_type=ClockType.STEADY_TIME))

    def _check_writers(self) -> None:
        if self.fatal is not None:
            return
        if self._writer_watch is None:
            from fso_ros.graph_watch import InputWriterWatch

            inputs = self.writer_watch_inputs()
            self._writer_watch = InputWriterWatch(self, inputs, {k: publisher_of(NODE_TOPICS, k) for k, _ in inputs})
        error = self._writer_watch.check()
        if error is not None:
            self._fail(error)

    def poll_inputs(self) -> int:
        """Hand every waiting input sample, in order, to its callback; return how many were taken."""
        taken_count = 0
        for polled, on_message, with_info in self._polled:
            if with_info:
                taken = polled.take_raw_with_info()
                while taken is not None:
                    on_message(*taken)
                    taken_count += 1
                    taken = polled.take_raw_with_info()
                continue
            take = polled.take_raw
            raw = take()
            while raw is not None:
                on_message(raw)
                taken_count += 1
                raw = take()
        return taken_count

    @property
    def polling_pending(self) -> bool:
        """True while a lockstep run with polled inputs has started and is not done: served by
        :func:`run_lockstep_polling`."""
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
        return all(sub.get_publisher_count() >= 1 for sub in self._inputs) and self._outputs_matched()

    def _check_ready(self) -> None:
        if self.ready:
            return
        if self.heard_source and self.connections_matched():
            self.ready = True
            self.destroy_timer(self._ready_timer)
            self.write_report()  # the launcher announces the epoch once every node reported ready

    def _announce(self) -> None:
        """Publish this node's announcement on fso/sync (with the epoch once it is the source's)."""
        self._sync_pub.publish(String(data=announcement(
            self.get_name(), self.scenario.mode, self.scenario.dt, self.epoch_source,
            self.epoch if self.is_epoch_source else None, namespace=self.get_namespace())))

    def _fail(self, error: FsoError) -> None:
        if self.fatal is None:
            self.fatal = error
            self.get_logger().error(str(error))

    def let_peers_hear(self, timeout_s: float = 2.0) -> None:
        """Before stopping on an error about a peer: give every peer's reader of fso/sync the time to
        match this node's writer and acknowledge its announcement, so that the peer finds the
        disagreement too (a peer that matches only after this node has gone would not)."""
        deadline = time.monotonic() + timeout_s
        while self._sync_pub.get_subscription_count() < len(self.peers) and time.monotonic() < deadline:
            time.sleep(0.01)
        remaining = max(0.0, deadline - time.monotonic())
        self._sync_pub.wait_for_all_acked(Duration(nanoseconds=int(remaining * 1e9)))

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
        me = self.get_name()
        if info.get("mode") != self.scenario.mode:
            self._fail(ParameterError(
                f"node '{peer}' runs in run.mode '{info.get('mode')}' but this node '{me}' in "
                f"'{self.scenario.mode}': start every node of the graph with the same run.mode"))
            return
        if info.get("dt") != self.scenario.dt:
            self._fail(ParameterError(
                f"node '{peer}' samples with sampling.dt = {info.get('dt')!r} s but this node '{me}' with "
                f"{self.scenario.dt!r} s: every node of the graph needs the same sample period"))
            return
        if info.get("epoch_source") != self.epoch_source:
            self._fail(ParameterError(
                f"node '{peer}' takes its epoch from '{info.get('epoch_source')}' but this node '{me}' from "
                f"'{self.epoch_source}': set the same sync.epoch_source on every node"))
            return
        if peer != self.epoch_source or self.is_epoch_source:
            return
        self.heard_source = True
        epoch = info.get("epoch")
        if not isinstance(epoch, (int, float)) or isinstance(epoch, bool):
            return  # the source is up but has not started its schedule yet
        if info.get("boot_id") != BOOT_ID:
            self._fail(GraphError(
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

    #: Where in the sample period this node's real-time slots start, as a fraction of dt: the two
    #: sources (channel, aperture) at 0, the photodetector at 0.3, the controller at 0.65, so each
    #: stage reads what the previous one published in the same period (each serves its slot in
    #: 0.05-0.25 ms, delivery between processes takes ~0.05-0.1 ms) and at most two nodes compete
    #: for the two cores at once. The channel applies u_k at the next period's step.
    period_phase = 0.0

    def begin(self, epoch: float | None = None) -> None:
        """Start the run (first sample of a source node, the periodic loop in real-time mode).

        ``epoch`` is the ``time.monotonic()`` instant (system-wide on Linux) at which sample 0 of the
        real-time schedule starts, as announced by the epoch source on ``fso/sync``; None on the
        epoch source itself, which then sets it :data:`START_LEAD_S` from now and announces it. The
        node's slots start at ``epoch + period_phase * dt``; a node joining a schedule that is
        already running starts at its next slot.
        """
        self.started = True
        self.cpu_at_begin = time.process_time()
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
        published = (int(info["source_timestamp"]) - offset_ns) * 1e-9
        epoch = self.run_clock.t0 - self.period_phase * self.run_clock.dt
        return int(math.floor((published - epoch) / self.run_clock.dt))

    @property
    def periodic_pending(self) -> bool:
        """True while a real-time run has started and is not done: :func:`run_periodic` serves it."""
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
                    self._input_waiter = InputWaiter(self.context, (polled for polled, _, _ in self._polled))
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

    #: Real time, for the stages that consume the sample in progress (photodetector, controller): the
    #: phase of the sample (fraction of dt) until which a slot waits for its inputs of that sample
    #: (:meth:`inputs_complete`); None: the slot runs on what has arrived at its start.
    input_deadline_phase: float | None = None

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
        """Mark the run done and write the report (in real time: :func:`run_periodic` writes it)."""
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
            self._report_writer = _ReportWriter(Path(self.stats_file))
        text = json.dumps(self.report(progress=progress), indent=1)
        if progress:
            self._report_writer.submit(text)
        else:
            self._report_writer.write(text)


class _ReportWriter:
    """Atomic writes of one report file; :meth:`submit` hands the text to a daemon thread.

    Every text gets a sequence number when it is made, and the file only ever moves forward: a
    progress report still waiting in the thread never replaces a newer report written directly
    (e.g. the final one).
    """

    def __init__(self, path: Path) -> None:
        self.path = path
        self._lock = threading.Lock()  # one writer of the file at a time; guards _written
        self._wake = threading.Condition()  # guards _pending and _made
        self._pending: tuple[int, str] | None = None
        self._made = 0
        self._written = 0
        self._thread: threading.Thread | None = None

    def _number(self) -> int:
        with self._wake:
            self._made += 1
            return self._made

    def _write_if_newer(self, number: int, text: str) -> None:
        with self._lock:
            if number <= self._written:
                return
            tmp = self.path.with_name(self.path.name + ".tmp")
            tmp.write_text(text, encoding="utf-8")
            os.replace(tmp, self.path)
            self._written = number

    def write(self, text: str) -> None:
        self._write_if_newer(self._number(), text)

    def submit(self, text: str) -> None:
        number = self._number()
        with self._wake:
            self._pending = (number, text)  # a newer progress report replaces one not yet written
            self._wake.notify()
        if self._thread is None:
            self._thread = threading.Thread(target=self._run, name="fso_report_writer", daemon=True)
            self._thread.start()

    def _run(self) -> None:
        while True:
            with self._wake:
                while self._pending is None:
                    self._wake.wait()
                (number, text), self._pending = self._pending, None
            try:
                self._write_if_newer(number, text)
            except OSError:
                pass  # a progress report is advisory; the final report is written synchronously


def _parse_expected(entries: list[str]) -> dict[str, int]:
    out: dict[str, int] = {}
    for entry in entries:
        if not entry:
            continue
        key, _, count = entry.partition("=")
        if key not in TOPICS or not count.isdigit():
            raise ParameterError(f"parameter 'expected_subscribers': entry {entry!r} is invalid: expected "
                                 f"'key=count' with key one of {', '.join(TOPICS)}")
        out[key] = int(count)
    return out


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
    assert node.run_clock is not None
    clock = node.run_clock
    set_timer_slack(1)
    priority = node.scenario.realtime_priority
    context = node.context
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
    busy = node.scenario.lockstep_inputs == "yield"
    waiter = None if busy else InputWaiter(context, (polled for polled, _, _ in node._polled))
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
    for tid in tids:
        if tid == me:
            continue
        try:
            os.setpriority(os.PRIO_PROCESS, tid, max(os.getpriority(os.PRIO_PROCESS, tid), niceness))
            changed += 1
        except OSError:  # the thread ended meanwhile
            continue
    return changed


def check_ros_arguments(argv: list[str]) -> None:
    """Check every ``--params-file`` and ``-p`` value of ``argv`` with the command-line tools' reader.

    rcl's parser accepts what :mod:`fso_ros.paramfile` refuses on purpose (duplicate keys and
    sections, node sections that disagree with ``/**``, tags, several documents), so the same
    reader runs here first: a node and ``fso design`` accept and refuse the same files, with the
    same one-line message. A value rcl cannot parse at all is refused here too, by the same rules,
    instead of a traceback from ``rclpy.init``.

    Raises
    ------
    ParameterError
        Naming the file (and line) or the ``-p`` argument.
    """
    from fso_ros.paramfile import parse_value_text, shown

    in_ros_args = False
    tokens = iter(argv)
    for token in tokens:
        if token == "--ros-args":
            in_ros_args = True
        elif token == "--":
            in_ros_args = False
        elif in_ros_args and token == "--params-file":
            # names that are no scenario parameter are the node's to check (after rclpy.init, with the
            # nearest valid name): check_parameter_overrides
            config.read_parameter_file(next(tokens, ""), other_names=lambda name: True)
        elif in_ros_args and token in ("-p", "--param"):
            item = next(tokens, "")
            name, sep, text = item.partition(":=")
            if not sep or not name:
                raise ParameterError(f"-p {shown(item)}: expected NAME:=VALUE")
            value = parse_value_text(text, f"-p {shown(item)}")
            if name in config.PARAMETERS:
                config.validate_value(name, value)


def _one_line(text: str) -> str:
    """rcl's error text, on one line and without its source locations (', at /project/src/...')."""
    return " ".join(text.split(", at /")[0].split())


def run_node(factory: Callable[[], FsoNode], args: list[str] | None = None, executor_kind: str | None = None,
             stop_when: Callable[[Any], bool] | None = None) -> int:
    """``main()`` of every node: init, build (clear one-line errors), spin until shutdown, report, clean up.

    ``--help`` (before any ``--ros-args``) prints the node's parameters and topics and returns 0
    without initialising ROS. In real time the spin is interrupted when the run starts,
    :func:`run_periodic` serves the slots, and spinning goes on once the run is done (until the
    node is stopped). An error a callback records (:attr:`FsoNode.fatal`, e.g. a peer in another
    mode) stops the node with that error's exit code.
    """
    global _ARGS
    argv = list(sys.argv if args is None else args)
    program = Path(argv[0]).name if argv else "fso_ros"
    if wants_help(argv):
        print(node_help(factory))
        return 0
    _ARGS = argv
    try:
        check_ros_arguments(argv)
        rclpy.init(args=args)
    except FsoError as exc:
        print(f"{program}: error: {exc}", file=sys.stderr)
        return exc.exit_code
    except (_RCLError, RuntimeError) as exc:  # rcl parses the --ros-args (and every --params-file) itself
        print(f"{program}: error: invalid ROS arguments: {_one_line(str(exc))}", file=sys.stderr)
        return ParameterError.exit_code
    install_stop_handlers()  # a signal during start-up is a clean stop too, not a traceback
    node: FsoNode | None = None
    executor: Any = None
    code = 0
    try:
        node = factory()
        built = node
        # Start-up garbage (parameters, synthesis, imports) is frozen out of the collector, before the
        # run starts: a full collection over it during a real-time run would cost missed slots.
        gc.collect()
        gc.freeze()
        executor = make_executor(executor_kind or node.scenario.executor, context=node.context)

        def should_stop() -> bool:
            return (built.periodic_pending or built.polling_pending or built.fatal is not None
                    or (stop_when is not None and stop_when(built)))

        # Waiting for the epoch in real time, the loop must notice it within a few ms (the shared epoch
        # is 0.25 s after it is announced); otherwise 50 ms bounds the reaction.
        waiting_period = 0.002 if node.scenario.mode == "realtime" else 0.05
        while True:
            period = waiting_period if not node.started else 0.05
            spin_until_shutdown(node, executor=executor, should_stop=should_stop, period_s=period)
            if node.fatal is not None:
                node.let_peers_hear()
                raise node.fatal
            if stop_signal() is not None or not node.context.ok() or (stop_when is not None and stop_when(node)):
                break
            if node.polling_pending:
                run_lockstep_polling(node, executor)
                if node.fatal is not None:
                    node.let_peers_hear()
                    raise node.fatal
                continue
            if not node.periodic_pending:
                break
            run_periodic(node, executor)
            if node.done and not node.launched:
                # A real-time node started by hand with -p run.steps:=N ends when its N slots are served (in
                # lockstep it keeps serving its writers' history to slower peers until stopped).
                break
    except FsoError as exc:
        print(f"{Path(argv[0]).name if argv else 'fso_ros'}: error: {exc}", file=sys.stderr)
        code = exc.exit_code
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        try:
            if executor is not None:
                executor.shutdown(timeout_sec=1.0)
        finally:
            if node is not None:
                node.final = True
                try:
                    node.write_report()
                    node.get_logger().info(f"shutting down: {node.summary_line()}")
                except FsoError as exc:  # e.g. the recorder's last flush on a full disk
                    code = code or _report_error(exc)
                finally:
                    try:
                        node.destroy_node()
                    except FsoError as exc:  # an error at shutdown (a bag not finalised) is the result
                        code = code or _report_error(exc)
            rclpy.try_shutdown()
    return code


def _report_error(exc: FsoError) -> int:
    print(f"{sys.argv[0].rsplit('/', 1)[-1]}: error: {exc}", file=sys.stderr)
    return exc.exit_code


# --------------------------------------------------------------------------------------------
# Announcements, command line, parameter overrides, --help
# --------------------------------------------------------------------------------------------

def announcement(node: str, mode: str, dt: float, epoch_source: str, epoch: float | None,
                 namespace: str = "/") -> str:
    """The JSON text a node (or the launcher) publishes on ``fso/sync``.

    ``epoch``: CLOCK_MONOTONIC seconds of sample 0 (only the epoch source sets it), valid on the
    host of ``boot_id``.
    """
    return json.dumps({"node": node, "namespace": namespace, "pid": os.getpid(), "mode": mode, "dt": dt,
                       "epoch_source": epoch_source, "epoch": epoch, "clock": "CLOCK_MONOTONIC",
                       "boot_id": BOOT_ID})


#: The command line of this node process (set by :func:`run_node`; ``sys.argv`` otherwise).
_ARGS: list[str] | None = None


def _node_args() -> list[str]:
    return list(sys.argv if _ARGS is None else _ARGS)


def _ros_arg_sections(argv: Iterable[str]) -> list[list[str]]:
    """The ``--ros-args ... [--]`` sections of a command line."""
    sections: list[list[str]] = []
    current: list[str] | None = None
    for token in argv:
        if token == "--ros-args":
            current = []
            sections.append(current)
        elif token == "--" and current is not None:
            current = None
        elif current is not None:
            current.append(token)
    return sections


def command_line_parameters(argv: Iterable[str]) -> set[str]:
    """Names set with ``-p NAME:=VALUE`` / ``--param NAME:=VALUE`` on a ROS command line."""
    names: set[str] = set()
    for section in _ros_arg_sections(argv):
        for flag, value in zip(section, section[1:]):
            if flag in ("-p", "--param") and ":=" in value:
                names.add(value.split(":=", 1)[0])
    return names


def parameter_files(argv: Iterable[str]) -> list[str]:
    """Paths given with ``--params-file`` on a ROS command line."""
    files: list[str] = []
    for section in _ros_arg_sections(argv):
        files += [value for flag, value in zip(section, section[1:]) if flag == "--params-file"]
    return files


def file_parameter_sections(argv: Iterable[str], node_name: str) -> tuple[set[str], set[str]]:
    """(names in wildcard sections such as ``/**``, names in this node's own sections) of the
    parameter files on the command line. rcl has already parsed them (inside ``rclpy.init``); this
    only tells where a name came from. An unreadable file contributes nothing."""
    import yaml

    shared: set[str] = set()
    own: set[str] = set()
    for path in parameter_files(argv):
        try:
            document = yaml.safe_load(Path(path).read_text(encoding="utf-8"))
        except (OSError, yaml.YAMLError):
            continue
        if not isinstance(document, Mapping):
            continue
        for section, body in document.items():
            params = body.get("ros__parameters") if isinstance(body, Mapping) else None
            if not isinstance(params, Mapping):
                continue
            names = set(config.flatten(params))
            key = str(section)
            if "*" in key:
                shared |= names
            elif key.rsplit("/", 1)[-1] == node_name:
                own |= names
    return shared, own


def _is_ros_own(name: str) -> bool:
    return name in ROS_OWN_PARAMETERS or name.startswith(QOS_OVERRIDES_PREFIX)


def node_parameter_names(cls: type[FsoNode]) -> set[str]:
    """Every parameter name a node of class ``cls`` declares (outputs excluded)."""
    return set(config.PARAMETERS) | {p.name for p in COMMON_PARAMETERS + cls.node_parameters}


def graph_parameter_names() -> set[str]:
    """The union of every fso_ros node's parameters: what a shared ``/**`` section may hold."""
    return (set(ROS_OWN_PARAMETERS) | node_parameter_names(FsoNode)
            | {p.name for p in RECORDER_PARAMETERS + REPLAY_PARAMETERS})


def nearest_name(name: str, candidates: Iterable[str]) -> str | None:
    """The valid name a misspelled ``name`` most likely meant (:func:`fso_ros.config.nearest_parameter`)."""
    return config.nearest_parameter(name, candidates)


def check_parameter_overrides(cls: type[FsoNode], node_name: str, overrides: Iterable[str],
                              argv: Iterable[str]) -> None:
    """Refuse overrides (``-p``, ``--params-file``) of names this node does not declare.

    A name from ``-p`` or from this node's own section of a file must be one of the node's
    parameters; a name from a wildcard section (``/**``, shared by every node) one of any fso_ros
    node's. The names rclpy declares itself (``use_sim_time``, ``start_type_description_service``,
    ``qos_overrides.*``) stay allowed. Output parameters cannot be overridden.

    :raises ParameterError: naming the parameter and the nearest valid name.
    """
    argv = list(argv)
    declared = node_parameter_names(cls)
    outputs = {name for name, _ in cls.output_parameters}
    unknown = sorted(n for n in overrides if n not in declared and not _is_ros_own(n))
    if not unknown:
        return
    cli = command_line_parameters(argv)
    shared, own = file_parameter_sections(argv, node_name)
    union: set[str] | None = None
    for name in unknown:
        if name in outputs:
            raise ParameterError(f"node '{node_name}': parameter '{name}' is a read-only output (the node sets it "
                                 "at start-up); it cannot be overridden")
        from_shared = name in shared and name not in cli and name not in own
        if from_shared:
            union = graph_parameter_names() if union is None else union
            if name in union:
                continue  # another node's parameter in the shared section
            candidates = union
        else:
            candidates = declared
        where = "the shared '/**' section" if from_shared else ("-p" if name in cli else "the parameters")
        hint = nearest_name(name, candidates)
        raise ParameterError(
            f"node '{node_name}': unknown parameter '{name}' (from {where})"
            + (f"; did you mean '{hint}'?" if hint else "")
            + f" ('{node_name} --help' lists the parameters)")


def wants_help(argv: list[str]) -> bool:
    """``-h``/``--help`` among the node's own arguments (before any ``--ros-args``)."""
    own = argv[1:argv.index("--ros-args")] if "--ros-args" in argv else argv[1:]
    return "-h" in own or "--help" in own


def _qos_text(profile: Any) -> str:
    d = qos_to_dict(profile)
    return f"{d['reliability']}, {d['durability']}, {d['history']} {d['depth']}".replace("_", "-")


def node_help(factory: Any) -> str:
    """The ``--help`` text of a node class: usage, topics with their QoS per mode, parameters."""
    cls: type[FsoNode] = factory if isinstance(factory, type) and issubclass(factory, FsoNode) else FsoNode
    module = sys.modules[cls.__module__]
    name = Path(getattr(module, "__file__", None) or "fso_ros").stem  # the executable's name, also under -m
    doc = (module.__doc__ or "").strip().split("\n\n")[0]
    lines = [f"usage: {name} [-h] [--ros-args [--params-file FILE] [-p NAME:=VALUE ...] [-r __ns:=/NS]]", ""]
    if doc:
        lines += [doc, ""]
    lines += ["Start as a ROS 2 user would, e.g. (the epoch source, transmitter_channel by default, sets the",
              "sample clock of every node started after it):",
              f"  ros2 run fso_ros {name} --ros-args --params-file $(ros2 pkg prefix fso_ros)/share/fso_ros/"
              "config/paper.yaml -p run.mode:=realtime", ""]
    lock, rt = _qos_text(fso_data_qos("lockstep")), _qos_text(fso_data_qos("realtime"))
    lines += [f"Topics (std_msgs/msg/Float64, relative names; QoS lockstep: {lock}; realtime: {rt}):"]
    pubs, subs_lock, subs_rt = NODE_TOPICS.get(name, ((), (), ()))
    if name == "bag_replay":
        lines.append("  publishes:  the recorded topics of the bag (parameter 'topics'), lockstep/realtime QoS")
    for label, keys in (("publishes", pubs), ("subscribes (lockstep)", subs_lock), ("subscribes (realtime)", subs_rt)):
        if keys:
            lines.append(f"  {label}: " + ", ".join(TOPICS[k] for k in keys))
    lines += [f"  {SYNC_TOPIC} (std_msgs/msg/String, JSON; {_qos_text(fso_sync_qos())}): published and subscribed:"
              " mode, sample period and the epoch", ""]
    lines += ["Parameters (all read-only at run time; unknown names stop the node with exit code 2):",
              "  scenario (the same on every node, e.g. config/paper.yaml's '/**' section):"]
    for spec in config.PARAMETERS.values():
        lines.append(f"    {spec.name} ({spec.kind}, default {spec.default!r}): {spec.description}"
                     + (f" [{spec.unit}]" if spec.unit else "") + f"; allowed: {spec.range_text()}")
    lines.append("    (real time: run.steps bounds a run only when given with -p, as the launcher does; a node "
                 "started by hand runs until stopped)")
    lines.append("  node:")
    for param in COMMON_PARAMETERS + cls.node_parameters:
        lines.append(f"    {param.name} (default {param.default!r}): {param.description}")
    if cls.output_parameters:
        lines.append("  outputs (read-only, set at start-up; ros2 param get):")
        for out_name, description in cls.output_parameters:
            lines.append(f"    {out_name}: {description}")
    lines.append("  also rclpy's own: " + ", ".join(ROS_OWN_PARAMETERS) + f", {QOS_OVERRIDES_PREFIX}*")
    return "\n".join(lines)
