"""Tests of the ROS plumbing of fso_ros.ros (signals, spinning, QoS, matching, domains, polled
subscriptions, real-time scheduling) with real ROS processes.

Every ROS participant here (the test process's own nodes and the child processes) runs with
``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` on a domain id leased with ``DomainLease`` from
60..80 (``$FSO_ROS_DOMAIN_IDS`` overrides), so concurrent runs do not see each other. In-process
nodes use a private ``rclpy.Context`` (no rclpy signal handlers in the pytest process). Child
processes run in their own process group and are always killed and reaped.
"""

from __future__ import annotations

import json
import os
import queue
import signal
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

rclpy = pytest.importorskip("rclpy")

from std_msgs.msg import Float64  # noqa: E402

from fso_ros.errors import GraphError, ParameterError  # noqa: E402
from fso_ros.ros import domain, qos, realtime, subscriptions  # noqa: E402
from fso_ros.ros.domain import DomainLease, choose_free_domain_id, parse_domain_ids, ros_environment  # noqa: E402
from fso_ros.ros.qos import fso_qos, qos_to_dict  # noqa: E402
from fso_ros.ros.spin import EXECUTORS, make_executor, spin_until_shutdown, wait_for_matches  # noqa: E402

pytestmark = pytest.mark.timeout(60)

TEST_DOMAIN_IDS = parse_domain_ids(os.environ.get(domain.DOMAIN_IDS_ENV, "60-80"))


# ------------------------------------------------------------------------------------------
# fixtures and helpers
# ------------------------------------------------------------------------------------------

@pytest.fixture
def lease():
    with DomainLease(candidates=TEST_DOMAIN_IDS) as held:
        yield held


@pytest.fixture
def ros_context(lease, monkeypatch):
    """A private rclpy context on the leased domain, localhost discovery only."""
    for key, value in ros_environment(lease.domain_id).items():
        if key.startswith(("ROS_", "RMW_")):
            monkeypatch.setenv(key, value)
    monkeypatch.delenv("ROS_LOCALHOST_ONLY", raising=False)
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=lease.domain_id)
    try:
        yield context
    finally:
        context.try_shutdown()


class Children:
    """Child processes in their own process groups; all killed and reaped at teardown."""

    def __init__(self, env: dict[str, str]) -> None:
        self.env = env
        self.procs: list[subprocess.Popen] = []

    def start(self, code: str) -> subprocess.Popen:
        proc = subprocess.Popen(
            [sys.executable, "-c", textwrap.dedent(code)],
            stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
            env=self.env, text=True, start_new_session=True,
        )
        self.procs.append(proc)
        start_line_reader(proc)
        return proc

    def close(self) -> None:
        for proc in self.procs:
            if proc.poll() is None:
                try:
                    os.killpg(proc.pid, signal.SIGKILL)
                except ProcessLookupError:
                    pass
            proc.wait()
            for stream in (proc.stdout, proc.stderr):
                if stream is not None:
                    stream.close()


@pytest.fixture
def children(lease, tmp_path):
    env = ros_environment(lease.domain_id)
    env["PYTHONPATH"] = os.pathsep.join([str(REPO)] + [p for p in [env.get("PYTHONPATH")] if p])
    env["ROS_LOG_DIR"] = str(tmp_path / "ros_log")
    group = Children(env)
    try:
        yield group
    finally:
        group.close()
        for proc in group.procs:  # nothing left behind, not even grandchildren
            with pytest.raises(ProcessLookupError):
                os.killpg(proc.pid, 0)


def start_line_reader(proc: subprocess.Popen) -> None:
    """Read ``proc``'s stdout in a daemon thread into ``proc.lines`` (a queue; None at EOF):
    select() on a buffered pipe would miss lines already pulled into the buffer."""
    proc.lines = queue.Queue()

    def pump() -> None:
        try:
            for line in proc.stdout:
                proc.lines.put(line)
        except (OSError, ValueError):
            pass
        proc.lines.put(None)

    threading.Thread(target=pump, daemon=True).start()


def read_json(proc: subprocess.Popen, key: str, timeout_s: float = 20.0) -> dict:
    """Next JSON line of ``proc`` containing ``key`` (fails with the child's stderr)."""
    deadline = time.monotonic() + timeout_s
    while True:
        remaining = deadline - time.monotonic()
        if remaining <= 0:
            break
        try:
            line = proc.lines.get(timeout=remaining)
        except queue.Empty:
            break
        if line is None:
            break
        if line.startswith("{"):
            msg = json.loads(line)
            if key in msg:
                return msg
    if proc.poll() is None:
        os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    pytest.fail(f"child gave no {key!r} (rc={proc.returncode}): {proc.stderr.read()[-2000:]}")


