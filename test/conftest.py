"""Every process a test starts discovers only on this machine (helpers: fso_testutil.py).

The design cache (fso_ros.design_cache) of every test, and of every process a test starts, is a
temporary directory, never the user's: one per session for fixtures of wider scope, and one per
test (``tmp_path``) for the test itself, so no test sees another's designs. A test that wants the
cache sets ``FSO_ROS_DESIGN_CACHE`` itself. A test that does not test the design (a graph launch
whose controller only needs the certified gain) uses the session's with ``shared_design_cache``:
the first such test designs, and every later one loads the entry, re-verified with numpy.

``./test.sh`` runs the suite with pytest-xdist (several worker processes; ``-n 0`` runs it in one).
Two rules keep that equivalent to a serial run:

* the tests of a module that defines a module- or session-scoped fixture run on one worker, so such
  a fixture (a colcon build, a Dask cluster, a design) is built once, as in a serial run; the other
  tests are spread one by one (``pytest_xdist_make_scheduler``, for ``--dist loadgroup``);
* a test marked ``exclusive`` (real-time timing assertions: replay timing, how fast a dead node is
  noticed, a real-time run's start margin, a 1 s watchdog, a 2 s limit on a check) runs while no other
  test of the session runs: the
  workers share a readers-writer lock, a file lock per session (``pytest_runtest_protocol``).
"""

from __future__ import annotations

import atexit
import compileall
import fcntl
import functools
import os
import re
import shutil
import signal
import sys
import tempfile
import threading
from pathlib import Path
from typing import Any, Iterator

import pytest

os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
os.environ.setdefault("RMW_IMPLEMENTATION", "rmw_fastrtps_cpp")
# A test process started with SIGINT ignored (a background job of a non-interactive shell: `./test.sh &`, or a
# runner that starts it so) would hand the ignored SIGINT to every child of every test (it survives exec), and
# the Ctrl-C tests of child processes would test something else. The session takes Python's own handler, as
# from a terminal; the guard below then names only a test that ignores SIGINT itself.
if threading.current_thread() is threading.main_thread() and signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
    signal.signal(signal.SIGINT, signal.default_int_handler)
_SESSION_CACHE = tempfile.mkdtemp(prefix="fso-design-cache-")
atexit.register(shutil.rmtree, _SESSION_CACHE, True)
os.environ["FSO_ROS_DESIGN_CACHE"] = _SESSION_CACHE
sys.path.insert(0, str(Path(__file__).resolve().parent))

from fso_testutil import REPO, no_leftovers, shared_launch  # noqa: E402,F401  (fixtures)

# The tests start a few hundred Python processes that import fso_ros (nodes, launchers, the CLI). Where
# PYTHONDONTWRITEBYTECODE is set (as on the machine the suite is measured on) each of them compiled the package
# again; compiled once here instead (Python checks every .pyc against its source; __pycache__ is git-ignored).
compileall.compile_dir(str(REPO / "fso_ros"), quiet=1)


