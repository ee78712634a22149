"""Graph integrity (issue 12, item 2): foreign writers, received <= published, explicit domain ids.

The unit tests feed :mod:`fso_ros.integrity` endpoint lists, sequence numbers and reports; the
process tests run the real launcher and a real hostile rclpy process in the run's domain.
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any, Callable

import pytest
from fso_testutil import NORMAL_RUN, PAPER, REPO, SharedRun, launcher_child, read_report, run_launch, \
    start_endless_launch, wait_for_report

from fso_ros.integrity import Endpoint, PublisherCheck, SequenceWatch, expected_publishers, gid_text, \
    received_exceeding_published, sequence_problems

# The graphs launched here need the controller's certified gain, not a test of its design: the session's
# design cache (conftest.py).
pytestmark = pytest.mark.usefixtures("shared_design_cache")

NODE_TOPICS = {
    "talker": (("a",), (), ()),
    "relay": (("b",), ("a",), ("a",)),
    "sink": ((), ("b",), ("b",)),
}
TOPICS = {"a": "x/a", "b": "x/b"}


def _ep(topic: str, name: str, gid: str, ns: str = "/") -> Endpoint:
    return Endpoint(topic, name, ns, gid)


# ----- pure parts ------------------------------------------------------------------------------

def test_expected_publishers_follow_the_topology() -> None:
    expected = expected_publishers(NODE_TOPICS, TOPICS, ["talker", "relay"], "x/sync", ["talker", "relay", "mon"])
    assert expected == {"/x/a": {"talker"}, "/x/b": {"relay"}, "/x/sync": {"talker", "relay", "mon"}}
    # a topic whose publisher is not part of this graph may have no publisher at all
    assert expected_publishers(NODE_TOPICS, TOPICS, ["sink"])["/x/a"] == frozenset()


def test_publisher_check_names_foreign_endpoints() -> None:
    check = PublisherCheck(expected_publishers(NODE_TOPICS, TOPICS, ["talker", "relay"]), unknown_grace_s=3.0)
    ours = {"/x/a": [_ep("/x/a", "talker", "01.01")], "/x/b": [_ep("/x/b", "relay", "01.02")]}
    assert check.foreign(ours, now=0.0) == []
    # another node name, another namespace, a same-named second publisher
    hostile = {"/x/a": ours["/x/a"] + [_ep("/x/a", "intruder", "02.01")],
               "/x/b": ours["/x/b"] + [_ep("/x/b", "relay", "03.01", ns="/rig2"), _ep("/x/b", "relay", "04.01")]}
    found = check.foreign(hostile, now=0.0)
    gids = sorted(e.gid for e, _ in found)
    # before freeze, two publishers named 'relay' in '/' cannot be told apart: both are named
    assert gids == ["01.02", "02.01", "03.01", "04.01"], found
    check.freeze(ours)
    found = check.foreign(hostile, now=1.0)
    assert sorted(e.gid for e, _ in found) == ["02.01", "03.01", "04.01"]
    assert "'/intruder'" in next(e.describe() for e, _ in found if e.gid == "02.01")


def test_an_unnamed_endpoint_is_pending_then_foreign() -> None:
    check = PublisherCheck(expected_publishers(NODE_TOPICS, TOPICS, ["talker"]), unknown_grace_s=3.0)
    unnamed = {"/x/a": [_ep("/x/a", "talker", "01.01"), _ep("/x/a", "_NODE_NAME_UNKNOWN_", "09.09")]}
    assert check.foreign(unnamed, now=10.0) == [] and [e.gid for e in check.pending] == ["09.09"]
    assert check.foreign(unnamed, now=12.9) == []
    found = check.foreign(unnamed, now=13.0)
    assert [e.gid for e, _ in found] == ["09.09"] and "3.0 s" in found[0][1]
    # named meanwhile (the usual case): its name decides, and the clock starts over if it is unnamed again
    named = {"/x/a": [_ep("/x/a", "talker", "01.01")]}
    assert check.foreign(named, now=14.0) == []
    assert check.foreign(unnamed, now=15.0) == []


def test_sequence_watch_counts_numbers_that_go_back() -> None:
    watch = SequenceWatch()
    for n in (1, 2, 3, 7, 8):  # gaps (lost samples) are no regression
        watch.observe("a", n)
    watch.observe("a", None)
    watch.observe("a", 0)  # the middleware gave no number
    assert watch.regressions == {}
    # a second writer: its numbers interleave with the first's
    for n in (1, 9, 2, 10, 3):
        watch.observe("a", n)
    assert watch.regressions == {"a": 3} and watch.first == {"a": (1, 8)}
    problems = sequence_problems({"sink": {**watch.report()}}, TOPICS)
    assert len(problems) == 1 and "/x/a" in problems[0] and "3 time(s)" in problems[0] and "1 after 8" in problems[0]


def test_received_more_than_published_is_named() -> None:
    reports: dict[str, Any] = {
        "talker": {"final": True, "published": {"a": 5000}},
        "relay": {"final": True, "published": {"b": 5000}, "received": {"a": 6023}},
        "sink": {"final": True, "received": {"b": 5000}},
    }
    problems = received_exceeding_published(reports, NODE_TOPICS, TOPICS)
    assert problems == ["node 'relay' received 6,023 messages on /x/a but its publisher 'talker' published 5,000: "
                        "another writer publishes on the topic"]
    reports["relay"]["received"]["a"] = 5000
    assert received_exceeding_published(reports, NODE_TOPICS, TOPICS) == []
    # a progress report (not final) is no evidence: the publisher's count may be older than the subscriber's
    reports["relay"]["received"]["a"] = 5001
    reports["talker"]["final"] = False
    assert received_exceeding_published(reports, NODE_TOPICS, TOPICS) == []


def test_gid_text_is_rclpys_format() -> None:
    assert gid_text([1, 15, 0xAB, 0, 3, 0, 0]) == "01.0f.ab.00.03"


# ----- real processes ----------------------------------------------------------------------------

HOSTILE = r"""
import sys, time, rclpy
from std_msgs.msg import Float64
from fso_ros.ros.qos import fso_data_qos
topic, mode = sys.argv[1], sys.argv[2]
rclpy.init()
node = rclpy.create_node("intruder")
pub = node.create_publisher(Float64, topic, fso_data_qos(mode))
print("publishing", flush=True)
while True:
    pub.publish(Float64(data=51.0))
    time.sleep(0.002)
