"""Read rosbag2 MCAP bags of ``std_msgs/msg/Float64`` topics into numpy arrays.

:func:`read_bag` checks everything it reads: the magic, header, footer and summary CRC, the
data-section CRC (in a file without one, each chunk's CRC), that the summary describes the data
section exactly, and that ``metadata.yaml`` agrees with the MCAP. Any failure is a one-line
:class:`~fso_ros.errors.BagError`; a bag never closed is reported as such, pointing at ``fso bag
recover``. The summary is parsed by the ``mcap`` library's ``StreamReader`` once its CRC, which the
library does not check, is; the chunks it indexes are read with :func:`fso_ros.bag._mcap.chunk_at`
(a file with messages outside indexed chunks, which rosbag2 and this package never write, is refused).
"""

from __future__ import annotations

import io
import mmap
import os
import struct
import zlib
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, BinaryIO

import numpy as np
from mcap.opcode import Opcode
from mcap.records import Channel, ChunkIndex, Schema, Statistics
from mcap.stream_reader import StreamReader

from fso_ros.bag import _mcap
from fso_ros.bag._metadata import (FLOAT64_TYPE, METADATA_FILE, ParsedMetadata, QosProfile, parse_qos_profiles,
                                   read_metadata_file)
from fso_ros.errors import BagError

ProgressCallback = Callable[[int, int], None]


@dataclass(frozen=True)
class TopicData:
    """The messages of one topic, sorted by log time (stable): read-only arrays of ns and values."""

    name: str
    type: str
    log_time_ns: np.ndarray  # int64, log (receive) times
    publish_time_ns: np.ndarray  # int64
    values: np.ndarray  # float64, the ``data`` fields
    qos: tuple[QosProfile, ...] = ()  # the offered QoS recorded for the topic

    def __len__(self) -> int:
        return len(self.values)


@dataclass(frozen=True)
class BagData:
    """A bag read by :func:`read_bag`: the ``rosbag2_bagfile_information`` mapping, topics by name, directory."""

    metadata: dict[str, Any]
    topics: dict[str, TopicData]
    directory: Path = field(default_factory=Path)

    @property
    def message_count(self) -> int:
        """Messages read (over the selected topics)."""
        return sum(len(t) for t in self.topics.values())


def bag_directory(directory: str | os.PathLike[str]) -> Path:
    """``directory`` as a Path if it is a directory, else BagError."""
    try:
        path = Path(directory)
    except TypeError:
        raise BagError(f"bag path must be a path, got {directory!r}") from None
    if not path.exists():
        raise BagError(f"bag directory {path} does not exist")
    if not path.is_dir():
        raise BagError(f"{path} is not a bag directory (it is a file; a bag is a directory with metadata.yaml)")
    return path


def _load_metadata(bag_dir: Path) -> tuple[ParsedMetadata, list[Path]]:
    if not (bag_dir / METADATA_FILE).is_file():
        mcaps = sorted(p.name for p in bag_dir.glob("*.mcap"))
        if mcaps:
            raise BagError(f"{bag_dir} has {mcaps[0]} but no metadata.yaml: the recording was not closed "
                           f"(run `fso bag recover {bag_dir}`)")
        raise BagError(f"{bag_dir} is not a bag: it has neither metadata.yaml nor an .mcap file")
    meta = read_metadata_file(bag_dir / METADATA_FILE)
    paths = [bag_dir / Path(rel).name for rel in meta.relative_file_paths]
    for rel, path in zip(meta.relative_file_paths, paths):
        if not path.is_file():
            raise BagError(f"{bag_dir}: metadata.yaml lists {rel!r}, which does not exist")
    return meta, paths


class Truncated(_mcap.Corrupt):
    """The file has no footer: it ends before the writer closed it."""