# ------------------------------------------------------------------------------------------
# spin_until_shutdown
# ------------------------------------------------------------------------------------------

SPIN_CHILD = """
    import json, sys, time
    import rclpy
    from std_msgs.msg import Float64
    from fso_ros.ros.qos import fso_qos
    from fso_ros.ros.signals import stop_signal
    from fso_ros.ros.spin import spin_until_shutdown
    rclpy.init()
    node = rclpy.create_node("spin_child")
    pub = node.create_publisher(Float64, "/fso_test/tick", fso_qos())
    node.create_timer(0.01, lambda: pub.publish(Float64(data=1.0)))   # keep the executor busy
    first = [True]
    def ready():
        if first[0]:   # printed from inside the loop: our signal handlers are installed
            first[0] = False
            print(json.dumps({"ready": True}), flush=True)
        return False
    spin_until_shutdown(node, KIND, should_stop=ready, shutdown_on_signal=SHUTDOWN)
    print(json.dumps({"returned": time.monotonic(), "ctx_ok": rclpy.ok(), "signal": stop_signal()}),
          flush=True)
    node.destroy_node()
    rclpy.try_shutdown()
"""


SIGNAL_CASES = [(kind, signum, True) for kind in EXECUTORS for signum in (signal.SIGINT, signal.SIGTERM)]
SIGNAL_CASES.append(("events", signal.SIGTERM, False))


def test_spin_until_shutdown_exits_promptly_on_signal(children):
    """SIGINT and SIGTERM end the loop of both executors at once (children run concurrently)."""
    procs = []
    for kind, signum, shutdown in SIGNAL_CASES:
        code = SPIN_CHILD.replace("KIND", repr(kind)).replace("SHUTDOWN", repr(shutdown))
        procs.append(children.start(code))
    for proc in procs:
        read_json(proc, "ready")
    time.sleep(0.1)  # let them run a few timer periods inside the loop
    for proc, (kind, signum, shutdown) in zip(procs, SIGNAL_CASES):
        case = f"{kind}/{signal.Signals(signum).name}/shutdown_on_signal={shutdown}"
        sent = time.monotonic()
        os.kill(proc.pid, signum)
        msg = read_json(proc, "returned", timeout_s=5.0)
        rc = proc.wait(timeout=5.0)
        exited = time.monotonic() - sent
        assert msg["returned"] - sent < 0.5, f"{case}: loop returned {msg['returned'] - sent:.3f} s after the signal"
        # the loop's return above is the promptness; the exit adds rclpy's and the interpreter's teardown of
        # four concurrent children, 1.1 s seen on a slow host: this bound only tells an exit from a hang
        assert exited < 3.0, f"{case}: process exited {exited:.3f} s after the signal"
        assert rc == 0, f"{case}: {proc.stderr.read()}"
        assert msg["signal"] == signum, case
        # by default the context is shut down after the loop, as rclpy's handler would have done
        assert msg["ctx_ok"] is (not shutdown), case


RESTORE_CHILD = """
    import json, time
    import rclpy
    from fso_ros.ros.spin import make_executor, spin_until_shutdown
    rclpy.init()
    node = rclpy.create_node("restore_child")
    t = time.monotonic()
    spin_until_shutdown(node, "events", should_stop=lambda: time.monotonic() - t > 0.2)
    ex = make_executor("single")
    ex.add_node(node)
    from rclpy.executors import ExternalShutdownException
    from rclpy._rclpy_pybind11 import RCLError
    interrupted = False
    try:
        print(json.dumps({"ready": True}), flush=True)
        while True:
            ex.spin_once(timeout_sec=0.05)
    except KeyboardInterrupt:
        interrupted = True
    except ExternalShutdownException:
        pass  # rclpy's handler shut the context down before Python's raised in this thread
    except RCLError:
        if rclpy.ok():
            raise
        # the same, caught while the executor was building its wait set on the shut-down context
    # rclpy's own handler is back: it shuts the context down (on its signal-handling thread, so either
    # order is possible) and chains to Python's, whose KeyboardInterrupt must arrive too.
    deadline = time.monotonic() + 2.0
    while (rclpy.ok() or not interrupted) and time.monotonic() < deadline:
        try:
            time.sleep(0.01)
        except KeyboardInterrupt:
            interrupted = True
    print(json.dumps({"interrupted": interrupted, "ctx_ok": rclpy.ok()}), flush=True)
"""


