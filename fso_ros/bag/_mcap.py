"""What the writer, reader and recovery share on top of the ``mcap`` library (https://mcap.dev/spec).

The 43-byte Float64 message record (a :mod:`struct` to write, a numpy dtype that decodes a whole
chunk at once), the channel CRC of fso_ros bags, :func:`chunk_at` (a chunk accepted on its CRC
alone) and :func:`scan`, recovery's walk of a data section, which resynchronises past damage
(the library stops at the first damaged record).
"""

from __future__ import annotations

import io
import math
import re
import struct
import zlib
from dataclasses import dataclass, field
from typing import Any, Mapping, Sequence

import numpy as np
from mcap.data_stream import ReadDataStream, RecordBuilder
from mcap.opcode import Opcode
from mcap.records import Channel, Chunk, Header, McapRecord, Message, Schema
from mcap.stream_reader import CRCValidationError, breakup_chunk

from fso_ros import cdr

MAGIC = b"\x89MCAP0\r\n"
HEAD = struct.Struct("<BQ")  # opcode, length: the framing of every record
#: A Message record holding a ``std_msgs/msg/Float64`` as rclpy serialises it: opcode, length,
#: channel_id, sequence, log_time, publish_time, then the 12-byte CDR payload of :mod:`fso_ros.cdr`.
FLOAT64_RECORD = struct.Struct("<BQHIqq" + cdr.FLOAT64.format.lstrip("<"))
FLOAT64_RECORD_SIZE = FLOAT64_RECORD.size  # 43 bytes
FLOAT64_BODY_LENGTH = FLOAT64_RECORD_SIZE - 9  # 34
#: The same record as a numpy structured type, for whole-chunk decoding.
FLOAT64_RECORD_DTYPE = np.dtype([("opcode", "u1"), ("length", "<u8"), ("channel_id", "<u2"), ("sequence", "<u4"),
                                 ("log_time", "<u8"), ("publish_time", "<u8"), ("encapsulation", ">u2"),
                                 ("options", ">u2"), ("value", "<f8")])
assert FLOAT64_RECORD_DTYPE.itemsize == FLOAT64_RECORD_SIZE
#: The ``encapsulation`` field of that record: the representation id of :data:`fso_ros.cdr.CDR_LE_HEADER`.
CDR_LE_ENCAPSULATION = int.from_bytes(cdr.CDR_LE_HEADER[:2], "big")
#: Channel metadata key of fso_ros bags: CRC-32 of the channel's topic, encodings, schema and other
#: metadata. MCAP gives records outside chunks no CRC; this lets recovery verify the channel records
#: of an unfinished file, which has no summary to compare them with. Other readers ignore the key.
CHANNEL_CRC_KEY = "fso_ros_crc32"
_CHUNK_FIXED = struct.Struct("<QQQI")  # start, end, uncompressed size, CRC of the records
_I64_MAX = 2**63 - 1


class Corrupt(Exception):
    """The bytes at ``offset`` are not a valid MCAP structure."""

    def __init__(self, message: str, offset: int) -> None:
        super().__init__(message)
        self.offset = offset


def channel_crc(topic: str, message_encoding: str, schema: Schema | None, metadata: Mapping[str, str]) -> str:
    """The :data:`CHANNEL_CRC_KEY` value of a channel (hex), given its schema (None: schemaless)."""
    fields = [topic, message_encoding] + ([schema.name, schema.encoding] if schema is not None else ["", ""])
    fields += [f"{k}={v}" for k, v in sorted(metadata.items()) if k != CHANNEL_CRC_KEY]
    crc = zlib.crc32(schema.data if schema is not None else b"", zlib.crc32("\0".join(fields).encode()))
    return f"{crc:08x}"


def record_bytes(rec: McapRecord) -> bytes:
    """The bytes of one record, framed by the ``mcap`` library."""
    builder = RecordBuilder()
    rec.write(builder)
    return bytes(builder.end())


@dataclass
class MessageBlock:
    """Messages decoded from one chunk (or one loose record), in file order."""

    channel_id: np.ndarray  # uint16
    log_time: np.ndarray  # int64
    publish_time: np.ndarray  # int64
    value: np.ndarray  # float64; NaN where the payload is not a CDR Float64
    undecodable: set[int] = field(default_factory=set)


def float64_from_cdr(payload: bytes) -> float | None:
    """Value of a CDR-serialised ``std_msgs/msg/Float64`` (any CDR representation), or None if it is not one."""
    if len(payload) < 12 or payload[0] != 0 or payload[1] not in (0x00, 0x01, 0x06, 0x07):
        return None
    return float(struct.unpack_from("<d" if payload[1] in (0x01, 0x07) else ">d", payload, 4)[0])