"""


def _domain_of(launcher: subprocess.Popen[str], marker: str) -> int:
    child = launcher_child(launcher, marker)
    assert child is not None, f"no child {marker}"
    return int(child.environ()["ROS_DOMAIN_ID"])


def _start_hostile(domain_id: int, topic: str, mode: str, tmp: Path) -> subprocess.Popen[str]:
    from fso_ros.ros.domain import ros_environment

    env = ros_environment(domain_id)
    env["ROS_LOG_DIR"] = str(tmp / "hostile_logs")
    return subprocess.Popen([sys.executable, "-c", HOSTILE, topic, mode], env=env, cwd=REPO, text=True,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT)


def _stop(proc: subprocess.Popen[str]) -> None:
    if proc.poll() is None:
        proc.kill()
    proc.wait(timeout=30)


@pytest.mark.exclusive  # timing assertions: nothing else of the session runs beside it
@pytest.mark.parametrize("mode,topic", [("lockstep", "/fso/control"), ("realtime", "/fso/pointing_error")])
def test_a_hostile_publisher_ends_the_run_with_exit_6_naming_it(no_leftovers: Path, mode: str, topic: str) -> None:
    run_dir = no_leftovers / "run"
    launcher = start_endless_launch(run_dir, no_leftovers / "bag", mode=mode)
    hostile = None
    try:
        report = wait_for_report(launcher, run_dir / "photodetector_feedback.json",
                                 lambda r: r["published"].get("pointing_error", 0) > 200, timeout_s=90)
        assert report is not None, "the run never got going"
        hostile = _start_hostile(_domain_of(launcher, "fso_ros.nodes.hinf_controller"), topic, mode, no_leftovers)
        started = time.monotonic()
        out, err = launcher.communicate(timeout=60)
        elapsed = time.monotonic() - started
    finally:
        if launcher.poll() is None:
            launcher.kill()
            launcher.wait()
        if hostile is not None:
            _stop(hostile)
    assert launcher.returncode == 6, err
    assert "Traceback" not in err
    line = err.strip().splitlines()[-1]
    # the foreign endpoint is named: topic, node, GID
    assert topic in line and "intruder" in line and "GID 01.0f." in line, line
    # discovery (up to ~3 s on this machine) plus a 0.5 s check period
    assert elapsed < 15.0, elapsed


@pytest.mark.parametrize("mode", ["lockstep", "realtime"])
def test_a_normal_run_raises_no_false_alarm(shared_launch: Callable[..., SharedRun], mode: str) -> None:
    # 3,000 lockstep steps / 3 s of real time, recorded (shared with test_qos_modes' QoS test)
    run = shared_launch(*NORMAL_RUN[mode])
    code, summary, stderr = run.code, run.summary, run.stderr
    assert code == 0, stderr
    assert summary["integrity_problems"] == []
    for name, report in summary["nodes"].items():
        assert report["sequence_regressions"] == {}, name
    # the recorder saw every topic's numbers from one writer, and the nodes' counts add up
    assert summary["recorded"]["pointing_error"] <= summary["published"]["pointing_error"]
    if mode == "lockstep":
        assert {k: summary["recorded"][k] for k in summary["published"]} == summary["published"]


def test_an_explicit_domain_id_leased_by_another_graph_is_refused(no_leftovers: Path) -> None:
    import os

    from fso_ros.ros.domain import choose_free_domain_id

    with choose_free_domain_id() as lease:  # this process plays the other fso graph holding the domain
        domain = str(lease.domain_id)
        code, _, stderr = run_launch(no_leftovers, "--steps", "300", "--domain-id", domain, name="refused")
        assert code == 6, stderr
        line = stderr.strip().splitlines()[-1]
        assert f"--domain-id {domain} is already used by another fso graph (pid {os.getpid()}" in line, line
        assert "--force-domain" in line and len(stderr.strip().splitlines()) == 1
        assert not (no_leftovers / "refused" / "transmitter_channel.log").exists()  # nothing was started
        # --force-domain: the run proceeds on that domain (nobody publishes there) and is correct
        code, summary, stderr = run_launch(no_leftovers, "--steps", "300", "--seed", "3", "--domain-id", domain,
                                           "--force-domain", name="forced")
        assert code == 0, stderr
        assert "warning: --force-domain" in stderr
        assert summary["domain_id"] == lease.domain_id and summary["steps"] == 300
        assert summary["integrity_problems"] == []
    code, _, stderr = run_launch(no_leftovers, "--steps", "10", "--force-domain", name="noid")
    assert code == 2 and "--force-domain needs --domain-id" in stderr


def _exit_6_or_the_reference(code: int, summary: Any, stderr: str, bag: Path, steps: int, seed: int) -> None:
    """Never exit 0 with a wrong result: exit 6 naming a foreign writer, or exit 0 with the reference numbers."""
    from numpy.testing import assert_allclose

    from fso_ros.bag import read_bag
    from fso_ros.config import load_scenario
    from fso_ros.simulation import simulate

    assert code in (0, 6), stderr
    if code == 6:
        assert "foreign writer" in stderr or "writers are matched" in stderr or "already used" in stderr, stderr
        return
    ref = simulate(load_scenario(PAPER), steps=steps, seed=seed, open_loop=False, record=True).traces
    y = read_bag(bag).topics["/fso/pointing_error"].values
    assert y.size == steps and summary["steps"] == steps
    assert_allclose(y, ref["pointing_error"][:, 0], rtol=0, atol=1e-9)


_DOMAIN_HOLDER = """
import sys, time
from fso_ros.ros.domain import lease_domain_id
lease = lease_domain_id(int(sys.argv[1]))
if sys.argv[2] == "launcher":  # what another graph's launcher shows first: its fso/sync publisher
    import rclpy
    from std_msgs.msg import String
    from fso_ros.ros.qos import fso_sync_qos
    rclpy.init(domain_id=int(sys.argv[1]))
    node = rclpy.create_node("fso_launch_monitor")
    node.create_publisher(String, "fso/sync", fso_sync_qos())