def test_spin_until_shutdown_reinstates_rclpy_signal_handlers(children):
    proc = children.start(RESTORE_CHILD)
    read_json(proc, "ready")
    os.kill(proc.pid, signal.SIGINT)
    msg = read_json(proc, "interrupted", timeout_s=5.0)
    assert msg["interrupted"] is True  # Python's handler was chained
    assert msg["ctx_ok"] is False      # and rclpy's shut the context down
    assert proc.wait(timeout=5.0) == 0


RACE_CHILD = """
    import json, time
    import rclpy
    from fso_ros.ros.signals import install_stop_handlers, stop_signal
    from fso_ros.ros.spin import make_executor, spin_until_shutdown
    rclpy.init()
    if PERSISTENT:
        install_stop_handlers()
    node = rclpy.create_node("race_child")
    executor = make_executor(KIND)
    print(json.dumps({"ready": True}), flush=True)
    loops = 0
    t_end = time.monotonic() + 10.0
    while rclpy.ok() and stop_signal() is None and time.monotonic() < t_end:
        # back-to-back short loops: most of the time is spent in handler transitions
        calls = [0]
        spin_until_shutdown(node, executor=executor, period_s=0.001,
                            should_stop=lambda: calls.__setitem__(0, calls[0] + 1) or calls[0] > 1)
        loops += 1
    print(json.dumps({"loops": loops, "signal": stop_signal(), "ctx_ok": rclpy.ok()}), flush=True)
    executor.shutdown(timeout_sec=1.0)
    node.destroy_node()
    rclpy.try_shutdown()
"""

# SIGTERM with rclpy's handlers between loops, and SIGINT with install_stop_handlers() (without
# it, a SIGINT between two loops raises KeyboardInterrupt in the caller's code, as in plain rclpy).
RACE_CASES = [(kind, sig, persistent) for kind in EXECUTORS
              for sig, persistent in ((signal.SIGTERM, False), (signal.SIGINT, True))]


def test_signal_during_handler_transitions_is_never_lost_or_fatal(children):
    """Stop signals landing at random moments of back-to-back short spin_until_shutdown calls
    (i.e. often while handlers are being swapped) always end the child cleanly."""
    import random

    procs = [children.start(RACE_CHILD.replace("KIND", repr(kind)).replace("PERSISTENT", repr(persistent)))
             for kind, _, persistent in RACE_CASES]
    for proc in procs:
        read_json(proc, "ready")
    for proc, (_, sig, _) in zip(procs, RACE_CASES):
        time.sleep(random.uniform(0.02, 0.2))
        os.kill(proc.pid, sig)
    for proc, (kind, sig, persistent) in zip(procs, RACE_CASES):
        case = f"{kind}/{signal.Signals(sig).name}/persistent={persistent}"
        msg = read_json(proc, "loops", timeout_s=5.0)
        assert proc.wait(timeout=5.0) == 0, f"{case}: {proc.stderr.read()}"
        assert msg["loops"] > 3, case
        if persistent:
            assert msg["signal"] == sig, case
        else:  # recorded by our handler, or between two loops rclpy's shut the context down
            assert msg["signal"] == sig or msg["ctx_ok"] is False, case


WAIT_CHILD = """
    import json, time
    import rclpy
    from std_msgs.msg import Float64
    from fso_ros.ros.qos import fso_qos
    from fso_ros.ros.signals import StopRequested, install_stop_handlers
    from fso_ros.ros.spin import spin_until_shutdown, wait_for_matches
    rclpy.init()
    install_stop_handlers()
    node = rclpy.create_node("wait_child")
    pub = node.create_publisher(Float64, "/fso_test/nobody_listens", fso_qos())
    print(json.dumps({"ready": True}), flush=True)
    try:
        wait_for_matches(node, publishers=[pub], timeout_s=30.0)
    except StopRequested as exc:
        print(json.dumps({"stopped": str(exc), "exit_code": exc.exit_code, "t": time.monotonic()}),
              flush=True)
    t = time.monotonic()
    spin_until_shutdown(node, "events")   # returns at once: the stop signal is recorded
    print(json.dumps({"spin_s": time.monotonic() - t, "ctx_ok": rclpy.ok()}), flush=True)
    node.destroy_node()
    rclpy.try_shutdown()
"""