def messages_block(messages: Sequence[Message], base: int = 0) -> MessageBlock:
    """The block of messages parsed by the ``mcap`` library (outside the numpy fast path)."""
    if any(m.log_time > _I64_MAX or m.publish_time > _I64_MAX for m in messages):
        raise Corrupt("message timestamp does not fit in int64", base)
    values = [float64_from_cdr(m.data) for m in messages]
    return MessageBlock(np.array([m.channel_id for m in messages], dtype=np.uint16),
                        np.array([m.log_time for m in messages], dtype=np.int64),
                        np.array([m.publish_time for m in messages], dtype=np.int64),
                        np.array([math.nan if v is None else v for v in values], dtype=np.float64),
                        {m.channel_id for m, v in zip(messages, values) if v is None})


def decode_chunk(chunk: Chunk, base: int) -> tuple[MessageBlock, list[Schema], list[Channel]]:
    """The messages, schemas and channels of a chunk (``uncompressed_crc``, if not 0, is checked).

    The fast path views an uncompressed chunk made only of 43-byte Float64 message records as a
    numpy structured array; anything else is broken up by the library.
    """
    n, rest = divmod(len(chunk.data), FLOAT64_RECORD_SIZE)
    if chunk.compression == "" and n and not rest:
        arr = np.frombuffer(chunk.data, FLOAT64_RECORD_DTYPE)
        if (bool((arr["opcode"] == Opcode.MESSAGE).all()) and bool((arr["length"] == FLOAT64_BODY_LENGTH).all())
                and bool((arr["encapsulation"] == CDR_LE_ENCAPSULATION).all())):
            log, pub = arr["log_time"], arr["publish_time"]
            if int(log.max()) > _I64_MAX or int(pub.max()) > _I64_MAX:
                raise Corrupt("message timestamp does not fit in int64", base)
            if chunk.uncompressed_crc and zlib.crc32(chunk.data) != chunk.uncompressed_crc:
                raise Corrupt("chunk CRC mismatch", base)
            return MessageBlock(arr["channel_id"].astype(np.uint16), log.astype(np.int64), pub.astype(np.int64),
                                arr["value"].astype(np.float64)), [], []
    try:
        records = breakup_chunk(chunk, validate_crc=True)
    except CRCValidationError:
        raise Corrupt("chunk CRC mismatch", base) from None
    except Exception as exc:  # the library raises struct, Unicode, decompression and its own errors
        raise Corrupt(f"chunk records unreadable ({type(exc).__name__}: {exc})".splitlines()[0], base) from None
    return (messages_block([r for r in records if isinstance(r, Message)], base),
            [r for r in records if isinstance(r, Schema)], [r for r in records if isinstance(r, Channel)])


def concatenate(blocks: Sequence[MessageBlock]) -> MessageBlock:
    """The messages of ``blocks`` as one block, in order."""
    if len(blocks) == 1:
        return blocks[0]
    if not blocks:
        return messages_block([])
    arrays = [np.concatenate([getattr(b, k) for b in blocks]) for k in ("channel_id", "log_time", "publish_time",
                                                                         "value")]
    return MessageBlock(*arrays, set().union(*(b.undecodable for b in blocks)))  # type: ignore[call-arg, arg-type]


@dataclass
class ChunkFound:
    """A chunk found by :func:`chunk_at`: its records, whether its header was damaged, and ``key``, what
    its chunk index must say (offset, length, start, end, compression, compressed and uncompressed size)."""

    end: int
    block: MessageBlock
    schemas: list[Schema]
    channels: list[Channel]
    header_damaged: bool
    key: tuple[int, int, int, int, str, int, int]


