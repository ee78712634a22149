"""Low-level MCAP records: encoders for the writer and a bounded scanner for readers.

Only what fso_ros bags need is implemented, following the MCAP specification
(https://mcap.dev/spec): the record framing ``opcode:u8, length:u64, body``,
little-endian integers, ``String``/``Bytes`` with a ``u32`` length prefix and
``Map`` with a ``u32`` byte-length prefix. Files are checked against the ``mcap``
library and ``rosbags`` in the tests.

The scanner walks the data section record by record with bounded reads (a bad
length can never make it allocate more than the file holds or loop forever). In
``strict`` mode any inconsistency raises :class:`_Corrupt`; in lenient mode
(recovery) it stops at the first bad record and reports how far it got.
"""

from __future__ import annotations

import math
import struct
import zlib
from dataclasses import dataclass, field
from typing import Mapping, Sequence

import numpy as np

from mcap.records import Message

from fso_ros import cdr

MAGIC = b"\x89MCAP0\r\n"

OP_HEADER = 0x01
OP_FOOTER = 0x02
OP_SCHEMA = 0x03
OP_CHANNEL = 0x04
OP_MESSAGE = 0x05
OP_CHUNK = 0x06
OP_MESSAGE_INDEX = 0x07
OP_CHUNK_INDEX = 0x08
OP_ATTACHMENT = 0x09
OP_ATTACHMENT_INDEX = 0x0A
OP_STATISTICS = 0x0B
OP_METADATA = 0x0C
OP_METADATA_INDEX = 0x0D
OP_SUMMARY_OFFSET = 0x0E
OP_DATA_END = 0x0F

#: CDR encapsulation header of little-endian plain CDR (``CDR_LE``, options 0).
CDR_LE_HEADER = cdr.CDR_LE_HEADER

#: A Message record holding a ``std_msgs/msg/Float64`` as rclpy serialises it:
#: opcode, length, channel_id, sequence, log_time, publish_time, then the 12-byte
#: CDR payload (4-byte encapsulation header + the double; CDR aligns the double
#: relative to the end of the header, so there is no padding).
FLOAT64_RECORD = struct.Struct("<BQHIqq" + cdr.FLOAT64.format.lstrip("<"))
FLOAT64_RECORD_SIZE = FLOAT64_RECORD.size  # 43 bytes
FLOAT64_BODY_LENGTH = FLOAT64_RECORD_SIZE - 9  # 34

#: The same record as a numpy structured type, for whole-chunk decoding.
FLOAT64_RECORD_DTYPE = np.dtype(
    [
        ("opcode", "u1"),
        ("length", "<u8"),
        ("channel_id", "<u2"),
        ("sequence", "<u4"),
        ("log_time", "<u8"),
        ("publish_time", "<u8"),
        ("encapsulation", ">u2"),
        ("options", ">u2"),
        ("value", "<f8"),
    ]
)
assert FLOAT64_RECORD_DTYPE.itemsize == FLOAT64_RECORD_SIZE

#: Channel metadata key of fso_ros bags: CRC-32 of the channel's topic, encodings, schema and other
#: metadata. MCAP gives records outside chunks no CRC; this lets recovery verify the channel records
#: of an unfinished file, which has no summary to compare them with. Other readers ignore the key.
CHANNEL_CRC_KEY = "fso_ros_crc32"


def channel_crc(
    topic: str, message_encoding: str, schema: SchemaInfo | None, metadata: Mapping[str, str]
) -> str:
    """The :data:`CHANNEL_CRC_KEY` value of a channel (hex), given its schema (None: schemaless)."""
    fields = [topic, message_encoding] + ([schema.name, schema.encoding] if schema is not None else ["", ""])
    fields += [f"{k}={v}" for k, v in sorted(metadata.items()) if k != CHANNEL_CRC_KEY]
    crc = zlib.crc32(schema.data if schema is not None else b"", zlib.crc32("\0".join(fields).encode()))
    return f"{crc:08x}"


_RECORD_HEAD = struct.Struct("<BQ")
_MESSAGE_HEAD = struct.Struct("<HIQQ")
_CHUNK_HEAD = struct.Struct("<QQQI")
_U16 = struct.Struct("<H")
_U32 = struct.Struct("<I")
_U64 = struct.Struct("<Q")
_I64_MAX = 2**63 - 1
_FOOTER_LENGTH = 20


