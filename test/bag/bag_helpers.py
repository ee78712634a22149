"""Helpers of the bag tests: a deterministic message sequence and its expected content."""

from __future__ import annotations

import errno
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from fso_ros.bag import BagWriter

TOPICS = ("/fso/error", "/fso/control", "/fso/power")
T0_NS = 1_700_000_000_000_000_000


@dataclass(frozen=True)
class Expected:
    """What a test bag holds, per topic, in log-time order."""

    log_time_ns: dict[str, np.ndarray]
    publish_time_ns: dict[str, np.ndarray]
    values: dict[str, np.ndarray]

    def counts(self) -> dict[str, int]:
        return {name: len(v) for name, v in self.values.items()}


def message(i: int) -> tuple[str, float, int, int]:
    """The i-th message of the deterministic test sequence (topic, value, log, publish)."""
    topic = TOPICS[i % len(TOPICS)]
    value = float(np.sin(0.001 * i) * 1e3 + i * 1e-7)
    log = T0_NS + i * 1_000 + (i % 7) * 13
    return topic, value, log, log - 5_000 - (i % 11)


def expected_prefix(n: int) -> Expected:
    """Expected per-topic content after writing messages 0..n-1."""
    logs: dict[str, list[int]] = {t: [] for t in TOPICS}
    pubs: dict[str, list[int]] = {t: [] for t in TOPICS}
    vals: dict[str, list[float]] = {t: [] for t in TOPICS}
    for i in range(n):
        topic, value, log, pub = message(i)
        logs[topic].append(log)
        pubs[topic].append(pub)
        vals[topic].append(value)
    return Expected(
        {t: np.array(v, dtype=np.int64) for t, v in logs.items()},
        {t: np.array(v, dtype=np.int64) for t, v in pubs.items()},
        {t: np.array(v, dtype=np.float64) for t, v in vals.items()},
    )


def write_bag(directory: Path, n: int, *, chunk_size: int = 4096) -> Expected:
    """Write messages 0..n-1 over TOPICS to ``directory``."""
    with BagWriter(directory, chunk_size=chunk_size) as writer:
        for topic in TOPICS:
            writer.add_topic(topic)
        for i in range(n):
            writer.write(*message(i))
    return expected_prefix(n)


def assert_matches(topics: dict, expected: Expected) -> None:
    """Assert that read topics (name -> TopicData) equal ``expected`` exactly."""
    assert set(topics) == set(expected.values)
    for name, data in topics.items():
        np.testing.assert_array_equal(data.log_time_ns, expected.log_time_ns[name])
        np.testing.assert_array_equal(data.publish_time_ns, expected.publish_time_ns[name])
        np.testing.assert_array_equal(data.values, expected.values[name])


@dataclass(frozen=True)
class ChunkAt:
    """A chunk of a finished file: where its record is and how many messages it holds."""

    offset: int
    length: int
    #: channel id of each of its messages, in file order
    channel_id: np.ndarray

    @property
    def messages(self) -> int:
        return len(self.channel_id)


@dataclass(frozen=True)
class Layout:
    """Chunks (in file order) and summary offset of a finished MCAP file, read with the mcap library."""

    chunks: list[ChunkAt]
    summary_start: int


def file_layout(path: Path) -> Layout:
    """The layout of a finished MCAP file, from its footer and chunk indexes (mcap library, CRCs checked)."""
    from mcap.reader import make_reader
    from mcap.records import Message
    from mcap.stream_reader import StreamReader, breakup_chunk

    with open(path, "rb") as stream:
        summary = make_reader(stream).get_summary()
        assert summary is not None
        stream.seek(-37, 2)
        footer = next(StreamReader(stream, skip_magic=True).records)
        chunks = []
        for index in sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset):
            stream.seek(index.chunk_start_offset)
            chunk = next(StreamReader(stream, skip_magic=True, emit_chunks=True).records)
            records = breakup_chunk(chunk, validate_crc=True)  # type: ignore[arg-type]
            ids = np.array([r.channel_id for r in records if isinstance(r, Message)], dtype=np.uint16)
            chunks.append(ChunkAt(index.chunk_start_offset, index.chunk_length, ids))
    return Layout(chunks, footer.summary_start)  # type: ignore[union-attr]


class FullAfter:
    """A real, unbuffered file whose writes fail with ENOSPC once ``budget`` bytes are written.

    The last write that fits is short, as on a real full disk. Tests give it to a writer by
    replacing :func:`fso_ros.bag.writer._open_output`.
    """

    def __init__(self, path: Path, budget: int) -> None:
        self._file = open(path, "xb", buffering=0)
        self.budget = budget
        self.closed = False

    def write(self, data: bytes | memoryview) -> int:
        if self.budget <= 0:
            raise OSError(errno.ENOSPC, "No space left on device")
        part = bytes(data[: self.budget])
        self.budget -= len(part)
        return self._file.write(part) or 0

    def fileno(self) -> int:
        return self._file.fileno()

    def close(self) -> None:
        self.closed = True
        self._file.close()
