"""Read rosbag2 MCAP bags of ``std_msgs/msg/Float64`` topics into numpy arrays.

:func:`read_bag` checks everything it reads: the MCAP magic, header, footer and
summary CRC, the data-section CRC (or, in a file without one, each chunk's CRC),
that the summary
(statistics, channels, chunk indexes) describes what the data section holds, and
that ``metadata.yaml`` agrees with the MCAP (topic set, types, QoS, message
counts, start time and duration). Any failure raises
:class:`~fso_ros.errors.BagError` with a one-line message; a bag that was never
closed (no footer, no ``metadata.yaml``) is reported as such, pointing at
the command ``fso bag recover``.

The records are read with the ``mcap`` library (its ``StreamReader``, which also
checks the data-section CRC); the footer's summary CRC, which the library does not
check, is checked here. Uncompressed chunks made only of 43-byte Float64 message
records (what :class:`~fso_ros.bag.BagWriter` writes) are decoded as one numpy
structured array each; other chunks are broken up by the library.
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
from mcap.records import (
    Channel,
    Chunk,
    ChunkIndex,
    Header,
    Message,
    Schema,
    Statistics,
)
from mcap.stream_reader import StreamReader, breakup_chunk

from fso_ros.bag import _mcap
from fso_ros.bag._metadata import (
    FLOAT64_TYPE,
    METADATA_FILE,
    ParsedMetadata,
    read_metadata_file,
)
from fso_ros.bag.qos import QosProfile, parse_qos_profiles
from fso_ros.errors import BagError

ProgressCallback = Callable[[int, int], None]


@dataclass(frozen=True)
class TopicData:
    """The messages of one topic, sorted by log time (stable).

    Attributes
    ----------
    name : str
        Topic name.
    type : str
        Message type (``std_msgs/msg/Float64``).
    log_time_ns : numpy.ndarray of int64
        Log (receive) times in ns.
    publish_time_ns : numpy.ndarray of int64
        Publish times in ns.
    values : numpy.ndarray of float64
        The ``data`` fields.
    qos : tuple of QosProfile
        The offered QoS recorded for the topic.
    """

    name: str
    type: str
    log_time_ns: np.ndarray
    publish_time_ns: np.ndarray
    values: np.ndarray
    qos: tuple[QosProfile, ...] = ()

    def __len__(self) -> int:
        return len(self.values)


@dataclass(frozen=True)
class BagData:
    """A bag read by :func:`read_bag`.

    Attributes
    ----------
    metadata : dict
        The parsed ``rosbag2_bagfile_information`` mapping of ``metadata.yaml``.
    topics : dict of str to TopicData
        The topics read, by name.
    directory : Path
        The bag directory.
    """

    metadata: dict[str, Any]
    topics: dict[str, TopicData]
    directory: Path = field(default_factory=Path)

    @property
    def message_count(self) -> int:
        """Messages read (over the selected topics)."""
        return sum(len(t) for t in self.topics.values())


# --------------------------------------------------------------------------- helpers


def bag_directory(directory: str | os.PathLike[str]) -> Path:
    """Check that ``directory`` is a directory and return it as a Path.

    Raises
    ------
    BagError
        If it is missing or not a directory.
    """
    try:
        path = Path(directory)
    except TypeError:
        raise BagError(f"bag path must be a path, got {directory!r}") from None
    if not path.exists():
        raise BagError(f"bag directory {path} does not exist")
    if not path.is_dir():
        raise BagError(
            f"{path} is not a bag directory (it is a file; a bag is a directory with metadata.yaml)"
        )
    return path


def _load_metadata(bag_dir: Path) -> ParsedMetadata:
    meta_path = bag_dir / METADATA_FILE
    if not meta_path.is_file():
        mcaps = sorted(p.name for p in bag_dir.glob("*.mcap"))
        if mcaps:
            raise BagError(
                f"{bag_dir} has {mcaps[0]} but no metadata.yaml: the recording was not closed "
                f"(run `fso bag recover {bag_dir}`)"
            )
        raise BagError(f"{bag_dir} is not a bag: it has neither metadata.yaml nor an .mcap file")
    return read_metadata_file(meta_path)


def _mcap_paths(bag_dir: Path, meta: ParsedMetadata) -> list[Path]:
    paths = []
    for rel in meta.relative_file_paths:
        path = bag_dir / Path(rel).name
        if not path.is_file():
            raise BagError(f"{bag_dir}: metadata.yaml lists {rel!r}, which does not exist")
        paths.append(path)
    return paths


@dataclass
class McapContent:
    """What :func:`read_mcap_file` read from one MCAP file."""

    path: Path
    channels: dict[int, Channel]
    schemas: dict[int, Schema]
    messages: _mcap.MessageBlock
    #: message count per channel id (from decoded messages or from the statistics)
    counts: dict[int, int]
    start: int
    end: int


def _corrupt(path: Path, exc: Exception, *, finished: bool = False) -> BagError:
    if isinstance(exc, _Truncated) and not finished:
        return BagError(
            f"{path} is truncated ({exc}); the recording was interrupted — "
            f"run `fso bag recover {path.parent}`"
        )
    if isinstance(exc, _mcap.Corrupt):
        return BagError(f"{path} is corrupted: {exc} (byte {exc.offset})")
    return BagError(f"{path} is corrupted: {type(exc).__name__}: {exc}".splitlines()[0])


class _Truncated(_mcap.Corrupt):
    """The file has no footer: it ends before the writer closed it."""


@dataclass
class Summary:
    """The summary section of an MCAP file, read through its footer with the ``mcap`` library."""

    schemas: dict[int, Schema] = field(default_factory=dict)
    channels: dict[int, Channel] = field(default_factory=dict)
    statistics: Statistics | None = None
    chunk_indexes: list[ChunkIndex] = field(default_factory=list)
    summary_start: int = 0
    #: CRC of the Data End record just before the summary (0: none; None: no Data End there).
    data_crc: int | None = None


_FOOTER_AND_MAGIC = 9 + 20 + len(_mcap.MAGIC)


def read_summary(stream: BinaryIO, size: int) -> Summary:
    """Read and CRC-check the footer and the summary section of an MCAP file.

    The footer is checked here (the ``mcap`` library does not check the summary
    CRC); the summary records are parsed by the library.

    Raises
    ------
    _Truncated
        If the file has no valid footer (it was not closed, or it was cut).
    fso_ros.bag._mcap.Corrupt
        If the summary fails its CRC or points outside the file.
    """
    if size < len(_mcap.MAGIC) + _FOOTER_AND_MAGIC:
        raise _Truncated("file is too short to hold an MCAP footer", 0)
    footer_at = size - _FOOTER_AND_MAGIC
    stream.seek(footer_at)
    tail = stream.read(_FOOTER_AND_MAGIC)
    if tail[-len(_mcap.MAGIC):] != _mcap.MAGIC or tail[:9] != struct.pack("<BQ", Opcode.FOOTER, 20):
        raise _Truncated("file does not end with an MCAP footer and magic", size)
    start, offsets_start, crc = struct.unpack_from("<QQI", tail, 9)
    if not len(_mcap.MAGIC) + 13 <= start <= footer_at or not (
        offsets_start == 0 or start <= offsets_start <= footer_at
    ):
        raise _mcap.Corrupt("footer points outside the file (or the file has no summary)", footer_at)
    stream.seek(start)
    body = stream.read(footer_at - start)
    if crc and zlib.crc32(tail[:25], zlib.crc32(body)) != crc:
        raise _mcap.Corrupt("summary CRC mismatch", start)
    summary = Summary(summary_start=start)
    stream.seek(start - 13)
    data_end = stream.read(13)
    if data_end[:9] == struct.pack("<BQ", Opcode.DATA_END, 4):
        summary.data_crc = int.from_bytes(data_end[9:], "little")
    try:
        for rec in StreamReader(io.BytesIO(body + tail), skip_magic=True, record_size_limit=size).records:
            if isinstance(rec, Schema):
                summary.schemas[rec.id] = rec
            elif isinstance(rec, Channel):
                summary.channels[rec.id] = rec
            elif isinstance(rec, Statistics):
                summary.statistics = rec
            elif isinstance(rec, ChunkIndex):
                summary.chunk_indexes.append(rec)
    except Exception as exc:  # the library raises struct, Unicode and its own errors
        raise _mcap.Corrupt(f"summary unreadable ({type(exc).__name__})", start) from None
    return summary


@dataclass
class _Scan:
    schemas: dict[int, Schema] = field(default_factory=dict)
    channels: dict[int, Channel] = field(default_factory=dict)
    #: (offset, record length, start, end, compression, compressed size, uncompressed size) per chunk
    chunks: list[tuple[int, int, int, int, str, int, int]] = field(default_factory=list)
    blocks: list[_mcap.MessageBlock] = field(default_factory=list)
    data_end_offset: int = -1


def _register(scan: _Scan, schemas: list[Schema], channels: list[Channel], at: int) -> None:
    for schema in schemas:
        if schema.id == 0 or scan.schemas.setdefault(schema.id, schema) != schema:
            raise _mcap.Corrupt(f"schema id {schema.id} is invalid or redefined differently", at)
    for channel in channels:
        if scan.channels.setdefault(channel.id, channel) != channel:
            raise _mcap.Corrupt(f"channel id {channel.id} is redefined differently", at)
        if channel.schema_id != 0 and channel.schema_id not in scan.schemas:
            raise _mcap.Corrupt(f"channel {channel.topic!r} refers to unknown schema {channel.schema_id}", at)


#: The data-section records parsed with the library; message indexes, metadata and attachments are skipped.
_PARSED: dict[int, Any] = {Opcode.HEADER: Header, Opcode.SCHEMA: Schema, Opcode.CHANNEL: Channel, Opcode.CHUNK: Chunk,
                           Opcode.MESSAGE: Message}
_SKIPPED = (Opcode.MESSAGE_INDEX, Opcode.METADATA, Opcode.ATTACHMENT)


def _scan_data(buf: Any, summary: Summary, progress: Callable[[int], None] | None) -> _Scan:
    """Walk the data section ``buf[:summary_start]``; the ``mcap`` library parses each record.

    Every record must fit in the data section and be read to its last byte; the
    data-section CRC is checked when the file has one, else each chunk's CRC.
    """
    scan = _Scan()
    limit, pos, decoded = summary.summary_start, len(_mcap.MAGIC), 0
    if bytes(buf[:pos]) != _mcap.MAGIC:
        raise _mcap.Corrupt("not an MCAP file (bad magic)", 0)
    while True:
        opcode, length = struct.unpack_from("<BQ", buf, pos) if pos + 9 <= limit else (None, 0)
        end = pos + 9 + length
        if opcode is None or end > limit:
            raise _mcap.Corrupt("record runs past the data section", pos)
        if opcode == Opcode.DATA_END:
            crc = int.from_bytes(buf[pos + 9 : end], "little") if length == 4 else -1
            if crc < 0 or (crc and crc != zlib.crc32(memoryview(buf)[:pos])):
                raise _mcap.Corrupt("Data End record is bad or the data section CRC mismatches", pos)
            scan.data_end_offset = pos
            return scan
        if (opcode == Opcode.HEADER) != (pos == len(_mcap.MAGIC)):
            raise _mcap.Corrupt("the file does not start with one Header record", pos)
        if opcode in _PARSED:
            rec = _mcap.parse(_PARSED[opcode], buf[pos + 9 : end], pos)
            if isinstance(rec, Schema):
                _register(scan, [rec], [], pos)
            elif isinstance(rec, Channel):
                _register(scan, [], [rec], pos)
            elif isinstance(rec, (Chunk, Message)):
                if isinstance(rec, Chunk):
                    block = _chunk_block(scan, rec, pos, not summary.data_crc)
                    scan.chunks.append((pos, end - pos, rec.message_start_time, rec.message_end_time,
                                        rec.compression, len(rec.data), rec.uncompressed_size))
                else:
                    block = _mcap.messages_block([rec])
                known = np.zeros(65536, dtype=bool)
                known[list(scan.channels)] = True
                if not known[block.channel_id].all():
                    raise _mcap.Corrupt("message on an unknown channel id", pos)
                scan.blocks.append(block)
                decoded += len(block.log_time)
                if progress is not None:
                    progress(decoded)
        elif opcode not in _SKIPPED and opcode < 0x80:
            raise _mcap.Corrupt(f"unexpected record opcode 0x{opcode:02x} in the data section", pos)
        pos = end


def _chunk_block(scan: _Scan, chunk: Chunk, at: int, check_crc: bool) -> _mcap.MessageBlock:
    if chunk.compression not in ("", "zstd", "lz4"):
        raise _mcap.Corrupt(f"unsupported chunk compression {chunk.compression!r}", at)
    if chunk.compression == "":  # what BagWriter writes: the numpy fast path
        if len(chunk.data) != chunk.uncompressed_size:
            raise _mcap.Corrupt("chunk size does not match its record", at)
        if check_crc and chunk.uncompressed_crc and zlib.crc32(chunk.data) != chunk.uncompressed_crc:
            raise _mcap.Corrupt("chunk CRC mismatch", at)
        block, schemas, channels = _mcap.decode_chunk_records(chunk.data, at)
    else:
        records = breakup_chunk(chunk, validate_crc=check_crc)
        schemas = [r for r in records if isinstance(r, Schema)]
        channels = [r for r in records if isinstance(r, Channel)]
        block = _mcap.messages_block([r for r in records if isinstance(r, Message)])
    _register(scan, schemas, channels, at)
    if len(block.log_time) and (
        int(block.log_time.min()) < chunk.message_start_time or int(block.log_time.max()) > chunk.message_end_time
    ):
        raise _mcap.Corrupt("chunk time range does not cover its messages", at)
    return block


def _counts(channel_ids: np.ndarray) -> dict[int, int]:
    counts = np.bincount(channel_ids)
    return {int(i): int(counts[i]) for i in np.flatnonzero(counts)}


def _check_summary(scan: _Scan, summary: Summary) -> None:
    """Check that the summary describes the data section exactly."""
    at = summary.summary_start
    if scan.data_end_offset + 13 != summary.summary_start:
        raise _mcap.Corrupt("the data section does not end where the summary starts", at)
    stats = summary.statistics
    if stats is None:
        raise _mcap.Corrupt("the summary has no Statistics record", at)
    ids = np.concatenate([b.channel_id for b in scan.blocks]) if scan.blocks else np.empty(0, np.uint16)
    decoded = _counts(ids)
    claimed = {k: v for k, v in stats.channel_message_counts.items() if v}
    if stats.message_count != len(ids) or claimed != decoded:
        raise _mcap.Corrupt(
            f"statistics count {stats.message_count} messages but the data holds {len(ids)}", at
        )
    if stats.chunk_count != len(scan.chunks):
        raise _mcap.Corrupt("statistics chunk count differs from the data section", at)
    if len(ids):
        logs = [b.log_time for b in scan.blocks if len(b.log_time)]
        lo, hi = min(int(x.min()) for x in logs), max(int(x.max()) for x in logs)
        if (stats.message_start_time, stats.message_end_time) != (lo, hi):
            raise _mcap.Corrupt("statistics time range differs from the messages", at)
    # Writers may put a channel (schema) in the data section only once it has a
    # message, but the summary, when it repeats them, must agree with the data.
    for kind, in_summary, in_data in (
        ("channel", summary.channels, scan.channels),
        ("schema", summary.schemas, scan.schemas),
    ):
        if in_summary and any(in_summary.get(k) != v for k, v in in_data.items()):
            raise _mcap.Corrupt(f"summary {kind}s differ from the data section", at)
    if summary.chunk_indexes:
        indexed = sorted(
            (c.chunk_start_offset, c.chunk_length, c.message_start_time, c.message_end_time,
             c.compression, c.compressed_size, c.uncompressed_size)
            for c in summary.chunk_indexes
        )
        if indexed != sorted(scan.chunks):
            raise _mcap.Corrupt("chunk indexes do not match the chunks of the data section", at)


def read_mcap_file(path: Path, *, decode: bool, progress: Callable[[int], None] | None) -> McapContent:
    """Read and check one MCAP file: its summary only (``decode=False``) or every message too.

    Raises
    ------
    BagError
        If the file is truncated (no footer), corrupted or unreadable.
    """
    try:
        with open(path, "rb") as stream:
            size = os.fstat(stream.fileno()).st_size
            try:
                summary = read_summary(stream, size)
                stats = summary.statistics
                if stats is None:
                    raise _mcap.Corrupt("the summary has no Statistics record", summary.summary_start)
            except _mcap.Corrupt as exc:
                raise _corrupt(path, exc) from None
            if not decode:
                empty = _mcap.messages_block([])
                return McapContent(path, summary.channels, summary.schemas, empty,
                                    dict(stats.channel_message_counts),
                                    stats.message_start_time, stats.message_end_time)
            try:
                with mmap.mmap(stream.fileno(), 0, access=mmap.ACCESS_READ) as buf:
                    scan = _scan_data(buf, summary, progress)
                _check_summary(scan, summary)
            except Exception as exc:  # the library raises struct, Unicode and its own errors
                raise _corrupt(path, exc, finished=True) from None
    except OSError as exc:
        raise BagError(f"cannot read {path}: {exc.strerror or exc}") from None
    block = _mcap.concatenate(scan.blocks)
    counts = _counts(block.channel_id)
    logs = block.log_time
    return McapContent(path, {**scan.channels, **summary.channels}, {**scan.schemas, **summary.schemas},
                        block, counts, int(logs.min()) if len(logs) else 0, int(logs.max()) if len(logs) else 0)


def _channel_qos(channel: Channel, path: Path) -> tuple[QosProfile, ...]:
    try:
        return parse_qos_profiles(channel.metadata.get("offered_qos_profiles", ""))
    except BagError as exc:
        raise BagError(f"{path}: channel {channel.topic!r}: {exc}") from None


def _check_against_metadata(
    bag_dir: Path, meta: ParsedMetadata, files: list[McapContent]
) -> dict[str, tuple[QosProfile, ...]]:
    """Check metadata.yaml against the MCAP files; return the QoS of each topic."""
    where = f"{bag_dir}: metadata.yaml disagrees with the MCAP"
    topic_types: dict[str, str] = {}
    topic_qos: dict[str, tuple[QosProfile, ...]] = {}
    topic_counts: dict[str, int] = {}
    for content in files:
        for channel_id, channel in content.channels.items():
            schema = content.schemas.get(channel.schema_id)
            type_name = schema.name if schema is not None else ""
            qos = _channel_qos(channel, content.path)
            if channel.topic in topic_types and (
                topic_types[channel.topic] != type_name or topic_qos[channel.topic] != qos
            ):
                raise BagError(
                    f"{content.path}: topic {channel.topic!r} has channels of different type or QoS"
                )
            topic_types[channel.topic] = type_name
            topic_qos[channel.topic] = qos
            count = content.counts.get(channel_id, 0)
            topic_counts[channel.topic] = topic_counts.get(channel.topic, 0) + count
            record = meta.topics.get(channel.topic)
            if record is not None:
                if channel.message_encoding != record.serialization_format:
                    raise BagError(
                        f"{where}: topic {channel.topic!r} is {channel.message_encoding!r} in the MCAP "
                        f"but {record.serialization_format!r} in metadata.yaml"
                    )
                hash_mcap = channel.metadata.get("topic_type_hash", "")
                if hash_mcap and record.type_description_hash and hash_mcap != record.type_description_hash:
                    raise BagError(f"{where}: topic {channel.topic!r} has a different type hash")
        unknown = set(content.counts) - set(content.channels)
        if unknown:
            raise BagError(f"{content.path} is corrupted: messages on undeclared channel {min(unknown)}")
    missing = sorted(set(meta.topics) - set(topic_types))
    if missing:
        raise BagError(f"{where}: topics {missing} are in metadata.yaml but not in the MCAP")
    extra = sorted(set(topic_types) - set(meta.topics))
    if extra:
        raise BagError(f"{where}: topics {extra} are in the MCAP but not in metadata.yaml")
    for name, record in meta.topics.items():
        if record.type != topic_types[name]:
            raise BagError(
                f"{where}: topic {name!r} is {topic_types[name]!r} in the MCAP "
                f"but {record.type!r} in metadata.yaml"
            )
        if record.qos != topic_qos[name]:
            raise BagError(f"{where}: offered_qos_profiles of topic {name!r} differ")
        if record.message_count != topic_counts[name]:
            raise BagError(
                f"{where}: topic {name!r} has {record.message_count} messages in metadata.yaml "
                f"but {topic_counts[name]} in the MCAP"
            )
    total = sum(topic_counts.values())
    if meta.message_count != total:
        raise BagError(f"{where}: message_count {meta.message_count} but the MCAP holds {total}")
    with_messages = [c for c in files if sum(c.counts.values())]
    if total:
        start = min(c.start for c in with_messages)
        end = max(c.end for c in with_messages)
        if meta.starting_time_ns != start or meta.duration_ns != end - start:
            raise BagError(
                f"{where}: starting_time/duration {meta.starting_time_ns}/{meta.duration_ns} ns "
                f"but the messages span {start}..{end} ns"
            )
    by_name = {c.path.name: c for c in files}
    for rec in meta.files:
        listed = by_name.get(Path(rec.path).name)
        if listed is None:
            raise BagError(f"{where}: files lists {rec.path!r}, which is not in relative_file_paths")
        count = sum(listed.counts.values())
        if rec.message_count != count:
            raise BagError(
                f"{where}: files entry {rec.path!r} has {rec.message_count} messages "
                f"but the file {count}"
            )
        span = (listed.start, listed.end - listed.start)
        if count and (rec.starting_time_ns, rec.duration_ns) != span:
            raise BagError(f"{where}: files entry {rec.path!r} has a wrong starting_time/duration")
    return topic_qos


def _selected(topics: str | Iterable[str] | None, meta: ParsedMetadata, bag_dir: Path) -> list[str]:
    if topics is None:
        return list(meta.topics)
    names = [topics] if isinstance(topics, str) else list(topics)
    if not all(isinstance(n, str) for n in names):
        raise BagError(f"topics must be topic names, got {topics!r}")
    unknown = [n for n in names if n not in meta.topics]
    if unknown:
        raise BagError(f"{bag_dir}: no topic {unknown[0]!r} in the bag (it has {sorted(meta.topics)})")
    return list(dict.fromkeys(names))


def _readonly(arr: np.ndarray) -> np.ndarray:
    arr.flags.writeable = False
    return arr


# --------------------------------------------------------------------------- public API


def read_bag(
    directory: str | os.PathLike[str],
    topics: str | Iterable[str] | None = None,
    *,
    progress: ProgressCallback | None = None,
) -> BagData:
    """Read the Float64 topics of a bag.

    Parameters
    ----------
    directory : str or Path
        The bag directory (``metadata.yaml`` + MCAP file).
    topics : str or iterable of str, optional
        Topics to return; all by default. Every topic is still checked.
    progress : callable, optional
        ``progress(done, total)`` in messages, called after each chunk and once at
        the end.

    Returns
    -------
    BagData
        Metadata and, per topic, read-only arrays sorted by log time.

    Raises
    ------
    BagError
        If the bag is missing, not a bag, truncated, corrupted, inconsistent with
        its metadata.yaml, or a selected topic is not ``std_msgs/msg/Float64``.
    """
    bag_dir = bag_directory(directory)
    meta = _load_metadata(bag_dir)
    wanted = _selected(topics, meta, bag_dir)
    total = meta.message_count
    files: list[McapContent] = []
    done_before = 0

    for path in _mcap_paths(bag_dir, meta):
        report = None
        if progress is not None:
            base = done_before

            def report(n: int, base: int = base) -> None:
                progress(min(base + n, total), total)

        content = read_mcap_file(path, decode=True, progress=report)
        done_before += len(content.messages.log_time)
        files.append(content)
    topic_qos = _check_against_metadata(bag_dir, meta, files)

    result: dict[str, TopicData] = {}
    for name in wanted:
        record = meta.topics[name]
        if record.type != FLOAT64_TYPE:
            raise BagError(
                f"{bag_dir}: topic {name!r} is {record.type!r}; read_bag reads {FLOAT64_TYPE} only"
            )
        logs, pubs, vals = [], [], []
        for content in files:
            ids = [cid for cid, ch in content.channels.items() if ch.topic == name]
            m = content.messages
            if any(cid in m.undecodable for cid in ids):
                raise BagError(f"{content.path}: topic {name!r} has messages that are not CDR Float64")
            if len(ids) == 1:
                mask = m.channel_id == ids[0]
            else:
                mask = np.isin(m.channel_id, np.array(ids, dtype=np.uint16))
            logs.append(m.log_time[mask])
            pubs.append(m.publish_time[mask])
            vals.append(m.value[mask])
        log, pub, val = (x[0] if len(x) == 1 else np.concatenate(x) for x in (logs, pubs, vals))
        if len(log) > 1 and not bool((log[1:] >= log[:-1]).all()):
            order = np.argsort(log, kind="stable")
            log, pub, val = log[order], pub[order], val[order]
        result[name] = TopicData(
            name=name,
            type=record.type,
            log_time_ns=_readonly(log),
            publish_time_ns=_readonly(pub),
            values=_readonly(val),
            qos=topic_qos[name],
        )
    if progress is not None:
        progress(total, total)
    return BagData(metadata=meta.raw, topics=result, directory=bag_dir)


def bag_info(directory: str | os.PathLike[str]) -> dict[str, Any]:
    """Summarise a bag from metadata.yaml and the MCAP summaries (no message is decoded).

    The MCAP footers, summary CRCs and statistics are checked against
    ``metadata.yaml``; chunks are not read (use :func:`read_bag` for a full check).

    Returns
    -------
    dict
        ``directory``, ``files``, ``size_bytes``, ``ros_distro``, ``version``,
        ``message_count``, ``starting_time_ns``, ``duration_ns``, ``end_time_ns`` and
        ``topics``: ``{name: {type, message_count, qos}}``.

    Raises
    ------
    BagError
        As :func:`read_bag`.
    """
    bag_dir = bag_directory(directory)
    meta = _load_metadata(bag_dir)
    paths = _mcap_paths(bag_dir, meta)
    files = [read_mcap_file(path, decode=False, progress=None) for path in paths]
    topic_qos = _check_against_metadata(bag_dir, meta, files)
    return {
        "directory": str(bag_dir),
        "files": [p.name for p in paths],
        "size_bytes": sum(p.stat().st_size for p in paths),
        "ros_distro": meta.ros_distro,
        "version": meta.version,
        "message_count": meta.message_count,
        "starting_time_ns": meta.starting_time_ns,
        "duration_ns": meta.duration_ns,
        "end_time_ns": meta.starting_time_ns + meta.duration_ns,
        "topics": {
            name: {
                "type": rec.type,
                "message_count": rec.message_count,
                "qos": [q.to_rosbag2_dict() for q in topic_qos[name]],
            }
            for name, rec in meta.topics.items()
        },
    }
