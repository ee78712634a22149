"""``fso launch``: start the node graph as separate OS processes, run it, stop it, summarise.

There is no ``ros2 launch`` on this machine, so this is the project's launcher
(also ``python -m fso_ros.launch``). It

1. validates the scenario and the synthesis before starting anything (exit 2 / 3);
2. leases a free ``ROS_DOMAIN_ID`` (or takes ``--domain-id``) and starts every node,
   plus the recorder with ``--bag``, as its own process with
   ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``, per-process logs in the run directory,
   and a parent-death signal so that no child outlives the launcher;
3. waits until the ROS graph shows every expected endpoint and every node reports
   its side of every connection matched (timeout: clear error), then announces the
   start on ``fso/sync`` with the mechanism a graph started node by node uses: the
   nodes are started with ``sync.epoch_source`` naming the launcher's monitor node,
   which announces itself at once and the shared epoch (CLOCK_MONOTONIC, sample 0
   0.25 s later) when the graph is ready;
4. watches the children: a child that dies is noticed within a second, the others
   are stopped, and the launcher exits non-zero naming it and its exit status;
5. when every node reports its run done (and the recorder has every message that
   was published), stops every process with SIGINT (then SIGTERM, SIGKILL) and prints
   the summary: steps, steps/s, late/missed periods, dropped feedback samples and the
   statistics of the pointing error actually exchanged on ``fso/pointing_error``.
"""

from __future__ import annotations

import argparse
import ctypes
import dataclasses
import json
import math
import os
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

from fso_ros.cliutil import parse_set  # noqa: F401  (also importable from here)
from fso_ros.errors import BagError, FsoError, GraphError, ParameterError

from fso_ros.topology import LOOP_NODES as NODE_EXECUTABLES
from fso_ros.topology import MONITOR_NODE, NODE_TOPICS, RECORDER, REPLAY, SYNC_TOPIC, TOPICS
from fso_ros.watchdog import StallConfirmation, process_state, stalls, watchdog_message

#: --force-domain onto a domain another graph holds: how long the launcher looks for that graph's
#: writers before it starts a node (discovery between processes took 0.01-2.8 s on this machine).
FORCED_DOMAIN_DISCOVERY_S = 5.0
#: Node names of fso_ros nodes, which listen on fso/sync (a foreign one hears the monitor; the launcher's
#: monitor itself only announces).
FSO_NODE_NAMES = frozenset(NODE_EXECUTABLES) | {RECORDER, REPLAY}
#: How long the launcher, having found a foreign fso node's writer, waits for that node to hear its
#: announcement before it stops the graph (as a node does before it stops on an error).
FOREIGN_HEAR_TIMEOUT_S = 2.0
#: Seconds between the launcher's checks of the publishers in the ROS graph (foreign writers).
GRAPH_CHECK_PERIOD_S = 0.5
#: Once sequence numbers went back on a topic, how long the launcher waits for the ROS graph to name
#: the writer's node before it fails on the sequence numbers alone.
SEQUENCE_NAMING_WAIT_S = 3.0
_PR_SET_PDEATHSIG = 1


@dataclass
class LaunchOptions:
    params: Path
    mode: str = "lockstep"
    steps: int | None = None
    duration: float | None = None
    seed: int | None = None
    open_loop: bool = False
    bag: Path | None = None
    domain_id: int | None = None
    #: Run on an explicit --domain-id even if another fso graph or ROS process already uses it.
    force_domain: bool = False
    run_dir: Path | None = None
    match_timeout_s: float = 60.0
    stall_timeout_s: float = 30.0
    overrides: dict[str, Any] = field(default_factory=dict)
    quiet: bool = False
    #: Called about every 0.2 s while running with (steps exchanged so far, seconds since start, {node: pid}).
    progress: Callable[[int, float, dict[str, int]], None] | None = None


@dataclass
class Child:
    name: str
    process: subprocess.Popen[bytes]
    stats_file: Path
    log_file: Path

    def report(self) -> dict[str, Any] | None:
        try:
            return json.loads(self.stats_file.read_text(encoding="utf-8"))
        except (OSError, ValueError):
            return None


def _set_parent_death_signal() -> None:
    """In the child: receive SIGTERM if the launcher dies (no orphaned node processes)."""
    try:
        libc = ctypes.CDLL("libc.so.6", use_errno=True)
        libc.prctl(_PR_SET_PDEATHSIG, signal.SIGTERM)
    except OSError:
        pass


#: Niceness of the recorder in real-time mode. Recording is not time-critical (its readers queue
#: everything, KEEP_ALL), the four nodes are: measured in BENCHMARKS.md, with the recorder at
#: niceness 0 its 10 ms bursts of takes and writes cost the nodes late slots.
RECORDER_NICENESS = 10
#: Once the nodes are done, how long the recorder's count may stand still before the launcher gives up
#: on the missing samples (lockstep then exits 6). A sample lost in transport is resent by DDS's
#: reliability protocol after the writer's next heartbeat (Fast DDS: every 3 s); seen in the test
#: suite: a recorder whose samples from three writers stopped for more than 2 s after a fast run.
RECORDER_REPAIR_WAIT_S = 8.0


#: What :func:`launch` changes in its own process, and restores before it returns or raises.
_STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)
_ENVIRONMENT_KEYS = ("ROS_AUTOMATIC_DISCOVERY_RANGE", "ROS_DOMAIN_ID")


@dataclass
class _ProcessState:
    """The caller's SIGINT/SIGTERM handlers and the environment variables the monitor node sets."""

    handlers: dict[int, Any]
    environment: dict[str, str | None]

    @classmethod
    def capture(cls) -> _ProcessState:
        return cls({int(sig): signal.getsignal(sig) for sig in _STOP_SIGNALS},
                   {key: os.environ.get(key) for key in _ENVIRONMENT_KEYS})

    def restore(self) -> None:
        for sig, handler in self.handlers.items():
            # None: a handler not installed from Python; the default is the closest there is
            signal.signal(sig, signal.SIG_DFL if handler is None else handler)
        for key, value in self.environment.items():
            if value is None:
                os.environ.pop(key, None)
            else:
                os.environ[key] = value


def _recorder_preexec() -> None:
    _set_parent_death_signal()
    os.nice(RECORDER_NICENESS)


