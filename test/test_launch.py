"""The real node graph in separate processes: lockstep equivalence, faults, shutdown, isolation.

Reference values come from the in-process simulator (:func:`fso_ros.simulation.simulate`)
run with the same scenario and seed: the graph must reproduce it to 1e-9 (it does
bit for bit, since every node calls the same step functions on the same streams).
"""

from __future__ import annotations

import json
import math
import signal
import threading
import time
from pathlib import Path
from typing import Callable

import numpy as np
import pytest
from fso_testutil import NORMAL_RUN, NORMAL_SEED, NORMAL_STEPS, PAPER, SharedRun, fso_processes, launcher_child, \
    run_launch, start_endless_launch, wait_for_report
from numpy.testing import assert_allclose

from fso_ros import noise
from fso_ros.bag import read_bag
from fso_ros.config import load_scenario
from fso_ros.simulation import simulate

# The graphs launched here need the controller's certified gain, not a test of its design: the session's
# design cache (conftest.py).
pytestmark = pytest.mark.usefixtures("shared_design_cache")

STEPS = 1200


def _reference(steps: int, seed: int, open_loop: bool, **overrides: object):
    scenario = load_scenario(PAPER, overrides=overrides)
    return simulate(scenario, steps=steps, seed=seed, open_loop=open_loop, record=True).traces


def _sets(overrides: dict[str, object]) -> list[str]:
    out: list[str] = []
    for key, value in overrides.items():
        out += ["--set", f"{key}={value}"]
    return out


@pytest.mark.parametrize("open_loop,overrides", [
    (False, {}),
    (True, {}),
    (False, {"feedback.latency_steps": 5, "feedback.drop_probability": 0.5}),
    # the polled input paths (direct takes, busy polling / a wait set) keep lockstep's guarantees
    (False, {"run.lockstep_inputs": "yield"}),
    (False, {"feedback.latency_steps": 2, "feedback.drop_probability": 0.3, "run.lockstep_inputs": "wait"}),
], ids=["closed", "open", "closed-lossy-link", "closed-polled-yield", "closed-lossy-polled-wait"])
def test_lockstep_equals_reference_simulator(no_leftovers: Path, shared_launch: Callable[..., SharedRun],
                                             open_loop: bool, overrides: dict[str, object]) -> None:
    seed = 7
    if not open_loop and not overrides:
        # the plain closed loop is the normal lockstep run (3,000 steps, seed 7), shared with the QoS and
        # no-false-alarm tests
        run = shared_launch(*NORMAL_RUN["lockstep"])
        code, summary, stderr, bag = run.code, run.summary, run.stderr, run.bag
        steps, seed = NORMAL_STEPS, NORMAL_SEED
    else:
        bag = no_leftovers / "bag"
        steps = STEPS
        args = ["--steps", str(steps), "--seed", str(seed), "--bag", str(bag), *_sets(overrides)]
        if open_loop:
            args.append("--open-loop")
        code, summary, stderr = run_launch(no_leftovers, *args)
    assert code == 0, stderr
    ref = _reference(steps, seed, open_loop, **overrides)
    data = read_bag(bag)
    for topic, column in (("/fso/pointing_error", "pointing_error"), ("/fso/beam_position", "beam_position"),
                          ("/fso/aperture_position", "aperture_position"), ("/fso/control", "control")):
        values = data.topics[topic].values
        assert values.size == steps, topic
        assert_allclose(values, ref[column][:, 0], rtol=0, atol=1e-9, err_msg=topic)
    # irradiance: same function, same inputs; the node evaluates one sample at a time, the reference a
    # whole trace (different summation blocking: relative differences ~1e-12 on values down to 1e-120)
    assert_allclose(data.topics["/fso/irradiance"].values, ref["irradiance"][:, 0], rtol=1e-9, atol=1e-15)
    # the launcher's own statistics are those of the exchanged messages
    y = ref["pointing_error"][:, 0]
    assert summary["steps"] == steps
    assert_allclose(summary["pointing_error"]["var"], y.var(), rtol=1e-12)
    assert_allclose(summary["pointing_error"]["max"], y.max(), rtol=0, atol=0)
    # nothing lost: the bag holds every published message of every topic
    for key, n in summary["published"].items():
        assert summary["recorded"][key] == n, key
    if "feedback.drop_probability" in overrides:
        q = float(overrides["feedback.drop_probability"])
        latency = int(overrides["feedback.latency_steps"])
        uniforms = noise.stream(seed, noise.FEEDBACK_STREAM, 0).random(steps)
        lost = uniforms < q
        assert summary["dropped_feedback"] == int(lost.sum())
        # a sample k is delivered at step k + latency unless lost; the last `latency` are still in flight
        delivered = int((~lost[: steps - latency]).sum())
        assert data.topics["/fso/feedback/beam_position"].values.size == delivered
        assert summary["held_measurements"] == steps - delivered