class _Corrupt(Exception):
    """Internal: the bytes at ``offset`` are not a valid MCAP structure."""

    def __init__(self, message: str, offset: int) -> None:
        super().__init__(message)
        self.offset = offset


# --------------------------------------------------------------------------- encoders


def _string(text: str) -> bytes:
    raw = text.encode("utf-8")
    return _U32.pack(len(raw)) + raw


def _prefixed(raw: bytes) -> bytes:
    return _U32.pack(len(raw)) + raw


def _string_map(items: Mapping[str, str]) -> bytes:
    body = b"".join(_string(k) + _string(v) for k, v in items.items())
    return _U32.pack(len(body)) + body


def record(opcode: int, body: bytes) -> bytes:
    """Frame ``body`` as one MCAP record."""
    return _RECORD_HEAD.pack(opcode, len(body)) + body


def header_record(profile: str, library: str) -> bytes:
    """Header record."""
    return record(OP_HEADER, _string(profile) + _string(library))


def schema_record(schema_id: int, name: str, encoding: str, data: bytes) -> bytes:
    """Schema record."""
    return record(
        OP_SCHEMA, _U16.pack(schema_id) + _string(name) + _string(encoding) + _prefixed(data)
    )


def channel_record(
    channel_id: int, schema_id: int, topic: str, encoding: str, metadata: Mapping[str, str]
) -> bytes:
    """Channel record."""
    body = struct.pack("<HH", channel_id, schema_id) + _string(topic) + _string(encoding)
    return record(OP_CHANNEL, body + _string_map(metadata))


def chunk_record(start: int, end: int, records: bytes, crc: int) -> bytes:
    """Uncompressed Chunk record holding ``records``."""
    body = _CHUNK_HEAD.pack(start, end, len(records), crc) + _string("") + _U64.pack(len(records))
    return _RECORD_HEAD.pack(OP_CHUNK, len(body) + len(records)) + body + records


def message_index_record(channel_id: int, pairs: np.ndarray) -> bytes:
    """Message Index record; ``pairs`` is an ``(n, 2)`` uint64 array of (log_time, offset)."""
    raw = np.ascontiguousarray(pairs, dtype="<u8").tobytes()
    return record(OP_MESSAGE_INDEX, _U16.pack(channel_id) + _U32.pack(len(raw)) + raw)


def chunk_index_record(
    start: int,
    end: int,
    chunk_offset: int,
    chunk_length: int,
    message_index_offsets: Mapping[int, int],
    message_index_length: int,
    compressed_size: int,
    uncompressed_size: int,
) -> bytes:
    """Chunk Index record of an uncompressed chunk."""
    offsets = b"".join(struct.pack("<HQ", k, v) for k, v in message_index_offsets.items())
    body = (
        struct.pack("<QQQQ", start, end, chunk_offset, chunk_length)
        + _prefixed(offsets)
        + _U64.pack(message_index_length)
        + _string("")
        + struct.pack("<QQ", compressed_size, uncompressed_size)
    )
    return record(OP_CHUNK_INDEX, body)


def metadata_record(name: str, items: Mapping[str, str]) -> bytes:
    """Metadata record."""
    return record(OP_METADATA, _string(name) + _string_map(items))


def metadata_index_record(offset: int, length: int, name: str) -> bytes:
    """Metadata Index record."""
    return record(OP_METADATA_INDEX, struct.pack("<QQ", offset, length) + _string(name))


def statistics_record(
    *,
    message_count: int,
    schema_count: int,
    channel_count: int,
    metadata_count: int,
    chunk_count: int,
    start: int,
    end: int,
    channel_counts: Mapping[int, int],
) -> bytes:
    """Statistics record (no attachments)."""
    counts = b"".join(struct.pack("<HQ", k, v) for k, v in sorted(channel_counts.items()))
    body = struct.pack(
        "<QHIIIIQQ",
        message_count,
        schema_count,
        channel_count,
        0,
        metadata_count,
        chunk_count,
        start,
        end,
    )
    return record(OP_STATISTICS, body + _prefixed(counts))


def summary_offset_record(group_opcode: int, start: int, length: int) -> bytes:
    """Summary Offset record."""
    return record(OP_SUMMARY_OFFSET, struct.pack("<BQQ", group_opcode, start, length))


def data_end_record(data_crc: int) -> bytes:
    """Data End record."""
    return record(OP_DATA_END, _U32.pack(data_crc))