@dataclass
class Summary:
    """The summary section of an MCAP file; ``data_crc``: of the Data End before it (None: no Data End)."""

    schemas: dict[int, Schema] = field(default_factory=dict)
    channels: dict[int, Channel] = field(default_factory=dict)
    statistics: Statistics | None = None
    chunk_indexes: list[ChunkIndex] = field(default_factory=list)
    summary_start: int = 0
    data_crc: int | None = None
    crc: int = 0


_TAIL = 9 + 20 + len(_mcap.MAGIC)  # footer record and magic


def read_summary(stream: BinaryIO, size: int) -> Summary:
    """Read and CRC-check the footer and summary section (an mmap is a stream too).

    Raises :class:`Truncated` if the file has no valid footer, :class:`~fso_ros.bag._mcap.Corrupt`
    if the summary fails its CRC or points outside the file.
    """
    if size < len(_mcap.MAGIC) + _TAIL:
        raise Truncated("file is too short to hold an MCAP footer", 0)
    footer_at = size - _TAIL
    stream.seek(footer_at)
    tail = stream.read(_TAIL)
    if tail[-len(_mcap.MAGIC):] != _mcap.MAGIC or tail[:9] != _mcap.HEAD.pack(Opcode.FOOTER, 20):
        raise Truncated("file does not end with an MCAP footer and magic", size)
    start, offsets_start, crc = struct.unpack_from("<QQI", tail, 9)
    if not len(_mcap.MAGIC) + 13 <= start <= footer_at or not (offsets_start == 0 or
                                                                start <= offsets_start <= footer_at):
        raise _mcap.Corrupt("footer points outside the file (or the file has no summary)", footer_at)
    stream.seek(start - 13)
    data_end, body = stream.read(13), stream.read(footer_at - start)
    if crc and zlib.crc32(tail[:25], zlib.crc32(body)) != crc:
        raise _mcap.Corrupt("summary CRC mismatch", start)
    summary = Summary(summary_start=start, crc=crc)
    if data_end[:9] == _mcap.HEAD.pack(Opcode.DATA_END, 4):
        summary.data_crc = int.from_bytes(data_end[9:], "little")
    try:
        for rec in StreamReader(io.BytesIO(body + tail), skip_magic=True, record_size_limit=size).records:
            if isinstance(rec, (Schema, Channel)):
                (summary.schemas if isinstance(rec, Schema) else summary.channels)[rec.id] = rec  # type: ignore
            elif isinstance(rec, Statistics):
                summary.statistics = rec
            elif isinstance(rec, ChunkIndex):
                summary.chunk_indexes.append(rec)
    except Exception as exc:  # the library raises struct, Unicode and its own errors
        raise _mcap.Corrupt(f"summary unreadable ({type(exc).__name__})", start) from None
    return summary


@dataclass
class McapContent:
    """What :func:`read_mcap_file` read from one MCAP file (counts per channel id; log-time span)."""

    path: Path
    channels: dict[int, Channel]
    schemas: dict[int, Schema]
    messages: _mcap.MessageBlock
    counts: dict[int, int]
    start: int
    end: int


def _counts(channel_ids: np.ndarray) -> dict[int, int]:
    counts = np.bincount(channel_ids)
    return {int(i): int(counts[i]) for i in np.flatnonzero(counts)}