@pytest.mark.exclusive  # timing assertions: nothing else of the session runs beside it
def test_sigkill_of_a_node_stops_the_graph(no_leftovers: Path) -> None:
    run_dir = no_leftovers / "run"
    bag = no_leftovers / "bag"
    launcher = start_endless_launch(run_dir, bag)
    try:
        # the loop is running and recorded
        wait_for_report(launcher, run_dir / "mcap_recorder.json",
                        lambda r: r["received"].get("control", 0) > 500, timeout_s=60)
        victim = launcher_child(launcher, "fso_ros.nodes.photodetector_feedback")
        assert victim is not None, "the photodetector never started"
        assert launcher.poll() is None
        killed_at = time.monotonic()
        victim.send_signal(signal.SIGKILL)
        out, err = launcher.communicate(timeout=30)
        elapsed = time.monotonic() - killed_at
    finally:
        if launcher.poll() is None:
            launcher.kill()
    assert launcher.returncode == 6, err
    assert "photodetector_feedback" in err and "SIGKILL" in err, err
    assert "Traceback" not in err
    # noticed within a second; stopping the other nodes cleanly takes a little longer
    assert elapsed < 4.0, elapsed
    # the recorder was stopped cleanly: its bag is finalised and holds every message it received
    received = json.loads((run_dir / "mcap_recorder.json").read_text())["received"]
    data = read_bag(bag)
    assert received["control"] > 100
    for key, n in received.items():
        topic = "/fso/" + key.replace("feedback_", "feedback/")
        assert data.topics[topic].values.size == n, topic


