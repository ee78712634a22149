"""Write rosbag2-layout MCAP bags of ``std_msgs/msg/Float64`` topics without rclpy.

A bag is a directory holding ``<name>_0.mcap`` and, once closed, ``metadata.yaml`` (the layout of
``ros2 bag record -s mcap`` on Jazzy). The ``mcap`` library's record classes frame every record but
the messages: those are packed straight into 43-byte records (:data:`~fso_ros.bag._mcap.FLOAT64_RECORD`)
of an in-memory chunk, written with its message indexes in one unbuffered ``write`` once it reaches
``chunk_size`` bytes. A killed process loses only that chunk (:func:`loss_window`); the first failed
write (disk full) cuts the file back to its last complete record, a prefix ``fso bag recover`` rebuilds.

**Why not** ``mcap.writer.Writer``: it puts the schema and channel records into the first chunk, so
a damaged first chunk of a killed recording (no summary) would take every topic name with it; here
they stand outside the chunks, each with its own CRC (:data:`~fso_ros.bag._mcap.CHANNEL_CRC_KEY`).
And its ``add_message``, called in the tightest loop with a pre-packed CDR payload, stays under 5x
the recorder's 40,000 msg/s: 129-146 k vs 0.98-1.11 M msg per CPU second for :meth:`BagWriter.write`
(1e6 messages, 8 topics, 2026-12-21).
"""

from __future__ import annotations

import math
import os
import struct
import zlib
from dataclasses import replace
from pathlib import Path
from types import TracebackType
from typing import BinaryIO, Mapping, NoReturn, Sequence

import numpy as np
from mcap.opcode import Opcode
from mcap.records import (Channel, Chunk, ChunkIndex, DataEnd, Header, Metadata, MetadataIndex, Schema, Statistics,
                          SummaryOffset)
from numpy.typing import ArrayLike

from fso_ros import cdr
from fso_ros.bag import _mcap
from fso_ros.bag._metadata import (DEFAULT_QOS, FLOAT64_SCHEMA, FLOAT64_TYPE, FLOAT64_TYPE_HASH, QosProfile,
                                   TopicRecord, build_metadata, dump_yaml, parse_qos_profiles, qos_profiles_to_yaml,
                                   write_metadata_file)
from fso_ros.errors import BagError, ParameterError

#: Default chunk size in bytes: a SIGKILL loses at most 1,524 Float64 messages, and the writer stays fast.
DEFAULT_CHUNK_SIZE = 64 * 1024
MIN_CHUNK_SIZE, MAX_CHUNK_SIZE = 1024, 64 * 1024 * 1024
_PACK, _OP, _LEN, _CDR = _mcap.FLOAT64_RECORD.pack, Opcode.MESSAGE, _mcap.FLOAT64_BODY_LENGTH, cdr.CDR_LE_HEADER
_RECORD = _mcap.FLOAT64_RECORD_SIZE


def messages_per_chunk(chunk_size: int) -> int:
    """Float64 messages a chunk of ``chunk_size`` bytes holds when it is closed."""
    return math.ceil(chunk_size / _RECORD)


def loss_window(chunk_size: int = DEFAULT_CHUNK_SIZE) -> int:
    """Most messages a SIGKILL can lose with this chunk size (the unfinished chunk)."""
    return messages_per_chunk(chunk_size) - 1


def _open_output(path: Path) -> BinaryIO:
    """Create ``path`` unbuffered; the one place the writers open their file (tests inject ENOSPC here)."""
    return open(path, "xb", buffering=0)


def _stamps(value: ArrayLike, name: str) -> np.ndarray:
    arr = np.asarray(value).reshape(-1)
    if arr.size and (arr.dtype.kind not in "iu" or int(arr.min()) < 0 or int(arr.max()) > 2**63 - 1):
        raise ParameterError(f"{name} must be integers (ns) in [0, 2**63), got dtype {arr.dtype}")
    return arr.astype(np.int64)


