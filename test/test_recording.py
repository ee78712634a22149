"""Recording and replay through real processes: crash recovery, Ctrl-C finalisation, replay timing.

* A SIGKILL of the recorder in a running graph stops the graph (exit 6, naming it) and
  ``fso bag recover`` gets back at least everything the recorder had reported as received,
  unchanged and in order (it equals the reference simulator number for number).
* ``fso replay`` re-publishes a bag's values exactly, in order, with the recorded timing
  divided by ``--rate``; a recorder listening to it and stopped with SIGINT finalises its bag.
* Bad replay input fails with one line and the documented exit code.

Every process runs on a leased ``ROS_DOMAIN_ID`` with discovery restricted to this machine;
bags, run directories and ROS logs live under the test's tmp dir, so ``no_leftovers`` sees any
process that survives.
"""

from __future__ import annotations

import json
import re
import resource
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from fso_testutil import PAPER, REPO, launcher_child, read_report, start_endless_launch, wait_for_report
from numpy.testing import assert_allclose

from fso_ros.bag import BagWriter, read_bag, recover_bag
from fso_ros.config import load_scenario
from fso_ros.topology import TOPICS
from fso_ros.ros.domain import choose_free_domain_id, ros_environment
from fso_ros.simulation import simulate

# The graphs launched here need the controller's certified gain, not a test of its design: the session's
# design cache (conftest.py).
pytestmark = pytest.mark.usefixtures("shared_design_cache")

#: Topic of every key of the recorder's report (its ``received`` counts).
KEY_TOPICS = {key: "/" + name for key, name in TOPICS.items() if key != "start"}
T0_NS = 1_700_000_000_000_000_000


def _fso(*args: str, env: dict[str, str] | None = None, timeout: float = 60.0) -> subprocess.CompletedProcess[str]:
    """Run ``python -m fso_ros.cli ARGS`` (the ``fso`` tool)."""
    return subprocess.run([sys.executable, "-m", "fso_ros.cli", *args], cwd=REPO, env=env, capture_output=True,
                          text=True, timeout=timeout)


def _stop(proc: subprocess.Popen[str], timeout: float = 10.0) -> None:
    """End a process this test started (SIGINT, then SIGKILL) and reap it."""
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=5)


def _rosbags_counts_and_values(bag: Path, topic: str) -> tuple[dict[str, int], list[float]]:
    """Per-topic counts, and the values of ``topic``, as the independent ``rosbags`` reader sees them."""
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import Stores, get_typestore

    typestore = get_typestore(Stores.ROS2_JAZZY)
    counts: dict[str, int] = {}
    values: list[float] = []
    with Reader(bag) as reader:
        for connection in reader.connections:
            counts[connection.topic] = counts.get(connection.topic, 0) + connection.msgcount
        wanted = [c for c in reader.connections if c.topic == topic]
        for connection, _, raw in reader.messages(connections=wanted):
            values.append(typestore.deserialize_cdr(raw, connection.msgtype).data)
    return counts, values


# ----------------------------------------------------------------------------------------------
# 1. SIGKILL of the recorder in a running graph, then recovery
# ----------------------------------------------------------------------------------------------

