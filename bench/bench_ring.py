#!/usr/bin/env python3
"""Bare N-process Float64 ring: the throughput ceiling of the fso_ros node graph.

Process 0 injects one token on ``/fso_bench/ring_1``; process i republishes what it receives on
``/fso_bench/ring_i`` to ``/fso_bench/ring_{i+1 mod N}``; process 0 counts the cycles (token back
on ``ring_0``) and their round-trip times during a fixed window that starts ``--warmup`` seconds
after the injection, itself sent only once every process reported all its endpoints matched.

Every process is spun with :func:`fso_ros.ros.spin.spin_until_shutdown` (the same loop the nodes
use), with the package QoS from :func:`fso_ros.ros.qos.fso_qos` (or the volatile variant for
comparison), in its own process group, on a domain id leased with
:class:`fso_ros.ros.domain.DomainLease`, with :func:`fso_ros.ros.domain.ros_environment` (discovery
restricted to localhost). Children are always stopped (SIGTERM, then SIGKILL of the group)
and reaped.

Usage::

    .venv/bin/python bench/bench_ring.py                  # both executors x both QoS, 5 s each
    .venv/bin/python bench/bench_ring.py --executor events --qos package --duration 10 --json

From Python (the lead's graph comparison)::

    from bench.bench_ring import measure_ring       # repo root on sys.path
    result = measure_ring(n_processes=4, duration_s=5.0, executor_kind="events")
    result["cycles_per_s"], result["rtt_ms"]["p50"]
"""

from __future__ import annotations

import argparse
import json
import os
import queue
import select
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

from fso_ros.errors import FsoError, GraphError, ParameterError  # noqa: E402

QOS_KINDS = ("package", "volatile")
TOPIC = "/fso_bench/ring_{}"

# Durability of each QoS kind; depth is a separate parameter (package default 1000; the
# comparison runs "volatile" with depth 100, the setting of the first executor measurements).
_DURABILITY = {"package": "transient_local", "volatile": "volatile"}


def _qos_profile(qos: str, depth: int) -> Any:
    from rclpy.qos import DurabilityPolicy

    from fso_ros.ros.qos import fso_qos

    profile = fso_qos(depth)
    if qos == "volatile":
        profile.durability = DurabilityPolicy.VOLATILE
    return profile


def _percentiles(values: Sequence[float]) -> dict[str, float]:
    if not values:
        return {}
    ordered = sorted(values)
    n = len(ordered)

    def q(p: float) -> float:
        return ordered[min(n - 1, int(p * n))] * 1e3

    return {
        "p50": q(0.50),
        "p90": q(0.90),
        "p99": q(0.99),
        "max": ordered[-1] * 1e3,
        "mean": sum(ordered) / n * 1e3,
    }


# --------------------------------------------------------------------------------------------
# Worker (one ring process)
# --------------------------------------------------------------------------------------------

