"""Helpers shared by the tests: paths, leftover-process checks, running the launcher."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import pytest

os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
os.environ.setdefault("RMW_IMPLEMENTATION", "rmw_fastrtps_cpp")

REPO = Path(__file__).resolve().parents[1]
PAPER = REPO / "config" / "paper.yaml"


def fso_processes(marker: str) -> list[Any]:
    """Live processes whose command line contains ``marker`` (e.g. a test's tmp dir)."""
    import psutil

    found = []
    for proc in psutil.process_iter(["pid", "cmdline"]):
        try:
            cmdline = " ".join(proc.info["cmdline"] or [])
        except (psutil.NoSuchProcess, psutil.AccessDenied):
            continue
        if marker in cmdline and proc.pid != os.getpid():
            found.append(proc)
    return found


def assert_no_processes_mention(folder: Path) -> None:
    """Assert that no process mentioning ``folder`` survives (5 s to end); kill any that does."""
    deadline = time.monotonic() + 5.0
    while fso_processes(str(folder)) and time.monotonic() < deadline:
        time.sleep(0.1)
    left = fso_processes(str(folder))
    for proc in left:
        proc.kill()
    assert not left, f"processes left behind: {[p.info['cmdline'] for p in left]}"


@pytest.fixture
def no_leftovers(tmp_path: Path):
    """Yield the test's tmp dir; afterwards assert no process mentioning it survived."""
    yield tmp_path
    assert_no_processes_mention(tmp_path)


#: Arguments of the paper scenario's normal run in each mode, shared by the tests that only read one
#: (``shared_launch(*NORMAL_RUN[mode])``): 3,000 lockstep steps of seed 7, 3 s of real time.
NORMAL_STEPS, NORMAL_SEED = 3000, 7
NORMAL_RUN = {"lockstep": ("--mode", "lockstep", "--steps", str(NORMAL_STEPS), "--seed", str(NORMAL_SEED)),
              "realtime": ("--mode", "realtime", "--duration", "3")}


@dataclass(frozen=True)
class SharedRun:
    """One finished ``fso launch --json ... --bag`` run: exit code, summary, stderr, run directory, bag."""

    code: int
    summary: Any
    stderr: str
    run_dir: Path
    bag: Path


@pytest.fixture(scope="session")
def shared_launch(tmp_path_factory: pytest.TempPathFactory) -> Callable[..., SharedRun]:
    """``shared_launch(*args)``: the run of ``fso launch ARGS --bag DIR``, launched once per session for
    each argument list, for tests that only read its results (summary, node reports, bag); a graph
    launch costs 5-10 s of process starts and discovery. The launch is checked like ``no_leftovers``
    right after it ends. Each test still asserts the exit code itself."""
    runs: dict[tuple[str, ...], SharedRun] = {}

    def get(*args: str) -> SharedRun:
        if args not in runs:
            folder = tmp_path_factory.mktemp("shared-launch")
            bag = folder / "bag"
            code, summary, stderr = run_launch(folder, *args, "--bag", str(bag))
            assert_no_processes_mention(folder)
            runs[args] = SharedRun(code, summary, stderr, folder / "run", bag)
        return runs[args]

    return get


def run_launch(tmp_path: Path, *args: str, timeout: float = 240.0, name: str = "run") -> tuple[int, Any, str]:
    """Run ``python -m fso_ros.launch ... --json``; return (exit code, parsed JSON or None, stderr)."""
    cmd = [sys.executable, "-m", "fso_ros.launch", "--params", str(PAPER), "--run-dir", str(tmp_path / name),
           "--json", *args]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, cwd=REPO)
    try:
        data = json.loads(proc.stdout) if proc.stdout.strip() else None
    except ValueError:
        data = None
    return proc.returncode, data, proc.stderr


def start_endless_launch(run_dir: Path, bag: Path | None = None, mode: str = "lockstep") -> subprocess.Popen[str]:
    """Start `python -m fso_ros.launch` with a practically endless run (stopped by the test)."""
    cmd = [sys.executable, "-m", "fso_ros.launch", "--params", str(PAPER), "--run-dir", str(run_dir),
           "--mode", mode, "--steps", "10000000"] + (["--bag", str(bag)] if bag is not None else [])
    return subprocess.Popen(cmd, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def read_report(path: Path) -> dict[str, Any] | None:
    """A node's JSON report, or None while it is not written yet (nodes replace it atomically)."""
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None


def wait_for_report(launcher: subprocess.Popen[str], report_file: Path, ready: Any, timeout_s: float,
                    poll_s: float = 0.2) -> dict[str, Any] | None:
    """Poll ``report_file`` while ``launcher`` runs until ``ready(report)`` holds; return that report,
    or None after ``timeout_s``. Fails the test (with the launcher's output) if the launcher exits."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        time.sleep(poll_s)
        assert launcher.poll() is None, launcher.communicate()
        report = read_report(report_file)
        if report is not None and ready(report):
            return report
    return None


def launcher_child(launcher: subprocess.Popen[str], marker: str) -> Any:
    """The launcher's child process whose command line contains ``marker`` (e.g. a node module), or None."""
    import psutil

    try:
        children = psutil.Process(launcher.pid).children()
    except psutil.Error:
        return None
    for proc in children:
        try:
            if marker in " ".join(proc.cmdline()):
                return proc
        except psutil.Error:  # a zombie or a process that just ended
            continue
    return None