@pytest.mark.exclusive  # timing assertions: nothing else of the session runs beside it
def test_recorder_sigkill_stops_the_graph_and_the_bag_is_recovered(no_leftovers: Path) -> None:
    run_dir = no_leftovers / "run"
    bag = no_leftovers / "bag"
    report_file = run_dir / "mcap_recorder.json"
    launcher = start_endless_launch(run_dir, bag)
    try:
        last_report = wait_for_report(launcher, report_file, lambda r: r["received"].get("control", 0) > 3000,
                                      timeout_s=90, poll_s=0.1)
        assert last_report is not None, "the recorder never reported 3000 control messages"
        victim = launcher_child(launcher, "fso_ros.nodes.mcap_recorder")
        assert victim is not None, "no recorder process among the launcher's children"
        assert victim.pid == last_report["pid"]
        killed_at = time.monotonic()
        victim.send_signal(signal.SIGKILL)
        out, err = launcher.communicate(timeout=30)
        elapsed = time.monotonic() - killed_at
    finally:
        if launcher.poll() is None:
            launcher.kill()
            launcher.communicate()
    assert launcher.returncode == 6, err
    assert re.search(r"node 'mcap_recorder' \(pid \d+\) died: killed by SIGKILL", err), err
    assert "Traceback" not in err, err
    assert elapsed < 5.0, elapsed  # noticed within a second, the other nodes stopped cleanly
    assert not (bag / "metadata.yaml").exists()  # the recorder never finalised: this is a cut bag
    # the error names the command that gets the bag back, for this bag
    assert f"the bag {bag} was not finalised; `fso bag recover {bag}`" in err, err
    assert len(err.strip().splitlines()) == 1, err

    result = _fso("bag", "recover", str(bag), "--json")
    assert result.returncode == 0, result.stderr
    recovered = json.loads(result.stdout)
    assert recovered["action"] == "rebuilt", recovered
    counts = recovered["messages_recovered"]
    # The documented worst case of a SIGKILL is the unfinished chunk (at most 1,524 messages).
    # In fact nothing of what the last report counted can be lost: the recorder's periodic
    # callback flushes the open chunk and *then* writes the report, and no message is counted
    # between the two (one callback), so what a report counts was already written to the file
    # when it appeared, and the OS keeps what was written when the process is killed.
    lost_allowed = 1524
    for key, n_reported in last_report["received"].items():
        topic = KEY_TOPICS[key]
        n = counts.get(topic, 0)
        # published only by a lossy feedback link (ideal here) / in real time (lockstep here)
        if key not in ("feedback_delivered", "feedback_sample_slot"):
            assert n > 0, (topic, counts)
        assert n >= n_reported - lost_allowed, (topic, n, n_reported)
        assert n >= n_reported, (topic, n, n_reported)  # the flush-then-report order
    assert recovered["total"] == sum(counts.values())
    print(f"recorder SIGKILL: launcher exited {elapsed:.2f} s later; recovered - last reported: "
          f"{ {KEY_TOPICS[k]: counts.get(KEY_TOPICS[k], 0) - v for k, v in last_report['received'].items()} }")

    # No message that the graph did not publish (nothing duplicated, nothing from another graph):
    # the nodes, stopped with SIGINT after the recorder died, wrote their final reports.
    published: dict[str, int] = {}
    for name in ("transmitter_channel", "receiving_aperture", "photodetector_feedback", "hinf_controller"):
        node_report = read_report(run_dir / f"{name}.json")
        assert node_report is not None, f"{name} wrote no report: it was not stopped cleanly"
        for key, n in node_report["published"].items():
            published[KEY_TOPICS[key]] = published.get(KEY_TOPICS[key], 0) + n
    for topic, n in counts.items():
        assert n <= published.get(topic, 0), (topic, n, published)

    # A finished, indexed bag now: both our reader and rosbags read the same counts and values.
    data = read_bag(bag)
    assert {t: len(d) for t, d in data.topics.items() if len(d)} == {t: n for t, n in counts.items() if n}
    rb_counts, rb_values = _rosbags_counts_and_values(bag, "/fso/pointing_error")
    assert {t: n for t, n in rb_counts.items() if n} == {t: n for t, n in counts.items() if n}
    np.testing.assert_array_equal(np.asarray(rb_values), data.topics["/fso/pointing_error"].values)

    # Nothing reordered, duplicated or corrupted: the recovered prefix is the reference simulation's.
    scenario = load_scenario(PAPER)
    n_max = max(len(data.topics[t]) for t in ("/fso/pointing_error", "/fso/beam_position",
                                               "/fso/aperture_position", "/fso/control"))
    ref = simulate(scenario, steps=n_max, seed=scenario.seed, record=True).traces
    for topic, column in (("/fso/pointing_error", "pointing_error"), ("/fso/beam_position", "beam_position"),
                          ("/fso/aperture_position", "aperture_position"), ("/fso/control", "control")):
        values = data.topics[topic].values
        assert_allclose(values, ref[column][: values.size, 0], rtol=0, atol=1e-9,
                        err_msg=f"{topic}: recovered {counts}, last report {last_report['received']}")
        assert bool(np.all(np.diff(data.topics[topic].log_time_ns) >= 0)), topic