def _exit_text(code: int) -> str:
    if code < 0:
        try:
            return f"killed by {signal.Signals(-code).name}"
        except ValueError:
            return f"killed by signal {-code}"
    return f"exit status {code}"


def _ros_arg(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (list, tuple)):
        return "[" + ",".join(_ros_arg(v) for v in value) + "]"
    if isinstance(value, float):
        return repr(value)
    if isinstance(value, str):
        from fso_ros.paramfile import ros_string

        # quoted: rcl types an unquoted -p value, so a path like runs/a #1 would lose its end to a comment
        return ros_string(value)
    return str(value)


class Graph:
    """The running graph: child processes plus the launcher's own monitor node."""

    def __init__(self, options: LaunchOptions, scenario: Any) -> None:
        self.options = options
        self.scenario = scenario
        self.children: list[Child] = []
        self.lease: Any = None
        self.domain_id = -1
        self.node: Any = None
        self.executor: Any = None
        self.t_start = math.nan
        self.t_done = math.nan
        self.stop_signal: int | None = None
        #: The nodes this graph starts (the recorder with --bag).
        self.planned_nodes = NODE_EXECUTABLES + ((RECORDER,) if options.bag is not None else ())
        self.publisher_check: Any = None
        self._next_graph_check = 0.0
        self._listed_counts: dict[str, int] | None = None
        self._sequence_alarm: float | None = None
        #: --force-domain onto a domain whose lease another graph (or ROS process) holds
        self.forced_onto_a_held_domain = False
        self.stall_confirmation = StallConfirmation()

    def _on_signal(self, signum: int, frame: Any) -> None:
        del frame
        self.stop_signal = signum

    def install_signal_handlers(self) -> None:
        """SIGINT/SIGTERM only set a flag: raising inside an executor callback would abort rclpy."""
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, self._on_signal)

    def check_stop(self) -> None:
        if self.stop_signal is not None:
            raise KeyboardInterrupt

    # ----- processes --------------------------------------------------------------------
    def claim_domain_id(self) -> None:
        """Lease a free domain id, or claim ``--domain-id`` (refused if another graph holds it, unless
        ``--force-domain``: then :attr:`forced_onto_a_held_domain`)."""
        from fso_ros.ros.domain import choose_free_domain_id

        from fso_ros.graph_watch import claim_domain

        opts = self.options
        if opts.domain_id is None:
            self.lease = choose_free_domain_id()
            self.domain_id = self.lease.domain_id
        else:
            self.domain_id = opts.domain_id
            self.lease = claim_domain(opts.domain_id, opts.force_domain)
            self.forced_onto_a_held_domain = self.lease is None

    def look_for_another_graph(self) -> None:
        """Forced onto a domain that another graph holds: before any node of this graph starts, look for
        that graph's writers on the fso topics for up to :data:`FORCED_DOMAIN_DISCOVERY_S`; any is a
        :class:`GraphError` (exit 6) naming them, so that no node of this graph ever publishes next to
        them. The graph checks of the run (:meth:`check_publishers`) see only writers discovered before
        the graph is complete or during its run; discovery between processes can take seconds, and a
        short run could end before it (CI: a forced 5,000-step run never saw the running graph)."""
        from fso_ros.graph_watch import publishers_by_topic

        data_topics, sync = sorted("/" + TOPICS[key] for key in TOPICS), "/" + SYNC_TOPIC
        deadline = time.monotonic() + FORCED_DOMAIN_DISCOVERY_S
        while time.monotonic() < deadline:
            self.check_stop()
            # this launcher's own fso/sync publisher is the only one this graph has so far
            if self.node.count_publishers(sync) > 1 or any(self.node.count_publishers(t) for t in data_topics):
                self.executor.spin_once(timeout_sec=0.2)  # the node names follow the endpoints closely
                seen = publishers_by_topic(self.node, data_topics + [sync])
                found = [e.describe() for t in data_topics for e in seen[t]]
                if not found:  # only the other graph's launcher so far; the two look alike by name
                    found = [f"{len(seen[sync])} publishers on {sync} where this graph has one, its launcher's: "
                             + ", ".join(e.describe() for e in seen[sync])]
                raise GraphError(f"a foreign writer on the fso topics of domain {self.domain_id}, which "
                                 f"--force-domain shares with another graph: " + "; ".join(found[:4])
                                 + (f"; and {len(found) - 4} more" if len(found) > 4 else "")
                                 + "; no node of this graph was started")
            self.executor.spin_once(timeout_sec=0.05)
        print(f"fso launch: warning: --force-domain: no writer of another graph seen on domain {self.domain_id} "
              f"within {FORCED_DOMAIN_DISCOVERY_S:g} s; starting, and the graph checks stay on", file=sys.stderr)

    def start_processes(self) -> None:
        from fso_ros.ros.domain import ros_environment

        opts = self.options
        env = ros_environment(self.domain_id)
        run_dir = opts.run_dir
        assert run_dir is not None
        (run_dir / "ros_logs").mkdir(parents=True, exist_ok=True)
        env["ROS_LOG_DIR"] = str(run_dir / "ros_logs")
        overrides = {
            "run.mode": self.scenario.mode, "run.steps": self.scenario.steps, "run.seed": self.scenario.seed,
            "control.open_loop": self.scenario.open_loop, **opts.overrides,
        }
        for name in self.planned_nodes:
            stats = run_dir / f"{name}.json"
            log = run_dir / f"{name}.log"
            cmd = [sys.executable, "-m", f"fso_ros.nodes.{name}", "--ros-args", "--params-file", str(opts.params)]
            for key, value in overrides.items():
                cmd += ["-p", f"{key}:={_ros_arg(value)}"]
            cmd += ["-p", "wait_for_start:=true", "-p", f"sync.epoch_source:={MONITOR_NODE}",
                    "-p", f"stats_file:={_ros_arg(str(stats))}"]
            if NODE_TOPICS[name][0]:
                # publish nothing until every subscriber of the complete graph has matched (a late reader
                # would otherwise depend on transient-local history alone)
                expected = self.expected_endpoints()
                counts = [f"{key}={expected['/' + TOPICS[key]][1]}" for key in NODE_TOPICS[name][0]
                          if '/' + TOPICS[key] in expected]
                cmd += ["-p", "expected_subscribers:=[" + ",".join(_ros_arg(c) for c in counts) + "]"]
            if name == RECORDER:
                cmd += ["-p", f"bag_dir:={_ros_arg(str(opts.bag))}"]
            preexec = _set_parent_death_signal
            if name == RECORDER and self.scenario.mode == "realtime":
                preexec = _recorder_preexec
            with open(log, "wb") as log_handle:
                process = subprocess.Popen(cmd, stdout=log_handle, stderr=subprocess.STDOUT, env=env,
                                           start_new_session=True, preexec_fn=preexec)
            self.children.append(Child(name, process, stats, log))

    def check_children(self, allow_exit: bool = False) -> None:
        for child in self.children:
            code = child.process.poll()
            if code is not None and not allow_exit:
                report = child.report() or {}
                if child.name == RECORDER and report.get("bag_error"):
                    # the recorder stopped itself on a write error (disk full): a bag failure, exit 5
                    raise BagError(f"the recorder stopped (pid {child.process.pid}, {_exit_text(code)}): "
                                   f"{report['bag_error']}")
                tail = _last_log_line(child)
                raise GraphError(f"node '{child.name}' (pid {child.process.pid}) died: {_exit_text(code)}"
                                 + (f"; last log line: {tail.strip()}" if tail else "")
                                 + f"; log: {child.log_file}")

    def shutdown_problems(self) -> list[str]:
        """After :meth:`stop_processes`: every child that did not exit 0 with a final report, in words."""
        problems = []
        for child in self.children:
            code = child.process.returncode
            report = child.report() or {}
            if code in (-signal.SIGTERM, -signal.SIGKILL) and report.get("final") and report.get("done"):
                # The node finished its run and wrote its final report, then did not leave rclpy's /
                # Fast DDS's teardown within the stop timeout (seen intermittently: the process hangs
                # after its "shutting down" line). Its results are complete and the bag is checked on
                # its own, so this is reported, not a failed run.
                print(f"fso launch: warning: node '{child.name}' (pid {child.process.pid}) finished its run but "
                      f"hung in the middleware's teardown and was stopped with {_exit_text(code)}; its results "
                      f"are complete; log: {child.log_file}", file=sys.stderr)
                continue
            if code != 0:
                tail = _last_log_line(child)
                problems.append(f"node '{child.name}' (pid {child.process.pid}) ended with {_exit_text(code)} at "
                                f"shutdown" + (f"; last log line: {tail.strip()}" if tail else "")
                                + f"; log: {child.log_file}")
            elif not report.get("final"):
                problems.append(f"node '{child.name}' (pid {child.process.pid}) exited without its final report "
                                f"({child.stats_file}); log: {child.log_file}")
        return problems

    def stop_processes(self, timeout_s: float = 10.0) -> None:
        """SIGINT every child, then SIGTERM, then SIGKILL; always reaps every child."""
        for sig, wait in ((signal.SIGINT, timeout_s), (signal.SIGTERM, 3.0), (signal.SIGKILL, 3.0)):
            alive = [c for c in self.children if c.process.poll() is None]
            if not alive:
                break
            for child in alive:
                try:
                    if sig == signal.SIGINT:
                        # a stopped child (SIGSTOP, a stalled node) must run again to handle the stop
                        os.killpg(child.process.pid, signal.SIGCONT)
                    os.killpg(child.process.pid, sig)
                except ProcessLookupError:
                    pass
            deadline = time.monotonic() + wait
            for child in alive:
                try:
                    child.process.wait(timeout=max(0.0, deadline - time.monotonic()))
                except subprocess.TimeoutExpired:
                    pass
        for child in self.children:
            if child.process.poll() is None:
                child.process.kill()
                child.process.wait()

    # ----- monitor node -----------------------------------------------------------------
    def start_monitor(self) -> None:
        import rclpy
        from std_msgs.msg import String

        from fso_ros.ros.qos import fso_sync_qos
        from fso_ros.ros.spin import make_executor

        os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
        os.environ["ROS_DOMAIN_ID"] = str(self.domain_id)
        self.context = rclpy.Context()
        rclpy.init(context=self.context, domain_id=self.domain_id, signal_handler_options=(
            rclpy.signals.SignalHandlerOptions.NO))
        self.node = rclpy.create_node(MONITOR_NODE, context=self.context)
        # The same announcements as a node that is its graph's epoch source: itself at once (the nodes
        # report ready only once they heard it), the epoch when the graph is ready (run()).
        self.start_pub = self.node.create_publisher(String, SYNC_TOPIC, fso_sync_qos())
        self.announce(None)
        self.executor = make_executor(self.scenario.executor, context=self.context)
        self.executor.add_node(self.node)

    def announce(self, epoch: float | None) -> None:
        """Publish the monitor's announcement on fso/sync (as an epoch source; ``epoch`` once started)."""
        from std_msgs.msg import String

        from fso_ros.ros.sync import announcement

        self.start_pub.publish(String(data=announcement(MONITOR_NODE, self.scenario.mode, self.scenario.dt,
                                                        MONITOR_NODE, epoch)))

    def expected_endpoints(self) -> dict[str, tuple[int, int]]:
        """Topic -> (publishers, subscriptions) the complete graph must show (:mod:`fso_ros.topology`)."""
        from fso_ros.topology import expected_endpoints

        return expected_endpoints(self.scenario.mode, not self.scenario.feedback.ideal, self.planned_nodes)

    def check_publishers(self, freeze: bool = False, force: bool = False) -> bool:
        """Every publisher of every fso topic must be this graph's (:class:`fso_ros.integrity.PublisherCheck`);
        ``freeze``: the graph is complete, record its GIDs, unless a publisher's node is not named yet (then
        nothing is recorded: call again). At most every :data:`GRAPH_CHECK_PERIOD_S`. Returns whether the
        GIDs were recorded.

        :raises GraphError: naming the foreign endpoints (topic, node, GID).
        """
        now = time.monotonic()
        if not (freeze or force) and now < self._next_graph_check:
            return False
        self._next_graph_check = now + GRAPH_CHECK_PERIOD_S
        from fso_ros.graph_watch import publishers_by_topic
        from fso_ros.integrity import PublisherCheck, expected_publishers, foreign_text

        if self.publisher_check is None:
            names = [c.name for c in self.children]
            self.publisher_check = PublisherCheck(expected_publishers(
                NODE_TOPICS, TOPICS, names, SYNC_TOPIC, names + [MONITOR_NODE]))
        # Counting costs ~0.1 ms a topic, listing the endpoints ~0.7 ms: list them only when a count changed.
        counts = {topic: self.node.count_publishers(topic) for topic in self.publisher_check.expected}
        if not (freeze or force) and counts == self._listed_counts:
            return False
        seen = publishers_by_topic(self.node, self.publisher_check.expected)
        found = self.publisher_check.foreign(seen, now)
        # endpoints whose node is not known yet: list again at the next check
        self._listed_counts = None if self.publisher_check.pending else counts
        if found:
            if any(e.node_name in FSO_NODE_NAMES for e, _ in found):
                self.let_foreign_fso_nodes_hear()
            raise GraphError(f"a foreign writer on the fso topics of domain {self.domain_id} (another graph on this "
                             f"ROS_DOMAIN_ID, a replay or a foreign process): {foreign_text(found)}; logs in "
                             f"{self.options.run_dir}")
        if not freeze or self.publisher_check.pending:
            return False
        self.publisher_check.freeze(seen)
        return True

    def let_foreign_fso_nodes_hear(self, timeout_s: float = FOREIGN_HEAR_TIMEOUT_S) -> None:
        """Before stopping the graph on a foreign fso node (a replay, another graph's node): give its
        fso/sync reader up to ``timeout_s`` to match the monitor's announcer and acknowledge its
        announcement, so that the foreign node finds the other graph too and stops (a replay refuses a
        graph's epoch source, exit 2). Discovery is per pair of processes: the foreign node may not have
        discovered this graph yet, and once the graph is stopped it never would (the likely cause of a
        replay that ran on for 60 s in CI). As a node does before it stops on an error."""
        from fso_ros.ros.node import let_readers_hear

        # every child is an FsoNode with one fso/sync reader; the foreign node's is one more
        let_readers_hear(self.start_pub, len(self.children) + 1, timeout_s)

    def check_sequences(self, reports: Mapping[str, dict[str, Any] | None]) -> None:
        """The nodes' and the recorder's reports must count no publication sequence number going back."""
        from fso_ros.integrity import sequence_problems

        problems = sequence_problems(reports, TOPICS)
        if not problems:
            return
        now = time.monotonic()
        if self._sequence_alarm is None:
            self._sequence_alarm = now
        # The writer is in the graph: name it (list every topic's publishers now), giving the middleware
        # up to SEQUENCE_NAMING_WAIT_S to tell its node; then fail on the sequence numbers alone.
        self.check_publishers(freeze=False, force=True)
        if now - self._sequence_alarm < SEQUENCE_NAMING_WAIT_S:
            return
        raise GraphError(f"a foreign writer on the fso topics of domain {self.domain_id}: "
                         + "; ".join(problems[:3]) + f"; logs in {self.options.run_dir}")

    def wait_for_graph(self) -> None:
        deadline = time.monotonic() + self.options.match_timeout_s
        expected = self.expected_endpoints()
        while True:
            self.check_stop()
            self.check_children()
            self.check_publishers()
            seen = {topic: (self.node.count_publishers(topic), self.node.count_subscribers(topic))
                    for topic in expected}
            short = {t: (seen[t], want) for t, want in expected.items()
                     if seen[t][0] < want[0] or seen[t][1] < want[1]}
            # The graph lists endpoints before they match; each node reports 'ready' once its own side
            # of every connection (the start topic included) has matched, and the start publisher
            # must see every node's start subscription matched.
            unready = [] if short else [c.name for c in self.children if not (c.report() or {}).get("ready")]
            start_matched = self.start_pub.get_subscription_count()
            # the graph is complete once, in addition, every publisher on its topics has a node name: a
            # baseline taken while one is unnamed would take a foreign writer in unchecked
            if not short and not unready and start_matched >= len(self.children) and self.check_publishers(freeze=True):
                return
            if time.monotonic() > deadline:
                if short:
                    detail = "; ".join(f"{t}: {s[0]} publisher(s)/{s[1]} subscription(s), expected {w[0]}/{w[1]}"
                                       for t, (s, w) in sorted(short.items()))
                elif unready:
                    detail = f"not ready (connections not matched on the node's side): {', '.join(unready)}"
                elif start_matched < len(self.children):
                    detail = f"fso/sync matched {start_matched} of {len(self.children)} nodes"
                else:  # the baseline waits for every publisher's node name (check_publishers)
                    pending = self.publisher_check.pending if self.publisher_check is not None else []
                    detail = ("publisher(s) whose node the middleware has not named yet: "
                              + ", ".join(e.describe() for e in pending[:4]))
                raise GraphError(f"the graph did not match within {self.options.match_timeout_s:g} s "
                                 f"(domain {self.domain_id}): {detail}; logs in {self.options.run_dir}")
            self.executor.spin_once(timeout_sec=0.05)

    def _reports(self) -> dict[str, dict[str, Any] | None]:
        return {child.name: child.report() for child in self.children}

    def run(self) -> None:
        from fso_ros.ros.sync import START_LEAD_S

        self.wait_for_graph()
        self.t_start = time.monotonic()
        # The shared sample clock of real-time mode starts a little after now (CLOCK_MONOTONIC is the
        # same in every process of this machine), so every node has received the epoch by then.
        self.announce(time.monotonic() + START_LEAD_S)
        last_progress = (0, time.monotonic())
        last_recorded = (-1, time.monotonic())
        next_poll = 0.0
        while True:
            self.executor.spin_once(timeout_sec=0.05)
            self.check_stop()
            now = time.monotonic()
            if now < next_poll:
                continue
            next_poll = now + 0.2
            self.check_children()
            reports = self._reports()
            self.check_watchdog(reports)
            self.check_publishers()
            self.check_sequences(reports)
            count = _exchanged(reports)
            if count != last_progress[0]:
                last_progress = (count, now)
            if self.options.progress is not None:
                self.options.progress(count, now - self.t_start, {c.name: c.process.pid for c in self.children})
            nodes_done = all(reports.get(n) and reports[n]["done"] for n in NODE_EXECUTABLES)  # type: ignore[index]
            # Lockstep delivers every sample, so wait for all of them; in real time a sample can be
            # overwritten before it is read, so "done" is when the counts stop growing.
            settled = count >= self.scenario.steps or (self.scenario.mode == "realtime"
                                                       and now - last_progress[1] > 0.5)
            if nodes_done and settled:
                if math.isnan(self.t_done):
                    # CLOCK_MONOTONIC is shared by the processes: the run ended when its last node finished
                    finished = [reports[n].get("done_at_monotonic") for n in NODE_EXECUTABLES]  # type: ignore[union-attr]
                    self.t_done = max((t for t in finished if t is not None), default=now)
                if self.options.bag is None:
                    return
                complete, recorded = self._recorder_complete(reports)
                if recorded != last_recorded[0]:
                    last_recorded = (recorded, now)
                if complete or now - last_recorded[1] > RECORDER_REPAIR_WAIT_S:
                    return
            if now - last_progress[1] > self.options.stall_timeout_s:
                counts = "; ".join(f"{name}: published {sum((r or {}).get('published', {}).values())}, received "
                                   f"{sum((r or {}).get('received', {}).values())}" for name, r in reports.items())
                raise GraphError(f"no sample exchanged for {self.options.stall_timeout_s:g} s at step {count} of "
                                 f"{self.scenario.steps} (every node still reports); {counts}; logs in "
                                 f"{self.options.run_dir}")

    def check_watchdog(self, reports: Mapping[str, dict[str, Any] | None]) -> None:
        """Exit 6 naming every node whose own loop stopped serving its samples (:mod:`fso_ros.watchdog`)."""
        state = {}
        for child in self.children:
            try:
                mtime: float | None = child.stats_file.stat().st_mtime
            except OSError:
                mtime = None
            state[child.name] = (reports.get(child.name), mtime, child.process.pid)
        found = stalls(state, time.time(), self.scenario.watchdog_s)
        states = {stall.node: process_state(stall.pid) for stall in found}
        # confirmed over a report period (a pause of the whole host must not name the healthy peers),
        # unless the process is stopped
        stalled = self.stall_confirmation.confirmed(found, time.monotonic(), states)
        if stalled:
            text = watchdog_message(stalled, states)
            # said now: stopping the graph cleanly (the recorder finalising its bag) takes a while longer
            print(f"fso launch: watchdog: {text}", file=sys.stderr, flush=True)
            raise GraphError(f"{text}; logs in {self.options.run_dir}")

    def _recorder_complete(self, reports: dict[str, dict[str, Any] | None]) -> tuple[bool, int]:
        """Whether the recorder received every published message, and how many it received."""
        recorder = reports.get(RECORDER)
        if not recorder:
            return False, 0
        received = recorder.get("received", {})
        published = _published_totals(reports)
        return all(received.get(key, 0) >= n for key, n in published.items()), sum(received.values())

    def close_monitor(self) -> None:
        if self.node is not None:
            import rclpy

            self.executor.remove_node(self.node)
            self.executor.shutdown(timeout_sec=1.0)
            self.node.destroy_node()
            rclpy.try_shutdown(context=self.context)
            self.node = None


