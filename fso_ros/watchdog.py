"""The launcher's watchdog: which node of a running graph has stalled (pure; no ROS import).

Every node process rewrites its report file every ``report_period_s`` (0.25 s) from the loop that
serves its samples, in both modes: in real time the report timer is served between slots by the
periodic loop, in lockstep by the executor that also runs the sample callbacks. A report file that
stands still for longer than ``run.watchdog_s`` therefore means that this process stopped serving
its samples — stopped (SIGSTOP), hung, or starved of CPU — whatever its peers do. The nodes left
waiting on it keep rewriting their reports, so they are not named: the watchdog names the root
cause, the node whose own loop stopped, not the ones whose inputs stopped arriving.

It arms per node after the node's first input of the run (its first received message, or its
first served slot for a node without inputs), so start-up (imports, the design) never counts, and
it disarms once the node reports its run done.

A stall is named only once it is confirmed (:class:`StallConfirmation`): seen again at least
:data:`CONFIRM_PERIODS` of the node's report periods later, or at once if the node's process is
stopped. A pause of the whole host (every process descheduled) also stops the reports of the
healthy nodes, and the launcher, resumed with them, may look before they have written again; they
write within one report period of resuming, a stopped node does not.

When one of the stalled nodes' processes is stopped (its state in ``/proc``: ``T``, a SIGSTOP or a
job-control stop; ``t``, a debugger), that node is the root cause (:func:`root_causes`): the others,
whose processes still run, are listed after it with their states, not blamed. In CI, peers of a
stopped node twice went without a report for as long as it did (the transmitter and the controller
1.0–1.1 s; the recorder 1.5 s beside the stopped node's 1.4 s), so the report files alone could not
tell the cause from the consequences. Why those peers paused is not known (it was not reproduced
outside CI).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping

#: A report file may stand still for this many of its own periods before the node counts as stalled,
#: whatever ``run.watchdog_s`` says (a node that reports rarely, e.g. a recorder with a long flush period).
MIN_PERIODS_STILL = 2.0

#: Process states (``/proc/<pid>/stat``) of a process that is stopped: by a signal, by a tracer.
STOPPED_STATES = frozenset("Tt")

#: What the other process states say of a node that went without a report (``/proc/<pid>/stat``).
RUNNING_STATES = {
    "R": "is running (state R): busy in one call, or starved of CPU",
    "S": "is sleeping (state S): waiting on something that does not come (a lock, the middleware): hung",
    "D": "is in an uninterruptible wait (state D): blocked in the kernel, e.g. on disk I/O",
}

#: A stall is confirmed when it is seen again this many of the node's report periods after it was
#: first seen: a node that was only paused with the host has rewritten its report by then.
CONFIRM_PERIODS = 1.2


@dataclass(frozen=True)
class Stall:
    """A node whose report file stood still for ``still_s`` seconds (more than ``limit_s``); it
    rewrites the file every ``report_period_s`` while it runs."""

    node: str
    pid: int | None
    still_s: float
    limit_s: float
    report_period_s: float = 0.0

    def describe(self, process_state: str | None = None) -> str:
        """The watchdog's sentence for this node; ``process_state``: its state letter in ``/proc``."""
        pid = f" (pid {self.pid})" if self.pid is not None else ""
        why = (f"its process is stopped (state {process_state}: SIGSTOP, a job-control stop or a debugger)"
               if process_state in STOPPED_STATES else
               f"its process {RUNNING_STATES[process_state]}" if process_state in RUNNING_STATES else
               "it is stopped, hung or starved of CPU")
        return (f"node '{self.node}'{pid} stopped serving its samples: no progress report for {self.still_s:.1f} s "
                f"(run.watchdog_s = {self.limit_s:g} s); {why}")


def armed(report: Mapping[str, Any] | None) -> bool:
    """Whether the watchdog watches a node with this report: started, not done, not stopping on an
    error of its own (``stopping_on_error``: it ends with that error), and it had an input (a
    received message) or, without inputs, served a slot."""
    if not report or not report.get("started") or report.get("done") or report.get("stopping_on_error"):
        return False
    received = report.get("received") or {}
    return sum(int(n or 0) for n in received.values()) > 0 or int(report.get("periods_served") or 0) > 0