class BagWriter:
    """Write a rosbag2 MCAP bag of ``std_msgs/msg/Float64`` topics.

    Parameters
    ----------
    directory : str or Path
        The bag directory; created if missing, refused if it is a file or not empty.
    name : str, optional
        Stem of the MCAP file, ``<name>_0.mcap`` (a name ending in ``.mcap``: the file name itself);
        defaults to the directory name, as ``ros2 bag record``.
    chunk_size : int
        Chunk size in bytes, in [1 KiB, 64 MiB] (default 64 KiB; see :func:`loss_window`).
    custom_data : mapping of str to str, optional
        Stored as ``custom_data`` in ``metadata.yaml``.

    Notes
    -----
    Not thread-safe: call it from one thread (e.g. a single-threaded executor). Only :meth:`close`
    and ``flush(fsync=True)`` put the data on the disk. After a failed write every call raises the
    same :class:`~fso_ros.errors.BagError`.

    Examples
    --------
    >>> with BagWriter("run1") as bag:                       # doctest: +SKIP
    ...     bag.add_topic("/fso/error")
    ...     bag.write("/fso/error", 0.25, log_time_ns=t, publish_time_ns=t)
    """

    #: The one-line error of the first failed write; the writer is unusable once set.
    error: str | None = None

    def __init__(self, directory: str | os.PathLike[str], *, name: str | None = None,
                 chunk_size: int = DEFAULT_CHUNK_SIZE, custom_data: Mapping[str, str] | None = None) -> None:
        self._closed, self._chunk_size = True, chunk_size  # until the file exists, close() has nothing to do
        if isinstance(chunk_size, bool) or not isinstance(chunk_size, int) or not (
                MIN_CHUNK_SIZE <= chunk_size <= MAX_CHUNK_SIZE):  # checked before the directory is made
            raise ParameterError(f"chunk_size must be an integer number of bytes in [{MIN_CHUNK_SIZE}, "
                                 f"{MAX_CHUNK_SIZE}], got {chunk_size!r}")
        bag_dir = Path(directory)
        if bag_dir.exists() or bag_dir.is_symlink():
            if not bag_dir.is_dir():
                raise BagError(f"{bag_dir} exists and is not a directory")
            if any(bag_dir.iterdir()):
                raise BagError(f"{bag_dir} is not empty; refusing to overwrite an existing bag")
        stem = bag_dir.resolve().name if name is None else name
        if not isinstance(stem, str) or not stem or "/" in stem or stem in (".", ".."):
            raise ParameterError(f"name must be a non-empty file name without '/', got {name!r}")
        if custom_data is not None and not all(isinstance(k, str) and isinstance(v, str)
                                               for k, v in custom_data.items()):
            raise ParameterError("custom_data must map strings to strings")
        try:
            bag_dir.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise BagError(f"cannot create {bag_dir}: {exc.strerror or exc}") from None
        self.directory, self._custom_data = bag_dir, custom_data
        self._path = bag_dir / (stem if stem.endswith(".mcap") else f"{stem}_0.mcap")
        try:
            self._file = _open_output(self._path)
        except OSError as exc:
            raise BagError(f"cannot create {self._path}: {exc.strerror or exc}") from None
        self._closed, self._offset, self._crc, self._buf = False, 0, 0, bytearray()
        self._channel_ids: dict[str, int] = {}
        self._schemas: dict[str, Schema] = {}
        self._topics: list[TopicRecord] = []  # index: channel id - 1 (message_count filled in by close)
        self._channels: list[Channel] = []
        self._chunk_indexes: list[ChunkIndex] = []
        self._counts: dict[int, int] = {}
        self._emit(_mcap.MAGIC + _mcap.record_bytes(Header("ros2", "fso_ros.bag")))

    def _emit(self, data: bytes) -> None:
        if self.error is not None:
            raise BagError(self.error)
        view = memoryview(data)
        try:
            while view:
                written = self._file.write(view)
                if not written:
                    raise OSError("nothing written")
                view = view[written:]
        except OSError as exc:
            self._fail(exc)
        self._crc = zlib.crc32(data, self._crc)
        self._offset += len(data)

    @property
    def messages_in_file(self) -> int:
        """Messages of the chunks written to the file (not those of the chunk being filled)."""
        return sum(self._counts.values())

    def _fail(self, exc: OSError, *, synced: bool = False) -> NoReturn:
        """Fail the writer after a write error: cut the file back to its last complete record, raise."""
        if not synced:
            try:
                os.ftruncate(self._file.fileno(), self._offset)
            except OSError:
                pass
        self.abandon()
        done = "could not be put on disk" if synced else f"keeps the {self._offset} bytes written before"
        self.error = (f"cannot write to {self._path}: {exc.strerror or exc}; the file {done} "
                      f"({self.messages_in_file} messages in complete chunks): run `fso bag recover "
                      f"{self._path.parent}` (with --out DIR on another disk if this one is full)")
        raise BagError(self.error)

    def abandon(self) -> None:
        """Close the file without finishing it (after an error); later writes fail."""
        try:
            self._file.close()
        except OSError:
            pass
        self._channel_ids = {}  # write() now fails at its topic lookup, at no cost to the fast path
        self._buf.clear()
        self._closed = True

    def add_channel(self, topic: str, type_name: str, schema: bytes, qos_yaml: str, type_hash: str) -> int:
        """Write a schema (once per type) and a CDR channel record outside any chunk; return the channel id.

        The channel metadata holds ``offered_qos_profiles`` (rosbag2's YAML string, copied verbatim),
        ``topic_type_hash`` if given, and :data:`~fso_ros.bag._mcap.CHANNEL_CRC_KEY`. Raises BagError
        if the topic was added already, the writer is closed or ``qos_yaml`` does not parse.
        """
        if self._closed:
            raise BagError(f"{self._path}: the writer is closed")
        if topic in self._channel_ids:
            raise BagError(f"topic {topic!r} was already added")
        profiles = parse_qos_profiles(qos_yaml)
        if type_name not in self._schemas:
            self._schemas[type_name] = Schema(id=len(self._schemas) + 1, data=schema, encoding="ros2msg",
                                              name=type_name)
            self._emit(_mcap.record_bytes(self._schemas[type_name]))
        info = self._schemas[type_name]
        metadata = {"offered_qos_profiles": qos_yaml, **({"topic_type_hash": type_hash} if type_hash else {})}
        metadata[_mcap.CHANNEL_CRC_KEY] = _mcap.channel_crc(topic, "cdr", info, metadata)
        channel = Channel(id=len(self._channel_ids) + 1, topic=topic, message_encoding="cdr", metadata=metadata,
                          schema_id=info.id)
        self._emit(_mcap.record_bytes(channel))
        self._topics.append(TopicRecord(topic, type_name, "cdr", profiles, type_hash, 0))
        self._channels.append(channel)
        self._channel_ids[topic], self._counts[channel.id] = channel.id, 0
        return channel.id

    def _not_writable(self, topic: object) -> BagError:
        if self.error is not None:
            return BagError(self.error)
        if self._closed:
            return BagError(f"{self._path}: the writer is closed")
        return BagError(f"topic {topic!r} was not added (call add_topic first)")

    def write(self, topic: str, value: float, log_time_ns: int, publish_time_ns: int) -> None:
        """Append one Float64 message: ``value`` on ``topic`` (added before), times in ns in ``[0, 2**63)``.

        Raises BagError if the topic is unknown or the writer closed or failed, ParameterError if a
        time is not such an integer or ``value`` is not a number.
        """
        try:
            if log_time_ns < 0 or publish_time_ns < 0:
                raise ValueError
            self._buf += _PACK(_OP, _LEN, self._channel_ids[topic], 0, log_time_ns, publish_time_ns, _CDR, value)
        except KeyError:
            raise self._not_writable(topic) from None
        except (struct.error, TypeError, ValueError):
            for name, stamp in (("log_time_ns", log_time_ns), ("publish_time_ns", publish_time_ns)):
                if isinstance(stamp, bool) or not isinstance(stamp, (int, np.integer)) or not 0 <= stamp < 2**63:
                    raise ParameterError(f"{name} must be an integer of nanoseconds in [0, 2**63), got "
                                         f"{stamp!r}") from None
            raise ParameterError(f"value must be a real number, got {value!r}") from None
        if len(self._buf) >= self._chunk_size:
            self._finish_chunk()

    def write_array(self, topic: str, values: ArrayLike, log_time_ns: ArrayLike,
                    publish_time_ns: ArrayLike | None = None) -> None:
        """Append many messages of one topic at once (vectorised :meth:`write`; publish times default to log)."""
        if self._closed or topic not in self._channel_ids:
            raise self._not_writable(topic)
        try:
            vals = np.asarray(values, dtype=np.float64).reshape(-1)
        except (TypeError, ValueError):
            raise ParameterError("values must be an array of real numbers") from None
        logs = _stamps(log_time_ns, "log_time_ns")
        pubs = logs if publish_time_ns is None else _stamps(publish_time_ns, "publish_time_ns")
        if not len(vals) == len(logs) == len(pubs):
            raise ParameterError(f"values, log_time_ns and publish_time_ns must have the same length, "
                                 f"got {len(vals)}, {len(logs)}, {len(pubs)}")
        self.write_block(np.full(len(vals), self._channel_ids[topic], dtype=np.uint16), logs, pubs, vals)

    def write_block(self, channel_ids: np.ndarray, logs: np.ndarray, pubs: np.ndarray, values: np.ndarray) -> None:
        """Append messages of any channels (ids from :meth:`add_channel`), in order."""
        arr = np.zeros(len(values), dtype=_mcap.FLOAT64_RECORD_DTYPE)
        arr["opcode"], arr["length"], arr["encapsulation"] = _OP, _LEN, _mcap.CDR_LE_ENCAPSULATION
        arr["channel_id"], arr["log_time"], arr["publish_time"], arr["value"] = channel_ids, logs, pubs, values
        data, done = memoryview(arr.tobytes()), 0
        while done < len(arr):
            take = min(max(1, math.ceil((self._chunk_size - len(self._buf)) / _RECORD)), len(arr) - done)
            self._buf += data[done * _RECORD : (done + take) * _RECORD]
            done += take
            if len(self._buf) >= self._chunk_size:
                self._finish_chunk()

    def _finish_chunk(self) -> None:
        if not self._buf:
            return
        data = bytes(self._buf)
        self._buf.clear()
        arr = np.frombuffer(data, _mcap.FLOAT64_RECORD_DTYPE)
        ids, logs = arr["channel_id"], arr["log_time"]
        start, end = int(logs.min()), int(logs.max())
        chunk = _mcap.record_bytes(Chunk(message_start_time=start, message_end_time=end, uncompressed_size=len(data),
                                         uncompressed_crc=zlib.crc32(data), compression="", data=data))
        # Message indexes (log time, offset in the chunk) per channel, sorted by time: numpy, not the
        # library's per-entry loop.
        order = np.lexsort((logs, ids))
        index_offsets, counted, parts, position = {}, {}, [], self._offset + len(chunk)
        for group in np.split(order, np.flatnonzero(np.diff(ids[order])) + 1):
            pairs = np.empty((len(group), 2), dtype="<u8")
            pairs[:, 0], pairs[:, 1] = logs[group], group.astype(np.uint64) * np.uint64(_RECORD)
            raw, channel_id = pairs.tobytes(), int(ids[group[0]])
            parts.append(struct.pack("<BQHI", Opcode.MESSAGE_INDEX, 6 + len(raw), channel_id, len(raw)) + raw)
            index_offsets[channel_id], counted[channel_id] = position, len(group)
            position += len(parts[-1])
        indexes, chunk_offset = b"".join(parts), self._offset
        self._emit(chunk + indexes)
        for channel_id, n in counted.items():  # counted once they are in the file (a failed write keeps none)
            self._counts[channel_id] += n
        self._chunk_indexes.append(ChunkIndex(
            message_start_time=start, message_end_time=end, chunk_start_offset=chunk_offset,
            chunk_length=len(chunk), message_index_offsets=index_offsets, message_index_length=len(indexes),
            compression="", compressed_size=len(data), uncompressed_size=len(data)))

    def flush(self, fsync: bool = False) -> None:
        """Write the chunk being filled now (the loss window drops to zero); ``fsync``: put the file on disk."""
        if self._closed:
            return
        self._finish_chunk()
        if fsync:
            try:
                os.fsync(self._file.fileno())
            except OSError as exc:
                self._fail(exc, synced=True)

    @property
    def time_range(self) -> tuple[int, int]:
        """First and last log time (ns) of the messages in complete chunks; (0, 0) without any."""
        indexes = self._chunk_indexes
        return (min(c.message_start_time for c in indexes), max(c.message_end_time for c in indexes)) if indexes \
            else (0, 0)

    @property
    def mcap_path(self) -> Path:
        """The MCAP file."""
        return self._path

    @property
    def closed(self) -> bool:
        """True once :meth:`close` has run."""
        return self._closed

    @property
    def message_count(self) -> int:
        """Messages written so far (including the chunk being filled)."""
        return sum(self._counts.values()) + len(self._buf) // _RECORD

    def add_topic(self, name: str, qos: QosProfile | Sequence[QosProfile] = DEFAULT_QOS) -> None:
        """Declare a ``std_msgs/msg/Float64`` topic (a name starting with ``/``) and its offered QoS.

        ``qos`` is one profile per publisher (default :data:`~fso_ros.bag.DEFAULT_QOS`). Raises
        BagError if the topic was added already or the writer is closed, ParameterError for a bad name or QoS.
        """
        if not isinstance(name, str) or not name.startswith("/") or len(name) < 2:
            raise ParameterError(f"topic name must be a string starting with '/', got {name!r}")
        profiles = (qos,) if isinstance(qos, QosProfile) else tuple(qos)
        if not all(isinstance(p, QosProfile) for p in profiles):
            raise ParameterError("qos must be a QosProfile or a sequence of QosProfile")
        self.add_channel(name, FLOAT64_TYPE, FLOAT64_SCHEMA, qos_profiles_to_yaml(profiles), FLOAT64_TYPE_HASH)

    def close(self) -> None:
        """Write the last chunk, the rosbag2 Metadata record, Data End, summary, footer, then ``metadata.yaml``.

        Twice is harmless. Raises BagError if a write failed, now or before; the file is then a
        clean prefix that ``fso bag recover`` rebuilds.
        """
        if self.error is not None:
            raise BagError(self.error)
        if self._closed:
            return
        self._finish_chunk()
        topics = [replace(t, message_count=self._counts[i + 1]) for i, t in enumerate(self._topics)]
        info = build_metadata(self._path.name, topics, *self.time_range, self._custom_data)
        rec = _mcap.record_bytes(Metadata(name="rosbag2", metadata={"serialized_metadata": dump_yaml(info)}))
        metadata_index = MetadataIndex(offset=self._offset, length=len(rec), name="rosbag2")
        self._emit(rec + _mcap.record_bytes(DataEnd(zlib.crc32(rec, self._crc))))
        summary_start, (start, end) = self._offset, self.time_range
        stats = Statistics(
            message_count=sum(self._counts.values()), schema_count=len(self._schemas),
            channel_count=len(self._channels), attachment_count=0, metadata_count=1,
            chunk_count=len(self._chunk_indexes), message_start_time=start, message_end_time=end,
            channel_message_counts=dict(sorted(self._counts.items())))
        groups: list[tuple[int, Sequence[_mcap.McapRecord]]] = [
            (Opcode.SCHEMA, list(self._schemas.values())), (Opcode.CHANNEL, self._channels),
            (Opcode.STATISTICS, [stats]), (Opcode.CHUNK_INDEX, self._chunk_indexes),
            (Opcode.METADATA_INDEX, [metadata_index])]
        body, offsets = bytearray(), bytearray()
        for opcode, records in groups:
            if records:
                data = b"".join(_mcap.record_bytes(r) for r in records)
                offsets += _mcap.record_bytes(SummaryOffset(opcode, summary_start + len(body), len(data)))
                body += data
        head = struct.pack("<BQQQ", Opcode.FOOTER, 20, summary_start, summary_start + len(body))
        summary = bytes(body + offsets)
        self._emit(summary + head + struct.pack("<I", zlib.crc32(head, zlib.crc32(summary))) + _mcap.MAGIC)
        try:
            os.fsync(self._file.fileno())
        except OSError as exc:
            self._fail(exc, synced=True)
        self._file.close()
        self._closed, self._channel_ids = True, {}
        try:
            write_metadata_file(self.directory, info)
        except BagError as exc:
            self.error = (f"{exc}; the MCAP file {self._path.name} is complete: run `fso bag recover "
                          f"{self.directory}` to write metadata.yaml")
            raise BagError(self.error) from None

    def __enter__(self) -> BagWriter:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        if exc_type is not None and self.error is not None:
            return  # the write error is already propagating; do not raise it a second time
        self.close()
