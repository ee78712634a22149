"""Tests of ``fso sweep`` on real Dask schedulers and workers (no mocks), and of the fixed run chunks.

References
----------
* A row of ``sweep.csv`` must equal :func:`fso_ros.simulation.simulate` of that point with the
  same seed, runs and steps, bit for bit (floats are written with ``repr``): both cut the runs into
  the chunks of :func:`~fso_ros.simulation.run_chunks` and merge them in chunk-index order.
* The cluster is a ``dask scheduler`` and two ``dask worker`` processes on 127.0.0.1, port 0, without
  dashboard, started here (``--no-nanny``: a worker killed while it runs a task stays dead, and Dask
  must run its task on the other one). ``fso sweep --workers N`` starts a LocalCluster of nannies.
"""

from __future__ import annotations

import csv
import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path
from typing import Any, Iterator

import numpy as np
import psutil
import pytest
from fso_testutil import PAPER, REPO

from fso_ros.cli import main
from fso_ros.config import load_scenario
from fso_ros.simulation import CHUNK_RUNS, run_chunks, simulate
from fso_ros.sweep import MARGIN_COLUMN, margin_db

distributed = pytest.importorskip("distributed")

ENV = {**os.environ, "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST"}
#: 2 points x 2 controllers (issue 14's names: paper = fixed, optimal = min_epsilon), 600 runs = two chunks
#: (500 + 100) per point
GRID = ["--grid", "channel.sigma2=0.02,0.05", "--controller", "paper,optimal", "--runs", "600", "--steps", "100",
        "--seed", "7"]


@pytest.fixture(scope="module")
def cluster(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[str, Any]]:
    """A scheduler and two single-threaded worker processes on loopback; yields (address, client)."""
    folder = tmp_path_factory.mktemp("dask")
    file = folder / "scheduler.json"
    bin_dir = Path(sys.executable).parent
    procs = [subprocess.Popen([str(bin_dir / "dask"), "scheduler", "--host", "127.0.0.1", "--port", "0",
                               "--no-dashboard", "--scheduler-file", str(file)], env=ENV, cwd=folder,
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)]
    for _ in range(2):
        # started at once: a worker waits for the scheduler file; no nanny, so a killed worker stays dead and
        # its task must move to the other one
        procs.append(subprocess.Popen([str(bin_dir / "dask"), "worker", "--scheduler-file", str(file), "--nthreads",
                                       "1", "--host", "127.0.0.1", "--no-dashboard", "--no-nanny"], env=ENV,
                                      cwd=folder, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
    deadline = time.monotonic() + 60
    while not file.exists() and time.monotonic() < deadline:
        time.sleep(0.1)
    client = distributed.Client(scheduler_file=str(file), timeout=30)
    try:
        client.wait_for_workers(2, timeout=60)
        yield json.loads(file.read_text())["address"], client
    finally:
        client.close()
        for proc in reversed(procs):
            proc.terminate()
        for proc in procs:
            try:
                proc.wait(timeout=15)
            except subprocess.TimeoutExpired:
                proc.kill()


def fso(*args: str, timeout: float = 180) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "fso_ros.cli", *args], capture_output=True, text=True,
                          timeout=timeout, cwd=REPO, env=ENV)


def read_rows(path: Path) -> list[dict[str, str]]:
    with path.open(newline="") as fh:
        return list(csv.DictReader(fh))


def transitions(client: Any) -> int:
    return int(client.run_on_scheduler(lambda dask_scheduler: dask_scheduler.transition_counter))


# ------------------------------------------------------------------------------------------------
# Chunks
# ------------------------------------------------------------------------------------------------
def test_runs_are_cut_into_fixed_chunks_whatever_the_workers() -> None:
    assert run_chunks(1) == [(0, 1)]
    assert run_chunks(2 * CHUNK_RUNS + 1) == [(0, CHUNK_RUNS), (CHUNK_RUNS, CHUNK_RUNS), (2 * CHUNK_RUNS, 1)]
    scenario = load_scenario(PAPER).with_values(**{"control.gain_source": "fixed", "feedback.drop_probability": 0.2,
                                                   "feedback.latency_steps": 1})
    kwargs: dict[str, Any] = dict(steps=40, runs=2 * CHUNK_RUNS + 1, seed=5, warmup_steps=3)
    one = simulate(scenario, workers=1, **kwargs).as_dict()
    two = simulate(scenario, workers=2, **kwargs).as_dict()
    for d in (one, two):
        d.pop("time_s"), d.pop("sample_steps_per_s")
    assert one == two      # exact: the same chunks, merged in the same order