# ----------------------------------------------------------------------------------------------
# 2.-4. fso replay into a standalone recorder
# ----------------------------------------------------------------------------------------------

def _make_bag(directory: Path, series: dict[str, tuple[np.ndarray, np.ndarray]]) -> None:
    """A bag of ``topic -> (log times ns, values)``; publish time = log time - 1 ms."""
    merged = sorted((int(t), topic, float(v)) for topic, (times, values) in series.items()
                    for t, v in zip(times, values))
    with BagWriter(directory) as writer:
        for topic in series:
            writer.add_topic(topic)
        for t, topic, value in merged:
            writer.write(topic, value, t, t - 1_000_000)


class Recorder:
    """A standalone ``mcap_recorder`` process on a leased domain, with its report file."""

    def __init__(self, tmp: Path, bag: Path, env: dict[str, str]) -> None:
        self.stats = tmp / "recorder.json"
        cmd = [sys.executable, "-m", "fso_ros.nodes.mcap_recorder", "--ros-args", "-p", f"bag_dir:={bag}",
               "-p", f"stats_file:={self.stats}"]
        self.log = open(tmp / "recorder.log", "w", encoding="utf-8")
        self.process = subprocess.Popen(cmd, cwd=REPO, env=env, stdout=self.log, stderr=subprocess.STDOUT,
                                        text=True)

    def received(self) -> dict[str, int]:
        report = read_report(self.stats)
        return report["received"] if report else {}

    def wait_for(self, expected: dict[str, int], timeout: float = 10.0) -> dict[str, int]:
        """Wait until the report (rewritten every 0.25 s) shows ``expected`` counts (topic -> n)."""
        deadline = time.monotonic() + timeout
        while True:
            got = {KEY_TOPICS[k]: n for k, n in self.received().items() if n}
            if got == expected or time.monotonic() > deadline:
                return got
            time.sleep(0.1)

    def interrupt(self) -> int:
        self.process.send_signal(signal.SIGINT)
        code = self.process.wait(timeout=15)
        self.log.close()
        return code

    def close(self) -> None:
        _stop(self.process)
        self.log.close()


@pytest.fixture
def domain(no_leftovers: Path):
    """A leased domain id and the environment of its processes (ROS logs in the tmp dir)."""
    lease = choose_free_domain_id()
    env = ros_environment(lease.domain_id)
    env["ROS_LOG_DIR"] = str(no_leftovers / "ros_logs")
    try:
        yield env
    finally:
        lease.release()


def _published_counts(replay_stderr: str) -> dict[str, int]:
    """The replay node's own count of what it published (its 'shutting down: published {...}' log line)."""
    match = re.search(r"shutting down: published (\{[^}]*\})", replay_stderr)
    assert match, replay_stderr
    return {k: int(v) for k, v in re.findall(r"'([^']+)': (\d+)", match.group(1))}