print("ready", flush=True)
sys.stdin.read()
"""


@pytest.mark.parametrize("holder", ["launcher", "lease_only"])
def test_forced_onto_a_held_domain_the_launcher_looks_for_the_other_graph_first(no_leftovers: Path,
                                                                                holder: str) -> None:
    """--force-domain onto a domain whose lease another process holds: an fso/sync publisher of another
    launcher there is found before any node starts (exit 6); with nothing of it on the domain after 5 s
    the run starts, says so, and gives the reference result."""
    from fso_ros.ros.domain import choose_free_domain_id, ros_environment

    with choose_free_domain_id() as lease:
        domain = lease.domain_id
    holder_process = subprocess.Popen([sys.executable, "-c", _DOMAIN_HOLDER, str(domain), holder], cwd=REPO,
                                      env=ros_environment(domain), stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                      text=True)
    try:
        assert holder_process.stdout is not None and holder_process.stdout.readline().strip() == "ready"
        code, summary, stderr = run_launch(no_leftovers, "--steps", "300", "--seed", "4", "--domain-id", str(domain),
                                           "--force-domain", "--bag", str(no_leftovers / "bag"), name="forced")
    finally:
        holder_process.communicate(input="", timeout=30)
    assert "warning: --force-domain" in stderr, stderr
    if holder == "launcher":
        assert code == 6 and "publishers on /fso/sync where this graph has one" in stderr, stderr
        assert "no node of this graph was started" in stderr and "GID" in stderr, stderr
        assert not (no_leftovers / "forced" / "hinf_controller.json").exists()
    else:
        assert "no writer of another graph seen" in stderr, stderr
        assert code == 0, stderr
        _exit_6_or_the_reference(code, summary, stderr, no_leftovers / "bag", 300, 4)


@pytest.mark.exclusive  # timing assertions: nothing else of the session runs beside it
def test_two_graphs_on_one_explicit_domain_never_exit_0_with_a_wrong_result(no_leftovers: Path) -> None:
    """The issue's scenario (it saw exit 0 with a pointing-error mean of 51 mm after 6,023 controls for
    5,000 steps). A second launch on the domain of a running graph is refused; with --force-domain it
    finds the first graph's writers before it starts a node and exits 6, and the first graph ends
    with its reference result. Two graphs forced onto one domain at once both exit 6."""
    import threading

    from fso_ros.ros.domain import choose_free_domain_id

    with choose_free_domain_id() as lease:
        domain = lease.domain_id
    run_a, steps_a = no_leftovers / "a", 10_000_000
    cmd = [sys.executable, "-m", "fso_ros.launch", "--params", str(PAPER), "--run-dir", str(run_a), "--json",
           "--steps", str(steps_a), "--seed", "5", "--domain-id", str(domain), "--bag", str(no_leftovers / "bag_a")]
    first = subprocess.Popen(cmd, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        wait_for_report(first, run_a / "photodetector_feedback.json",
                        lambda r: r["published"].get("pointing_error", 0) > 100, timeout_s=90)
        code, _, stderr = run_launch(no_leftovers, "--steps", "5000", "--domain-id", str(domain), name="b1")
        assert code == 6 and "already used by another fso graph" in stderr, stderr
        code, _, stderr = run_launch(no_leftovers, "--steps", "5000", "--domain-id", str(domain),
                                     "--force-domain", name="b2")
        assert code == 6 and "foreign writer" in stderr and "GID" in stderr, stderr
        assert "warning: --force-domain" in stderr
        # found before any of its nodes started (a short forced run had ended before discovery, exit 0)
        assert "no node of this graph was started" in stderr, stderr
        nodes = ("transmitter_channel", "receiving_aperture", "photodetector_feedback", "hinf_controller")
        assert not any((no_leftovers / "b2" / f"{name}.json").exists() for name in nodes), stderr
        # the first graph either found the second one's writers (exit 6) or runs on, undisturbed: watched
        # for 3 s (a wait that ends as soon as it exits)
        try:
            first.wait(timeout=3.0)
        except subprocess.TimeoutExpired:
            first.send_signal(signal.SIGINT)
        out_a, err_a = first.communicate(timeout=60)
    finally:
        if first.poll() is None:
            first.kill()
            first.wait()
    assert first.returncode in (6, 130), err_a
    if first.returncode == 6:
        assert "foreign writer" in err_a or "writers are matched" in err_a, err_a
    else:  # interrupted: every sample it recorded is the reference's
        from numpy.testing import assert_allclose

        from fso_ros.bag import read_bag
        from fso_ros.config import load_scenario
        from fso_ros.simulation import simulate

        y = read_bag(no_leftovers / "bag_a").topics["/fso/pointing_error"].values
        ref = simulate(load_scenario(PAPER), steps=y.size, seed=5, open_loop=False, record=True).traces
        assert y.size > 100
        assert_allclose(y, ref["pointing_error"][:, 0], rtol=0, atol=1e-9)

    # both at once, forced onto one domain
    results: dict[str, tuple[int, Any, str]] = {}

    def run(name: str) -> None:
        results[name] = run_launch(no_leftovers, "--steps", "2000", "--seed", "6", "--domain-id", str(domain),
                                   "--force-domain", "--bag", str(no_leftovers / f"bag_{name}"), name=name)

    threads = [threading.Thread(target=run, args=(name,)) for name in ("c", "d")]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    for name, (code, summary, stderr) in results.items():
        _exit_6_or_the_reference(code, summary, stderr, no_leftovers / f"bag_{name}", 2000, 6)
    assert any(code == 6 for code, _, _ in results.values()), results


def test_a_replay_into_a_live_graph_is_noticed_by_both(no_leftovers: Path) -> None:
    """`fso replay` of the beam motion into a launched graph whose channel publishes it too: the run ends
    with exit 6 naming the replay, and the replay stops too."""
    from fso_ros.ros.domain import ros_environment

    run_dir = no_leftovers / "run"
    launcher = start_endless_launch(run_dir)  # lockstep, as the replay (its parameters' run.mode)
    replay = None
    try:
        report = wait_for_report(launcher, run_dir / "photodetector_feedback.json",
                                 lambda r: r["published"].get("pointing_error", 0) > 200, timeout_s=90)
        assert report is not None
        env = ros_environment(_domain_of(launcher, "fso_ros.nodes.hinf_controller"))
        env["ROS_LOG_DIR"] = str(no_leftovers / "replay_logs")
        replay = subprocess.Popen([sys.executable, "-m", "fso_ros.cli", "replay", str(REPO / "bags" / "paper_open"),
                                   "--topics", "/fso/beam_position", "--loop"], env=env, cwd=REPO, text=True,
                                  stdout=subprocess.PIPE, stderr=subprocess.PIPE)
        try:
            _, replay_err = replay.communicate(timeout=60)
        except subprocess.TimeoutExpired:
            # say which side did not notice the other (seen once in CI, without the launcher's side)
            state = "still running" if launcher.poll() is None else f"exited {launcher.returncode}"
            launcher.kill()
            _, launcher_err = launcher.communicate(timeout=30)
            pytest.fail(f"the replay ran on for 60 s; the launcher had {state}: {launcher_err.strip()[-600:]}")
        refused_early = False
        try:
            _, err = launcher.communicate(timeout=20)
        except subprocess.TimeoutExpired:
            # Seen in CI: the replay heard the monitor's announcement, refused the graph (exit 2) and stopped
            # within 0.15 s, before any check of the graph saw it. Then it must not have published, and the
            # graph runs on untouched: stop it and check that no foreign sample reached the photodetector.
            refused_early = True
            launcher.send_signal(signal.SIGINT)
            _, err = launcher.communicate(timeout=60)
    finally:
        for proc in (launcher, replay):
            if proc is not None and proc.poll() is None:
                proc.kill()
                proc.wait()
    if refused_early:
        assert replay.returncode == 2 and "takes its epoch from" in replay_err, replay_err
        assert launcher.returncode == 130, err
        channel = read_report(run_dir / "transmitter_channel.json") or {}
        detector = read_report(run_dir / "photodetector_feedback.json") or {}
        # a foreign sample taken would make the count exceed what the channel published (one may be in flight)
        assert 0 < detector["received"]["beam_position"] <= channel["published"]["beam_position"], (detector, channel)
        return
    assert launcher.returncode == 6, err
    line = err.strip().splitlines()[-1]
    # Named by whichever check fires first: the launcher's graph check (the replay's fso/sync announcer or
    # its beam publisher, with the GID), or a node that heard the replay announce another epoch source
    assert "bag_replay" in line, line
    if "foreign writer" in line:
        assert "'/bag_replay'" in line and "GID" in line, line
    # the replay stops too: on the graph's other writer (exit 6) or on the mismatched announcements (exit 2)
    assert replay.returncode in (2, 6), replay_err
    if replay.returncode == 6:
        assert "another writer publishes on /fso/beam_position" in replay_err, replay_err


def test_nodes_started_one_by_one_stop_on_a_second_writer_of_an_input(no_leftovers: Path) -> None:
    """No launcher watches a graph started by hand: the channel itself stops (exit 6) when a second
    writer joins the controller on /fso/control, and names it."""
    from node_by_node import LOOP_NODES, NodeByNodeGraph

    graph = NodeByNodeGraph(no_leftovers, PAPER)
    hostile = None
    try:
        for node in LOOP_NODES:
            graph.start(node, "run.mode:=realtime")
        graph.wait_started(LOOP_NODES, timeout_s=90)
        time.sleep(2.0)  # a few watch periods of a healthy graph: no alarm
        graph.check_alive()
        hostile = _start_hostile(graph.domain_id, "/fso/control", "realtime", no_leftovers)
        channel = graph.processes["transmitter_channel"]
        code = channel.wait(timeout=60)
    finally:
        if hostile is not None:
            _stop(hostile)
        graph.close()
    log = graph.log("transmitter_channel")
    assert code == 6, log[-3000:]
    assert "2 writers are matched to this node's subscription of /fso/control" in log, log[-3000:]
    assert "'/intruder'" in log and "GID 01.0f." in log, log[-3000:]