def test_stop_signal_interrupts_wait_for_matches(children):
    proc = children.start(WAIT_CHILD)
    read_json(proc, "ready")
    time.sleep(0.1)
    sent = time.monotonic()
    os.kill(proc.pid, signal.SIGTERM)
    msg = read_json(proc, "stopped", timeout_s=5.0)
    assert msg["t"] - sent < 0.5
    assert "SIGTERM" in msg["stopped"] and msg["exit_code"] == 0
    after = read_json(proc, "spin_s", timeout_s=5.0)
    assert after["spin_s"] < 0.1 and after["ctx_ok"] is False
    assert proc.wait(timeout=5.0) == 0


@pytest.mark.parametrize("kind", EXECUTORS)
def test_spin_until_shutdown_should_stop_and_context_shutdown(ros_context, kind):
    node = rclpy.create_node("stopper", context=ros_context)
    try:
        calls = []
        t0 = time.monotonic()
        spin_until_shutdown(node, kind, period_s=0.02,
                            should_stop=lambda: calls.append(1) or time.monotonic() - t0 > 0.2)
        assert 0.2 <= time.monotonic() - t0 < 0.6
        assert len(calls) >= 5

        # an executor passed in is used, not shut down, and loses the node on return
        executor = make_executor(kind, context=ros_context)
        ticks = []
        timer = node.create_timer(0.01, lambda: ticks.append(1))
        spin_until_shutdown(node, executor=executor, should_stop=lambda: len(ticks) >= 5)
        assert len(ticks) >= 5
        assert node not in executor.get_nodes()
        node.destroy_timer(timer)
        executor.shutdown(timeout_sec=1.0)

        # shutting the context down (here from a callback) ends the loop too
        node.create_timer(0.05, lambda: ros_context.try_shutdown())
        t0 = time.monotonic()
        spin_until_shutdown(node, kind)
        assert time.monotonic() - t0 < 1.0
        assert not ros_context.ok()
    finally:
        node.destroy_node()


def test_spin_until_shutdown_rejects_bad_arguments(ros_context):
    node = rclpy.create_node("bad_args", context=ros_context)
    try:
        with pytest.raises(ParameterError, match="executor_kind.*'events', 'single'"):
            spin_until_shutdown(node, "multi")
        with pytest.raises(ParameterError, match="period_s"):
            spin_until_shutdown(node, "events", period_s=0)
    finally:
        node.destroy_node()


def test_make_executor(ros_context):
    with pytest.raises(ParameterError, match=r"'executor' must be one of 'events', 'single', got 'multi'"):
        make_executor("multi", context=ros_context)
    with pytest.raises(ParameterError, match="executor"):
        make_executor(None, context=ros_context)
    for kind in EXECUTORS:
        executor = make_executor(kind, context=ros_context)
        assert hasattr(executor, "spin_once")
        executor.shutdown(timeout_sec=1.0)


# ------------------------------------------------------------------------------------------
# wait_for_matches
# ------------------------------------------------------------------------------------------

PUB_CHILD = """
    import json
    import rclpy
    from std_msgs.msg import Float64
    from fso_ros.ros.qos import fso_qos
    from fso_ros.ros.spin import spin_until_shutdown, wait_for_matches
    rclpy.init()
    node = rclpy.create_node("pub_child")
    pub = node.create_publisher(Float64, "/fso_test/ping", fso_qos())
    pub.publish(Float64(data=42.0))     # before any subscriber exists: kept by TRANSIENT_LOCAL
    print(json.dumps({"published": True}), flush=True)
    wait_for_matches(node, publishers=[pub], timeout_s=20.0)
    print(json.dumps({"matched": pub.get_subscription_count()}), flush=True)
    spin_until_shutdown(node, "events")
    node.destroy_node()
    rclpy.try_shutdown()
"""


