"""Start the node graph the way a ROS 2 user does with ``ros2 run``: one process per node, by hand, in
any order, without the launcher; and listen to it like ``ros2 topic echo`` with a best-effort subscriber.

Used by test_colcon.py (short runs of the colcon-installed executables) and by
bench/bench_node_by_node.py (the 10 s goal measurement). Every process runs on the leased domain of
the :class:`NodeByNodeGraph`, with ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``.
"""

from __future__ import annotations

import json
import math
import signal
import struct
import subprocess
import sys
import time
from pathlib import Path
from typing import Any, Sequence

from fso_ros.ros.domain import choose_free_domain_id

LOOP_NODES = ("transmitter_channel", "receiving_aperture", "photodetector_feedback", "hinf_controller")
_CDR_FLOAT64 = struct.Struct("<4sd")


class NodeByNodeGraph:
    """Node processes started one at a time on one leased ROS domain.

    ``lib_dir``: the directory of the installed executables (``install/fso_ros/lib/fso_ros``, what
    ``ros2 run fso_ros <node>`` executes); None runs ``python -m fso_ros.nodes.<node>`` instead.
    """

    def __init__(self, run_dir: Path, params: Path, lib_dir: Path | None = None,
                 env: dict[str, str] | None = None) -> None:
        self.lease = choose_free_domain_id()
        self.env = self.lease.environment(env)
        self.run_dir = run_dir
        (run_dir / "ros_logs").mkdir(parents=True, exist_ok=True)
        self.env["ROS_LOG_DIR"] = str(run_dir / "ros_logs")
        self.params = params
        self.lib_dir = lib_dir
        self.processes: dict[str, subprocess.Popen[bytes]] = {}
        self.started_at: dict[str, float] = {}

    @property
    def domain_id(self) -> int:
        return self.lease.domain_id

    def command(self, node: str, *params: str) -> list[str]:
        if self.lib_dir is not None:
            exe = [str(self.lib_dir / node)]  # what `ros2 run fso_ros <node>` executes
        else:
            exe = [sys.executable, "-m", f"fso_ros.nodes.{node}"]
        cmd = exe + ["--ros-args", "--params-file", str(self.params), "-p", f"stats_file:={self.report_path(node)}"]
        for param in params:
            cmd += ["-p", param]
        return cmd

    def start(self, node: str, *params: str) -> subprocess.Popen[bytes]:
        """Start ``node`` with ``-p`` overrides ``params`` (``'run.mode:=realtime'``); output to its log."""
        with open(self.run_dir / f"{node}.log", "wb") as log:
            proc = subprocess.Popen(self.command(node, *params), stdout=log, stderr=subprocess.STDOUT, env=self.env)
        self.processes[node] = proc
        self.started_at[node] = time.monotonic()
        return proc

    def report_path(self, node: str) -> Path:
        return self.run_dir / f"{node}.json"

    def report(self, node: str) -> dict[str, Any] | None:
        try:
            return json.loads(self.report_path(node).read_text(encoding="utf-8"))
        except (OSError, ValueError):
            return None

    def log(self, node: str) -> str:
        try:
            return (self.run_dir / f"{node}.log").read_text(encoding="utf-8", errors="replace")
        except OSError:
            return ""

    def check_alive(self) -> None:
        for node, proc in self.processes.items():
            if proc.poll() is not None:
                raise AssertionError(f"{node} exited with {proc.returncode}: {self.log(node)[-2000:]}")

    def wait_started(self, nodes: Sequence[str], timeout_s: float = 60.0) -> dict[str, dict[str, Any]]:
        """Wait until every node's progress report says its run started; return the reports."""
        deadline = time.monotonic() + timeout_s
        while True:
            self.check_alive()
            reports = {n: self.report(n) for n in nodes}
            if all(r is not None and r.get("started") for r in reports.values()):
                return reports  # type: ignore[return-value]
            if time.monotonic() > deadline:
                raise AssertionError(f"not started within {timeout_s} s: {reports}")
            time.sleep(0.1)

    def stop(self, timeout_s: float = 15.0) -> dict[str, int]:
        """SIGINT every node (as Ctrl-C in its terminal), then SIGKILL what is left; exit codes."""
        for proc in self.processes.values():
            if proc.poll() is None:
                proc.send_signal(signal.SIGINT)
        deadline = time.monotonic() + timeout_s
        codes: dict[str, int] = {}
        for node, proc in self.processes.items():
            try:
                codes[node] = proc.wait(timeout=max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                proc.kill()
                codes[node] = proc.wait()
        return codes

    def close(self) -> dict[str, int]:
        try:
            return self.stop()
        finally:
            self.lease.release()


class Listener:
    """A best-effort, volatile subscriber on the graph's domain (as ``ros2 topic echo`` would be
    against a best-effort publisher), counting the samples of one Float64 topic."""

    def __init__(self, domain_id: int, topic: str = "/fso/pointing_error", depth: int = 100) -> None:
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
        from std_msgs.msg import Float64

        self._rclpy = rclpy
        self.context = rclpy.Context()
        rclpy.init(context=self.context, domain_id=domain_id)
        self.node = rclpy.create_node("fso_test_listener", context=self.context)
        qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth, reliability=ReliabilityPolicy.BEST_EFFORT,
                         durability=DurabilityPolicy.VOLATILE)
        self.values: list[float] = []
        self.recording = False
        unpack = _CDR_FLOAT64.unpack

        def on_message(raw: bytes) -> None:
            if self.recording:
                self.values.append(unpack(raw)[1])

        self.sub = self.node.create_subscription(Float64, topic, on_message, qos, raw=True)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)

    def spin_for(self, seconds: float, graph: NodeByNodeGraph | None = None) -> None:
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline:
            self.executor.spin_once(timeout_sec=0.01)
            if graph is not None:
                graph.check_alive()

    def measure(self, seconds: float, graph: NodeByNodeGraph | None = None) -> dict[str, Any]:
        """Samples received in ``seconds`` and their statistics."""
        self.values.clear()
        self.recording = True
        t0 = time.monotonic()
        self.spin_for(seconds, graph)
        elapsed = time.monotonic() - t0
        self.recording = False
        n = len(self.values)
        mean = sum(self.values) / n if n else math.nan
        var = sum((v - mean) ** 2 for v in self.values) / n if n else math.nan
        return {"samples": n, "seconds": elapsed, "rate_hz": n / elapsed, "mean": mean, "std": math.sqrt(var),
                "max_abs": max((abs(v) for v in self.values), default=math.nan)}

    def offered_qos(self, topic: str = "/fso/pointing_error") -> list[Any]:
        """The QoS profiles the topic's publishers offer, as discovered through the ROS graph."""
        return [info.qos_profile for info in self.node.get_publishers_info_by_topic(topic)]

    def close(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()
        self._rclpy.try_shutdown(context=self.context)