def _last_log_line(child: Child) -> str:
    """The child's last log line that mentions an error (else its last line), or ''."""
    try:
        lines = child.log_file.read_text(encoding="utf-8", errors="replace").strip().splitlines()
    except OSError:
        return ""
    # an error line of rcl's logging ([ERROR]/[FATAL]) or of the node's exit (': error:'); not any line that
    # merely says 'error' (a report line names the topic pointing_error)
    return next((ln for ln in reversed(lines) if ln.startswith(("[ERROR]", "[FATAL]")) or ": error:" in ln),
                lines[-1] if lines else "")


def _bag_state(graph: Graph, summary: dict[str, Any]) -> tuple[str, BagError | None]:
    """What the run left in ``--bag`` (one clause for a message) and the error if it is not a complete bag.

    The bag is checked on disk (metadata.yaml, footer, summary CRC and statistics, through
    :func:`fso_ros.bag.bag_info`) against the recorder's final report, not taken on trust.
    """
    bag = graph.options.bag
    if bag is None:
        return "", None
    from fso_ros.bag import bag_info

    recorder = next((c for c in graph.children if c.name == RECORDER), None)
    report = (recorder.report() if recorder is not None else None) or {}
    recover = f"`fso bag recover {bag}` rebuilds what reached the disk"
    if not bag.is_dir() or not any(bag.glob("*.mcap")):
        return "no bag was written (the recorder had not created it)", BagError(
            f"no bag was written to {bag}: the recorder did not create it")
    if report.get("bag_error"):
        return (f"the bag {bag} was not finalised: {report['bag_error']}",
                BagError(f"the bag {bag} is incomplete: {report['bag_error']}"))
    try:
        info = bag_info(bag)
    except BagError as exc:
        if not (bag / "metadata.yaml").exists():
            return (f"the bag {bag} was not finalised; {recover}",
                    BagError(f"the bag {bag} was not finalised (no metadata.yaml); {recover}"))
        return f"the bag {bag} is unreadable: {exc}", BagError(f"the bag {bag} is unreadable: {exc}")
    written = report.get("messages_written")
    if not report.get("final") or written != info["message_count"]:
        return (f"the bag {bag} holds {info['message_count']} messages but the recorder's final report says "
                f"{written}", BagError(f"the bag {bag} holds {info['message_count']} messages but the recorder's "
                                       f"final report says {written} (report: {recorder.stats_file if recorder else '-'})"))
    note = f"bag finalised in {bag} ({info['message_count']} messages)"
    missing = dict(summary.get("bag_missing") or {})
    for key, n in (report.get("rejected_nonfinite") or {}).items():
        if n:
            note += f"; {n} non-finite {key} samples were not recorded"
    if missing:
        note += (f"; {sum(missing.values())} published messages are not in it (in flight when the graph "
                 f"was stopped): {missing}")
    return note, None