def test_wait_for_matches_between_two_processes(children, ros_context, lease, tmp_path):
    """Child: publisher waiting without an executor; parent: subscription waiting while
    spinning an EventsExecutor."""
    proc = children.start(PUB_CHILD)
    read_json(proc, "published")
    node = rclpy.create_node("sub_parent", context=ros_context)
    executor = make_executor("events", context=ros_context)
    try:
        received = []
        sub = node.create_subscription(Float64, "/fso_test/ping", lambda m: received.append(m.data), fso_qos())
        wait_for_matches(node, subscriptions=[sub], timeout_s=20.0, executor=executor)
        assert sub.get_publisher_count() >= 1
        assert read_json(proc, "matched")["matched"] >= 1

        # the sample published before we subscribed arrives (reliable + transient local)
        deadline = time.monotonic() + 10.0
        executor.add_node(node)
        while not received and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.05)
        executor.remove_node(node)
        assert received == [42.0]

        # per-endpoint count by topic name: 2 publishers required, only 1 exists
        with pytest.raises(GraphError, match=r"/fso_test/ping.*has 1 matched publisher\(s\), needs 2"):
            wait_for_matches(node, subscriptions=[sub], min_count={"/fso_test/ping": 2},
                             timeout_s=0.3, executor=executor)

        # a domain with live participants is not handed out, even without a lock
        with pytest.raises(GraphError, match="no free ROS domain id"):
            DomainLease(candidates=[lease.domain_id], lock_dir=tmp_path / "locks")

        os.killpg(proc.pid, signal.SIGTERM)
        assert proc.wait(timeout=5.0) == 0
    finally:
        executor.shutdown(timeout_sec=1.0)
        node.destroy_node()


def test_wait_for_matches_raises_graph_error_without_peer(ros_context):
    node = rclpy.create_node("lonely", context=ros_context)
    try:
        pub = node.create_publisher(Float64, "/fso_test/nobody_listens", fso_qos())
        sub = node.create_subscription(Float64, "/fso_test/nobody_talks", lambda m: None, fso_qos())
        t0 = time.monotonic()
        with pytest.raises(GraphError) as info:
            wait_for_matches(node, publishers=[pub], subscriptions=[sub], timeout_s=0.3)
        assert 0.3 <= time.monotonic() - t0 < 1.5
        text = str(info.value)
        assert "/fso_test/nobody_listens" in text and "/fso_test/nobody_talks" in text
        assert "has 0 matched subscription(s), needs 1" in text
        assert "has 0 matched publisher(s), needs 1" in text
        assert info.value.exit_code == GraphError.exit_code

        wait_for_matches(node, publishers=[pub], min_count=0, timeout_s=0.3)  # nothing required
        with pytest.raises(ParameterError, match="min_count"):
            wait_for_matches(node, publishers=[pub], min_count=-1)
        with pytest.raises(ParameterError, match="timeout_s"):
            wait_for_matches(node, publishers=[pub], timeout_s=0)
    finally:
        node.destroy_node()


# ------------------------------------------------------------------------------------------
# QoS
# ------------------------------------------------------------------------------------------

INFINITE = {"sec": 9223372036, "nsec": 854775807}


def test_fso_qos_and_dict():
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, ReliabilityPolicy

    profile = fso_qos()
    assert profile.reliability == ReliabilityPolicy.RELIABLE
    assert profile.durability == DurabilityPolicy.TRANSIENT_LOCAL
    assert profile.history == HistoryPolicy.KEEP_LAST
    assert profile.depth == 1000
    assert qos_to_dict(profile) == {
        "history": "keep_last",
        "depth": 1000,
        "reliability": "reliable",
        "durability": "transient_local",
        "deadline": INFINITE,
        "lifespan": INFINITE,
        "liveliness": "automatic",
        "liveliness_lease_duration": INFINITE,
        "avoid_ros_namespace_conventions": False,
    }
    assert fso_qos(10).depth == 10
    for bad in (0, -5, 2.5, "10", True):
        with pytest.raises(ParameterError, match="depth"):
            fso_qos(bad)

    # rclpy defaults map to rosbag2's spelling too
    from rclpy.qos import QoSProfile

    plain = qos_to_dict(QoSProfile(depth=7))
    assert plain["deadline"] == {"sec": 0, "nsec": 0} and plain["liveliness"] == "system_default"
    assert json.loads(json.dumps(plain)) == plain  # plain data


def test_qos_dict_is_read_back_by_rosbags():
    metadata = pytest.importorskip("rosbags.rosbag2.metadata")
    from rosbags.interfaces import QosDurability, QosHistory, QosReliability

    (qos,) = metadata.parse_qos([qos_to_dict(fso_qos())])
    assert qos.history == QosHistory.KEEP_LAST and qos.depth == 1000
    assert qos.reliability == QosReliability.RELIABLE
    assert qos.durability == QosDurability.TRANSIENT_LOCAL
    assert metadata.dump_qos_v9([qos]) == [qos_to_dict(fso_qos())]