def footer_bytes(summary: bytes, summary_start: int, summary_offset_start: int) -> bytes:
    """Footer record (with the summary CRC) followed by the closing magic."""
    head = _RECORD_HEAD.pack(OP_FOOTER, _FOOTER_LENGTH) + struct.pack(
        "<QQ", summary_start, summary_offset_start
    )
    crc = zlib.crc32(head, zlib.crc32(summary))
    return head + _U32.pack(crc) + MAGIC


# --------------------------------------------------------------------------- decoders


class _Body:
    """Cursor over one record body; every read is bounds-checked."""

    __slots__ = ("data", "pos", "base")

    def __init__(self, data: bytes, base: int) -> None:
        self.data = data
        self.pos = 0
        self.base = base

    def take(self, n: int) -> bytes:
        if n < 0 or self.pos + n > len(self.data):
            raise _Corrupt("field runs past the end of its record", self.base + self.pos)
        out = self.data[self.pos : self.pos + n]
        self.pos += n
        return out

    def u16(self) -> int:
        return int(_U16.unpack(self.take(2))[0])

    def u32(self) -> int:
        return int(_U32.unpack(self.take(4))[0])

    def u64(self) -> int:
        return int(_U64.unpack(self.take(8))[0])

    def string(self) -> str:
        raw = self.take(self.u32())
        try:
            return raw.decode("utf-8")
        except UnicodeDecodeError:
            raise _Corrupt("string is not UTF-8", self.base + self.pos) from None

    def string_map(self) -> dict[str, str]:
        inner = _Body(self.take(self.u32()), self.base + self.pos)
        out: dict[str, str] = {}
        while inner.pos < len(inner.data):
            key = inner.string()
            out[key] = inner.string()
        return out


@dataclass(frozen=True)
class SchemaInfo:
    """A Schema record."""

    id: int
    name: str
    encoding: str
    data: bytes


@dataclass(frozen=True)
class ChannelInfo:
    """A Channel record."""

    id: int
    schema_id: int
    topic: str
    message_encoding: str
    metadata: dict[str, str]


def parse_schema(body: bytes, base: int) -> SchemaInfo:
    """Parse a Schema record body."""
    cur = _Body(body, base)
    schema_id = cur.u16()
    name = cur.string()
    encoding = cur.string()
    data = cur.take(cur.u32())
    return SchemaInfo(schema_id, name, encoding, data)


def parse_channel(body: bytes, base: int) -> ChannelInfo:
    """Parse a Channel record body."""
    cur = _Body(body, base)
    channel_id = cur.u16()
    schema_id = cur.u16()
    topic = cur.string()
    encoding = cur.string()
    return ChannelInfo(channel_id, schema_id, topic, encoding, cur.string_map())


def _decompress(data: bytes, compression: str, size: int, offset: int) -> bytes:
    if compression == "":
        return data
    try:
        if compression == "zstd":
            import zstandard

            return bytes(zstandard.ZstdDecompressor().decompress(data, max_output_size=size))
        if compression == "lz4":
            import lz4.frame

            return bytes(lz4.frame.decompress(data))
    except ImportError:
        raise _Corrupt(
            f"chunk compression {compression!r} needs a module that is not installed", offset
        ) from None
    except Exception as exc:  # the decompressors raise their own error types
        raise _Corrupt(f"chunk does not decompress ({compression}: {exc})", offset) from None
    raise _Corrupt(f"unsupported chunk compression {compression!r}", offset)


@dataclass
class MessageBlock:
    """Messages decoded from one chunk (or one loose record), in file order."""

    channel_id: np.ndarray  # uint16
    log_time: np.ndarray  # int64
    publish_time: np.ndarray  # int64
    value: np.ndarray  # float64; NaN where the payload is not a CDR Float64
    undecodable: set[int] = field(default_factory=set)


def _float64_from_cdr(payload: bytes) -> float | None:
    """Value of a CDR-serialised ``std_msgs/msg/Float64``, or None if it is not one."""
    if len(payload) < 12 or payload[0] != 0:
        return None
    kind = payload[1]
    if kind in (0x01, 0x07):  # CDR_LE, PLAIN_CDR2_LE
        return float(struct.unpack_from("<d", payload, 4)[0])
    if kind in (0x00, 0x06):  # CDR_BE, PLAIN_CDR2_BE
        return float(struct.unpack_from(">d", payload, 4)[0])
    return None