def _integrity_problems(reports: Mapping[str, dict[str, Any] | None]) -> list[str]:
    """From the final reports: a node (or the recorder) that received more messages of a topic than its
    publisher published, or saw a topic's sequence numbers go back: another writer was on the topic."""
    from fso_ros.integrity import received_exceeding_published, sequence_problems

    return received_exceeding_published(reports, NODE_TOPICS, TOPICS) + sequence_problems(reports, TOPICS)


def _exchanged(reports: Mapping[str, dict[str, Any] | None]) -> int:
    """Samples of the pointing error published so far (the loop's step counter)."""
    return int(((reports.get("photodetector_feedback") or {}).get("published") or {}).get("pointing_error", 0))


def _published_totals(reports: Mapping[str, dict[str, Any] | None]) -> dict[str, int]:
    published: dict[str, int] = {}
    for name in NODE_EXECUTABLES:
        for key, n in ((reports.get(name) or {}).get("published", {})).items():
            published[key] = published.get(key, 0) + n
    return published


def _summary(graph: Graph) -> dict[str, Any]:
    reports = {c.name: c.report() or {} for c in graph.children}
    elapsed = graph.t_done - graph.t_start
    steps = _exchanged(reports)  # type: ignore[arg-type]
    # The photodetector keeps the statistics of every pointing-error sample it published on the topic.
    stats = {k: (reports.get("photodetector_feedback") or {}).get("pointing_error", {}).get(k)
             for k in ("mean", "var", "std", "min", "max")}
    late = sum(int(r.get("late_periods", 0) or 0) for r in reports.values())
    missed = sum(int(r.get("missed_periods", 0) or 0) for r in reports.values())
    controller = reports.get("hinf_controller", {})
    photodetector = reports.get("photodetector_feedback", {})
    on_time = [r["on_time_fraction"] for n, r in reports.items()
               if n in NODE_EXECUTABLES and r.get("on_time_fraction") is not None]
    p99 = [r["lateness_p99_ms"] for n, r in reports.items()
           if n in NODE_EXECUTABLES and r.get("lateness_p99_ms") is not None]
    # every process of the graph (recorder included), all of its threads, from its start of the run on
    cpu = {n: r["run_cpu_s"] for n, r in reports.items() if r.get("run_cpu_s") is not None}
    return {
        "mode": graph.scenario.mode, "rate_hz": 1.0 / graph.scenario.channel.dt, "steps": steps, "elapsed_s": elapsed,
        "steps_per_s": steps / elapsed if elapsed > 0 else None,
        "late_periods": late, "missed_periods": missed,
        "worst_on_time_fraction": min(on_time) if on_time else None,
        "worst_lateness_p99_ms": max(p99) if p99 else None,
        "run_cpu_s": cpu, "cpu_cores": sum(cpu.values()) / elapsed if cpu and elapsed > 0 else None,
        "dropped_feedback": int(photodetector.get("feedback_lost", 0)),
        "held_measurements": int(controller.get("held_measurements", 0)),
        "epsilon": controller.get("epsilon"), "K": controller.get("K"),
        "open_loop": graph.scenario.open_loop,
        "pointing_error": stats, "bag": str(graph.options.bag) if graph.options.bag is not None else None,
        "published": _published_totals(reports),
        "recorded": reports.get(RECORDER, {}).get("received") if graph.options.bag is not None else None,
        # real time (best effort): samples that never reached the recorder (gaps in the sequence numbers)
        "recorder_lost": reports.get(RECORDER, {}).get("lost") if graph.options.bag is not None else None,
        "bag_missing": ({k: n - reports.get(RECORDER, {}).get("received", {}).get(k, 0)
                         for k, n in _published_totals(reports).items()
                         if n > reports.get(RECORDER, {}).get("received", {}).get(k, 0)}
                        if graph.options.bag is not None else None),
        "domain_id": graph.domain_id, "run_dir": str(graph.options.run_dir),
        "rejected_nonfinite": {n: r.get("rejected_nonfinite", {}) for n, r in reports.items()},
        "freshness": _freshness(reports) if graph.scenario.mode == "realtime" else None,
        "nodes": reports,
    }


