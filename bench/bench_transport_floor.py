#!/usr/bin/env python3
"""The CPU floor of the real-time graph's message pattern: what 1 kHz costs before any model runs.

Issue 16 asks the real-time graph and its recorder to use at most 0.6 cores. This script measures what
the bare transport pattern of that graph costs on this machine, with no model, no parameters, no report
files: five processes on one 1 kHz schedule (``--rate``), each waking once per slot at a fixed phase,
taking what has arrived without blocking and publishing ``std_msgs/Float64`` samples with the package's
real-time QoS (best effort, volatile, keep last 5):

========== ====== ================================================ ==================
process    phase  takes                                            publishes
========== ====== ================================================ ==================
channel    0.0    control                                          beam_position
aperture   0.0    --                                               aperture_position
detector   0.3    beam_position, aperture_position                 5 topics
controller 0.6    3 feedback topics                                control
recorder   every  all 8 topics (every ``--recorder-batch`` slots)  --
========== ====== ================================================ ==================

Three variants in one run: ``sleep`` (the five processes only sleep to their slots: the cost of
1 kHz wake-ups), ``graph`` (the pattern without the recorder) and ``graph+recorder``. Each reports the
sum of the processes' CPU (utime + stime of all threads, from /proc) over a ``--duration`` s window
after ``--warmup`` s, in cores, and the messages each process took.

    .venv/bin/python bench/bench_transport_floor.py [--duration 5] [--json]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

from _common import REPO, machine

ROLES = ("channel", "aperture", "detector", "controller", "recorder")
DETECTOR_OUT = ("pointing_error", "irradiance", "feedback_beam", "feedback_aperture", "feedback_slot")
CONTROLLER_IN = ("feedback_beam", "feedback_aperture", "feedback_slot")
ALL_TOPICS = ("beam_position", "aperture_position", *DETECTOR_OUT, "control")
WIRING: dict[str, tuple[float, tuple[str, ...], tuple[str, ...]]] = {
    "channel": (0.0, ("control",), ("beam_position",)),
    "aperture": (0.0, (), ("aperture_position",)),
    "detector": (0.3, ("beam_position", "aperture_position"), DETECTOR_OUT),
    "controller": (0.6, CONTROLLER_IN, ("control",)),
    "recorder": (0.9, ALL_TOPICS, ()),
}


def _process_cpu_s(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _worker(role: str, variant: str, rate: float, t0: float, t_end: float, batch: int) -> None:
    """One process of the pattern: fixed-phase slots until ``t_end`` (CLOCK_MONOTONIC)."""
    dt = 1.0 / rate
    phase, takes, publishes = WIRING[role]
    if variant == "sleep":
        takes, publishes = (), ()
    import rclpy
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
    from std_msgs.msg import Float64

    rclpy.init()
    node = rclpy.create_node(f"floor_{role}", namespace="/fso_floor")
    qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=5, reliability=ReliabilityPolicy.BEST_EFFORT,
                     durability=DurabilityPolicy.VOLATILE)
    recorder_qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=4 * batch,
                              reliability=ReliabilityPolicy.BEST_EFFORT, durability=DurabilityPolicy.VOLATILE)
    pubs = [node.create_publisher(Float64, f"/fso_floor/{topic}", qos) for topic in publishes]
    subs = [node.create_subscription(Float64, f"/fso_floor/{topic}", lambda _msg: None,
                                     recorder_qos if role == "recorder" else qos) for topic in takes]
    handles = [sub.handle for sub in subs]  # taken directly: no executor, as the nodes' polled inputs
    msg = Float64()
    taken = 0
    slot = 0
    every = batch if role == "recorder" else 1
    while True:
        wake = t0 + (slot + phase) * dt
        if wake >= t_end:
            break
        now = time.monotonic()
        if wake > now:
            time.sleep(wake - now)
        for handle in handles:
            while handle.take_message(Float64, True) is not None:
                taken += 1
        for pub in pubs:
            msg.data = float(slot)
            pub.publish(msg)
        slot += every
    print(json.dumps({"role": role, "taken": taken, "slots": slot // every}), flush=True)
    node.destroy_node()
    rclpy.try_shutdown()


def measure(variant: str, rate: float, duration: float, warmup: float, batch: int, domain: int) -> dict[str, Any]:
    """Run the five processes of ``variant`` and return their CPU over the window, in cores."""
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST", ROS_DOMAIN_ID=str(domain))
    start = time.monotonic() + 3.0  # discovery of five processes, on CLOCK_MONOTONIC shared by all
    t_end = start + warmup + duration
    procs = {role: subprocess.Popen([sys.executable, __file__, "--worker", role, "--variant", variant,
                                     "--rate", str(rate), "--t0", repr(start), "--t-end", repr(t_end),
                                     "--recorder-batch", str(batch)],
                                    stdout=subprocess.PIPE, text=True, env=env, cwd=REPO)
             for role in ROLES if role != "recorder" or variant == "graph+recorder"}
    try:
        time.sleep(max(start + warmup - time.monotonic(), 0.0))
        cpu0 = {role: _process_cpu_s(p.pid) for role, p in procs.items() if p.poll() is None}
        time.sleep(max(start + warmup + duration - time.monotonic(), 0.0) - 0.05)
        cpu1 = {role: _process_cpu_s(p.pid) for role, p in procs.items() if role in cpu0 and p.poll() is None}
        # a worker that does not end (seen once: a hung DDS shutdown) is killed and named in the row, so
        # the other rows of the run are still reported
        outputs: dict[str, str] = {}
        hung: list[str] = []
        deadline = time.monotonic() + 30.0
        for role, p in procs.items():
            try:
                outputs[role] = p.communicate(timeout=max(deadline - time.monotonic(), 0.1))[0]
            except subprocess.TimeoutExpired:
                hung.append(role)
                p.kill()
                outputs[role] = p.communicate()[0] or ""
    finally:
        for p in procs.values():
            if p.poll() is None:
                p.kill()
                p.wait()
    per_role = {role: (cpu1[role] - cpu0[role]) / duration for role in cpu1}
    taken = {}
    for role, text in outputs.items():
        for line in text.splitlines():
            try:
                taken[role] = json.loads(line)["taken"]
            except (ValueError, KeyError, TypeError):
                continue  # a killed worker's partial line
    return {"variant": variant, "cores": sum(per_role.values()), "cores_per_process": per_role, "taken": taken,
            "hung_workers": hung, "valid": not hung and len(per_role) == len(procs)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=5.0)
    parser.add_argument("--warmup", type=float, default=1.0)
    parser.add_argument("--rate", type=float, default=1000.0)
    parser.add_argument("--recorder-batch", type=int, default=10, help="slots between two recorder drains")
    parser.add_argument("--domain", type=int, default=None,
                        help="ROS_DOMAIN_ID (default: a free id leased for this run, as the launcher does)")
    parser.add_argument("--json", action="store_true")
    parser.add_argument("--worker", choices=ROLES, help=argparse.SUPPRESS)
    parser.add_argument("--variant", default="graph", help=argparse.SUPPRESS)
    parser.add_argument("--t0", type=float, help=argparse.SUPPRESS)
    parser.add_argument("--t-end", type=float, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.worker:
        _worker(args.worker, args.variant, args.rate, args.t0, args.t_end, args.recorder_batch)
        return
    from fso_ros.ros.domain import choose_free_domain_id, lease_domain_id

    # a leased id: no other fso run (a test, the launcher, another bench) shares this one's domain
    with (choose_free_domain_id() if args.domain is None else lease_domain_id(args.domain, param="--domain")) as lease:
        rows = [measure(v, args.rate, args.duration, args.warmup, args.recorder_batch, lease.domain_id)
                for v in ("sleep", "graph", "graph+recorder")]
    result = {"date": time.strftime("%Y-%m-%d %H:%M:%S"), "machine": machine(), "load": os.getloadavg(),
              "rate_hz": args.rate, "duration_s": args.duration, "rows": rows}
    if args.json:
        print(json.dumps(result, indent=1))
    else:
        print(f"load {result['load'][0]:.2f}; {args.rate:g} Hz, {args.duration:g} s window")
        for row in rows:
            parts = ", ".join(f"{r} {c:.3f}" for r, c in row["cores_per_process"].items())
            flag = "" if row["valid"] else (f"  INVALID: worker(s) {', '.join(row['hung_workers']) or '?'} did not "
                                            f"finish in 30 s and were killed, or ended before the window closed")
            print(f"{row['variant']:>15}: {row['cores']:.3f} cores ({parts}); taken {row['taken']}{flag}")


if __name__ == "__main__":
    main()