def chunk_at(buf: Any, pos: int, limit: int, check_crc: bool = True) -> ChunkFound | str:
    """The chunk whose record starts at ``pos`` in ``buf[:limit]``, or why there is none.

    Its extent is taken from its data length, not from the record's length, and its records are
    accepted on their CRC alone: a chunk whose opcode, record length or time range was damaged is kept.
    (``check_crc=False``: a reader of a file whose data-section CRC, already checked, covers the chunk.)
    """
    fixed_at = pos + 9
    if fixed_at + _CHUNK_FIXED.size + 4 > limit:
        return "the file ends inside a chunk header"
    start, stop, size, crc = _CHUNK_FIXED.unpack_from(buf, fixed_at)
    n = struct.unpack_from("<I", buf, fixed_at + _CHUNK_FIXED.size)[0]
    name_at = fixed_at + _CHUNK_FIXED.size + 4
    if n > 8 or name_at + n + 8 > limit:
        return "not a chunk (bad compression field)"
    compression = bytes(buf[name_at : name_at + n]).decode("ascii", "replace")
    if compression not in ("", "zstd", "lz4"):
        return f"not a chunk (compression {compression!r})"
    data_at = name_at + n + 8
    end = data_at + struct.unpack_from("<Q", buf, name_at + n)[0]
    if end > limit:
        return "the file ends inside a chunk"
    opcode, length = HEAD.unpack_from(buf, pos)
    header_damaged = opcode != Opcode.CHUNK or length != end - pos - 9
    if crc == 0 and header_damaged:
        return "not a chunk (no CRC to verify it)"
    if compression == "" and size != end - data_at and not header_damaged:
        return "chunk size does not match its record"
    try:
        chunk = Chunk(message_start_time=start, message_end_time=stop, uncompressed_size=size, compression=compression,
                      uncompressed_crc=crc if check_crc else 0, data=bytes(buf[data_at:end]))
        block, schemas, channels = decode_chunk(chunk, pos)
    except Corrupt as exc:
        return str(exc) if str(exc) == "chunk CRC mismatch" else f"chunk records unreadable ({exc})"
    return ChunkFound(end, block, schemas, channels, header_damaged,
                      (pos, end - pos, start, stop, compression, end - data_at, size))


@dataclass(frozen=True)
class Skipped:
    """A byte range ``[offset, end)`` of a file that recovery could not use, and why."""

    offset: int
    end: int
    reason: str


@dataclass
class Found:
    """What :func:`scan` found in a data section (schemas and channels: every copy, with its offset)."""

    schemas: dict[int, list[tuple[int, Schema]]] = field(default_factory=dict)
    channels: dict[int, list[tuple[int, Channel]]] = field(default_factory=dict)
    blocks: list[MessageBlock] = field(default_factory=list)
    chunks: list[ChunkFound] = field(default_factory=list)
    skipped: list[Skipped] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    good_until: int = 0
    stop_reason: str | None = None
    magic_ok: bool = True


_SCHEMA_ENCODINGS = ("ros2msg", "ros2idl", "omgidl", "jsonschema", "protobuf", "flatbuffer", "")
#: A ROS topic (relative or absolute) or message type name: what a damaged record rarely still is.
_TOPIC = re.compile(r"/?[A-Za-z_~{][A-Za-z0-9_~{}]*(/[A-Za-z_][A-Za-z0-9_{}]*)*")
_TYPE = re.compile(r"[A-Za-z][A-Za-z0-9_]*(/[A-Za-z][A-Za-z0-9_]*)+")
#: Header, schema and channel records are small; a longer one is a damaged length.
_MAX_SMALL_RECORD = 1 << 20
_SMALL: dict[int, Any] = {Opcode.HEADER: Header, Opcode.SCHEMA: Schema, Opcode.CHANNEL: Channel}


def _small_record(buf: Any, pos: int, limit: int) -> tuple[int, Any] | str:
    """A header, schema or channel record at ``pos`` (or why not): it must fit, parse with the library,
    re-encode to exactly its bytes and look like a ROS name."""
    opcode, length = HEAD.unpack_from(buf, pos)
    end = pos + 9 + length
    if length > _MAX_SMALL_RECORD or end > limit:
        return "record length runs past the file" if end > limit else "record length implausible"
    raw = bytes(buf[pos:end])
    try:
        info = _SMALL[opcode].read(ReadDataStream(io.BytesIO(raw[9:])))
        again = record_bytes(info)
    except Exception as exc:  # the library raises struct, Unicode and its own errors
        return f"damaged record ({type(exc).__name__})"
    if again != raw:  # (also when its fields do not add up to its length)
        return "damaged record (it does not re-encode to its bytes)"
    if isinstance(info, Schema):
        plausible = info.id != 0 and bool(_TYPE.fullmatch(info.name)) and info.encoding in _SCHEMA_ENCODINGS
    elif isinstance(info, Channel):
        plausible = bool(_TOPIC.fullmatch(info.topic)) and info.message_encoding.isprintable() and bool(
            info.message_encoding)
    else:
        plausible = True
    return (end, info) if plausible else "damaged record (implausible name or encoding)"


def _resync(buf: Any, start: int, limit: int) -> int | None:
    """Offset of the first chunk, schema, channel or Data End record at or after ``start`` that proves itself."""
    nxt = {op: buf.find(bytes([op]), start, limit) for op in (Opcode.CHUNK, Opcode.SCHEMA, Opcode.CHANNEL,
                                                               Opcode.DATA_END)}
    while True:
        live = [(at, op) for op, at in nxt.items() if at >= 0]
        if not live:
            return None
        at, op = min(live)
        if at + 9 <= limit:
            if op == Opcode.CHUNK:
                if isinstance(chunk_at(buf, at, limit), ChunkFound):
                    return at
            elif op == Opcode.DATA_END:
                if HEAD.unpack_from(buf, at)[1] == 4 and at + 13 <= limit:
                    return at
            elif not isinstance(_small_record(buf, at, limit), str):
                return at
        nxt[op] = buf.find(bytes([op]), at + 1, limit)