def _worker(args: argparse.Namespace) -> int:
    import rclpy
    from std_msgs.msg import Float64

    from fso_ros.ros.signals import install_stop_handlers, stop_signal
    from fso_ros.ros.spin import make_executor, spin_until_shutdown, wait_for_matches

    index, n = args.index, args.processes
    parent = os.getppid()
    hard_deadline = time.monotonic() + args.lifetime

    rclpy.init()
    install_stop_handlers()  # several loops in a row: no signal may fall between them
    node = rclpy.create_node(f"ring_{index}", namespace="/fso_bench")
    profile = _qos_profile(args.qos, args.depth)
    pub = node.create_publisher(Float64, TOPIC.format((index + 1) % n), profile)

    st: dict[str, Any] = {
        "sent": 0.0, "cycles": 0, "rtt": [], "t_inject": None, "t_window": None,
        "t_end": None, "done": False, "last_return": None,
    }

    if index == 0:
        def on_token(msg: Any) -> None:
            now = time.perf_counter()
            st["last_return"] = now
            if now >= st["t_window"]:
                st["cycles"] += 1
                st["rtt"].append(now - st["sent"])
                if now >= st["t_end"]:
                    st["done"] = True
                    return
            st["sent"] = time.perf_counter()
            pub.publish(msg)
    else:
        def on_token(msg: Any) -> None:
            pub.publish(msg)

    sub = node.create_subscription(Float64, TOPIC.format(index), on_token, profile)
    executor = make_executor(args.executor)

    orphan_check = {"next": 0.0}

    def orphaned() -> bool:
        now = time.monotonic()
        if now < orphan_check["next"]:
            return False
        orphan_check["next"] = now + 0.2
        return os.getppid() != parent or now > hard_deadline

    code = 0
    try:
        t0 = time.monotonic()
        wait_for_matches(node, [pub], [sub], timeout_s=args.match_timeout, executor=executor)
        print(json.dumps({"ready": index, "match_s": time.monotonic() - t0}), flush=True)
        if index != 0:
            spin_until_shutdown(node, executor=executor, should_stop=orphaned)
            return 0

        # Wait for the parent's GO (every process matched), then inject the token.
        go = {"seen": False}

        def go_or_orphaned() -> bool:
            if select.select([sys.stdin], [], [], 0)[0]:
                go["seen"] = bool(sys.stdin.readline())  # "" = EOF: the parent is gone
                return True
            return orphaned()

        spin_until_shutdown(node, executor=executor, should_stop=go_or_orphaned)
        if not go["seen"]:
            return 0
        now = time.perf_counter()
        st.update(t_inject=now, t_window=now + args.warmup, t_end=now + args.warmup + args.duration,
                  last_return=now, sent=now)
        pub.publish(Float64(data=1.0))

        def finished() -> bool:
            if st["done"]:
                return True
            if time.perf_counter() - st["last_return"] > args.stall:
                return True
            return orphaned()

        spin_until_shutdown(node, executor=executor, should_stop=finished)
        t_stop = time.perf_counter()
        window = (min(t_stop, st["t_end"]) if st["done"] else t_stop) - st["t_window"]
        result = {
            "cycles": st["cycles"],
            "window_s": max(window, 0.0),
            "rtt_ms": _percentiles(st["rtt"]),
            "complete": bool(st["done"]),
        }
        if not st["done"]:
            result["error"] = (f"interrupted by signal {stop_signal()}" if stop_signal() is not None
                               else f"token lost: no cycle for {args.stall:g} s "
                                    f"after {st['cycles']} measured cycles")
            code = 1
        print(json.dumps({"result": result}), flush=True)
        # Stay alive (and keep the ring's endpoints) until the parent stops us.
        spin_until_shutdown(node, executor=executor, should_stop=orphaned)
        return code
    except FsoError as exc:
        print(json.dumps({"error": f"ring process {index}: {exc}"}), flush=True)
        return exc.exit_code
    finally:
        executor.shutdown(timeout_sec=1.0)
        node.destroy_node()
        rclpy.try_shutdown()


# --------------------------------------------------------------------------------------------
# Parent
# --------------------------------------------------------------------------------------------

class _Lines:
    """Lines of a child's stdout, read by a daemon thread (select() on a buffered pipe can miss
    lines already read into the buffer)."""

    def __init__(self, proc: subprocess.Popen) -> None:
        self.proc = proc
        self.queue: queue.Queue[str | None] = queue.Queue()
        threading.Thread(target=self._pump, daemon=True).start()

    def _pump(self) -> None:
        assert self.proc.stdout is not None
        try:
            for line in self.proc.stdout:
                self.queue.put(line)
        except (OSError, ValueError):
            pass
        self.queue.put(None)

    def next_json(self, deadline: float, what: str) -> dict[str, Any]:
        """Next JSON line before ``deadline`` (monotonic); ``{"error": ...}`` lines raise."""
        while True:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                raise GraphError(f"ring benchmark: timed out waiting for {what}")
            try:
                line = self.queue.get(timeout=remaining)
            except queue.Empty:
                continue
            if line is None:
                raise GraphError(
                    f"ring benchmark: process exited (code {self.proc.wait()}) before {what}")
            line = line.strip()
            if not line.startswith("{"):
                continue  # stray output
            msg = json.loads(line)
            if "error" in msg:
                raise GraphError(msg["error"])
            return msg


def _cpu_seconds(pids: Sequence[int]) -> float:
    try:
        import psutil
    except ImportError:  # pragma: no cover
        return float("nan")
    total = 0.0
    for pid in pids:
        try:
            t = psutil.Process(pid).cpu_times()
            total += t.user + t.system
        except psutil.Error:
            pass
    return total


def _machine_busy_seconds() -> float | None:
    """CPU-seconds spent non-idle by the whole machine since boot (/proc/stat)."""
    try:
        with open("/proc/stat") as f:
            fields = [int(x) for x in f.readline().split()[1:]]
        ticks = os.sysconf("SC_CLK_TCK")
        return (sum(fields[:8]) - fields[3] - fields[4]) / ticks
    except (OSError, ValueError, IndexError):
        return None