@pytest.mark.exclusive  # timing assertions: nothing else of the session runs beside it
def test_replay_rate_2_reproduces_values_order_and_timing(no_leftovers: Path, domain: dict[str, str]) -> None:
    n = 300
    period_ns = 10_000_000  # 10 ms: 2.99 s of recording, 1.495 s of replay at rate 2
    k = np.arange(n)
    series = {
        "/fso/beam_position": (T0_NS + k * period_ns, np.sin(0.05 * k) * 1.25 + 1e-12 * k),
        # 3 ms later than the beam samples, so the two topics interleave
        "/fso/aperture_position": (T0_NS + 3_000_000 + k * period_ns, -np.cos(0.031 * k) * 0.75 - 1e-300),
    }
    original = no_leftovers / "original"
    _make_bag(original, series)
    rerecorded = no_leftovers / "rerecorded"
    recorder = Recorder(no_leftovers, rerecorded, domain)
    try:
        replay = _fso("replay", str(original), "--rate", "2", "--topics", *series, env=domain, timeout=60)
        assert replay.returncode == 0, replay.stderr
        assert _published_counts(replay.stderr) == {t: n for t in series}
        assert recorder.wait_for({t: n for t in series}) == {t: n for t in series}
        assert recorder.interrupt() == 0
    finally:
        recorder.close()
    data = read_bag(rerecorded)
    assert {t: len(d) for t, d in data.topics.items() if len(d)} == {t: n for t in series}

    # values: exactly the originals, in order (reliable QoS, one publisher per topic)
    for topic, (_, values) in series.items():
        np.testing.assert_array_equal(data.topics[topic].values, values, err_msg=topic)

    # Timing. Receive time of every message relative to the first one, against its recorded
    # offset divided by the rate: error_i = (t_i - t_0) - (o_i - o_0) / 2.
    orig_t = np.concatenate([series[t][0] for t in series])
    new_t = np.concatenate([data.topics[t].log_time_ns for t in series])
    order = np.argsort(orig_t, kind="stable")
    orig_t, new_t = orig_t[order], new_t[order]
    error = (new_t - new_t[0]) / 1e9 - (orig_t - orig_t[0]) / 2 / 1e9
    abs_ms = np.abs(error) * 1e3
    # the same without the first message as reference: offset by the median instead
    jitter_ms = np.abs(error - np.median(error)) * 1e3
    half = orig_t.size // 2
    slope = float(np.median((new_t[half:] - new_t[:half]) / (orig_t[half:] - orig_t[:half])))
    span_orig = (orig_t[-1] - orig_t[0]) / 1e9
    span_new = (new_t.max() - new_t.min()) / 1e9
    print(f"replay timing error vs first message [ms]: median {np.median(abs_ms):.3f}, "
          f"p95 {np.percentile(abs_ms, 95):.3f}, max {abs_ms.max():.3f}; vs median offset: median "
          f"{np.median(jitter_ms):.3f}, p95 {np.percentile(jitter_ms, 95):.3f}, max {jitter_ms.max():.3f}; "
          f"rate {1 / slope:.5f}; span {span_new:.4f} s for {span_orig / 2:.4f} s")
    # Errors come from the replay's 0.5 ms polling timer, scheduling delays of the replay's
    # Python thread and of Fast DDS's threads on two busy cores (a stalled replay catches up
    # with a burst), and the first message's own delay (its first publish is slower). Measured
    # over ~50 runs with 4-8 runnable processes per core: median 0.1-5 ms, p95 0.2-31 ms, rate
    # within 0.4 %. Without the settle time before the first message (bag_replay.MATCH_SETTLE_S),
    # 3 of 20 runs received the first message 84-143 ms late, which shifts every offset.
    assert abs(slope * 2 - 1) < 0.01, slope  # the rate: 2, within 1 %
    assert np.median(abs_ms) < 8.0, abs_ms  # a late first message (or start) shows here
    assert np.percentile(jitter_ms, 95) < 50.0, jitter_ms  # no bursts (coarse polling, stalls)
    # the replay took half the recorded duration
    assert 0.7 * span_orig / 2 <= span_new <= 1.3 * span_orig / 2, (span_new, span_orig)


def test_replay_rejects_bad_input_with_one_line(no_leftovers: Path, domain: dict[str, str]) -> None:
    original = no_leftovers / "original"
    _make_bag(original, {"/fso/control": (T0_NS + np.arange(5) * 1_000_000, np.arange(5.0))})

    missing = _fso("replay", str(no_leftovers / "nonexistent"), env=domain)
    assert missing.returncode == 5, missing
    assert len(missing.stderr.strip().splitlines()) == 1, missing.stderr
    assert "nonexistent" in missing.stderr and "Traceback" not in missing.stderr

    rate = _fso("replay", str(original), "--rate", "0", env=domain)
    assert rate.returncode == 2, rate
    assert len(rate.stderr.strip().splitlines()) == 1, rate.stderr
    assert "--rate" in rate.stderr and "Traceback" not in rate.stderr

    topic = _fso("replay", str(original), "--topics", "/fso/no_such_topic", env=domain)
    assert topic.returncode == 5, topic
    assert len(topic.stderr.strip().splitlines()) == 1, topic.stderr
    assert "/fso/no_such_topic" in topic.stderr and "Traceback" not in topic.stderr, topic.stderr
    assert "/fso/control" in topic.stderr  # and says what the bag has