def _read_chunks(buf: Any, summary: Summary, progress: Callable[[int], None] | None
                 ) -> tuple[_mcap.MessageBlock, dict[int, Channel], dict[int, Schema]]:
    """The messages of the chunks the summary indexes and the channels and schemas known.

    The data-section CRC is checked first (then it covers the chunk CRCs); every chunk must match
    its index, cover its messages' times, and the statistics the messages.
    """
    start, data_crc, stats = summary.summary_start, summary.data_crc, summary.statistics
    if bytes(buf[: len(_mcap.MAGIC)]) != _mcap.MAGIC or buf[len(_mcap.MAGIC)] != Opcode.HEADER:
        raise _mcap.Corrupt("not an MCAP file (bad magic or no Header record)", 0)
    if data_crc is None or (data_crc and zlib.crc32(memoryview(buf)[: start - 13]) != data_crc):
        raise _mcap.Corrupt("data section CRC mismatch" if data_crc else "no Data End before the summary", start)
    blocks, channels, schemas = [], dict(summary.channels), dict(summary.schemas)
    for index in sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset):
        key = (index.chunk_start_offset, index.chunk_length, index.message_start_time, index.message_end_time,
               index.compression, index.compressed_size, index.uncompressed_size)
        chunk = _mcap.chunk_at(buf, key[0], start - 13, check_crc=not data_crc)
        if isinstance(chunk, str):
            raise _mcap.Corrupt(chunk, key[0])
        logs = chunk.block.log_time
        if chunk.header_damaged or chunk.key != key or len(logs) and (int(logs.min()) < key[2] or
                                                                      int(logs.max()) > key[3]):
            raise _mcap.Corrupt("chunk differs from its chunk index or its time range misses messages", key[0])
        channels.update((c.id, c) for c in chunk.channels)
        schemas.update((s.id, s) for s in chunk.schemas)
        blocks.append(chunk.block)
        if progress is not None:
            progress(sum(len(b.log_time) for b in blocks))
    block = _mcap.concatenate(blocks)
    ids, logs = block.channel_id, block.log_time
    if stats is None or (stats.message_count, stats.chunk_count, {k: v for k, v in stats.channel_message_counts.items()
                                                                    if v}) != (len(ids), len(blocks), _counts(ids)):
        raise _mcap.Corrupt("the summary's Statistics record is missing or does not count the chunks' messages", start)
    if len(ids) and (stats.message_start_time, stats.message_end_time) != (int(logs.min()), int(logs.max())):
        raise _mcap.Corrupt("statistics time range differs from the messages", start)
    return block, channels, schemas


def read_mcap_file(path: Path, *, decode: bool, progress: Callable[[int], None] | None) -> McapContent:
    """Read and check one MCAP file: its summary only (``decode=False``) or every message too.

    Raises BagError if the file is truncated (no footer), corrupted or unreadable.
    """
    try:
        with open(path, "rb") as stream:
            try:
                summary = read_summary(stream, os.fstat(stream.fileno()).st_size)
                stats = summary.statistics
                if stats is None:
                    raise _mcap.Corrupt("the summary has no Statistics record", summary.summary_start)
                if not decode:
                    return McapContent(path, summary.channels, summary.schemas, _mcap.messages_block([]),
                                       dict(stats.channel_message_counts), stats.message_start_time,
                                       stats.message_end_time)
                with mmap.mmap(stream.fileno(), 0, access=mmap.ACCESS_READ) as buf:
                    block, channels, schemas = _read_chunks(buf, summary, progress)
            except Truncated as exc:
                raise BagError(f"{path} is truncated ({exc}); the recording was interrupted — "
                               f"run `fso bag recover {path.parent}`") from None
            except _mcap.Corrupt as exc:
                raise BagError(f"{path} is corrupted: {exc} (byte {exc.offset})") from None
            except (OSError, BagError):
                raise
            except Exception as exc:  # the library raises struct, Unicode and its own errors
                raise BagError(f"{path} is corrupted: {type(exc).__name__}: {exc}".splitlines()[0]) from None
    except OSError as exc:
        raise BagError(f"cannot read {path}: {exc.strerror or exc}") from None
    logs = block.log_time
    return McapContent(path, channels, schemas, block, _counts(block.channel_id), int(logs.min()) if len(logs) else 0,
                       int(logs.max()) if len(logs) else 0)


