"""The launcher's watchdog (issue 12): a node that stops serving its samples is named, exit 6.

Unit tests of :mod:`fso_ros.watchdog` on synthetic reports, then real graphs in which one node
process is stopped with SIGSTOP: the launcher must name that node (the root cause, not the nodes
left waiting on it; they may be listed after it, never blamed) within 2 s and end the run with exit 6,
and the recorder's bag is finalised.
"""

from __future__ import annotations

import json
import signal
import subprocess
import time
from pathlib import Path

import pytest

from fso_testutil import launcher_child, read_report, start_endless_launch, wait_for_report
from fso_ros.watchdog import (CONFIRM_PERIODS, MIN_PERIODS_STILL, RUNNING_STATES, StallConfirmation, armed,
                              process_state, root_causes, stalls, watchdog_message)


# The graphs launched here need the controller's certified gain, not a test of its design: the session's
# design cache (conftest.py).
pytestmark = pytest.mark.usefixtures("shared_design_cache")

def _report(**fields: object) -> dict[str, object]:
    base: dict[str, object] = {"started": True, "done": False, "received": {"control": 5}, "report_period_s": 0.25}
    base.update(fields)
    return base


def test_armed_after_the_first_input_and_until_done() -> None:
    assert not armed(None)
    assert not armed(_report(started=False))
    assert not armed(_report(received={"control": 0}))  # started, no input yet: start-up never counts
    assert armed(_report())
    assert armed(_report(received={}, periods_served=3))  # a source without inputs: its first slot
    assert not armed(_report(done=True))
    # stopping on its own error (a foreign writer found): it waits up to 2 s for its peers' acknowledgements
    assert not armed(_report(stopping_on_error="2 writers are matched to this node's subscription of /fso/control"))


def test_only_the_node_whose_report_stands_still_is_named() -> None:
    now = 1000.0
    found = stalls({"a": (_report(), now - 1.2, 11), "b": (_report(), now - 0.3, 12),
                    "c": (_report(received={"x": 0}), now - 50.0, 13), "d": (_report(), None, 14)},
                   now, watchdog_s=1.0)
    assert [(s.node, s.pid) for s in found] == [("a", 11)]
    assert found[0].still_s == pytest.approx(1.2)
    assert "node 'a' (pid 11)" in found[0].describe() and "run.watchdog_s = 1 s" in found[0].describe()


def test_a_node_reporting_rarely_gets_its_own_periods() -> None:
    now = 1000.0
    slow = _report(report_period_s=2.0)  # e.g. a recorder with flush_period_s = 2
    assert stalls({"r": (slow, now - 3.9, 1)}, now, 1.0) == []
    assert [s.limit_s for s in stalls({"r": (slow, now - 4.1, 1)}, now, 1.0)] == [MIN_PERIODS_STILL * 2.0]


def test_a_pause_of_the_whole_host_names_only_the_node_that_stays_stopped() -> None:
    # Synthetic report files around a host-wide pause of 1.05 s (what CI once saw: three nodes named): the
    # node "stopped" wrote last just before the pause and never again; "peer" and "other" wrote just before
    # the pause too, and again 0.1 s after it ended. The launcher looks every 0.2 s from the pause's end.
    period, limit = 0.25, 1.0
    pause_end = 1000.0 + 1.05
    last_write = {"stopped": 1000.0, "peer": 1000.01, "other": 1000.02}
    confirmation = StallConfirmation()
    named: list[list[str]] = []
    for look in range(6):
        now = pause_end + 0.2 * look
        mtimes = {n: (t if n == "stopped" or now < pause_end + 0.1 else pause_end + 0.1) for n, t in last_write.items()}
        found = stalls({n: (_report(report_period_s=period), mtimes[n], None) for n in last_write}, now, limit)
        if look == 0:  # what the watchdog named before the confirmation: every node of the pause
            assert sorted(s.node for s in found) == ["other", "peer", "stopped"]
        named.append(sorted(s.node for s in confirmation.confirmed(found, now)))
    # confirmed at the first look at least CONFIRM_PERIODS report periods after the first sighting
    first_named = next(i for i, n in enumerate(named) if n)
    assert 0.2 * first_named >= CONFIRM_PERIODS * period > 0.2 * (first_named - 1)
    assert all(n in ([], ["stopped"]) for n in named) and named[-1] == ["stopped"], named


def test_a_stall_that_ends_before_its_confirmation_is_never_named() -> None:
    confirmation = StallConfirmation()
    now = 1000.0
    stall = stalls({"a": (_report(), now - 1.1, 1)}, now, 1.0)
    assert len(stall) == 1 and confirmation.confirmed(stall, now) == []
    assert confirmation.confirmed([], now + 0.2) == []  # it wrote again
    # stalled again later: the confirmation starts over from this sighting
    assert confirmation.confirmed(stall, now + 0.4) == []
    assert StallConfirmation().confirmed(stall, now, {"a": "T"}) == stall  # stopped: at once
    assert StallConfirmation().confirmed(stall, now, {"a": "S"}) == []  # running: confirmed later
    confirm_s = CONFIRM_PERIODS * 0.25
    assert confirmation.confirmed(stall, now + 0.4 + confirm_s - 0.01) == []
    assert confirmation.confirmed(stall, now + 0.4 + confirm_s + 0.01) == stall