def stalls(reports: Mapping[str, tuple[Mapping[str, Any] | None, float | None, int | None]], now: float,
           watchdog_s: float) -> list[Stall]:
    """The armed nodes whose report file stood still for longer than their limit.

    Parameters
    ----------
    reports
        node name -> (its last report, the report file's modification time, its pid); times on the
        same clock as ``now`` (the file system's: ``time.time()``).
    now
        The current time.
    watchdog_s
        ``run.watchdog_s``: the longest a node may go without serving its samples.
    """
    found = []
    for name, (report, mtime, pid) in reports.items():
        if mtime is None or not armed(report):
            continue
        assert report is not None
        period = float(report.get("report_period_s") or 0.0)
        limit = max(watchdog_s, MIN_PERIODS_STILL * period)
        still = now - mtime
        if still > limit:
            found.append(Stall(name, pid, still, limit, period))
    return found


class StallConfirmation:
    """The stalls seen at successive checks that lasted :data:`CONFIRM_PERIODS` report periods.

    :meth:`confirmed` takes each check's :func:`stalls` and returns those of nodes found stalled at
    every check since one at least ``CONFIRM_PERIODS`` report periods ago (the launcher's clock): a node
    whose report moved again in between starts over.
    """

    def __init__(self) -> None:
        self._first_seen: dict[str, float] = {}

    def confirmed(self, found: list[Stall], now: float,
                  process_states: Mapping[str, str | None] | None = None) -> list[Stall]:
        """The stalls of ``found`` (one check's :func:`stalls`, at ``now``) that are confirmed; those of
        nodes whose processes are stopped (``process_states`` in :data:`STOPPED_STATES`) at once: a stopped
        process does not resume by itself."""
        states = process_states or {}
        names = {stall.node for stall in found}
        self._first_seen = {name: t for name, t in self._first_seen.items() if name in names}
        out = []
        for stall in found:
            first = self._first_seen.setdefault(stall.node, now)
            if states.get(stall.node) in STOPPED_STATES or now - first >= CONFIRM_PERIODS * stall.report_period_s:
                out.append(stall)
        return out


def root_causes(stalled: list[Stall], process_states: Mapping[str, str | None]) -> tuple[list[Stall], list[Stall]]:
    """Split confirmed stalls into (causes, still too): if the process of any stalled node is stopped
    (``process_states[node]`` in :data:`STOPPED_STATES`), those nodes are the causes and the others
    are listed as still too; otherwise every stalled node is a cause."""
    stopped = [stall for stall in stalled if process_states.get(stall.node) in STOPPED_STATES]
    if not stopped:
        return list(stalled), []
    return stopped, [stall for stall in stalled if stall not in stopped]


def process_state(pid: int | None) -> str | None:
    """The state letter of process ``pid`` (``/proc/<pid>/stat``, Linux), or None if unknown."""
    if pid is None:
        return None
    try:
        text = Path(f"/proc/{pid}/stat").read_text(encoding="ascii", errors="replace")
    except OSError:
        return None
    # "pid (comm) S ...": comm may contain spaces and parentheses, the state follows the last ')'
    fields = text[text.rfind(")") + 1:].split()
    return fields[0] if fields else None


def watchdog_message(stalled: list[Stall], process_states: Mapping[str, str | None]) -> str:
    """The watchdog's line: each root cause (:func:`root_causes`), then the nodes still beside it."""
    causes, beside = root_causes(stalled, process_states)
    text = "; ".join(stall.describe(process_states.get(stall.node)) for stall in causes)
    if beside:
        names = ", ".join(f"{stall.node} ({stall.still_s:.1f} s, state {process_states.get(stall.node) or '?'})"
                          for stall in beside)
        text += (f"; also without a new report meanwhile, with their processes running (waiting on it, or "
                 f"starved): {names}")
    return text