#: Real time: below this on-time fraction of the worst node, or above this fraction of the detector's
#: periods whose own sample came late, or of its slots skipped unpaired, the summary warns that the run
#: measured the machine's timing as much as the control law.
TIMING_WARNING_ON_TIME = 0.5
TIMING_WARNING_LATE = 0.5


def _freshness(reports: dict[str, dict[str, Any]]) -> dict[str, float | None]:
    """Real time: the fractions of samples whose data were not fresh where they were used."""
    def fraction(node: str, key: str, of: str = "periods_served") -> float | None:
        report = reports.get(node) or {}
        count, total = report.get(key), report.get(of)
        return None if count is None or not total else int(count) / int(total)

    return {
        # the detector's slot ended before the beam and aperture samples of its sample had both arrived
        # (the pair is processed late, in a later period)
        "detector_late_inputs": fraction("photodetector_feedback", "late_inputs"),
        # slots the detector skipped: their beam or aperture sample never arrived
        "detector_unpaired_samples": fraction("photodetector_feedback", "unpaired_samples"),
        # the controller's slot had no new complete measurement (it predicted from an older one)
        "controller_held_measurements": fraction("hinf_controller", "held_measurements"),
        # channel steps that had no control of their own sample (u* applied) / controls applied a step late
        "channel_steps_without_control": fraction("transmitter_channel", "steps_without_control"),
        "channel_late_controls": fraction("transmitter_channel", "late_controls"),
    }