def decode_chunk_records(
    data: bytes, base: int
) -> tuple[MessageBlock, list[SchemaInfo], list[ChannelInfo]]:
    """Decode the records of an (uncompressed) chunk.

    The fast path views a chunk made only of 43-byte Float64 message records as a
    numpy structured array; anything else is walked record by record.
    """
    n, rest = divmod(len(data), FLOAT64_RECORD_SIZE)
    if n and not rest:
        arr = np.frombuffer(data, FLOAT64_RECORD_DTYPE)
        if (
            bool((arr["opcode"] == OP_MESSAGE).all())
            and bool((arr["length"] == FLOAT64_BODY_LENGTH).all())
            and bool((arr["encapsulation"] == 1).all())
        ):
            log = arr["log_time"]
            pub = arr["publish_time"]
            if int(log.max()) > _I64_MAX or int(pub.max()) > _I64_MAX:
                raise _Corrupt("message timestamp does not fit in int64", base)
            block = MessageBlock(
                arr["channel_id"].astype(np.uint16),
                log.astype(np.int64),
                pub.astype(np.int64),
                arr["value"].astype(np.float64),
            )
            return block, [], []
    return _walk_records(data, base)


def _walk_records(
    data: bytes, base: int
) -> tuple[MessageBlock, list[SchemaInfo], list[ChannelInfo]]:
    channels: list[int] = []
    logs: list[int] = []
    pubs: list[int] = []
    values: list[float] = []
    undecodable: set[int] = set()
    schemas: list[SchemaInfo] = []
    chans: list[ChannelInfo] = []
    pos, size = 0, len(data)
    nan = float("nan")
    while pos < size:
        if size - pos < 9:
            raise _Corrupt("chunk ends inside a record header", base + pos)
        opcode, length = _RECORD_HEAD.unpack_from(data, pos)
        start, end = pos + 9, pos + 9 + length
        if end > size:
            raise _Corrupt("record runs past the end of its chunk", base + pos)
        if opcode == OP_MESSAGE:
            if length < _MESSAGE_HEAD.size:
                raise _Corrupt("message record too short", base + pos)
            channel_id, _seq, log, pub = _MESSAGE_HEAD.unpack_from(data, start)
            if log > _I64_MAX or pub > _I64_MAX:
                raise _Corrupt("message timestamp does not fit in int64", base + pos)
            value = _float64_from_cdr(data[start + _MESSAGE_HEAD.size : end])
            if value is None:
                undecodable.add(channel_id)
                value = nan
            channels.append(channel_id)
            logs.append(log)
            pubs.append(pub)
            values.append(value)
        elif opcode == OP_SCHEMA:
            schemas.append(parse_schema(data[start:end], base + start))
        elif opcode == OP_CHANNEL:
            chans.append(parse_channel(data[start:end], base + start))
        elif opcode < 0x80 and opcode not in (OP_SCHEMA, OP_CHANNEL, OP_MESSAGE):
            raise _Corrupt(f"record opcode 0x{opcode:02x} is not allowed in a chunk", base + pos)
        pos = end
    block = MessageBlock(
        np.array(channels, dtype=np.uint16),
        np.array(logs, dtype=np.int64),
        np.array(pubs, dtype=np.int64),
        np.array(values, dtype=np.float64),
        undecodable,
    )
    return block, schemas, chans


def messages_block(messages: Sequence[Message]) -> MessageBlock:
    """The block of messages read by the ``mcap`` library (outside the numpy fast path)."""
    values = [_float64_from_cdr(m.data) for m in messages]
    for m in messages:
        if m.log_time > _I64_MAX or m.publish_time > _I64_MAX:
            raise _Corrupt("message timestamp does not fit in int64", 0)
    return MessageBlock(
        np.array([m.channel_id for m in messages], dtype=np.uint16),
        np.array([m.log_time for m in messages], dtype=np.int64),
        np.array([m.publish_time for m in messages], dtype=np.int64),
        np.array([math.nan if v is None else v for v in values], dtype=np.float64),
        {m.channel_id for m, v in zip(messages, values) if v is None},
    )


def concatenate(blocks: Sequence[MessageBlock]) -> MessageBlock:
    """The messages of ``blocks`` as one block, in order."""
    if len(blocks) == 1:
        return blocks[0]
    if not blocks:
        return messages_block([])
    return MessageBlock(
        np.concatenate([b.channel_id for b in blocks]),
        np.concatenate([b.log_time for b in blocks]),
        np.concatenate([b.publish_time for b in blocks]),
        np.concatenate([b.value for b in blocks]),
        set().union(*(b.undecodable for b in blocks)),
    )