def _cpu_pressure() -> float | None:
    """Linux PSI: % of the last 10 s during which some runnable task waited for a CPU (other
    load on the machine skews the ring; recorded with every run)."""
    try:
        with open("/proc/pressure/cpu") as f:
            for line in f:
                if line.startswith("some"):
                    return float(line.split("avg10=")[1].split()[0])
    except (OSError, IndexError, ValueError):
        pass
    return None


def _stop(procs: Sequence[subprocess.Popen], timeout_s: float = 3.0,
          stderr_files: Sequence[Any] = ()) -> dict[str, Any]:
    """SIGTERM every process group and wait; a process still alive after ``timeout_s`` gets
    SIGABRT (faulthandler, enabled by the EventsExecutor, dumps its Python stacks to stderr,
    returned in ``stuck``), then SIGKILL of its group. Always reaps."""
    t0 = time.monotonic()
    for p in procs:
        if p.poll() is None:
            try:
                os.killpg(p.pid, signal.SIGTERM)
            except ProcessLookupError:
                pass
    exit_s: list[float] = []
    stuck: dict[int, str] = {}
    for index, p in enumerate(procs):
        try:
            p.wait(timeout=max(0.0, timeout_s - (time.monotonic() - t0)))
            exit_s.append(time.monotonic() - t0)
        except subprocess.TimeoutExpired:
            stuck[index] = ""
    for index in stuck:
        try:
            os.kill(procs[index].pid, signal.SIGABRT)
            procs[index].wait(timeout=1.0)
        except (ProcessLookupError, subprocess.TimeoutExpired):
            pass
    for index, p in enumerate(procs):
        if p.poll() is None:
            try:
                os.killpg(p.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
            p.wait()
        for stream in (p.stdin, p.stdout):
            if stream is not None:
                try:
                    stream.close()
                except OSError:
                    pass
        if index in stuck and index < len(stderr_files):
            try:
                stderr_files[index].seek(0)
                stuck[index] = stderr_files[index].read()[-3000:].decode(errors="replace")
            except (OSError, ValueError):
                pass
    return {
        "exit_codes": [p.returncode for p in procs],
        "sigterm_exit_s_max": max(exit_s) if exit_s else None,
        "stuck": stuck,
    }


def measure_ring(
    n_processes: int = 4,
    duration_s: float = 5.0,
    executor_kind: str = "events",
    qos_depth: int = 1000,
    qos: str = "package",
    *,
    warmup_s: float = 0.5,
    domain_id: int | None = None,
    domain_ids: Sequence[int] | None = None,
    match_timeout_s: float = 20.0,
    stall_s: float = 2.0,
) -> dict[str, Any]:
    """Run one ring and return its measurements.

    :param qos: ``"package"`` (:func:`fso_ros.ros.qos.fso_qos`: reliable, transient local,
        keep last ``qos_depth``) or ``"volatile"`` (the same but volatile durability).
    :param domain_id: use this domain id; default: lease one (from ``domain_ids``, else from
        ``$FSO_ROS_DOMAIN_IDS``, else 1..101) for the duration of the run.
    :returns: dict with ``cycles_per_s``, ``cycles``, ``window_s``, ``rtt_ms``
        (p50/p90/p99/max/mean), ``cpu_cores`` (CPU seconds of all ring processes per second
        during the measurement), ``match_s`` (spawn to all matched), ``sigterm_exit_s_max``,
        ``exit_codes``, the configuration and ``qos_profile`` (:func:`qos_to_dict`).
    :raises GraphError: if the ring does not match, loses the token or a process dies.
    :raises ParameterError: for invalid arguments.
    """
    from fso_ros.ros.domain import DomainLease, ros_environment
    from fso_ros.ros.qos import qos_to_dict
    from fso_ros.ros.spin import EXECUTORS

    if isinstance(n_processes, bool) or not isinstance(n_processes, int) or n_processes < 2:
        raise ParameterError(f"parameter 'n_processes' must be an integer >= 2, got {n_processes!r}")
    if not isinstance(duration_s, (int, float)) or not duration_s > 0:
        raise ParameterError(f"parameter 'duration_s' must be > 0, got {duration_s!r}")
    if executor_kind not in EXECUTORS:
        raise ParameterError(f"parameter 'executor_kind' must be one of {EXECUTORS}, got {executor_kind!r}")
    if qos not in QOS_KINDS:
        raise ParameterError(f"parameter 'qos' must be one of {QOS_KINDS}, got {qos!r}")
    profile = _qos_profile(qos, qos_depth)  # validates qos_depth

    lease = None
    if domain_id is None:
        lease = DomainLease(candidates=domain_ids)
        domain_id = lease.domain_id
    procs: list[subprocess.Popen] = []
    stop_info: dict[str, Any] = {}
    lifetime = match_timeout_s + warmup_s + duration_s + stall_s + 30.0
    try:
        with tempfile.TemporaryDirectory(prefix="fso_bench_ring_") as tmp:
            env = ros_environment(domain_id)
            env["PYTHONPATH"] = os.pathsep.join(
                [str(REPO)] + ([env["PYTHONPATH"]] if env.get("PYTHONPATH") else []))
            env["ROS_LOG_DIR"] = tmp
            load_before = os.getloadavg()[0]
            pressure_before = _cpu_pressure()
            t_spawn = time.monotonic()
            stderr_files = []
            try:
                for index in range(n_processes):
                    err = open(Path(tmp) / f"ring_{index}.stderr", "w+b")  # noqa: SIM115
                    stderr_files.append(err)
                    procs.append(subprocess.Popen(
                        [sys.executable, str(Path(__file__).resolve()), "--worker",
                         "--index", str(index), "--processes", str(n_processes),
                         "--executor", executor_kind, "--qos", qos, "--depth", str(qos_depth),
                         "--duration", repr(float(duration_s)), "--warmup", repr(float(warmup_s)),
                         "--match-timeout", repr(float(match_timeout_s)),
                         "--stall", repr(float(stall_s)), "--lifetime", repr(lifetime)],
                        stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=err,
                        env=env, text=True, start_new_session=True,
                    ))
                lines = [_Lines(p) for p in procs]
                deadline = time.monotonic() + match_timeout_s + 15.0  # + interpreter start-up
                for index, reader in enumerate(lines):
                    reader.next_json(deadline, f"ring process {index} to match")
                match_s = time.monotonic() - t_spawn
                pids = [p.pid for p in procs]
                cpu0, wall0, busy0 = _cpu_seconds(pids), time.monotonic(), _machine_busy_seconds()
                assert procs[0].stdin is not None
                procs[0].stdin.write("GO\n")
                procs[0].stdin.flush()
                msg = lines[0].next_json(time.monotonic() + warmup_s + duration_s + stall_s + 10.0,
                                         "the ring result")
                cpu1, wall1, busy1 = _cpu_seconds(pids), time.monotonic(), _machine_busy_seconds()
                pressure_after = _cpu_pressure()
                result = msg["result"]
                if not result["complete"]:
                    raise GraphError(f"ring benchmark ({executor_kind}, {qos}): {result.get('error')}")
            except GraphError as exc:
                tails = []
                for index, err in enumerate(stderr_files):
                    err.seek(0)
                    tail = err.read()[-400:].decode(errors="replace").strip()
                    if tail:
                        tails.append(f"[ring_{index} stderr] {tail}")
                raise GraphError("; ".join([str(exc)] + tails)) from None
            finally:
                stop_info = _stop(procs, stderr_files=stderr_files)
                procs = []
                for err in stderr_files:
                    err.close()
    finally:
        if procs:
            _stop(procs)
        if lease is not None:
            lease.release()

    window = result["window_s"]
    return {
        "executor": executor_kind,
        "qos": qos,
        "qos_depth": qos_depth,
        "qos_profile": qos_to_dict(profile),
        "n_processes": n_processes,
        "duration_s": duration_s,
        "warmup_s": warmup_s,
        "domain_id": domain_id,
        "cycles": result["cycles"],
        "window_s": window,
        "cycles_per_s": result["cycles"] / window if window > 0 else 0.0,
        "rtt_ms": result["rtt_ms"],
        "cpu_cores": (cpu1 - cpu0) / (wall1 - wall0) if wall1 > wall0 else float("nan"),
        # CPU used meanwhile by everything else on the machine (other users' load skews cycles/s)
        "other_cpu_cores": ((busy1 - busy0) - (cpu1 - cpu0)) / (wall1 - wall0)
        if busy0 is not None and busy1 is not None and wall1 > wall0 else None,
        # cycles per CPU-second of the ring processes: less sensitive to other load than cycles/s
        "cycles_per_cpu_s": (result["cycles"] / window) / ((cpu1 - cpu0) / (wall1 - wall0))
        if window > 0 and cpu1 > cpu0 and wall1 > wall0 else float("nan"),
        "match_s": match_s,
        "loadavg_1min_before": load_before,
        "cpu_pressure_avg10_before": pressure_before,
        "cpu_pressure_avg10_after": pressure_after,
        **stop_info,
    }


def _parse_args(argv: Sequence[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--executor", choices=("events", "single", "both"), default="both")
    parser.add_argument("--qos", choices=QOS_KINDS + ("both",), default="both",
                        help="package = reliable+transient_local depth --depth (1000); "
                             "volatile = reliable+volatile depth --volatile-depth (100)")
    parser.add_argument("--duration", type=float, default=5.0, help="measured seconds per run")
    parser.add_argument("--warmup", type=float, default=0.5)
    parser.add_argument("--processes", type=int, default=4)
    parser.add_argument("--depth", type=int, default=1000)
    parser.add_argument("--volatile-depth", type=int, default=100)
    parser.add_argument("--repeat", type=int, default=1, help="repeat the whole matrix")
    parser.add_argument("--domain-ids", default=None,
                        help="ids to lease from, e.g. 60-80 (default: $FSO_ROS_DOMAIN_IDS or 1-101)")
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    # internal: one ring process
    parser.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--index", type=int, default=0, help=argparse.SUPPRESS)
    parser.add_argument("--match-timeout", type=float, default=20.0, help=argparse.SUPPRESS)
    parser.add_argument("--stall", type=float, default=2.0, help=argparse.SUPPRESS)
    parser.add_argument("--lifetime", type=float, default=120.0, help=argparse.SUPPRESS)
    return parser.parse_args(argv)


def main(argv: Sequence[str] | None = None) -> int:
    args = _parse_args(argv)
    if args.worker:
        return _worker(args)

    from fso_ros.ros.domain import parse_domain_ids

    try:
        domain_ids = parse_domain_ids(args.domain_ids) if args.domain_ids else None
        executors = ("events", "single") if args.executor == "both" else (args.executor,)
        qos_kinds = QOS_KINDS if args.qos == "both" else (args.qos,)
        runs = []
        for _ in range(max(1, args.repeat)):
            for qos in qos_kinds:
                for kind in executors:
                    depth = args.depth if qos == "package" else args.volatile_depth
                    run = measure_ring(args.processes, args.duration, kind, depth, qos,
                                       warmup_s=args.warmup, domain_ids=domain_ids)
                    runs.append(run)
                    if not args.json:
                        r = run["rtt_ms"]
                        print(f"{kind:6s} {qos:8s} depth {depth:4d}: {run['cycles_per_s']:7.0f} cycles/s"
                              f"  RTT p50 {r['p50']:.3f} ms  p99 {r['p99']:.3f} ms  max {r['max']:.1f} ms"
                              f"  cpu {run['cpu_cores']:.2f} cores  load {run['loadavg_1min_before']:.2f}"
                              f"  other load {run['other_cpu_cores']:.2f} cores"
                              f"  (matched in {run['match_s']:.1f} s, SIGTERM exit "
                              f"{run['sigterm_exit_s_max'] or float('nan'):.3f} s)", flush=True)
                        for index, tail in run["stuck"].items():
                            print(f"  ring process {index} did not exit on SIGTERM:\n{tail}", flush=True)
    except FsoError as exc:
        print(f"bench_ring: error: {exc}", file=sys.stderr)
        return exc.exit_code

    summary: dict[str, Any] = {}
    for run in runs:
        key = f"{run['executor']}/{run['qos']}"
        summary.setdefault(key, []).append(run["cycles_per_s"])
    summary = {k: {"cycles_per_s_median": sorted(v)[len(v) // 2], "runs": len(v)} for k, v in summary.items()}
    if args.json:
        print(json.dumps({
            "benchmark": "ring",
            "n_processes": args.processes,
            "duration_s": args.duration,
            "cpu_count": os.cpu_count(),
            "runs": runs,
            "summary": summary,
        }))
    else:
        for key, value in summary.items():
            print(f"median {key}: {value['cycles_per_s_median']:.0f} cycles/s over {value['runs']} run(s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