@pytest.mark.parametrize("stop", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_ctrl_c_stops_cleanly_and_finalises_the_bag(no_leftovers: Path, stop: signal.Signals) -> None:
    run_dir = no_leftovers / "run"
    bag = no_leftovers / "bag"
    launcher = start_endless_launch(run_dir, bag)
    try:
        # stopped mid-run, once the recorder has more than the 100 samples asserted below
        assert wait_for_report(launcher, run_dir / "mcap_recorder.json",
                               lambda r: r.get("received", {}).get("control", 0) > 150, timeout_s=90,
                               poll_s=0.1) is not None
        launcher.send_signal(stop)
        out, err = launcher.communicate(timeout=30)
    finally:
        if launcher.poll() is None:
            launcher.kill()
    assert launcher.returncode == 130, err
    assert (bag / "metadata.yaml").is_file()
    data = read_bag(bag)
    counts = {t: d.values.size for t, d in data.topics.items()}
    assert counts["/fso/pointing_error"] > 100
    # lockstep: every topic of the loop advanced together (within the few samples in flight)
    assert abs(counts["/fso/beam_position"] - counts["/fso/control"]) <= 2
    # The message says what the bag holds, and every published message that is not in it.
    assert f"bag finalised in {bag} ({data.message_count} messages)" in err, err
    summary = json.loads((run_dir / "summary.json").read_text())
    missing = summary["bag_missing"]
    published = sum(summary["published"].values())
    assert published - data.message_count == sum(missing.values())
    if missing:
        assert f"{sum(missing.values())} published messages are not in it" in err, err
    else:
        assert "not in it" not in err, err


@pytest.mark.exclusive  # timing assertions: nothing else of the session runs beside it
def test_ctrl_c_stops_a_real_time_run_cleanly(no_leftovers: Path) -> None:
    # The real-time loops run in the nodes' main threads, outside any executor: a stop must still end
    # them within a slot, write every node's final report and finalise the bag.
    run_dir = no_leftovers / "run"
    bag = no_leftovers / "bag"
    launcher = start_endless_launch(run_dir, bag, mode="realtime")
    try:
        # on what the assertions below count: in a run's first half second the nodes miss up to half their
        # slots (no control published in a missed one), so 500 periods served can be fewer than 500 controls
        wait_for_report(launcher, run_dir / "hinf_controller.json",
                        lambda r: r.get("published", {}).get("control", 0) > 500, timeout_s=90, poll_s=0.5)
        launcher.send_signal(signal.SIGINT)
        t_stop = time.monotonic()
        out, err = launcher.communicate(timeout=30)
        stop_s = time.monotonic() - t_stop
    finally:
        if launcher.poll() is None:
            launcher.kill()
    assert launcher.returncode == 130, err
    assert stop_s < 10.0
    counts = {t: d.values.size for t, d in read_bag(bag).topics.items()}
    for name in ("transmitter_channel", "receiving_aperture", "photodetector_feedback", "hinf_controller"):
        final = json.loads((run_dir / f"{name}.json").read_text())
        assert final["periods_served"] > 500 and "lateness_p99_ms" in final, final  # a final, not a progress report
        assert not final["done"]
    recorder = json.loads((run_dir / "mcap_recorder.json").read_text())
    # the bag holds what the recorder received, and that is what the nodes published (up to the samples
    # in flight when the stop came)
    assert counts["/fso/control"] == recorder["received"]["control"] > 500
    published = json.loads((run_dir / "hinf_controller.json").read_text())["published"]["control"]
    assert 0 <= published - counts["/fso/control"] <= 5


def test_two_graphs_at_once_never_hear_each_other(no_leftovers: Path) -> None:
    results: dict[int, tuple[int, object, str]] = {}

    def run(seed: int) -> None:
        results[seed] = run_launch(no_leftovers, "--steps", "800", "--seed", str(seed), "--bag",
                                   str(no_leftovers / f"bag{seed}"), name=f"run{seed}")

    threads = [threading.Thread(target=run, args=(seed,)) for seed in (11, 12)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    domains = set()
    for seed in (11, 12):
        code, summary, stderr = results[seed]
        assert code == 0, stderr
        domains.add(summary["domain_id"])
        y = read_bag(no_leftovers / f"bag{seed}").topics["/fso/pointing_error"].values
        ref = _reference(800, seed, False)["pointing_error"][:, 0]
        assert y.size == 800
        assert_allclose(y, ref, rtol=0, atol=1e-9)
    assert len(domains) == 2


def test_bad_parameters_fail_before_any_process_starts(no_leftovers: Path) -> None:
    code, _, stderr = run_launch(no_leftovers, "--steps", "10", "--set", "channel.sigma2=-1")
    assert code == 2
    assert "channel.sigma2" in stderr and "Traceback" not in stderr
    assert not fso_processes(str(no_leftovers))


@pytest.mark.exclusive  # timing assertions: nothing else of the session runs beside it
def test_realtime_mode_runs_and_counts_periods(no_leftovers: Path) -> None:
    bag = no_leftovers / "bag"
    code, summary, stderr = run_launch(no_leftovers, "--mode", "realtime", "--duration", "1.5", "--bag", str(bag))
    assert code == 0, stderr
    assert summary["mode"] == "realtime"
    for name in ("transmitter_channel", "receiving_aperture", "photodetector_feedback", "hinf_controller"):
        report = summary["nodes"][name]
        # one sample per period served; slots the loop jumped over are counted, not silently lost
        assert report["periods_served"] == 1500, report
        assert report["missed_periods"] >= 0 and report["late_periods"] >= 0
        assert 0.0 <= report["lateness_p99_ms"] < 1000.0 * 0.001  # lateness is measured within a period
        slots = report["periods_served"] + report["missed_periods"]
        assert report["on_time_fraction"] == (report["periods_served"] - report["late_periods"]) / slots
        assert sum(n for _, n in report["missed_gaps"]) <= report["missed_periods"]
        # the launcher sent the start only once this node's side of every connection had matched, and the
        # shared epoch is 0.25 s after the send: the start normally arrives before the node's first slot. On
        # a slow host it can arrive later (-371 ms seen in CI): the node then joins at the next slot, and the
        # slots before it are neither served nor missed
        assert report["ready"] and math.isfinite(report["start_margin_ms"]), report
        if report["start_margin_ms"] <= 0.0:
            assert report["first_slot"] >= math.floor(-report["start_margin_ms"] / 1.0), report
    # real time has no lockstep clock: the aperture does not listen to the control
    assert summary["nodes"]["receiving_aperture"]["received"] == {}
    detector = summary["nodes"]["photodetector_feedback"]
    assert 0 <= detector["late_inputs"] <= detector["periods_served"]
    assert summary["steps"] > 0
    assert np.isfinite(summary["pointing_error"]["var"])
    _assert_positions_paired_by_slot(read_bag(bag), detector)


def _assert_positions_paired_by_slot(data, detector: dict) -> None:
    """Real time: every pointing error and relayed measurement is computed from the beam and aperture
    positions of one sample slot, the slot its tag names (ideal link: every pair is relayed at once)."""
    scenario = load_scenario(PAPER)
    topics = data.topics
    y = topics["/fso/pointing_error"].values
    theta_fb, alpha_fb = topics["/fso/feedback/beam_position"].values, topics["/fso/feedback/aperture_position"].values
    tags = topics["/fso/feedback/sample_slot"].values
    # how many slots got their pair is the host's real-time quality (bench/bench_loop.py measures it; 450 of
    # 1,500 were seen in CI on a slow host); 100 pairs are plenty to pin the epoch below
    assert y.size == theta_fb.size == alpha_fb.size == tags.size == detector["published"]["pointing_error"] > 100
    assert np.all(np.diff(tags) >= 1)  # one pair a slot, in slot order
    theta_star = scenario.channel.c_p * scenario.channel.operating_point
    assert_allclose(y, scenario.d * (theta_fb - alpha_fb - theta_star), rtol=0, atol=1e-15)
    # Each relayed position is a recorded source message; one epoch must put both positions of every
    # pair into the slot of its tag: t_publish in [epoch + j dt, epoch + (j + 1) dt) (50 us of slack for
    # the system-to-monotonic clock offset, which the detector reads anew at each message).
    dt_ns = scenario.dt * 1e9
    lower, upper = -np.inf, np.inf
    for source, relayed in (("/fso/beam_position", theta_fb), ("/fso/aperture_position", alpha_fb)):
        recorded = topics[source]
        assert np.unique(recorded.values).size == recorded.values.size  # a value names its message
        order = np.argsort(recorded.values)
        found = order[np.searchsorted(recorded.values, relayed, sorter=order)]
        assert_allclose(recorded.values[found], relayed, rtol=0, atol=0)
        published = recorded.publish_time_ns[found].astype(float)
        lower = max(lower, float(np.max(published - (tags + 1) * dt_ns)))
        upper = min(upper, float(np.min(published - tags * dt_ns)))
    assert lower < upper + 50e3, (lower, upper)


def test_every_child_must_exit_0_with_a_final_report(tmp_path: Path) -> None:
    import subprocess
    import sys

    from fso_ros.launch import Child, Graph

    def child(name: str, code: int, report: dict[str, object] | None) -> Child:
        stats = tmp_path / f"{name}.json"
        if report is not None:
            stats.write_text(json.dumps(report))
        log = tmp_path / f"{name}.log"
        log.write_text("starting\nhinf_controller: error: something at shutdown\n" if code else "fine\n")
        proc = subprocess.Popen([sys.executable, "-c", f"raise SystemExit({code})"])
        proc.wait(timeout=30)
        return Child(name, proc, stats, log)

    graph = Graph.__new__(Graph)
    graph.children = [
        child("transmitter_channel", 0, {"final": True}),
        child("hinf_controller", 1, {"final": True}),
        child("receiving_aperture", 0, {"final": False}),  # a progress report only
        child("photodetector_feedback", 0, None),  # no report at all
    ]
    problems = graph.shutdown_problems()
    assert len(problems) == 3, problems
    assert "node 'hinf_controller'" in problems[0] and "exit status 1 at shutdown" in problems[0]
    assert "something at shutdown" in problems[0]
    assert "node 'receiving_aperture'" in problems[1] and "without its final report" in problems[1]
    assert "node 'photodetector_feedback'" in problems[2] and "without its final report" in problems[2]


_RESTORE_SCRIPT = r'''
import dataclasses, json, os, signal, sys, time
from pathlib import Path
from fso_ros.launch import LaunchOptions, launch

def caller_handler(signum, frame):
    raise RuntimeError("the caller's handler ran")

signal.signal(signal.SIGINT, caller_handler)
signal.signal(signal.SIGTERM, signal.SIG_IGN)
os.environ["ROS_DOMAIN_ID"] = "97"  # the caller's value (not the leased domain)
os.environ.pop("ROS_AUTOMATIC_DISCOVERY_RANGE", None)  # the nodes' environment sets it itself
tmp = Path(sys.argv[1])
options = LaunchOptions(params=Path(sys.argv[2]), steps=40, seed=3, overrides={"feedback.latency_steps": 2})
before = dataclasses.asdict(options)
summary = launch(options)
out = {"steps": summary["steps"], "options_unchanged": dataclasses.asdict(options) == before,
       "run_dir_default": options.run_dir is None, "summary_run_dir": summary["run_dir"],
       "sigint_is_callers": signal.getsignal(signal.SIGINT) is caller_handler,
       "sigterm_is_callers": signal.getsignal(signal.SIGTERM) is signal.SIG_IGN,
       "domain_env": os.environ.get("ROS_DOMAIN_ID"),
       "range_env": os.environ.get("ROS_AUTOMATIC_DISCOVERY_RANGE")}
# Ctrl-C after the launch (e.g. during fso reproduce's analysis) reaches the caller's handler again
signal.signal(signal.SIGINT, signal.default_int_handler)
try:
    os.kill(os.getpid(), signal.SIGINT)
    time.sleep(5)
    out["interrupt"] = "swallowed"
except KeyboardInterrupt:
    out["interrupt"] = "KeyboardInterrupt"
print(json.dumps(out))
'''


def test_launch_restores_signal_handlers_environment_and_options(no_leftovers: Path) -> None:
    import subprocess
    import sys

    proc = subprocess.run([sys.executable, "-c", _RESTORE_SCRIPT, str(no_leftovers), str(PAPER)],
                          capture_output=True, text=True, timeout=240, cwd=no_leftovers)
    assert proc.returncode == 0, proc.stderr[-3000:]
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    assert out["steps"] == 40
    assert out["options_unchanged"] and out["run_dir_default"]
    assert Path(no_leftovers, out["summary_run_dir"]).is_dir()  # the default runs/<stamp> went to the summary
    assert out["sigint_is_callers"] and out["sigterm_is_callers"]
    assert out["domain_env"] == "97" and out["range_env"] is None
    assert out["interrupt"] == "KeyboardInterrupt"


def test_a_dead_childs_error_line_is_quoted_not_its_report_line(tmp_path: Path) -> None:
    """The launcher quotes the child's error line; a later report line that merely names the topic
    pointing_error is not an error (seen in CI: a recorder's integrity error was hidden behind it)."""
    from types import SimpleNamespace

    from fso_ros.launch import _last_log_line

    log = tmp_path / "mcap_recorder.log"
    log.write_text("[INFO] [1.0] [mcap_recorder]: recording 9 topics\n"
                   "[ERROR] [2.0] [mcap_recorder]: 2 writers are matched to /fso/control\n"
                   "mcap_recorder.py: error: 2 writers are matched to /fso/control\n"
                   "[INFO] [3.0] [mcap_recorder]: shutting down: received {'pointing_error': 5}\n", encoding="utf-8")
    assert _last_log_line(SimpleNamespace(log_file=log)) == "mcap_recorder.py: error: 2 writers are matched to /fso/control"
    log.write_text("[INFO] [1.0] [x]: shutting down: received {'pointing_error': 5}\n", encoding="utf-8")
    assert "shutting down" in _last_log_line(SimpleNamespace(log_file=log))  # no error line: the last line
