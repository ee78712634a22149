"""Single nodes under hostile input: runtime set_parameters and non-finite values on topics."""

from __future__ import annotations

import json
import math
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest
from fso_testutil import PAPER, REPO

rclpy = pytest.importorskip("rclpy")
from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue  # noqa: E402
from rcl_interfaces.srv import DescribeParameters, GetParameters, SetParameters  # noqa: E402
from std_msgs.msg import Float64  # noqa: E402

from fso_ros.ros.domain import choose_free_domain_id, ros_environment  # noqa: E402
from fso_ros.ros.qos import fso_qos  # noqa: E402


# The graphs launched here need the controller's certified gain, not a test of its design: the session's
# design cache (conftest.py).
pytestmark = pytest.mark.usefixtures("shared_design_cache")

class Harness:
    """One node in a subprocess on a leased domain, and a client node in this process."""

    def __init__(self, node: str, tmp_path: Path, *params: str) -> None:
        self.lease = choose_free_domain_id()
        self.stats = tmp_path / f"{node}.json"
        cmd = [sys.executable, "-m", f"fso_ros.nodes.{node}", "--ros-args", "--params-file", str(PAPER),
               "-p", f"stats_file:={self.stats}", *params]
        self.log = open(tmp_path / f"{node}.log", "wb")
        self.proc = subprocess.Popen(cmd, cwd=REPO, env=ros_environment(self.lease.domain_id), stdout=self.log,
                                     stderr=subprocess.STDOUT)
        self.context = rclpy.Context()
        rclpy.init(context=self.context, domain_id=self.lease.domain_id)
        self.node = rclpy.create_node("test_client", context=self.context)
        self.executor = rclpy.executors.SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)

    def spin_until(self, condition: Any, timeout: float = 30.0) -> None:
        deadline = time.monotonic() + timeout
        while not condition():
            assert self.proc.poll() is None, f"node died: {self.proc.returncode}"
            assert time.monotonic() < deadline, "timed out"
            self.executor.spin_once(timeout_sec=0.02)

    def call(self, client: Any, request: Any, timeout: float = 30.0) -> Any:
        self.spin_until(lambda: client.service_is_ready(), timeout)
        future = client.call_async(request)
        self.spin_until(future.done, timeout)
        return future.result()

    def close(self) -> dict[str, Any]:
        try:
            if self.proc.poll() is None:
                self.proc.send_signal(signal.SIGINT)
                self.proc.wait(timeout=15)
        finally:
            if self.proc.poll() is None:
                self.proc.kill()
                self.proc.wait()
            self.executor.shutdown()
            self.node.destroy_node()
            rclpy.try_shutdown(context=self.context)
            self.lease.release()
            self.log.close()
        return json.loads(self.stats.read_text())


def _double(name: str, value: float) -> Parameter:
    return Parameter(name=name, value=ParameterValue(type=ParameterType.PARAMETER_DOUBLE, double_value=value))


def test_every_parameter_is_read_only_at_run_time_and_the_node_keeps_running(tmp_path: Path) -> None:
    # channel.sigma2 used to be accepted by the channel alone: the controller's K (designed for the old
    # value) and the photodetector never saw the change. Every parameter is now fixed for the run.
    h = Harness("transmitter_channel", tmp_path)
    try:
        client = h.node.create_client(SetParameters, "/transmitter_channel/set_parameters")
        for param in (_double("channel.sigma2", 0.05), _double("channel.sigma2", -0.5),
                      Parameter(name="run.mode", value=ParameterValue(type=ParameterType.PARAMETER_STRING,
                                                                      string_value="realtime")),
                      Parameter(name="sync.epoch_source", value=ParameterValue(
                          type=ParameterType.PARAMETER_STRING, string_value="hinf_controller"))):
            result = h.call(client, SetParameters.Request(parameters=[param])).results[0]
            assert not result.successful, param.name
            assert "read-only" in result.reason and param.name in result.reason, result.reason
        get = h.node.create_client(GetParameters, "/transmitter_channel/get_parameters")
        values = h.call(get, GetParameters.Request(names=["channel.sigma2", "run.mode"])).values
        assert values[0].double_value == 0.038 and values[1].string_value == "lockstep"
        # the descriptor says why, and still carries the range and the source
        describe = h.node.create_client(DescribeParameters, "/transmitter_channel/describe_parameters")
        desc = h.call(describe, DescribeParameters.Request(names=["aperture.a_l"])).descriptors[0]
        assert desc.read_only and "restart the graph" in desc.additional_constraints
        assert desc.floating_point_range[0].from_value == -1.0 and desc.floating_point_range[0].to_value == 1.0
        assert "source:" in desc.description
        # rclpy's own parameters stay writable
        sim = Parameter(name="use_sim_time", value=ParameterValue(type=ParameterType.PARAMETER_BOOL, bool_value=False))
        assert h.call(client, SetParameters.Request(parameters=[sim])).results[0].successful
        assert h.proc.poll() is None
    finally:
        report = h.close()
    assert report["published"]["beam_position"] >= 1