def timing_warning(summary: dict[str, Any]) -> str | None:
    """A real-time run whose schedule the machine did not keep: the sentence that says so, else None."""
    on_time, fresh = summary.get("worst_on_time_fraction"), summary.get("freshness") or {}
    late, unpaired = fresh.get("detector_late_inputs"), fresh.get("detector_unpaired_samples")
    if on_time is None or (on_time >= TIMING_WARNING_ON_TIME and (late or 0.0) <= TIMING_WARNING_LATE
                           and (unpaired or 0.0) <= TIMING_WARNING_LATE):
        return None
    rate = summary.get("rate_hz")
    return (f"the machine did not keep the {f'{rate:g} Hz ' if rate else ''}schedule: worst node "
            f"{100 * on_time:.0f} % of periods on time, {100 * (late or 0.0):.0f} % of the detector's samples late, "
            f"{100 * (unpaired or 0.0):.0f} % skipped (a source missed their slot); "
            f"the pointing-error statistics of this run describe this machine's timing as much as the control law "
            f"(compare with --mode lockstep)")


#: Longest --match-timeout: a graph on this machine matches in seconds; a day is a typo, nan is never.
MAX_MATCH_TIMEOUT_S = 3600.0


def check_launch_arguments(options: LaunchOptions) -> None:
    """Every launcher argument that is not a scenario parameter, checked before anything starts (exit 2)."""
    from fso_ros import argcheck
    from fso_ros.config import PARAMETERS

    for argument, value, name in (("--steps", options.steps, "run.steps"), ("--seed", options.seed, "run.seed")):
        if value is not None:  # named as the argument, not as the parameter it sets
            argcheck.check_integer(value, argument, int(PARAMETERS[name].low or 0), int(PARAMETERS[name].high or 0))
    argcheck.check_number(options.match_timeout_s, "--match-timeout", 0.1, MAX_MATCH_TIMEOUT_S, "s")
    argcheck.check_number(options.stall_timeout_s, "stall timeout", 0.1, 86400.0, "s")
    if options.domain_id is not None and (isinstance(options.domain_id, bool) or not 0 <= options.domain_id <= 101):
        raise ParameterError(f"--domain-id {options.domain_id} is invalid: expected an integer in 0..101")
    if options.force_domain and options.domain_id is None:
        raise ParameterError("--force-domain needs --domain-id N (without it a free domain id is leased)")
    for argument, path in (("--bag", options.bag), ("--run-dir", options.run_dir)):
        if path is None:
            continue
        argcheck.check_output_dir(path, argument, must_be_empty=argument == "--bag")
        try:
            _ros_arg(str(path))  # the nodes get it as a ROS parameter: no control characters
        except ParameterError as exc:
            raise ParameterError(f"{argument} {exc}") from None


