"""The ament side: ``colcon build`` produces what ``ros2 run fso_ros <node>`` uses, and it runs."""

from __future__ import annotations

import math
import os
import random
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from fso_testutil import REPO

from fso_ros.ros.domain import choose_free_domain_id

# The graphs launched here need the controller's certified gain, not a test of its design: the session's
# design cache (conftest.py).
pytestmark = pytest.mark.usefixtures("shared_design_cache")

NODES = ("transmitter_channel", "receiving_aperture", "photodetector_feedback", "hinf_controller",
         "mcap_recorder", "bag_replay")


@pytest.fixture(scope="module")
def colcon_install(tmp_path_factory: pytest.TempPathFactory) -> Path:
    colcon = Path(sys.executable).with_name("colcon")
    if not colcon.exists():
        pytest.skip("colcon is not installed in this environment")
    ws = tmp_path_factory.mktemp("ws")
    src = ws / "src" / "fso_ros"
    files = subprocess.run(["git", "ls-files", "--cached", "--others", "--exclude-standard"], cwd=REPO,
                           capture_output=True, text=True, check=True).stdout.split()
    for name in files:
        if not (REPO / name).is_file():
            continue
        target = src / name
        target.parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(REPO / name, target)
    proc = subprocess.run([str(colcon), "build"], cwd=ws, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    return ws / "install"


def _env(install: Path) -> dict[str, str]:
    env = dict(os.environ)
    site = next((install / "fso_ros" / "lib").glob("python3*/site-packages"))
    env["PYTHONPATH"] = str(site)
    env["AMENT_PREFIX_PATH"] = str(install / "fso_ros")
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env["ROS_DOMAIN_ID"] = "97"
    return env


def test_colcon_installs_every_node_and_the_ament_marker(colcon_install: Path) -> None:
    lib = colcon_install / "fso_ros" / "lib" / "fso_ros"
    for node in NODES:
        assert (lib / node).is_file() and os.access(lib / node, os.X_OK), node
    assert (colcon_install / "fso_ros" / "share" / "ament_index" / "resource_index" / "packages" / "fso_ros").is_file()
    assert (colcon_install / "fso_ros" / "share" / "fso_ros" / "config" / "paper.yaml").is_file()
    assert (colcon_install / "fso_ros" / "share" / "fso_ros" / "package.xml").is_file()


def test_built_executables_run(colcon_install: Path, tmp_path: Path) -> None:
    env = _env(colcon_install)
    lib = colcon_install / "fso_ros" / "lib" / "fso_ros"
    # The installed package is the one imported (not the checkout).
    where = subprocess.run([sys.executable, "-c", "import fso_ros; print(fso_ros.__file__)"], env=env,
                           cwd=tmp_path, capture_output=True, text=True, check=True).stdout
    assert str(colcon_install) in where
    # A node started as `ros2 run fso_ros transmitter_channel --ros-args ...` would be: it validates its
    # parameters (from the installed share/fso_ros/config/paper.yaml) and refuses a bad one with exit 2.
    params = colcon_install / "fso_ros" / "share" / "fso_ros" / "config" / "paper.yaml"
    proc = subprocess.run([str(lib / "transmitter_channel"), "--ros-args", "--params-file", str(params),
                           "-p", "channel.tau_c:=-1.0"], env=env, cwd=tmp_path, capture_output=True, text=True,
                          timeout=60)
    assert proc.returncode == 2, proc.stderr
    assert "channel.tau_c" in proc.stderr
    # The installed `fso` finds the installed config through the ament index and designs the controller.
    proc = subprocess.run([str(lib / "fso"), "design", "--json"], env=env, cwd=tmp_path, capture_output=True,
                          text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert '"epsilon"' in proc.stdout


# ---- the graph as a ROS 2 user starts it: the installed executables, one by one (`ros2 run` runs exactly
# install/fso_ros/lib/fso_ros/<node>), no launcher ------------------------------------------------------

def _installed(colcon_install: Path) -> tuple[Path, Path, dict[str, str]]:
    lib = colcon_install / "fso_ros" / "lib" / "fso_ros"
    params = colcon_install / "fso_ros" / "share" / "fso_ros" / "config" / "paper.yaml"
    return lib, params, _env(colcon_install)


@pytest.mark.exclusive  # timing assertions: nothing else of the session runs beside it
def test_nodes_started_one_by_one_in_real_time_share_one_sample_clock(colcon_install: Path, tmp_path: Path) -> None:
    from node_by_node import LOOP_NODES, Listener, NodeByNodeGraph

    lib, params, env = _installed(colcon_install)
    rng = random.Random(11)
    order = list(LOOP_NODES)
    rng.shuffle(order)
    graph = NodeByNodeGraph(tmp_path, params, lib_dir=lib, env=env)
    listener = None
    try:
        listener = Listener(graph.domain_id)
        for node in order:
            graph.start(node, "run.mode:=realtime")
            listener.spin_for(rng.uniform(0.1, 0.8), graph)
        graph.wait_started(LOOP_NODES, timeout_s=90)
        measured = listener.measure(3.0, graph)
        offered = listener.offered_qos()
    finally:
        if listener is not None:
            listener.close()
        codes = graph.close()
    # Ctrl-C is a clean stop for every node
    assert codes == {n: 0 for n in LOOP_NODES}, codes
    final = {n: graph.report(n) for n in LOOP_NODES}
    channel = final["transmitter_channel"]
    assert channel is not None
    for node, report in final.items():
        assert report is not None
        # one schedule: the epoch the channel announced; a node that joined later started at the slot that
        # came next after it joined, not at slot 0 of its own clock
        assert report["epoch"] == channel["epoch"] and report["epoch_source"] == "transmitter_channel", node
        assert report["started"] and not report["done"] and not report["steps_bounded"], node
        # first slot = the next slot of the shared schedule when the node got the epoch (dt = 1 ms):
        # start_margin_ms = (start of the node's slot 0) - (the time it began), < 0 for a late joiner
        late_by_ms = -report["start_margin_ms"]
        if report["first_slot"] == 0:
            assert late_by_ms <= 1e-6, report
        else:
            assert report["first_slot"] - 1 <= late_by_ms <= report["first_slot"] + 1e-6, report
        # running until stopped in real time: nothing bounded the run at paper.yaml's 10,000 steps
        assert report["periods_served"] > 0
    # the channel (the epoch source, the default) started the schedule: its slot 0 was ahead of it
    assert channel["first_slot"] == 0 and channel["start_margin_ms"] > 0
    # A best-effort subscriber gets the loop's pointing error. How close to 1 kHz depends on the host's load
    # (a 2-core machine shared with other work: 34-83 % measured), so that is the benchmark's business
    # (bench/bench_node_by_node.py, the 10 s goal); here: the stream is live and finite.
    assert measured["samples"] >= 0.1 * 1000 * measured["seconds"], measured
    assert math.isfinite(measured["std"]), measured
    # what the photodetector offers, seen by any ROS tool: a conventional sensor stream, no backlog
    from rclpy.qos import DurabilityPolicy, ReliabilityPolicy

    assert [(q.reliability, q.durability) for q in offered] == [(ReliabilityPolicy.BEST_EFFORT,
                                                                 DurabilityPolicy.VOLATILE)]


def test_a_misspelled_override_stops_an_installed_node_naming_the_nearest_parameter(
        colcon_install: Path, tmp_path: Path) -> None:
    lib, params, env = _installed(colcon_install)
    with choose_free_domain_id() as lease:
        env["ROS_DOMAIN_ID"] = str(lease.domain_id)
        proc = subprocess.run([str(lib / "hinf_controller"), "--ros-args", "--params-file", str(params),
                               "-p", "mode:=realtime"], env=env, cwd=tmp_path, capture_output=True, text=True,
                              timeout=60)
    assert proc.returncode == 2, proc.stderr
    assert "'mode'" in proc.stderr and "'run.mode'" in proc.stderr and "Traceback" not in proc.stderr


def test_a_shared_section_is_checked_against_every_nodes_parameters(colcon_install: Path, tmp_path: Path) -> None:
    lib, params, env = _installed(colcon_install)
    shared = tmp_path / "shared.yaml"
    # the recorder's bag_dir in '/**' is fine for every node (it is some node's parameter); a typo is not
    shared.write_text("/**:\n  ros__parameters:\n    bag_dir: /tmp/unused\n    chanel:\n      sigma2: 0.03\n")
    with choose_free_domain_id() as lease:
        env["ROS_DOMAIN_ID"] = str(lease.domain_id)
        proc = subprocess.run([str(lib / "receiving_aperture"), "--ros-args", "--params-file", str(params),
                               "--params-file", str(shared)], env=env, cwd=tmp_path, capture_output=True, text=True,
                              timeout=60)
        assert proc.returncode == 2, proc.stderr
        assert "'chanel.sigma2'" in proc.stderr and "'channel.sigma2'" in proc.stderr
        assert "bag_dir" not in proc.stderr
        # in the node's own section, another node's parameter is an error
        own = tmp_path / "own.yaml"
        own.write_text("receiving_aperture:\n  ros__parameters:\n    bag_dir: /tmp/unused\n")
        proc = subprocess.run([str(lib / "receiving_aperture"), "--ros-args", "--params-file", str(params),
                               "--params-file", str(own)], env=env, cwd=tmp_path, capture_output=True, text=True,
                              timeout=60)
    assert proc.returncode == 2, proc.stderr
    assert "'bag_dir'" in proc.stderr


def test_help_prints_parameters_and_topics_without_starting_ros(colcon_install: Path, tmp_path: Path) -> None:
    lib, _, env = _installed(colcon_install)
    # An invalid domain id makes any rcl initialisation fail: exit 0 shows that --help never starts ROS.
    env["ROS_DOMAIN_ID"] = "not-a-domain"
    for node in NODES:
        proc = subprocess.run([str(lib / node), "--help"], env=env, cwd=tmp_path, capture_output=True, text=True,
                              timeout=60)
        assert proc.returncode == 0, (node, proc.stderr)
        out = proc.stdout
        assert out.startswith(f"usage: {node}"), out[:200]
        assert "run.mode" in out and "sync.epoch_source" in out and "fso/sync" in out, node
        assert "best-effort, volatile, keep-last 5" in out and "reliable, transient-local, keep-last 1000" in out
    controller = subprocess.run([str(lib / "hinf_controller"), "--help"], env=env, cwd=tmp_path,
                                capture_output=True, text=True, timeout=60).stdout
    assert "fso/control" in controller and "control.gain" in controller
    recorder = subprocess.run([str(lib / "mcap_recorder"), "--help"], env=env, cwd=tmp_path,
                              capture_output=True, text=True, timeout=60).stdout
    assert "bag_dir" in recorder and "fso/pointing_error" in recorder


def test_nodes_started_in_different_modes_stop_naming_each_other(colcon_install: Path, tmp_path: Path) -> None:
    from node_by_node import NodeByNodeGraph

    lib, params, env = _installed(colcon_install)
    graph = NodeByNodeGraph(tmp_path, params, lib_dir=lib, env=env)
    try:
        channel = graph.start("transmitter_channel", "run.mode:=realtime")
        aperture = graph.start("receiving_aperture")  # lockstep, the file's mode
        codes = (channel.wait(timeout=60), aperture.wait(timeout=60))
    finally:
        graph.close()
    assert codes == (2, 2), (graph.log("transmitter_channel")[-1000:], graph.log("receiving_aperture")[-1000:])
    assert "node 'receiving_aperture' runs in run.mode 'lockstep'" in graph.log("transmitter_channel")
    assert "node 'transmitter_channel' runs in run.mode 'realtime'" in graph.log("receiving_aperture")


def test_launch_file_is_installed_and_declares_the_graph(colcon_install: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    # launch/launch_ros are not on PyPI: minimal stand-ins record what the file asks for.
    import types

    path = colcon_install / "fso_ros" / "share" / "fso_ros" / "launch" / "fso_graph.launch.py"
    assert path.is_file()

    class Recorder:
        def __init__(self, *args: object, **kwargs: object) -> None:
            self.args, self.kwargs = args, kwargs

    class Configuration:
        values = {"params": "/p.yaml", "mode": "realtime", "steps": "", "bag": "/tmp/b"}

        def __init__(self, name: str) -> None:
            self.name = name

        def perform(self, context: object) -> str:
            return self.values[self.name]

    launch = types.ModuleType("launch")
    launch.LaunchDescription = lambda actions: actions  # type: ignore[attr-defined]
    actions = types.ModuleType("launch.actions")
    actions.DeclareLaunchArgument = Recorder  # type: ignore[attr-defined]
    actions.OpaqueFunction = Recorder  # type: ignore[attr-defined]
    substitutions = types.ModuleType("launch.substitutions")
    substitutions.LaunchConfiguration = Configuration  # type: ignore[attr-defined]
    launch_ros = types.ModuleType("launch_ros")
    ros_actions = types.ModuleType("launch_ros.actions")
    ros_actions.Node = Recorder  # type: ignore[attr-defined]
    index = types.ModuleType("ament_index_python.packages")
    share = lambda pkg: str(colcon_install / pkg / "share" / pkg)  # noqa: E731
    index.get_package_share_directory = share  # type: ignore[attr-defined]
    for name, module in (("launch", launch), ("launch.actions", actions), ("launch.substitutions", substitutions),
                         ("launch_ros", launch_ros), ("launch_ros.actions", ros_actions),
                         ("ament_index_python.packages", index)):
        monkeypatch.setitem(sys.modules, name, module)
    namespace: dict[str, object] = {"__name__": "fso_graph_launch"}
    exec(compile(path.read_text(), str(path), "exec"), namespace)
    description = namespace["generate_launch_description"]()  # type: ignore[operator]
    declared = {a.args[0]: a.kwargs["default_value"] for a in description if a.args}
    assert declared["mode"] == "realtime"
    assert str(declared["params"]).endswith("share/fso_ros/config/paper.yaml")
    opaque = next(a for a in description if "function" in a.kwargs)
    nodes = opaque.kwargs["function"](None)
    executables = [n.kwargs["executable"] for n in nodes]
    setup_text = (REPO / "setup.py").read_text()
    assert executables == ["transmitter_channel", "receiving_aperture", "photodetector_feedback", "hinf_controller",
                           "mcap_recorder"]
    for exe in executables:
        assert f'"{exe}"' in setup_text
    for node in nodes:
        params, overrides = node.kwargs["parameters"]
        assert params == "/p.yaml" and overrides["run.mode"] == "realtime" and "run.steps" not in overrides
    assert nodes[-1].kwargs["parameters"][1]["bag_dir"] == "/tmp/b"


def test_a_restarted_epoch_source_is_followed_by_the_running_nodes(colcon_install: Path, tmp_path: Path) -> None:
    from node_by_node import NodeByNodeGraph

    lib, params, env = _installed(colcon_install)
    graph = NodeByNodeGraph(tmp_path, params, lib_dir=lib, env=env)
    try:
        graph.start("transmitter_channel", "run.mode:=realtime")
        graph.start("receiving_aperture", "run.mode:=realtime")
        first = graph.wait_started(("transmitter_channel", "receiving_aperture"), timeout_s=60)
        old_epoch = first["transmitter_channel"]["epoch"]
        channel = graph.processes["transmitter_channel"]
        channel.send_signal(signal.SIGINT)
        assert channel.wait(timeout=30) == 0
        graph.report_path("transmitter_channel").unlink()
        graph.start("transmitter_channel", "run.mode:=realtime")
        new = graph.wait_started(("transmitter_channel",), timeout_s=60)["transmitter_channel"]
        assert new["epoch"] > old_epoch
        deadline = time.monotonic() + 30
        while True:
            graph.check_alive()
            aperture = graph.report("receiving_aperture") or {}
            if aperture.get("epoch") == new["epoch"]:
                break
            assert time.monotonic() < deadline, aperture
            time.sleep(0.1)
    finally:
        codes = graph.close()
    assert codes == {"transmitter_channel": 0, "receiving_aperture": 0}
    final = graph.report("receiving_aperture")
    assert final is not None and final["epochs_followed"] == 1 and final["epoch"] == new["epoch"]


def test_nodes_started_one_by_one_in_lockstep_equal_the_reference(colcon_install: Path, tmp_path: Path) -> None:
    # Lockstep needs no epoch: each sample waits for its inputs, whatever the start order (the transient-local
    # history hands a late node what was published before it matched).
    import numpy as np

    from node_by_node import LOOP_NODES, NodeByNodeGraph

    from fso_ros.config import load_scenario
    from fso_ros.simulation import simulate

    lib, params, env = _installed(colcon_install)
    steps = 600
    graph = NodeByNodeGraph(tmp_path, params, lib_dir=lib, env=env)
    try:
        for node in ("photodetector_feedback", "transmitter_channel", "hinf_controller", "receiving_aperture"):
            graph.start(node, f"run.steps:={steps}")
            time.sleep(0.3)
        deadline = time.monotonic() + 120
        while not all((graph.report(n) or {}).get("done") for n in LOOP_NODES):
            graph.check_alive()
            assert time.monotonic() < deadline, {n: graph.report(n) for n in LOOP_NODES}
            time.sleep(0.2)
    finally:
        graph.close()
    detector = graph.report("photodetector_feedback")
    assert detector is not None and detector["published"]["pointing_error"] == steps
    reference = simulate(load_scenario(params), steps=steps, seed=1, record=True).traces["pointing_error"][:, 0]
    assert detector["pointing_error"]["std"] == pytest.approx(float(np.std(reference)), rel=1e-9)


def test_a_real_time_node_started_by_hand_with_explicit_steps_ends_by_itself(colcon_install: Path,
                                                                             tmp_path: Path) -> None:
    from node_by_node import NodeByNodeGraph

    lib, params, env = _installed(colcon_install)
    graph = NodeByNodeGraph(tmp_path, params, lib_dir=lib, env=env)
    try:
        channel = graph.start("transmitter_channel", "run.mode:=realtime", "run.steps:=300")
        code = channel.wait(timeout=60)
    finally:
        graph.close()
    report = graph.report("transmitter_channel")
    assert code == 0 and report is not None, graph.log("transmitter_channel")
    assert report["done"] and report["steps_bounded"] and report["periods_served"] == 300