@pytest.fixture(autouse=True)
def _private_design_cache(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Iterator[Path]:
    directory = tmp_path / "design-cache"
    monkeypatch.setenv("FSO_ROS_DESIGN_CACHE", str(directory))
    yield directory


@pytest.fixture
def shared_design_cache(_private_design_cache: Path, monkeypatch: pytest.MonkeyPatch) -> Iterator[Path]:
    """The session's design cache instead of the test's own, for a test that does not test the design: each
    graph it launches then starts a controller that loads the certified design (re-verified on load) instead of
    importing cvxpy and solving it again (~2 s on the path of every launch)."""
    monkeypatch.setenv("FSO_ROS_DESIGN_CACHE", _SESSION_CACHE)
    yield Path(_SESSION_CACHE)


EXCLUSIVE_MARKER = "exclusive"


def pytest_configure(config: pytest.Config) -> None:
    config.addinivalue_line(
        "markers", f"{EXCLUSIVE_MARKER}: real-time timing assertions; under pytest-xdist the test runs while no "
        "other test of the session runs")


_WIDE_FIXTURE = re.compile(r"""scope\s*=\s*["'](module|package|session)["']""")


@functools.lru_cache(maxsize=None)
def _has_wide_fixture(path: Path) -> bool:
    """Whether the test module ``path`` defines a module-, package- or session-scoped fixture."""
    try:
        return _WIDE_FIXTURE.search(path.read_text(encoding="utf-8")) is not None
    except OSError:
        return False


def _work_unit(nodeid: str, root: Path) -> str:
    """The scheduling unit of a test: its module if that defines a module- or session-scoped fixture
    (or its explicit ``@group`` suffix), else the test itself."""
    if "@" in nodeid:
        return nodeid.rsplit("@", 1)[-1]
    module = nodeid.split("::", 1)[0]
    return module if _has_wide_fixture(root / module) else nodeid


# Single tests known to take a core for half a minute or more: started first, so that none of them is
# the last test still running while the other workers idle.
_LONG_SINGLE_MODULES = ("test/test_reproduce.py", "test/test_typing.py")


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """Under pytest-xdist, the order in which work units are handed out (every worker sorts alike;
    a unit's tests keep their order): exclusive tests first, while no other test runs and none has
    to be waited for; then the long single tests; the modules run as one unit, most tests first; the
    other tests in collection order."""
    if os.environ.get("PYTEST_XDIST_WORKER") is None:  # a serial run keeps pytest's order
        return
    root = Path(str(config.rootpath))
    units: dict[str, list[pytest.Item]] = {}
    for item in items:
        units.setdefault(_work_unit(item.nodeid, root), []).append(item)

    def rank(entry: tuple[int, tuple[str, list[pytest.Item]]]) -> tuple[int, int, int]:
        index, (unit, members) = entry
        if len(members) == 1 and members[0].get_closest_marker(EXCLUSIVE_MARKER) is not None:
            return (0, 0, index)
        if len(members) == 1 and members[0].nodeid.split("::", 1)[0] in _LONG_SINGLE_MODULES:
            return (1, 0, index)
        if len(members) > 1:
            return (2, -len(members), index)
        return (3, 0, index)

    ordered = sorted(enumerate(units.items()), key=rank)
    items[:] = [item for _, (_, members) in ordered for item in members]


def pytest_xdist_make_scheduler(config: pytest.Config, log: Any) -> Any:
    """``--dist loadgroup``'s schedule, made to work with this pytest and told about wide fixtures.

    pytest-xdist 3.8's loadgroup marks a grouped test by rewriting ``item._nodeid``, which pytest 9.2
    no longer reads (node ids live in ``item._id``), so its groups fall apart silently. This scheduler
    forms the work units on the controller from node ids alone (``_work_unit``) and hands them out in
    the workers' collection order (``pytest_collection_modifyitems``).
    """
    if config.getvalue("dist") != "loadgroup":
        return None
    from xdist.scheduler import LoadScopeScheduling

    root = Path(str(config.rootpath))
    config.option.loadscopereorder = False  # the order is pytest_collection_modifyitems'

    class ModuleFixtureScheduling(LoadScopeScheduling):  # type: ignore[misc]
        def _split_scope(self, nodeid: str) -> str:
            return _work_unit(nodeid, root)

    return ModuleFixtureScheduling(config, log)


def _lock(path: Path, mode: int) -> int:
    fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o600)
    fcntl.flock(fd, mode)
    return fd


@pytest.hookimpl(wrapper=True)
def pytest_runtest_protocol(item: pytest.Item, nextitem: pytest.Item | None) -> Iterator[Any]:
    """Under pytest-xdist: an ``exclusive`` test holds the session's run lock exclusively, every other
    test holds it shared, for its whole protocol (so also while a module fixture is set up or torn down
    in it). A waiting exclusive test first takes the gate, which every test passes on its way in, so
    tests that start later wait behind it (no starvation)."""
    run_id = os.environ.get("PYTEST_XDIST_TESTRUNUID")
    basetemp = getattr(item.config.option, "basetemp", None)
    if os.environ.get("PYTEST_XDIST_WORKER") is None or not run_id or not basetemp:
        return (yield)
    # the session's base temporary directory, shared by its workers (theirs are popen-gwN in it)
    folder = Path(basetemp).parent / f"fso-locks-{run_id}"
    folder.mkdir(parents=True, exist_ok=True)
    exclusive = item.get_closest_marker(EXCLUSIVE_MARKER) is not None
    gate = _lock(folder / "gate", fcntl.LOCK_EX)
    try:
        run = _lock(folder / "run", fcntl.LOCK_EX if exclusive else fcntl.LOCK_SH)
    finally:
        os.close(gate)  # closing the descriptor releases its lock
    try:
        return (yield)
    finally:
        os.close(run)


@pytest.fixture(autouse=True)
def _sigint_left_as_found(request: pytest.FixtureRequest) -> Iterator[None]:
    """A test that leaves SIGINT ignored in this process would hand the ignored SIGINT to every child process
    of every later test (it survives exec), and their Ctrl-C tests would fail for a reason of their own (seen
    in CI). Put back the handler the test found after such a test and name the test on stderr."""
    found = signal.getsignal(signal.SIGINT)
    yield
    if os.environ.get("PYTEST_XDIST_WORKER") is None and signal.getsignal(signal.SIGINT) is signal.SIG_IGN \
            and found is not signal.SIG_IGN:
        # None: a handler not installed from Python; Python's own is the closest there is
        signal.signal(signal.SIGINT, signal.default_int_handler if found is None else found)
        print(f"\nconftest: {request.node.nodeid} left SIGINT ignored; restored", file=sys.stderr)