def _check_against_metadata(bag_dir: Path, meta: ParsedMetadata,
                            files: list[McapContent]) -> dict[str, tuple[QosProfile, ...]]:
    """Check metadata.yaml against the MCAP files; return the QoS of each topic."""
    where = f"{bag_dir}: metadata.yaml disagrees with the MCAP"
    types: dict[str, str] = {}
    qos: dict[str, tuple[QosProfile, ...]] = {}
    counts: dict[str, int] = {}
    for content in files:
        for channel_id, channel in content.channels.items():
            topic, schema = channel.topic, content.schemas.get(channel.schema_id)
            record = meta.topics.get(topic)
            try:
                profiles = parse_qos_profiles(channel.metadata.get("offered_qos_profiles", ""))
            except BagError as exc:
                raise BagError(f"{content.path}: channel {topic!r}: {exc}") from None
            type_name = schema.name if schema is not None else ""
            if topic in types and (types[topic], qos[topic]) != (type_name, profiles):
                raise BagError(f"{content.path}: topic {topic!r} has channels of different type or QoS")
            types[topic], qos[topic] = type_name, profiles
            counts[topic] = counts.get(topic, 0) + content.counts.get(channel_id, 0)
            if record is not None and channel.message_encoding != record.serialization_format:
                raise BagError(f"{where}: topic {topic!r} is {channel.message_encoding!r} in the MCAP "
                               f"but {record.serialization_format!r} in metadata.yaml")
            type_hash = channel.metadata.get("topic_type_hash", "")
            if record is not None and type_hash and record.type_description_hash not in ("", type_hash):
                raise BagError(f"{where}: topic {topic!r} has a different type hash")
        unknown = set(content.counts) - set(content.channels)
        if unknown:
            raise BagError(f"{content.path} is corrupted: messages on undeclared channel {min(unknown)}")
    for names, there in ((set(meta.topics) - set(types), "are in metadata.yaml but not in the MCAP"),
                         (set(types) - set(meta.topics), "are in the MCAP but not in metadata.yaml")):
        if names:
            raise BagError(f"{where}: topics {sorted(names)} {there}")
    for name, record in meta.topics.items():  # (then message_count, their sum, agrees too)
        for wrong, text in ((record.type != types[name], f"topic {name!r} is {types[name]!r} in the MCAP but "
                             f"{record.type!r} in metadata.yaml"),
                            (record.qos != qos[name], f"offered_qos_profiles of topic {name!r} differ"),
                            (record.message_count != counts[name], f"topic {name!r} has {record.message_count} "
                             f"messages in metadata.yaml but {counts[name]} in the MCAP")):
            if wrong:
                raise BagError(f"{where}: {text}")
    spans = [(c.start, c.end) for c in files if sum(c.counts.values())]
    start, end = (min(s for s, _ in spans), max(e for _, e in spans)) if spans else (0, 0)
    if spans and (meta.starting_time_ns, meta.duration_ns) != (start, end - start):
        raise BagError(f"{where}: starting_time/duration {meta.starting_time_ns}/{meta.duration_ns} ns "
                       f"but the messages span {start}..{end} ns")
    by_name = {c.path.name: c for c in files}
    for file_path, start, duration, message_count in meta.files:
        listed = by_name.get(Path(file_path).name)
        if listed is None:
            raise BagError(f"{where}: files lists {file_path!r}, which is not in relative_file_paths")
        count = sum(listed.counts.values())
        if message_count != count:
            raise BagError(f"{where}: files entry {file_path!r} has {message_count} messages but the file {count}")
        if count and (start, duration) != (listed.start, listed.end - listed.start):
            raise BagError(f"{where}: files entry {file_path!r} has a wrong starting_time/duration")
    return qos


def _readonly(arr: np.ndarray) -> np.ndarray:
    arr.flags.writeable = False
    return arr