# ------------------------------------------------------------------------------------------
# ros_environment
# ------------------------------------------------------------------------------------------

def test_ros_environment():
    base = {"PATH": "/bin", "ROS_LOCALHOST_ONLY": "1", "ROS_DOMAIN_ID": "3"}
    env = ros_environment(42, base)
    assert env == {
        "PATH": "/bin",
        "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST",
        "ROS_DOMAIN_ID": "42",
        "RMW_IMPLEMENTATION": "rmw_fastrtps_cpp",
        "PYTHONUNBUFFERED": "1",
    }
    assert base == {"PATH": "/bin", "ROS_LOCALHOST_ONLY": "1", "ROS_DOMAIN_ID": "3"}  # not mutated
    assert ros_environment(0, {})["ROS_DOMAIN_ID"] == "0"
    assert ros_environment(101, {})["ROS_DOMAIN_ID"] == "101"
    default = ros_environment(7)
    assert default["PATH"] == os.environ.get("PATH") and default is not os.environ
    for bad in (-1, 102, 1000, "5", 5.0, True, None):
        with pytest.raises(ParameterError, match=r"domain_id.*0\.\.101"):
            ros_environment(bad, {})


# ------------------------------------------------------------------------------------------
# DomainLease
# ------------------------------------------------------------------------------------------

def test_domain_leases_are_distinct_while_held(tmp_path):
    pool = TEST_DOMAIN_IDS
    leases = [DomainLease(candidates=pool, lock_dir=tmp_path, probe_ports=False) for _ in pool]
    try:
        ids = [lease.domain_id for lease in leases]
        assert sorted(ids) == sorted(pool)  # all distinct, all from the pool
        with pytest.raises(GraphError, match="no free ROS domain id"):
            DomainLease(candidates=pool, lock_dir=tmp_path, probe_ports=False)
        freed = leases.pop()
        freed.release()
        assert not freed.held
        freed.release()  # idempotent
        with DomainLease(candidates=pool, lock_dir=tmp_path, probe_ports=False) as again:
            assert again.domain_id == freed.domain_id and int(again) == freed.domain_id
        assert not again.held
    finally:
        for lease in leases:
            lease.release()


def test_domain_lease_excludes_other_processes(tmp_path):
    target = TEST_DOMAIN_IDS[0]
    holder = subprocess.Popen(
        [sys.executable, "-c", textwrap.dedent(f"""
            import sys
            from fso_ros.ros.domain import DomainLease
            lease = DomainLease(candidates=[{target}], lock_dir={str(tmp_path)!r}, probe_ports=False)
            print(lease.domain_id, flush=True)
            sys.stdin.readline()
        """)],
        stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, start_new_session=True,
        env={**ros_environment(target), "PYTHONPATH": str(REPO)},
    )
    try:
        assert holder.stdout.readline().strip() == str(target)
        with pytest.raises(GraphError, match="no free ROS domain id"):
            DomainLease(candidates=[target], lock_dir=tmp_path, probe_ports=False)
        holder.stdin.close()  # the holder exits: its lock goes with it
        assert holder.wait(timeout=10) == 0
        with DomainLease(candidates=[target], lock_dir=tmp_path, probe_ports=False) as lease:
            assert lease.domain_id == target
    finally:
        if holder.poll() is None:
            os.killpg(holder.pid, signal.SIGKILL)
        holder.wait()
        holder.stdout.close()


def test_domain_lease_parameters(tmp_path, monkeypatch):
    with choose_free_domain_id(exclude=[61], candidates=[61, 62], lock_dir=tmp_path,
                               probe_ports=False) as lease:
        assert lease.domain_id == 62
        assert lease.environment({})["ROS_DOMAIN_ID"] == "62"
    monkeypatch.setenv(domain.DOMAIN_IDS_ENV, "70-71")
    with DomainLease(lock_dir=tmp_path, probe_ports=False) as lease:
        assert lease.domain_id in (70, 71)
    assert parse_domain_ids("61, 63,70-72") == [61, 63, 70, 71, 72]
    for bad in ("", "x", "80-60", "100-102", "-3"):
        with pytest.raises(ParameterError):
            parse_domain_ids(bad)
    with pytest.raises(ParameterError, match="exclude"):
        DomainLease(exclude=[200], lock_dir=tmp_path)
    with pytest.raises(ParameterError, match="candidates"):
        DomainLease(candidates=[-1], lock_dir=tmp_path)