def launch(options: LaunchOptions) -> dict[str, Any]:
    """Run the graph once and return the summary (raises :class:`FsoError` subclasses).

    ``options`` is not changed (the run directory chosen and the overrides applied are in the
    summary), and the process is left as it was found: the SIGINT/SIGTERM handlers the run
    replaces (an interrupt only sets a flag while the graph runs) and the environment variables
    its monitor node sets are restored before :func:`launch` returns or raises.
    """
    from fso_ros.config import PARAMETERS, load_scenario
    from fso_ros.models.plant import augmented_plant

    check_launch_arguments(options)
    options = dataclasses.replace(options, overrides=dict(options.overrides))  # the caller's stays as it is
    overrides: dict[str, Any] = {"run.mode": options.mode}
    scenario = load_scenario(options.params)
    if options.duration is not None:
        steps_limit = PARAMETERS["run.steps"].high or 1
        if not (math.isfinite(options.duration) and 0 < options.duration <= steps_limit * scenario.dt):
            raise ParameterError(f"--duration {options.duration!r} is invalid: expected seconds in (0, "
                                 f"{steps_limit * scenario.dt:g}] (at most {steps_limit:g} steps of dt = "
                                 f"{scenario.dt:g} s)")
        overrides["run.steps"] = max(1, int(round(options.duration / scenario.dt)))
    if options.steps is not None:
        overrides["run.steps"] = options.steps
    if options.seed is not None:
        overrides["run.seed"] = options.seed
    if options.open_loop:
        overrides["control.open_loop"] = True
    for key, value in options.overrides.items():
        overrides[key] = value
    scenario = load_scenario(options.params, overrides=overrides)
    if not scenario.open_loop and scenario.gain_source == "synthesize":
        from fso_ros.synthesis import synthesize

        synthesize(augmented_plant(scenario), scenario.solver)  # fail fast (exit 3) before any process starts
    if scenario.mode == "realtime" and scenario.realtime_priority > 0:
        from fso_ros.ros.realtime import check_fifo_priority

        check_fifo_priority(scenario.realtime_priority)  # exit 2 now, not from four nodes later
    if options.run_dir is None:
        stamp = time.strftime("%Y%m%d-%H%M%S")
        options.run_dir = Path("runs") / f"{stamp}-{os.getpid()}"
    from fso_ros.argcheck import check_output_dir

    check_output_dir(options.run_dir, "run directory (default runs/<stamp>; --run-dir DIR chooses one)")
    try:
        options.run_dir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ParameterError(f"--run-dir {options.run_dir}: cannot create it: {exc.strerror or exc}") from None
    options.overrides = {k: v for k, v in overrides.items() if k not in ("run.mode", "run.steps", "run.seed",
                                                                          "control.open_loop")}
    graph = Graph(options, scenario)
    interrupted = False
    failure: FsoError | None = None
    caller_state = _ProcessState.capture()
    graph.install_signal_handlers()
    try:
        graph.claim_domain_id()
        if graph.forced_onto_a_held_domain:
            graph.start_monitor()  # the other graph's writers are looked for before any node of this one starts
            graph.look_for_another_graph()
        graph.start_processes()
        if graph.node is None:
            graph.start_monitor()  # after the nodes' start: their imports overlap with the monitor's
        graph.run()
    except KeyboardInterrupt:
        interrupted = True
    except FsoError as exc:
        failure = exc  # raised once every child is stopped and the bag is looked at
    finally:
        try:
            graph.stop_processes()
        finally:
            try:
                graph.close_monitor()
                if graph.lease is not None:
                    graph.lease.release()
            finally:
                caller_state.restore()
    if math.isnan(graph.t_done):
        graph.t_done = time.monotonic()
    summary = _summary(graph)
    problems = graph.shutdown_problems()
    integrity = _integrity_problems(summary["nodes"])
    bag_note, bag_error = _bag_state(graph, summary)
    summary["shutdown_problems"] = problems
    summary["integrity_problems"] = integrity
    summary["bag_state"] = bag_note or None
    (options.run_dir / "summary.json").write_text(json.dumps(summary, indent=1), encoding="utf-8")
    if failure is not None:
        if bag_error is not None and not isinstance(failure, BagError):
            failure.args = (f"{failure}; {bag_note}",)  # e.g. a killed recorder: say how to get the bag back
        raise failure
    if interrupted:
        summary["interrupted"] = True
        # Nodes still importing when the interrupt came end by SIGINT: named, not detailed.
        unclean = [f"{c.name} ({_exit_text(c.process.returncode)})" for c in graph.children
                   if c.process.returncode != 0 or not (c.report() or {}).get("final")]
        if unclean:
            unclean = [f"not cleanly: {', '.join(unclean)}; logs in {options.run_dir}"]
        raise _Interrupted(summary, bag_note, unclean)
    if bag_error is not None:
        recorder = next((c for c in graph.children if c.name == RECORDER), None)
        status = "" if recorder is None else f" (the recorder ended with {_exit_text(recorder.process.returncode)})"
        raise BagError(f"{bag_error}{status}")
    if problems or integrity:
        raise GraphError("; ".join(integrity + problems))
    if scenario.mode == "lockstep" and summary["bag_missing"]:
        raise IncompleteBag(summary)
    return summary


