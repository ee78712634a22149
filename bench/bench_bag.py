"""Benchmark of fso_ros.bag: write and read speed, and read speed of rosbags on the same bag.

Writes a bag of ``--messages`` Float64 messages over ``--topics`` topics with
:class:`fso_ros.bag.BagWriter` (per-message ``write`` at the default 64 KiB chunk
with the recorder's flush every 0.25 s of recorded time, the same at
``--compare-chunk`` to show the cost of the small chunk, and the vectorised
``write_array``), writes the same messages with the ``mcap`` library's own
``Writer.add_message`` (pre-registered channels, uncompressed 64 KiB chunks, data
CRCs on, CDR bytes packed per message, the same flushes: what a recorder built on
``mcap.Writer`` would cost; and once more with ``add_message`` alone in the loop), then
reads the bag with :func:`fso_ros.bag.read_bag` and with ``rosbags`` (``rosbag2.Reader``
+ ``deserialize_cdr`` of every message, and raw).
Writer rates are also given as a ratio to what the recorder must sustain,
``--topics`` x 1 kHz.

Usage::

    python bench/bench_bag.py                  # table
    python bench/bench_bag.py --json           # one JSON object
    python bench/bench_bag.py --messages 200000

Not a test; nothing here imports rclpy.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path
from typing import Any, Callable

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from fso_ros.bag import BagWriter, loss_window, read_bag  # noqa: E402
from fso_ros.bag.writer import DEFAULT_CHUNK_SIZE  # noqa: E402

T0_NS = 1_700_000_000_000_000_000


def _timed(func: Callable[[], Any]) -> tuple[float, float, Any]:
    """Run ``func``; return (wall seconds, CPU seconds of this process, result)."""
    wall, cpu = time.perf_counter(), time.process_time()
    result = func()
    return time.perf_counter() - wall, time.process_time() - cpu, result


#: Messages between two flushes: the recorder flushes every 0.25 s, i.e. every 250 messages per topic at 1 kHz.
FLUSH_PER_TOPIC = 250


def write_loop(directory: Path, n: int, topics: list[str], chunk_size: int, flush: bool = True) -> None:
    """Per-message write() and (``flush``) the periodic flush(), the recorder's path."""
    values = np.sin(np.arange(n) * 1e-3).tolist()
    k = len(topics)
    every = FLUSH_PER_TOPIC * k
    with BagWriter(directory, chunk_size=chunk_size) as writer:
        for topic in topics:
            writer.add_topic(topic)
        write = writer.write
        for i in range(n):
            t = T0_NS + i * 125_000
            write(topics[i % k], values[i], t, t)
            if flush and i % every == every - 1:
                writer.flush()