def read_bag(directory: str | os.PathLike[str], topics: str | Iterable[str] | None = None, *,
             progress: ProgressCallback | None = None) -> BagData:
    """Read the Float64 topics of a bag.

    Parameters
    ----------
    directory : str or Path
        The bag directory (``metadata.yaml`` + MCAP file).
    topics : str or iterable of str, optional
        Topics to return; all by default. Every topic is still checked.
    progress : callable, optional
        ``progress(done, total)`` in messages, called after each chunk and once at the end.

    Returns
    -------
    BagData
        Metadata and, per topic, read-only arrays sorted by log time.

    Raises
    ------
    BagError
        If the bag is missing, not a bag, truncated, corrupted, inconsistent with its metadata.yaml,
        or a selected topic is not ``std_msgs/msg/Float64``.
    """
    bag_dir = bag_directory(directory)
    meta, paths = _load_metadata(bag_dir)
    names = list(meta.topics) if topics is None else [topics] if isinstance(topics, str) else list(topics)
    if not all(isinstance(n, str) for n in names):
        raise BagError(f"topics must be topic names, got {topics!r}")
    unknown = [n for n in names if n not in meta.topics]
    if unknown:
        raise BagError(f"{bag_dir}: no topic {unknown[0]!r} in the bag (it has {sorted(meta.topics)})")
    total, files = meta.message_count, list[McapContent]()
    for path in paths:
        base = sum(len(c.messages.log_time) for c in files)
        report = None if progress is None else lambda n, call=progress, base=base: call(min(base + n, total), total)
        files.append(read_mcap_file(path, decode=True, progress=report))
    topic_qos = _check_against_metadata(bag_dir, meta, files)
    result: dict[str, TopicData] = {}
    for name in dict.fromkeys(names):
        record = meta.topics[name]
        if record.type != FLOAT64_TYPE:
            raise BagError(f"{bag_dir}: topic {name!r} is {record.type!r}; read_bag reads {FLOAT64_TYPE} only")
        parts = []
        for content in files:
            ids = [cid for cid, ch in content.channels.items() if ch.topic == name]
            m = content.messages
            if any(cid in m.undecodable for cid in ids):
                raise BagError(f"{content.path}: topic {name!r} has messages that are not CDR Float64")
            mask = m.channel_id == ids[0] if len(ids) == 1 else np.isin(m.channel_id, np.array(ids, np.uint16))
            parts.append((m.log_time[mask], m.publish_time[mask], m.value[mask]))
        log, pub, val = (p[0] if len(p) == 1 else np.concatenate(p) for p in zip(*parts))
        if len(log) > 1 and not bool((log[1:] >= log[:-1]).all()):
            order = np.argsort(log, kind="stable")
            log, pub, val = log[order], pub[order], val[order]
        result[name] = TopicData(name, record.type, _readonly(log), _readonly(pub), _readonly(val), topic_qos[name])
    if progress is not None:
        progress(total, total)
    return BagData(metadata=meta.raw, topics=result, directory=bag_dir)


def bag_info(directory: str | os.PathLike[str]) -> dict[str, Any]:
    """Summarise a bag from metadata.yaml and the MCAP summaries, checked against each other (no chunk is read).

    Returns ``directory``, ``files``, ``size_bytes``, ``ros_distro``, ``version``, ``message_count``,
    ``starting_time_ns``, ``duration_ns``, ``end_time_ns`` and ``topics``: ``{name: {type,
    message_count, qos}}``. Raises BagError as :func:`read_bag`.
    """
    bag_dir = bag_directory(directory)
    meta, paths = _load_metadata(bag_dir)
    topic_qos = _check_against_metadata(bag_dir, meta, [read_mcap_file(p, decode=False, progress=None)
                                                         for p in paths])
    return {
        "directory": str(bag_dir), "files": [p.name for p in paths], "size_bytes": sum(p.stat().st_size for p in paths),
        "ros_distro": meta.ros_distro, "version": meta.version, "message_count": meta.message_count,
        "starting_time_ns": meta.starting_time_ns, "duration_ns": meta.duration_ns,
        "end_time_ns": meta.starting_time_ns + meta.duration_ns,
        "topics": {name: {"type": rec.type, "message_count": rec.message_count,
                          "qos": [q.to_rosbag2_dict() for q in topic_qos[name]]} for name, rec in meta.topics.items()},
    }