def test_a_stopped_process_is_the_root_cause_and_its_running_peers_are_not_blamed() -> None:
    now = 1000.0
    found = stalls({"victim": (_report(), now - 1.4, 11), "recorder": (_report(), now - 1.5, 12),
                    "peer": (_report(), now - 0.1, 13)}, now, 1.0)
    assert [s.node for s in found] == ["victim", "recorder"]
    causes, beside = root_causes(found, {"victim": "T", "recorder": "S"})
    assert [s.node for s in causes] == ["victim"] and [s.node for s in beside] == ["recorder"]
    line = watchdog_message(found, {"victim": "T", "recorder": "S"})
    cause, _, rest = line.partition("; also without a new report meanwhile")
    assert "node 'victim' (pid 11)" in cause and "state T" in cause and "recorder" not in cause, line
    assert "recorder (1.5 s, state S)" in rest and "node 'recorder'" not in rest, line
    # no stopped process (a hung node, a starved host): every stalled node is a cause, named as such
    assert root_causes(found, {"victim": "S", "recorder": None}) == (found, [])
    assert "node 'recorder'" in watchdog_message(found, {}) and "also without" not in watchdog_message(found, {})
    # a running process's state says what it does: a sleeping one waits (hung), a D one is blocked in the kernel
    assert "state S): waiting" in watchdog_message(found, {"victim": "S"})
    assert "state D): blocked in the kernel" in watchdog_message(found, {"recorder": "D"})
    assert "stopped, hung or starved" in watchdog_message(found, {"victim": None})
    assert root_causes(found, {"victim": "t", "recorder": "T"}) == (found, [])  # two stopped: both causes


def test_process_state_reads_a_stopped_and_a_running_process() -> None:
    child = subprocess.Popen(["sleep", "30"])
    try:
        # A process just started may read D while exec pages the binary in (seen on the CI host): it is
        # running all the same. What matters is that it never reads as stopped.
        assert process_state(child.pid) in RUNNING_STATES
        child.send_signal(signal.SIGSTOP)
        deadline = time.monotonic() + 5.0
        while process_state(child.pid) != "T" and time.monotonic() < deadline:
            time.sleep(0.01)
        assert process_state(child.pid) == "T"
    finally:
        child.kill()
        child.wait()
    assert process_state(child.pid) is None and process_state(None) is None  # reaped: no /proc entry


@pytest.mark.exclusive  # timing assertions: nothing else of the session runs beside it
@pytest.mark.parametrize("mode,victim", [("realtime", "hinf_controller"), ("lockstep", "photodetector_feedback")])
def test_a_stopped_node_is_named_within_2_s(no_leftovers: Path, mode: str, victim: str) -> None:
    run_dir, bag = no_leftovers / "run", no_leftovers / "bag"
    launcher = start_endless_launch(run_dir, bag, mode=mode)
    try:
        report = wait_for_report(launcher, run_dir / f"{victim}.json",
                                 lambda r: sum(r["received"].values()) > 2000, timeout_s=90)
        assert report is not None, "the loop never ran"
        process = launcher_child(launcher, f"fso_ros.nodes.{victim}")
        assert process is not None
        process.send_signal(signal.SIGSTOP)
        stopped_at = time.monotonic()
        # the watchdog's line comes before the graph is stopped; read stderr line by line
        assert launcher.stderr is not None
        line = launcher.stderr.readline()
        named_after = time.monotonic() - stopped_at
        rest_out, rest_err = launcher.communicate(timeout=60)
    finally:
        if launcher.poll() is None:
            launcher.kill()
            launcher.wait()
    # the root cause only: the stopped node is named as the cause; a peer may be listed after it as
    # having gone without a report meanwhile (CI: the recorder, 1.5 s), never blamed
    cause, _, beside = line.partition("; also without a new report meanwhile")
    assert "watchdog" in cause and f"node '{victim}'" in cause and "its process is stopped (state T" in cause, line
    others = {"transmitter_channel", "receiving_aperture", "photodetector_feedback", "hinf_controller",
              "mcap_recorder"} - {victim}
    assert not any(name in cause for name in others) and "node '" not in beside, line
    assert named_after < 2.0, named_after
    assert launcher.returncode == 6, rest_err
    assert "Traceback" not in rest_err
    # the stopped node was resumed and stopped cleanly, and the bag was finalised
    assert (read_report(run_dir / f"{victim}.json") or {}).get("final"), rest_err
    assert (bag / "metadata.yaml").exists()
    recorder = json.loads((run_dir / "mcap_recorder.json").read_text())
    assert recorder["bag_finalised"], recorder