def write_loop_library(path: Path, n: int, topics: list[str], flush: bool = True) -> None:
    """The same messages through ``mcap.writer.Writer.add_message``, used as well as it can be
    (``flush=False``: add_message alone in the loop, the CDR payload packed once per message)."""
    from mcap.writer import CompressionType, Writer

    from fso_ros import cdr

    values = np.sin(np.arange(n) * 1e-3).tolist()
    k = len(topics)
    every = FLUSH_PER_TOPIC * k
    with open(path, "wb") as stream:
        writer = Writer(stream, chunk_size=DEFAULT_CHUNK_SIZE, compression=CompressionType.NONE,
                        enable_data_crcs=True)
        writer.start("ros2", "bench")
        schema = writer.register_schema("std_msgs/msg/Float64", "ros2msg", b"float64 data")
        ids = [writer.register_channel(t, "cdr", schema, {"offered_qos_profiles": ""}) for t in topics]
        add, pack, head = writer.add_message, cdr.FLOAT64.pack, cdr.CDR_LE_HEADER
        if not flush:
            for i, (channel, value) in enumerate(zip(ids * (n // k + 1), values)):
                t = T0_NS + i * 125_000
                add(channel, t, pack(head, value), t)
        for i in range(n if flush else 0):
            t = T0_NS + i * 125_000
            add(ids[i % k], t, pack(head, values[i]), t)
            if i % every == every - 1:
                writer.flush()
        writer.finish()


def write_vectorised(directory: Path, n: int, topics: list[str]) -> None:
    """write_array() per topic."""
    k = len(topics)
    times = T0_NS + np.arange(n, dtype=np.int64) * 125_000
    values = np.sin(np.arange(n) * 1e-3)
    with BagWriter(directory) as writer:
        for topic in topics:
            writer.add_topic(topic)
        for j, topic in enumerate(topics):
            writer.write_array(topic, values[j::k], times[j::k], times[j::k])


def read_rosbags(directory: Path, deserialise: bool) -> int:
    """Read every message with rosbags; optionally deserialise its data."""
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import Stores, get_typestore

    typestore = get_typestore(Stores.ROS2_JAZZY)
    count = 0
    total = 0.0
    with Reader(directory) as reader:
        for connection, _timestamp, raw in reader.messages():
            if deserialise:
                total += typestore.deserialize_cdr(raw, connection.msgtype).data
            count += 1
    return count


def run(n: int, n_topics: int, compare_chunk: int, workdir: Path) -> dict[str, Any]:
    """Run every measurement; rates are messages per wall-clock second (``*_cpu``: per CPU second)."""
    topics = [f"/bench/topic_{i}" for i in range(n_topics)]
    r: dict[str, Any] = {"messages": n, "topics": n_topics, "chunk_size": DEFAULT_CHUNK_SIZE}

    def rate(key: str, func: Callable[[], Any]) -> Any:
        wall, cpu, result = _timed(func)
        r[key] = n / wall
        r[f"{key}_cpu"] = n / cpu if cpu > 0 else float("inf")
        r[f"{key}_seconds"] = wall
        return result

    bag = workdir / "bench"
    rate("write_msgs_per_s", lambda: write_loop(bag, n, topics, DEFAULT_CHUNK_SIZE))
    r["file_bytes"] = (bag / "bench_0.mcap").stat().st_size
    r["loss_window_messages"] = loss_window(DEFAULT_CHUNK_SIZE)

    r["compare_chunk_size"] = compare_chunk
    rate("write_msgs_per_s_compare_chunk", lambda: write_loop(workdir / "big", n, topics, compare_chunk, flush=False))
    r["loss_window_messages_compare_chunk"] = loss_window(compare_chunk)

    rate("write_array_msgs_per_s", lambda: write_vectorised(workdir / "vectorised", n, topics))
    rate("mcap_writer_msgs_per_s", lambda: write_loop_library(workdir / "library.mcap", n, topics))
    rate("mcap_writer_tight_msgs_per_s", lambda: write_loop_library(workdir / "tight.mcap", n, topics, flush=False))
    required = 1000.0 * n_topics
    r["required_msgs_per_s"] = required
    for key in ("write_msgs_per_s", "mcap_writer_msgs_per_s", "mcap_writer_tight_msgs_per_s"):
        for suffix in ("", "_cpu"):
            r[f"{key}{suffix}_over_required"] = r[f"{key}{suffix}"] / required

    data = rate("read_bag_msgs_per_s", lambda: read_bag(bag))
    assert data.message_count == n
    assert rate("rosbags_msgs_per_s", lambda: read_rosbags(bag, deserialise=True)) == n
    assert rate("rosbags_raw_msgs_per_s", lambda: read_rosbags(bag, deserialise=False)) == n
    for suffix in ("", "_cpu"):
        ours = r[f"read_bag_msgs_per_s{suffix}"]
        r[f"ratio_ours_over_rosbags{suffix}"] = ours / r[f"rosbags_msgs_per_s{suffix}"]
        r[f"ratio_ours_over_rosbags_raw{suffix}"] = ours / r[f"rosbags_raw_msgs_per_s{suffix}"]
    return r


def _table(r: dict[str, Any]) -> str:
    kib = r["chunk_size"] // 1024
    big = r["compare_chunk_size"] // 1024
    rows = [
        (
            f"write() loop, {kib} KiB chunks",
            "write_msgs_per_s",
            f"loss window {r['loss_window_messages']} msgs; {r['write_msgs_per_s_over_required']:.1f}x "
            f"({r['write_msgs_per_s_cpu_over_required']:.1f}x CPU) the {r['required_msgs_per_s']:,.0f} msg/s needed",
        ),
        (
            f"write() loop, {big} KiB chunks, no flush",
            "write_msgs_per_s_compare_chunk",
            f"loss window {r['loss_window_messages_compare_chunk']} msgs",
        ),
        ("write_array()", "write_array_msgs_per_s", ""),
        (
            f"mcap.Writer.add_message, {kib} KiB",
            "mcap_writer_msgs_per_s",
            f"{r['mcap_writer_msgs_per_s_over_required']:.1f}x ({r['mcap_writer_msgs_per_s_cpu_over_required']:.1f}x "
            f"CPU) the {r['required_msgs_per_s']:,.0f} msg/s needed",
        ),
        (
            "mcap.Writer.add_message, tightest loop",
            "mcap_writer_tight_msgs_per_s",
            f"{r['mcap_writer_tight_msgs_per_s_over_required']:.1f}x "
            f"({r['mcap_writer_tight_msgs_per_s_cpu_over_required']:.1f}x CPU), no flush",
        ),
        ("read_bag (ours)", "read_bag_msgs_per_s", f"{r['read_bag_msgs_per_s_seconds']:.2f} s"),
        ("rosbags + deserialize_cdr", "rosbags_msgs_per_s", f"{r['rosbags_msgs_per_s_seconds']:.2f} s"),
        ("rosbags, raw bytes only", "rosbags_raw_msgs_per_s", f"{r['rosbags_raw_msgs_per_s_seconds']:.2f} s"),
    ]
    width = max(len(label) for label, _, _ in rows)
    lines = [
        f"{r['messages']:,} Float64 messages, {r['topics']} topics, file {r['file_bytes'] / 2**20:.1f} MiB",
        f"{'':<{width}}  {'msg/s (wall)':>14}  {'msg/s (CPU)':>14}",
    ]
    for label, key, note in rows:
        lines.append(f"{label:<{width}}  {r[key]:>14,.0f}  {r[key + '_cpu']:>14,.0f}  {note}")
    lines.append(
        f"{'ratio ours / rosbags':<{width}}  {r['ratio_ours_over_rosbags']:>13.1f}x  "
        f"{r['ratio_ours_over_rosbags_cpu']:>13.1f}x  "
        f"(vs raw rosbags: {r['ratio_ours_over_rosbags_raw']:.1f}x wall)"
    )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--messages", type=int, default=1_000_000)
    parser.add_argument("--topics", type=int, default=8)
    parser.add_argument("--compare-chunk", type=int, default=1024 * 1024, help="bytes")
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument("--dir", type=Path, default=None, help="work directory (default: temporary)")
    args = parser.parse_args(argv)
    if args.messages < 1 or args.topics < 1:
        parser.error("--messages and --topics must be >= 1")
    if args.dir is not None:
        args.dir.mkdir(parents=True, exist_ok=True)
        results = run(args.messages, args.topics, args.compare_chunk, Path(tempfile.mkdtemp(dir=args.dir)))
    else:
        with tempfile.TemporaryDirectory() as tmp:
            results = run(args.messages, args.topics, args.compare_chunk, Path(tmp))
    print(json.dumps(results) if args.json else _table(results))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