def test_controller_exposes_its_gain_as_read_only_output_parameters(tmp_path: Path) -> None:
    from fso_ros.config import load_scenario
    from fso_ros.design import resolve_law

    h = Harness("hinf_controller", tmp_path)
    try:
        get = h.node.create_client(GetParameters, "/hinf_controller/get_parameters")
        names = ["control.gain", "control.epsilon", "control.verified_hinf_norm",
                 "control.closed_loop_spectral_radius"]
        values = h.call(get, GetParameters.Request(names=names), timeout=90.0).values
        assert values[0].type == ParameterType.PARAMETER_DOUBLE_ARRAY
        scenario = load_scenario(PAPER)
        law = resolve_law(scenario)  # the default law (control.gain_source: delay_aware), designed here again
        assert scenario.gain_source == "delay_aware"
        assert list(values[0].double_array_value) == pytest.approx(list(law.spec.K), rel=1e-6)
        assert values[1].double_value == pytest.approx(law.epsilon, rel=1e-6)
        assert 0.0 < values[2].double_value <= 1.0 + 1e-9
        assert 0.0 <= values[3].double_value < 1.0
        client = h.node.create_client(SetParameters, "/hinf_controller/set_parameters")
        result = h.call(client, SetParameters.Request(parameters=[Parameter(
            name="control.gain", value=ParameterValue(type=ParameterType.PARAMETER_DOUBLE_ARRAY,
                                                      double_array_value=[0.0, 0.0]))])).results[0]
        assert not result.successful and "read-only" in result.reason
    finally:
        h.close()


def test_an_output_parameter_cannot_be_overridden(tmp_path: Path) -> None:
    with choose_free_domain_id() as lease:
        proc = subprocess.run([sys.executable, "-m", "fso_ros.nodes.hinf_controller", "--ros-args", "--params-file",
                               str(PAPER), "-p", "control.gain:=[0.0,0.0]"], cwd=REPO, env=lease.environment(),
                              capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2, proc.stderr
    assert "control.gain" in proc.stderr and "read-only output" in proc.stderr


def test_non_finite_inputs_are_rejected_counted_and_never_propagated(tmp_path: Path) -> None:
    h = Harness("photodetector_feedback", tmp_path, "-p", "run.steps:=6")
    try:
        qos = fso_qos()
        theta_pub = h.node.create_publisher(Float64, "/fso/beam_position", qos)
        alpha_pub = h.node.create_publisher(Float64, "/fso/aperture_position", qos)
        errors: list[float] = []
        feedback: list[float] = []
        h.node.create_subscription(Float64, "/fso/pointing_error", lambda m: errors.append(m.data), qos)
        h.node.create_subscription(Float64, "/fso/feedback/beam_position", lambda m: feedback.append(m.data), qos)
        h.spin_until(lambda: theta_pub.get_subscription_count() >= 1 and alpha_pub.get_subscription_count() >= 1)
        thetas = [4.1, math.nan, math.inf, 4.2, -math.inf, 4.3]
        for value in thetas:
            theta_pub.publish(Float64(data=value))
            alpha_pub.publish(Float64(data=0.01))
        h.spin_until(lambda: len(errors) == 6 and len(feedback) == 6)
    finally:
        report = h.close()
    assert all(math.isfinite(v) for v in errors + feedback)
    # the last valid beam position is held through a burst: 4.1, 4.1, 4.1, 4.2, 4.2, 4.3
    held = [4.1, 4.1, 4.1, 4.2, 4.2, 4.3]
    assert feedback == pytest.approx(held, abs=0, rel=0)
    assert errors == pytest.approx([t - 0.01 - 4.0 for t in held], abs=1e-15)
    assert report["rejected_nonfinite"]["beam_position"] == 3
    assert report["rejected_nonfinite"]["aperture_position"] == 0
    log = (tmp_path / "photodetector_feedback.log").read_text()
    # logged once per burst (two bursts), not once per value
    assert log.count("rejected non-finite value") == 2


def test_bad_parameter_file_stops_a_node_with_a_clear_error(tmp_path: Path) -> None:
    bad = tmp_path / "bad.yaml"
    bad.write_text(PAPER.read_text().replace("sigma2: 0.0380", "sigma2: -0.2"))
    proc = subprocess.run([sys.executable, "-m", "fso_ros.nodes.hinf_controller", "--ros-args", "--params-file",
                           str(bad)], cwd=REPO, env=ros_environment(99), capture_output=True, text=True,
                          timeout=60)
    assert proc.returncode == 2
    assert "channel.sigma2" in proc.stderr and "Traceback" not in proc.stderr


def test_out_of_range_inputs_are_rejected_like_nan(tmp_path: Path) -> None:
    """Issue 12: +-1e308 and a beam 'position' beyond its physical range are held over, not computed with.

    Ranges (fso_ros.models.bounds, paper scenario): beam in [I0 e^{s2 - 10 s}, I0 e^{s2 + 10 s}], aperture
    within 10 stationary std (0.1 mm each); the controller's inputs are the relayed positions.
    """
    from fso_ros.config import load_scenario
    from fso_ros.models.bounds import signal_ranges

    ranges = signal_ranges(load_scenario(None))
    h = Harness("photodetector_feedback", tmp_path, "-p", "run.steps:=5")
    try:
        qos = fso_qos()
        theta_pub = h.node.create_publisher(Float64, "/fso/beam_position", qos)
        alpha_pub = h.node.create_publisher(Float64, "/fso/aperture_position", qos)
        feedback: list[float] = []
        h.node.create_subscription(Float64, "/fso/feedback/aperture_position", lambda m: feedback.append(m.data), qos)
        h.spin_until(lambda: theta_pub.get_subscription_count() >= 1 and alpha_pub.get_subscription_count() >= 1)
        alphas = [0.02, 1e308, -1e308, ranges.aperture_position[1] * 1.01, 0.03]
        for value in alphas:
            theta_pub.publish(Float64(data=4.0))
            alpha_pub.publish(Float64(data=value))
        h.spin_until(lambda: len(feedback) == 5)
    finally:
        report = h.close()
    assert feedback == [0.02, 0.02, 0.02, 0.02, 0.03]
    assert report["rejected_nonfinite"]["aperture_position"] == 3
    log = (tmp_path / "photodetector_feedback.log").read_text()
    assert log.count("outside the physical range") == 1  # one burst