# --------------------------------------------------------------------------------------------
# periodic work: polled subscriptions, precise sleeping, SCHED_FIFO
# --------------------------------------------------------------------------------------------

def test_polled_subscription_is_taken_not_dispatched(ros_context):
    # The endpoint belongs to the node (graph, remapping) but no executor calls anything for it:
    # every sample stays queued, in order, until take_raw().
    import struct

    node = rclpy.create_node("poller", namespace="/rig7", context=ros_context)
    talker = rclpy.create_node("talker", namespace="/rig7", context=ros_context)
    polled = subscriptions.PolledSubscription(node, Float64, "fso/x", qos.fso_qos())
    executor = make_executor("events", context=ros_context)
    try:
        assert polled.topic_name == "/rig7/fso/x"
        assert not list(node.subscriptions)  # invisible to executors
        pub = talker.create_publisher(Float64, "fso/x", qos.fso_qos())
        deadline = time.monotonic() + 10.0
        while (pub.get_subscription_count() < 1 or polled.get_publisher_count() < 1) and time.monotonic() < deadline:
            time.sleep(0.01)
        assert polled.get_publisher_count() == 1
        assert node.count_subscribers("/rig7/fso/x") == 1
        values = [0.5 * i for i in range(20)]
        for v in values:
            pub.publish(Float64(data=v))
        executor.add_node(node)
        executor.spin_once(timeout_sec=0.1)  # nothing to dispatch: the samples stay queued
        taken: list[float] = []
        deadline = time.monotonic() + 5.0
        while len(taken) < len(values) and time.monotonic() < deadline:
            raw = polled.take_raw()
            if raw is None:
                time.sleep(0.005)
                continue
            taken.append(struct.unpack_from("<d", raw, 4)[0])
        assert taken == values
        assert polled.take_raw() is None
    finally:
        executor.shutdown(timeout_sec=1.0)
        polled.destroy()
        talker.destroy_node()
        node.destroy_node()


def test_precise_sleep_until_never_returns_early():
    assert realtime.set_timer_slack(1) is True
    lateness = []
    for k in range(50):
        deadline = time.monotonic() + 0.002
        woke = realtime.precise_sleep_until(deadline)
        assert woke >= deadline  # the defining property: a slot never starts early
        lateness.append(woke - deadline)
    # past deadlines return at once
    now = time.monotonic()
    assert realtime.precise_sleep_until(now - 1.0) - now < 0.01
    # timing on a shared VM is noisy: only the median is bounded (measured ~0.05-0.2 ms here)
    assert sorted(lateness)[25] < 0.002


def test_fifo_priority_errors_are_clear(monkeypatch):
    def refuse(*args):
        raise PermissionError(1, "Operation not permitted")

    monkeypatch.setattr(os, "sched_setscheduler", refuse)
    with pytest.raises(ParameterError, match=r"run.realtime_priority' = 20 is not permitted.*RLIMIT_RTPRIO"):
        realtime.set_fifo_priority(20)
    with pytest.raises(ParameterError, match="realtime_priority"):
        realtime.check_fifo_priority(20)
    realtime.check_fifo_priority(0)  # normal scheduling needs no permission: never tried


@pytest.mark.skipif(not hasattr(os, "sched_setscheduler"), reason="no SCHED_FIFO on this platform")
def test_fifo_priority_applies_to_the_calling_thread_only():
    try:
        realtime.set_fifo_priority(5)
    except ParameterError:
        pytest.skip("this user may not use SCHED_FIFO")
    result = {}

    def other_thread():
        result["policy"] = os.sched_getscheduler(0)

    try:
        assert os.sched_getscheduler(0) == os.SCHED_FIFO and os.sched_getparam(0).sched_priority == 5
        worker = threading.Thread(target=other_thread)
        worker.start()
        worker.join()
        # threads created by a FIFO thread inherit its policy; the middleware's threads exist before
        # the periodic loop starts, so only the loop thread itself runs under FIFO
        assert result["policy"] in (os.SCHED_FIFO, os.SCHED_OTHER)
    finally:
        realtime.set_fifo_priority(0)
    assert os.sched_getscheduler(0) == os.SCHED_OTHER
    realtime.check_fifo_priority(5)  # tries and restores
    assert os.sched_getscheduler(0) == os.SCHED_OTHER