def test_recorder_ctrl_c_finalises_what_replay_published(no_leftovers: Path, domain: dict[str, str]) -> None:
    # three topics at 1 kHz for 0.8 s: 2,400 messages, more than one 1,525-message chunk
    n = 800
    k = np.arange(n)
    series = {
        "/fso/pointing_error": (T0_NS + k * 1_000_000, np.linspace(-3.0, 3.0, n)),
        "/fso/control": (T0_NS + 200_000 + k * 1_000_000, k * 0.5),
        "/fso/irradiance": (T0_NS + 400_000 + k * 1_000_000, np.exp(-0.01 * k)),
    }
    original = no_leftovers / "original"
    _make_bag(original, series)
    rerecorded = no_leftovers / "rerecorded"
    recorder = Recorder(no_leftovers, rerecorded, domain)
    try:
        replay = _fso("replay", str(original), env=domain, timeout=60)  # every topic of the bag
        assert replay.returncode == 0, replay.stderr
        published = _published_counts(replay.stderr)
        assert published == {t: n for t in series}
        assert recorder.wait_for(published) == published
        assert not (rerecorded / "metadata.yaml").exists()  # still recording
        assert recorder.interrupt() == 0
    finally:
        recorder.close()
    assert (rerecorded / "metadata.yaml").is_file()
    log = (no_leftovers / "recorder.log").read_text()
    assert "bag finalised" in log and "Traceback" not in log, log
    # complete as it is: nothing for recovery to do
    assert recover_bag(rerecorded).action == "none"
    data = read_bag(rerecorded)
    counts = {t: len(d) for t, d in data.topics.items() if len(d)}
    assert counts == published
    meta_counts = {entry["topic_metadata"]["name"]: entry["message_count"]
                   for entry in data.metadata["topics_with_message_count"] if entry["message_count"]}
    assert meta_counts == published
    rb_counts, rb_values = _rosbags_counts_and_values(rerecorded, "/fso/pointing_error")
    assert {t: c for t, c in rb_counts.items() if c} == published
    np.testing.assert_array_equal(rb_values, series["/fso/pointing_error"][1])
    for topic, (_, values) in series.items():
        np.testing.assert_array_equal(data.topics[topic].values, values, err_msg=topic)


# ----------------------------------------------------------------------------------------------
# 5. A full disk and an error while finalising: exit 5, and a bag that recovery rebuilds
# ----------------------------------------------------------------------------------------------

#: Largest file the graph may write in the disk-full test (RLIMIT_FSIZE, inherited by every child):
#: above Fast DDS's 512 KiB shared-memory segments, below the ~2.1 MB bag of 5,040 steps.
FILE_LIMIT = 1_000_000


def _limit_file_size() -> None:
    resource.setrlimit(resource.RLIMIT_FSIZE, (FILE_LIMIT, FILE_LIMIT))


def _reference_prefix(values: np.ndarray, column: str) -> None:
    scenario = load_scenario(PAPER)
    ref = simulate(scenario, steps=values.size, seed=scenario.seed, record=True).traces
    assert_allclose(values, ref[column][: values.size, 0], rtol=0, atol=1e-9)


def test_disk_full_mid_run_is_exit_5_and_the_bag_is_recovered(no_leftovers: Path) -> None:
    # Without root: a file size limit makes every write past FILE_LIMIT fail (EFBIG; Python ignores
    # SIGXFSZ), the same path as ENOSPC. Measured once on a real 2 MiB tmpfs (unshare -rm): exit 5,
    # the file kept 2,093,913 bytes = all 35,280 messages, and `recover --out` rebuilt them.
    run_dir = no_leftovers / "run"
    bag = no_leftovers / "bag"
    cmd = [sys.executable, "-m", "fso_ros.launch", "--params", str(PAPER), "--run-dir", str(run_dir),
           "--steps", "5040", "--bag", str(bag)]
    proc = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, timeout=240,
                          preexec_fn=_limit_file_size)
    assert proc.returncode == 5, proc.stderr
    assert "Traceback" not in proc.stderr and len(proc.stderr.strip().splitlines()) == 1, proc.stderr
    assert "File too large" in proc.stderr and f"fso bag recover {bag}" in proc.stderr, proc.stderr
    report = read_report(run_dir / "mcap_recorder.json")
    assert report is not None and report["final"] and not report["bag_finalised"]
    assert "File too large" in report["bag_error"]
    path = bag / "bag_0.mcap"
    assert not (bag / "metadata.yaml").exists()
    assert path.stat().st_size <= FILE_LIMIT
    in_file = report["messages_in_file"]
    assert 0 < in_file < sum(report["received"].values())

    out = no_leftovers / "rebuilt"
    before = path.read_bytes()
    result = _fso("bag", "recover", str(bag), "--out", str(out), "--json")
    assert result.returncode == 0, result.stderr
    recovered = json.loads(result.stdout)
    assert recovered["action"] == "rebuilt" and recovered["out"] == str(out)
    assert recovered["total"] == in_file  # exactly what the recorder said is in the file
    assert recovered["skipped"] == []
    assert path.read_bytes() == before and sorted(p.name for p in bag.iterdir()) == ["bag_0.mcap"]
    data = read_bag(out)
    assert data.message_count == in_file
    for topic, column in (("/fso/pointing_error", "pointing_error"), ("/fso/control", "control")):
        _reference_prefix(data.topics[topic].values, column)