class IncompleteBag(GraphError):
    """Lockstep promises a complete bag; the recorder did not get every published message."""

    def __init__(self, summary: dict[str, Any]) -> None:
        super().__init__(f"the bag {summary['bag']} misses messages that were published: {summary['bag_missing']} "
                         "(the recorder fell behind or was stopped early); the bag itself is finalised")
        self.summary = summary


class _Interrupted(FsoError):
    exit_code = 130

    def __init__(self, summary: dict[str, Any], bag_note: str = "", problems: Sequence[str] = ()) -> None:
        stopped = "the graph was stopped cleanly" if not problems else f"the graph was stopped ({'; '.join(problems)})"
        super().__init__(f"interrupted after {summary['steps']} steps; {stopped}"
                         + (f"; {bag_note}" if bag_note else ""))
        self.summary = summary


def print_summary(summary: dict[str, Any]) -> None:
    pe = summary["pointing_error"]
    print(f"fso launch: {summary['mode']} {'open' if summary['open_loop'] else 'closed'} loop, "
          f"{summary['steps']} steps in {summary['elapsed_s']:.2f} s = {summary['steps_per_s'] or 0:.0f} steps/s "
          f"(domain {summary['domain_id']})")
    if summary["K"] is not None:
        print(f"  controller: K = {summary['K']}, epsilon = {summary['epsilon']}")
    print(f"  late periods {summary['late_periods']}, missed periods {summary['missed_periods']}, dropped feedback "
          f"{summary['dropped_feedback']}, held measurements {summary['held_measurements']}")
    if summary.get("worst_on_time_fraction") is not None:
        print(f"  real time: worst node {100 * summary['worst_on_time_fraction']:.2f} % of periods on time, "
              f"worst p99 lateness {summary['worst_lateness_p99_ms']:.3f} ms")
    fresh = summary.get("freshness")
    if fresh:
        print("  freshness (fraction of samples): " + ", ".join(
            f"{name.replace('_', ' ')} {value:.3f}" for name, value in fresh.items() if value is not None))
    warning = timing_warning(summary)
    if warning:
        print(f"fso launch: warning: {warning}", file=sys.stderr)
    if summary.get("cpu_cores") is not None:
        print(f"  CPU of the graph's processes: {summary['cpu_cores']:.2f} cores over the run "
              + ", ".join(f"{name} {seconds:.2f} s" for name, seconds in summary["run_cpu_s"].items()))
    if pe["mean"] is not None:
        print(f"  pointing error exchanged on fso/pointing_error [mm]: mean {pe['mean']:.6g}, var {pe['var']:.6g}, "
              f"std {pe['std']:.6g}, range [{pe['min']:.4g}, {pe['max']:.4g}]")
    lost = sum((summary.get("recorder_lost") or {}).values())
    if lost:
        print(f"  recorder: {lost} samples never reached it (real time is best effort): {summary['recorder_lost']}")
    print(f"  bag: {summary['bag']}   logs: {summary['run_dir']}")
    if summary.get("bag_state"):
        print(f"  {summary['bag_state']}")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--params", help="ROS 2 parameters file (default config/paper.yaml)")
    p.add_argument("--mode", choices=("lockstep", "realtime"), default="lockstep")
    group = p.add_mutually_exclusive_group()
    group.add_argument("--steps", type=int)
    group.add_argument("--duration", type=float, help="seconds of simulated (lockstep) or wall (realtime) time")
    p.add_argument("--seed", type=int)
    p.add_argument("--open-loop", action="store_true")
    p.add_argument("--bag", help="record every fso topic to this rosbag2 (MCAP) directory")
    p.add_argument("--domain-id", type=int, help="ROS_DOMAIN_ID (default: a free one is leased); refused if "
                   "another fso graph or ROS process uses it")
    p.add_argument("--force-domain", action="store_true",
                   help="run on --domain-id even if another fso graph or ROS process uses it (exit 6 before any "
                        "node starts if that graph's writers are seen within 5 s)")
    p.add_argument("--run-dir", help="directory for per-process logs and reports (default runs/<stamp>)")
    p.add_argument("--set", action="append", default=[], metavar="NAME=VALUE",
                   help="override a scenario parameter, e.g. --set feedback.drop_probability=0.2")
    p.add_argument("--match-timeout", type=float, default=60.0, help="seconds to wait for the graph to match")
    p.add_argument("--json", action="store_true")


def options_from_args(args: argparse.Namespace) -> LaunchOptions:
    from fso_ros.config import default_params_file

    return LaunchOptions(
        params=Path(args.params) if args.params else default_params_file(), mode=args.mode, steps=args.steps,
        duration=args.duration, seed=args.seed, open_loop=args.open_loop,
        bag=Path(args.bag) if args.bag else None, domain_id=args.domain_id,
        force_domain=bool(getattr(args, "force_domain", False)),
        run_dir=Path(args.run_dir) if args.run_dir else None, match_timeout_s=args.match_timeout,
        overrides=parse_set(args.set),
    )


def cmd_launch(args: argparse.Namespace) -> int:
    try:
        summary = launch(options_from_args(args))
    except (_Interrupted, IncompleteBag) as exc:
        if args.json:
            from fso_ros.cliutil import print_json

            print_json(exc.summary)
        raise
    if args.json:
        from fso_ros.cliutil import print_json

        print_json(summary)
    else:
        print_summary(summary)
    return 0


def register(sub: Any) -> None:
    p = sub.add_parser("launch", help="run the node graph as separate processes")
    add_arguments(p)
    p.set_defaults(func=cmd_launch)


def main(argv: Sequence[str] | None = None) -> int:
    from fso_ros.cliutil import OneLineArgumentParser

    parser = OneLineArgumentParser(prog="python -m fso_ros.launch", description="start the fso_ros node graph")
    add_arguments(parser)
    args = parser.parse_args(argv)
    try:
        return cmd_launch(args)
    except FsoError as exc:
        print(f"fso launch: error: {exc}", file=sys.stderr)
        return exc.exit_code


if __name__ == "__main__":
    sys.exit(main())