# ------------------------------------------------------------------------------------------------
# Sweeps
# ------------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def external_sweep(cluster: tuple[str, Any], tmp_path_factory: pytest.TempPathFactory) -> Path:
    address, client = cluster
    out = tmp_path_factory.mktemp("sweep") / "external"
    proc = fso("sweep", *GRID, "--scheduler", address, "--out", str(out), "--json")
    assert proc.returncode == 0, proc.stderr
    summary = json.loads(proc.stdout)
    assert set(summary) == {"points", "runs", "steps", "time_s", "workers", "scheduler", "sample_steps_per_s",
                            "cluster_start_s", "warm_up_s", "out"}
    assert (summary["points"], summary["runs"], summary["steps"], summary["workers"]) == (4, 600, 100, 2)
    assert 0.0 < summary["warm_up_s"] < summary["cluster_start_s"]
    assert summary["scheduler"] == address
    assert proc.stderr == ""                     # --json: no progress line
    return out


def test_workers_are_warmed_before_their_first_task(external_sweep: Path, cluster: tuple[str, Any],
                                                     tmp_path: Path) -> None:
    """The sweep registered the warm-up plugin on the external scheduler: a worker that joins afterwards
    has the compiled kernel loaded before it was given any task (and its first task's time does not
    include loading it)."""
    from fso_ros.sweep_worker import PLUGIN_NAME

    def _kernel_loaded() -> int:
        """On a worker (shipped by value): the compiled kernel's loaded signatures (0 unless loaded)."""
        from fso_ros import loop_kernel

        return len(loop_kernel.run_block.signatures)

    address, client = cluster
    assert client.run_on_scheduler(lambda dask_scheduler: PLUGIN_NAME in dask_scheduler.worker_plugins)
    before = set(client.scheduler_info(n_workers=-1)["workers"])
    proc = subprocess.Popen([str(Path(sys.executable).parent / "dask"), "worker", address, "--nthreads", "1",
                             "--host", "127.0.0.1", "--no-dashboard", "--no-nanny"], env=ENV, cwd=tmp_path,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        client.wait_for_workers(len(before) + 1, timeout=60)
        (new,) = set(client.scheduler_info(n_workers=-1)["workers"]) - before
        assert client.run(_kernel_loaded, workers=[new])[new] >= 1
    finally:
        proc.terminate()
        proc.wait(timeout=30)
        deadline = time.monotonic() + 30
        while len(client.scheduler_info(n_workers=-1)["workers"]) > len(before) and time.monotonic() < deadline:
            time.sleep(0.1)
    assert len(client.scheduler_info(n_workers=-1)["workers"]) == len(before)


def test_external_cluster_rows_equal_simulate(external_sweep: Path, cluster: tuple[str, Any]) -> None:
    rows = read_rows(external_sweep / "sweep.csv")
    assert list(rows[0]) == ["channel.sigma2", "runs", "steps", "seed", "pointing_error_mean", "pointing_error_var",
                             "pointing_error_std", "left_region_fraction", MARGIN_COLUMN, "controller"]
    assert [(r["channel.sigma2"], r["controller"]) for r in rows] == [
        ("0.02", "fixed"), ("0.02", "min_epsilon"), ("0.05", "fixed"), ("0.05", "min_epsilon")]
    for row in rows:
        # what `fso simulate --set ... --runs 600 --steps 200 --seed 7` computes (its law designed itself)
        scenario = load_scenario(PAPER, overrides={"channel.sigma2": float(row["channel.sigma2"]),
                                                   "control.gain_source": row["controller"]})
        ref = simulate(scenario, steps=100, runs=600, seed=7)
        assert (int(row["runs"]), int(row["steps"]), int(row["seed"])) == (600, 100, 7)
        assert float(row["pointing_error_mean"]) == ref.pointing_error["mean"]
        assert float(row["pointing_error_var"]) == ref.pointing_error["var"]
        assert float(row["pointing_error_std"]) == ref.pointing_error["std"]
        assert float(row["left_region_fraction"]) == ref.left_region_fraction
        assert float(row[MARGIN_COLUMN]) == margin_db(ref.pointing_error["var"])
    # the laws differ, so the rows do (the test compares something)
    assert rows[0]["pointing_error_var"] != rows[1]["pointing_error_var"]
    data = json.loads((external_sweep / "sweep.json").read_text())
    assert len(data["points"]) == 4 and data["tasks"] == 8 and data["chunk_runs"] == CHUNK_RUNS
    figures = sorted(p.name for p in (external_sweep / "figures").iterdir())
    assert figures == ["left_region_fraction.png", "outage_margin_dB.png", "pointing_error_var.png"]
    # the law was designed on the client: no worker imported cvxpy
    _, client = cluster
    assert set(client.run(lambda: "cvxpy" in sys.modules).values()) == {False}


def test_local_cluster_of_one_worker_gives_the_same_file(external_sweep: Path, tmp_path: Path) -> None:
    """1 worker (chunks in sequence) against 2 on the external cluster (chunks finishing in any order)."""
    proc = fso("sweep", *GRID, "--workers", "1", "--out", str(tmp_path / "local"))
    assert proc.returncode == 0, proc.stderr
    assert "[sweep] 8/8 tasks (100 %)" in proc.stderr and "ETA" in proc.stderr
    assert (tmp_path / "local" / "sweep.csv").read_bytes() == (external_sweep / "sweep.csv").read_bytes()


def test_local_cluster_runs_without_the_wake_ups_nothing_reads() -> None:
    """The LocalCluster of `fso sweep` has no dashboard, so its workers' profiler (a thread that takes
    the GIL every 10 ms in each worker) is switched off, and so is work stealing; a worker or a
    scheduler that got Dask's defaults would say otherwise. Its scheduler's HTTP server takes a free
    loopback port: with Dask's default, 8787, held by another process, a UserWarning said it was taken."""
    import warnings

    import dask.config

    from fso_ros.sweep import connect

    with socket.socket() as taken, warnings.catch_warnings():
        warnings.simplefilter("error", UserWarning)
        try:
            taken.bind(("127.0.0.1", 8787))
            taken.listen()
        except OSError:
            pass  # already held (by a scheduler of another test): the case this checks
        client, cluster, n, _warm_up = connect(None, 1)
    try:
        listening = [c.laddr for c in psutil.Process().net_connections("inet") if c.status == psutil.CONN_LISTEN]
        assert {address.ip for address in listening} == {"127.0.0.1"}, listening  # scheduler, HTTP server
        assert n == 1
        assert set(client.run(lambda: dask.config.get("distributed.worker.profile.enabled")).values()) == {False}
        assert "stealing" not in cluster.scheduler.extensions  # the scheduler queues; nothing to steal
    finally:
        client.close()
        cluster.close()
    assert dask.config.get("distributed.worker.profile.enabled") is True  # the caller's configuration is untouched


@pytest.mark.parametrize("grid, message", [
    ([], "the grid is empty"),
    (["--grid", "channel.sigma2="], "empty value list"),
    (["--grid", "channel.nonsense=1.0"], "unknown parameter 'channel.nonsense'"),
    (["--grid", "channel.sigma2=0.02,1.5"], "'channel.sigma2' = 1.5 is invalid"),
    (["--grid", "feedback.latency_steps=0,21"], "'feedback.latency_steps' = 21 is invalid"),
    (["--grid", "control.fixed_gain=0.1"], "list-valued"),
    (["--grid", "run.seed=1,2"], "not a grid axis"),
    (["--grid", "channel.sigma2=0.02", "--controller", "best"], "--controller 'best' is unknown"),
    (["--grid", "synthesis.region_p=1.0,4.5"], "below the operating point"),
])
def test_bad_input_exits_2_before_any_task(grid: list[str], message: str, cluster: tuple[str, Any],
                                           tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    address, client = cluster
    before = transitions(client)
    assert main(["sweep", *grid, "--scheduler", address, "--runs", "2", "--steps", "10",
                 "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("fso: error: ") and err.count("\n") == 1 and message in err, err
    assert transitions(client) == before                 # the scheduler got no task
    assert not (tmp_path / "o").exists()


def test_unreachable_scheduler_exits_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]           # closed again: nothing listens there
    start = time.monotonic()
    assert main(["sweep", "--grid", "channel.sigma2=0.02", "--scheduler", f"tcp://127.0.0.1:{port}",
                 "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"fso: error: --scheduler tcp://127.0.0.1:{port}: cannot reach") and err.count("\n") == 1
    assert time.monotonic() - start < 30
    assert main(["sweep", "--grid", "channel.sigma2=0.02", "--scheduler", "http://127.0.0.1", "--out",
                 str(tmp_path / "o")]) == 2
    assert "expected tcp://HOST:PORT" in capsys.readouterr().err


def _terminal_sigint() -> None:
    """The child's SIGINT as a terminal gives it (default action). An ignored SIGINT survives exec, and the
    test process may have one ignored (seen in CI: the sweep then ran on after Ctrl-C, as POSIX wants)."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def test_ctrl_c_cancels_and_exits_130(tmp_path: Path) -> None:
    proc = subprocess.Popen([sys.executable, "-m", "fso_ros.cli", "sweep", "--grid", "channel.sigma2=0.02,0.03,0.04",
                             "--controller", "fixed", "--runs", "500", "--steps", "200000", "--workers", "1",
                             "--out", str(tmp_path / "o")], cwd=REPO, env=ENV, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, preexec_fn=_terminal_sigint)
    assert proc.stderr is not None
    lines = []
    while not any("[sweep] 3 point(s)" in line for line in lines):   # the cluster is up, tasks about to go out
        lines.append(proc.stderr.readline())
        assert lines[-1] != "", lines
    time.sleep(1.0)
    family = [proc.pid] + [p.pid for p in psutil.Process(proc.pid).children(recursive=True)]
    assert len(family) >= 3                   # the fso process, a nanny, its worker
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    assert "fso: interrupted" in err
    deadline = time.monotonic() + 10
    while any(psutil.pid_exists(pid) and psutil.Process(pid).status() != psutil.STATUS_ZOMBIE for pid in family[1:]) \
            and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not [pid for pid in family[1:] if psutil.pid_exists(pid)
                and psutil.Process(pid).status() != psutil.STATUS_ZOMBIE]
    assert not (tmp_path / "o" / "sweep.csv").exists()


def test_worker_killed_mid_sweep_changes_nothing(cluster: tuple[str, Any], tmp_path: Path) -> None:
    """Runs last: it kills one of the module's two workers for good."""
    address, client = cluster
    args = ["--grid", "feedback.drop_probability=0.0,0.1,0.2,0.3", "--controller", "fixed", "--runs", "500",
            "--steps", "600", "--seed", "3"]
    proc = subprocess.Popen([sys.executable, "-m", "fso_ros.cli", "sweep", *args, "--scheduler", address,
                             "--out", str(tmp_path / "o"), "--json"], cwd=REPO, env=ENV, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    victim = None
    deadline = time.monotonic() + 60
    while victim is None and time.monotonic() < deadline and proc.poll() is None:
        busy = {w: keys for w, keys in client.processing().items() if any("fso-sweep" in str(k) for k in keys)}
        if busy:
            worker = sorted(busy)[0]
            victim = client.run(os.getpid, workers=[worker])[worker]
        else:
            time.sleep(0.05)
    assert victim is not None, "no task was seen running"
    os.kill(victim, signal.SIGKILL)
    out, err = proc.communicate(timeout=180)
    assert proc.returncode == 0, err
    assert not psutil.pid_exists(victim) or psutil.Process(victim).status() == psutil.STATUS_ZOMBIE
    assert len(client.scheduler_info(n_workers=-1)["workers"]) == 1     # the sweep finished on the other one
    rows = read_rows(tmp_path / "o" / "sweep.csv")
    assert len(rows) == 4
    for row in rows:
        scenario = load_scenario(PAPER, overrides={"feedback.drop_probability": float(row["feedback.drop_probability"]),
                                                   "control.gain_source": "fixed"})
        ref = simulate(scenario, steps=600, runs=500, seed=3, workers=1)
        assert float(row["pointing_error_var"]) == ref.pointing_error["var"]
        assert float(row["pointing_error_mean"]) == ref.pointing_error["mean"]
        assert float(row["left_region_fraction"]) == ref.left_region_fraction
    assert np.isfinite([float(r["pointing_error_var"]) for r in rows]).all()