def _loose_float64(buf: Any, pos: int, end: int, found: Found) -> bool:
    """No CRC covers a message outside a chunk: recovery keeps one only if it is exactly a Float64
    record on a known channel with int64 times (a channel record whose opcode flipped to 0x05 is not)."""
    if end - pos != FLOAT64_RECORD_SIZE:
        return False
    _, _, channel_id, _, log_time, publish_time, _, _ = FLOAT64_RECORD.unpack_from(buf, pos)
    return (channel_id in found.channels and log_time >= 0 and publish_time >= 0
            and float64_from_cdr(bytes(buf[pos + 31 : end])) is not None)


def scan(buf: Any, limit: int) -> Found:
    """Walk the data section ``buf[:limit]`` record by record up to its Data End (recovery's parser).

    Past a record it cannot read, the walk resynchronises on the next record that proves itself
    and records what it skipped and why; a cut file gives ``stop_reason``.
    """
    found = Found(magic_ok=bytes(buf[: len(MAGIC)]) == MAGIC)
    pos = len(MAGIC)
    header = _small_record(buf, pos, limit) if pos + 9 <= limit and buf[pos] == Opcode.HEADER else ""
    pos = found.good_until = pos if isinstance(header, str) else header[0]
    while pos < limit:
        if limit - pos < 9:
            found.stop_reason = f"the file ends inside a record header at byte {pos}"
            break
        opcode, length = HEAD.unpack_from(buf, pos)
        end = pos + 9 + length
        reason: str
        if opcode == Opcode.DATA_END and length == 4 and end <= limit:
            found.good_until = end
            return found
        if opcode in (Opcode.SCHEMA, Opcode.CHANNEL):
            small = _small_record(buf, pos, limit)
            if not isinstance(small, str):
                table: Any = found.schemas if opcode == Opcode.SCHEMA else found.channels
                table.setdefault(small[1].id, []).append((pos, small[1]))
                pos = found.good_until = small[0]
                continue
            reason = small
        elif opcode == Opcode.HEADER and pos == len(MAGIC):
            # (a cut one, if nothing verifiable follows; a damaged length, if something does)
            reason = "the Header record runs past the file" if end > limit else "damaged Header record"
        elif end <= limit and (opcode in (Opcode.METADATA, Opcode.ATTACHMENT) or (
                opcode == Opcode.MESSAGE_INDEX and length >= 6 and length == 6 + struct.unpack_from(
                    "<I", buf, pos + 11)[0] and length % 16 == 6)):
            pos = found.good_until = end  # nothing to keep: indexes and metadata.yaml are rebuilt
            continue
        elif opcode == Opcode.MESSAGE and end <= limit and _loose_float64(buf, pos, end, found):
            loose = Chunk(message_start_time=0, message_end_time=0, uncompressed_size=end - pos, uncompressed_crc=0,
                          compression="", data=bytes(buf[pos:end]))  # decoded as a chunk of one record
            found.blocks.append(decode_chunk(loose, pos)[0])
            pos = found.good_until = end
            continue
        else:
            # A chunk, or a record whose opcode was damaged: a chunk proves itself by its CRC.
            chunk = chunk_at(buf, pos, limit)
            if isinstance(chunk, ChunkFound):
                if chunk.header_damaged:
                    found.notes.append(f"the chunk at byte {pos} has a damaged record header; its "
                                       f"{len(chunk.block.log_time)} messages were kept (their CRC verifies)")
                rec: Any
                for rec in [*chunk.schemas, *chunk.channels]:
                    table = found.schemas if isinstance(rec, Schema) else found.channels
                    table.setdefault(rec.id, []).append((pos, rec))
                found.blocks.append(chunk.block)
                found.chunks.append(chunk)
                pos = found.good_until = chunk.end
                continue
            reason = chunk if opcode == Opcode.CHUNK else f"damaged record (opcode 0x{opcode:02x})"
        resumed = _resync(buf, pos + 1, limit)
        if resumed is None:
            cut = "ends inside" in reason or "runs past the file" in reason
            if not cut:  # (a cut tail of an unfinished write is reported as the stop reason only)
                found.skipped.append(Skipped(pos, limit, reason))
            found.stop_reason = f"{reason} at byte {pos}" + ("" if cut else ", and no verifiable record after it")
            break
        found.skipped.append(Skipped(pos, resumed, reason))
        pos = resumed
    else:
        if limit == len(buf):
            found.stop_reason = "the file ends after its last complete record"
    return found
