"""Benchmark of ``fso analyze``: :func:`fso_ros.analysis.analyze_bag` on a 1,000,000-message bag.

Writes a bag of the fso graph's 8 Float64 topics (``/fso/beam_position`` ...
``/fso/feedback/delivered``) with ``--steps`` messages each (default 125,000, so
1,000,000 messages), recorded in time order, 1 ms apart, like the MCAP recorder does.
The values are synthetic but shaped like a run (a slow beam wander, a Brownian aperture,
lognormal fading times the Gaussian pointing loss). Then it times

* ``analyze_bag`` (read + check + statistics + both routes' margins and SNRs),
* ``read_bag`` alone (the part of the above spent reading),
* reading the same bag with the independent ``rosbags`` library:
  ``rosbags.rosbag2.Reader`` + ``get_typestore(Stores.ROS2_JAZZY).deserialize_cdr`` of every
  message (summing the ``data`` fields),

and prints the times and the ratio ``rosbags / analyze_bag``. Each timing is the best of
``--repeat`` runs.

Usage::

    python bench/bench_analysis.py            # table
    python bench/bench_analysis.py --json     # one JSON object
    python bench/bench_analysis.py --steps 12500

Not a test; nothing here imports rclpy.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path
from typing import Any, Callable

import numpy as np

os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from fso_ros.analysis import TOPIC_SUFFIXES, analyze_bag  # noqa: E402
from fso_ros.bag import BagWriter, read_bag  # noqa: E402

T0_NS = 1_700_000_000_000_000_000
DT_NS = 1_000_000


def synthetic_run(steps: int, seed: int = 1) -> dict[str, np.ndarray]:
    """Per-topic values of a plausible closed-loop run (not a simulation of the model)."""
    rng = np.random.default_rng(seed)
    # AR(1) beam wander around 4 mm and a Brownian-like aperture (a = 0.995, 0.01 mm steps).
    from scipy.signal import lfilter

    beam = 4.0 + lfilter([0.02], [1.0, -0.99], rng.standard_normal(steps))
    aperture = lfilter([0.01], [1.0, -0.995], rng.standard_normal(steps))
    error = beam - aperture - 4.0
    fading = np.exp(0.2 * rng.standard_normal(steps) - 0.02)
    irradiance = fading * 0.0308 * np.exp(-2.0 * error**2 / 4.0)
    return {
        "beam_position": beam,
        "aperture_position": aperture,
        "pointing_error": error,
        "irradiance": irradiance,
        "control": -error,
        "feedback_beam_position": beam,
        "feedback_aperture_position": aperture,
        "feedback_delivered": np.arange(1, steps + 1, dtype=np.float64),
    }


def write_bag(directory: Path, steps: int) -> int:
    """Write the 8 topics, message by message in time order (the recorder's path)."""
    values = synthetic_run(steps)
    names = [TOPIC_SUFFIXES[role] for role in values]
    columns = [values[role].tolist() for role in values]
    with BagWriter(directory) as writer:
        for name in names:
            writer.add_topic(name)
        write = writer.write
        for k in range(steps):
            t = T0_NS + k * DT_NS
            for name, column in zip(names, columns):
                write(name, column[k], t, t - 20_000)
    return steps * len(names)


def read_rosbags(directory: Path) -> tuple[int, float]:
    """Read and deserialise every message with rosbags; return (count, sum of data)."""
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import Stores, get_typestore

    typestore = get_typestore(Stores.ROS2_JAZZY)
    deserialize = typestore.deserialize_cdr
    count = 0
    total = 0.0
    with Reader(directory) as reader:
        for connection, _timestamp, raw in reader.messages():
            total += deserialize(raw, connection.msgtype).data
            count += 1
    return count, total


def _best(func: Callable[[], Any], repeat: int) -> tuple[float, float, Any]:
    """(best wall time, its CPU time, result) over ``repeat`` runs."""
    best = (float("inf"), 0.0, None)
    for _ in range(repeat):
        w0, c0 = time.perf_counter(), time.process_time()
        result = func()
        wall, cpu = time.perf_counter() - w0, time.process_time() - c0
        if wall < best[0]:
            best = (wall, cpu, result)
    return best


def run(steps: int, repeat: int, workdir: Path) -> dict[str, Any]:
    bag = workdir / "bench_analysis"
    t0 = time.perf_counter()
    n = write_bag(bag, steps)
    write_s = time.perf_counter() - t0
    size = sum(p.stat().st_size for p in bag.iterdir())

    analyze_s, analyze_cpu, analysis = _best(lambda: analyze_bag(bag), repeat)
    result = analysis.as_dict()
    assert result["steps"] == steps and sum(result["topics"].values()) == n
    read_s, read_cpu, data = _best(lambda: read_bag(bag), repeat)
    assert data.message_count == n
    rosbags_s, rosbags_cpu, (count, _total) = _best(lambda: read_rosbags(bag), max(1, min(repeat, 2)))
    assert count == n
    return {
        "messages": n,
        "topics": len(TOPIC_SUFFIXES),
        "steps": steps,
        "file_bytes": size,
        "write_s": write_s,
        "repeat": repeat,
        "analyze_bag_s": analyze_s,
        "analyze_bag_cpu_s": analyze_cpu,
        "read_bag_s": read_s,
        "read_bag_cpu_s": read_cpu,
        "analysis_without_read_s": analyze_s - read_s,
        "rosbags_read_deserialize_s": rosbags_s,
        "rosbags_read_deserialize_cpu_s": rosbags_cpu,
        "ratio_rosbags_over_analyze_bag": rosbags_s / analyze_s,
        "ratio_rosbags_over_read_bag": rosbags_s / read_s,
        "analyze_bag_msgs_per_s": n / analyze_s,
        "rosbags_msgs_per_s": n / rosbags_s,
        "pointing_error_var": result["pointing_error"]["var"],
        "under_5_s": analyze_s < 5.0,
    }


def _table(r: dict[str, Any]) -> str:
    lines = [
        f"{r['messages']:,} Float64 messages ({r['topics']} topics x {r['steps']:,}), "
        f"file {r['file_bytes'] / 2**20:.1f} MiB, written in {r['write_s']:.2f} s; best of {r['repeat']}",
        f"{'':<44}{'wall [s]':>10}{'CPU [s]':>10}{'msg/s':>14}",
        f"{'analyze_bag (read + check + metrics)':<44}{r['analyze_bag_s']:>10.3f}{r['analyze_bag_cpu_s']:>10.3f}"
        f"{r['analyze_bag_msgs_per_s']:>14,.0f}",
        f"{'  of which read_bag':<44}{r['read_bag_s']:>10.3f}{r['read_bag_cpu_s']:>10.3f}",
        f"{'  of which analysis':<44}{r['analysis_without_read_s']:>10.3f}",
        f"{'rosbags Reader + deserialize_cdr':<44}{r['rosbags_read_deserialize_s']:>10.3f}"
        f"{r['rosbags_read_deserialize_cpu_s']:>10.3f}{r['rosbags_msgs_per_s']:>14,.0f}",
        f"ratio rosbags / analyze_bag = {r['ratio_rosbags_over_analyze_bag']:.1f}x "
        f"(rosbags / read_bag = {r['ratio_rosbags_over_read_bag']:.1f}x); "
        f"analyze_bag under 5 s: {'yes' if r['under_5_s'] else 'NO'}",
    ]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=125_000, help="messages per topic (8 topics)")
    parser.add_argument("--repeat", type=int, default=3, help="timed runs of analyze_bag/read_bag (best kept)")
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument("--dir", type=Path, default=None, help="work directory (default: temporary)")
    args = parser.parse_args(argv)
    if args.steps < 2 or args.repeat < 1:
        parser.error("--steps must be >= 2 and --repeat >= 1")
    if args.dir is not None:
        args.dir.mkdir(parents=True, exist_ok=True)
        results = run(args.steps, args.repeat, Path(tempfile.mkdtemp(dir=args.dir)))
    else:
        with tempfile.TemporaryDirectory() as tmp:
            results = run(args.steps, args.repeat, Path(tmp))
    print(json.dumps(results) if args.json else _table(results))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