def test_error_while_finalising_is_exit_5_and_the_bag_is_recovered(no_leftovers: Path) -> None:
    # A directory where the recorder's temporary metadata.yaml goes makes the last step of close() fail
    # with a real I/O error (EISDIR) after the MCAP file is complete. 1,500 steps: the directory is made
    # within ~0.3 s of the first recorded sample, and the run lasts over 1.3 s (lockstep runs at most
    # ~1,100 steps/s here).
    run_dir = no_leftovers / "run"
    bag = no_leftovers / "bag"
    steps = 1500
    launcher = subprocess.Popen(
        [sys.executable, "-m", "fso_ros.launch", "--params", str(PAPER), "--run-dir", str(run_dir),
         "--steps", str(steps), "--bag", str(bag)], cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
        text=True)
    try:
        started = wait_for_report(launcher, run_dir / "mcap_recorder.json",
                                  lambda r: r["received"].get("control", 0) > 0, timeout_s=90, poll_s=0.05)
        assert started is not None
        (bag / ".metadata.yaml.tmp").mkdir()
        out, err = launcher.communicate(timeout=120)
    finally:
        if launcher.poll() is None:
            launcher.kill()
            launcher.communicate()
    assert launcher.returncode == 5, err
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1, err
    assert "metadata.yaml" in err and "the recorder ended with exit status 5" in err, err
    assert f"`fso bag recover {bag}` to write metadata.yaml" in err, err
    report = read_report(run_dir / "mcap_recorder.json")
    assert report is not None and report["final"] and not report["bag_finalised"]
    (bag / ".metadata.yaml.tmp").rmdir()
    result = _fso("bag", "recover", str(bag), "--json")
    assert result.returncode == 0, result.stderr
    recovered = json.loads(result.stdout)
    assert recovered["action"] == "metadata"
    assert recovered["total"] == report["messages_written"] == 7 * steps  # 7 topics (ideal link) x steps
    assert read_bag(bag).message_count == 7 * steps


def test_early_interrupt_does_not_claim_a_bag(no_leftovers: Path) -> None:
    run_dir = no_leftovers / "run"
    bag = no_leftovers / "bag"
    launcher = start_endless_launch(run_dir, bag)
    try:
        deadline = time.monotonic() + 60
        while not run_dir.exists() and time.monotonic() < deadline:  # the launcher is about to start nodes
            time.sleep(0.01)
        assert run_dir.exists()
        time.sleep(0.05)
        launcher.send_signal(signal.SIGINT)
        out, err = launcher.communicate(timeout=60)
    finally:
        if launcher.poll() is None:
            launcher.kill()
            launcher.communicate()
    assert launcher.returncode == 130, err
    assert "Traceback" not in err, err
    print(f"early interrupt: {err.strip()}")
    # what the message says about the bag is what is on disk
    if not bag.exists() or not any(bag.glob("*.mcap")):
        assert "no bag was written" in err and "finalised" not in err, err
    else:  # the recorder was fast enough to create it: then it finalised it
        assert f"bag finalised in {bag} ({read_bag(bag).message_count} messages)" in err, err
