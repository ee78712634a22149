"""Recover a bag whose recording was interrupted (SIGKILL, crash, full disk).

Such a bag has an MCAP file without Data End, summary or footer, possibly ending
in a half-written chunk or garbage, and no ``metadata.yaml``. :func:`recover_bag`
reads the file from its start without seeking, accepts records up to the first
one that is cut or fails its CRC, rewrites a finished, indexed MCAP (temporary
file, then rename; the original is kept as ``<file>.orig``) and writes
``metadata.yaml``. Channel metadata (topic, ``offered_qos_profiles`` string, type
hash) is copied verbatim from the cut file.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from fso_ros.bag import _mcap
from fso_ros.bag._metadata import (
    FLOAT64_TYPE,
    METADATA_FILE,
    TopicRecord,
    build_metadata,
    dump_yaml,
    parse_metadata_text,
    write_metadata_file,
)
from fso_ros.bag.qos import parse_qos_profiles
from fso_ros.bag.reader import _read_file, bag_directory, read_bag
from fso_ros.bag.writer import DEFAULT_CHUNK_SIZE, _McapFile
from fso_ros.errors import BagError


@dataclass(frozen=True)
class RecoveryReport:
    """What :func:`recover_bag` did.

    Attributes
    ----------
    messages_recovered : dict of str to int
        Messages per topic in the bag after recovery.
    total : int
        Their sum.
    lost_window_note : str
        One sentence on what was kept and what was lost.
    action : str
        ``"none"`` (the bag was complete), ``"metadata"`` (only ``metadata.yaml``
        was rewritten from a complete MCAP) or ``"rebuilt"``.
    mcap_path : Path or None
        The bag's MCAP file.
    original_path : Path or None
        Where the cut original was kept (``"rebuilt"`` only).
    bytes_kept : int
        Bytes of the original file that were readable.
    bytes_total : int
        Size of the original file.
    """

    messages_recovered: dict[str, int]
    total: int
    lost_window_note: str
    action: str = "none"
    mcap_path: Path | None = None
    original_path: Path | None = None
    bytes_kept: int = 0
    bytes_total: int = 0
    stop_reason: str | None = field(default=None, compare=False)


def _find_mcap(bag_dir: Path) -> Path:
    meta_path = bag_dir / METADATA_FILE
    if meta_path.is_file():
        try:
            meta = parse_metadata_text(meta_path.read_text(encoding="utf-8"))
        except (BagError, OSError, UnicodeDecodeError):
            meta = None
        if meta is not None and len(meta.relative_file_paths) == 1:
            candidate = bag_dir / Path(meta.relative_file_paths[0]).name
            if candidate.is_file():
                return candidate
    found = sorted(p for p in bag_dir.glob("*.mcap") if p.is_file())
    if not found:
        raise BagError(f"{bag_dir}: nothing to recover (no .mcap file)")
    if len(found) > 1:
        raise BagError(
            f"{bag_dir}: {len(found)} .mcap files ({', '.join(p.name for p in found)}); "
            f"recover_bag handles single-file bags only"
        )
    return found[0]


def _backup_name(path: Path) -> Path:
    candidate = path.with_name(path.name + ".orig")
    n = 1
    while candidate.exists():
        candidate = path.with_name(f"{path.name}.orig{n}")
        n += 1
    return candidate


def _scan(path: Path) -> _mcap.ScanResult:
    try:
        with open(path, "rb") as stream:
            size = os.fstat(stream.fileno()).st_size
            return _mcap.scan_data_section(stream, size, strict=False)
    except _mcap._Corrupt as exc:
        raise BagError(f"{path} cannot be recovered: {exc}") from None
    except OSError as exc:
        raise BagError(f"cannot read {path}: {exc.strerror or exc}") from None


def _complete_file(path: Path) -> bool:
    """True if the MCAP has a valid footer and summary matching its data."""
    try:
        _read_file(path, decode=True, progress=None)
    except BagError:
        return False
    return True


def _topics_of(scan: _mcap.ScanResult) -> tuple[list[tuple[_mcap.ChannelInfo, str, bytes]], dict[int, int]]:
    """Channels of the scan with their type name and schema; counts per channel id."""
    ids = np.concatenate([b.channel_id for b in scan.blocks]) if scan.blocks else np.empty(0, np.uint16)
    counts = {int(i): int(c) for i, c in zip(*np.unique(ids, return_counts=True))}
    undecodable = set().union(*(b.undecodable for b in scan.blocks)) if scan.blocks else set()
    channels = []
    for channel in scan.channels.values():
        schema = scan.schemas.get(channel.schema_id)
        type_name = schema.name if schema is not None else ""
        if type_name != FLOAT64_TYPE or channel.id in undecodable:
            raise BagError(
                f"topic {channel.topic!r} is {type_name or 'schemaless'!r}: recover_bag rebuilds "
                f"{FLOAT64_TYPE} bags only"
            )
        assert schema is not None
        channels.append((channel, schema.name, schema.data))
    return channels, counts


def _metadata_for(
    file_name: str,
    channels: list[tuple[_mcap.ChannelInfo, str, bytes]],
    counts_by_topic: dict[str, int],
    start: int,
    end: int,
) -> dict[str, object]:
    records = []
    for channel, type_name, _schema in channels:
        try:
            qos = parse_qos_profiles(channel.metadata.get("offered_qos_profiles", ""))
        except BagError as exc:
            raise BagError(f"channel {channel.topic!r}: {exc}") from None
        records.append(
            TopicRecord(
                name=channel.topic,
                type=type_name,
                serialization_format=channel.message_encoding,
                qos=qos,
                type_description_hash=channel.metadata.get("topic_type_hash", ""),
                message_count=counts_by_topic.get(channel.topic, 0),
            )
        )
    return build_metadata(
        file_name=file_name, topics=records, starting_time_ns=start, duration_ns=end - start
    )


def _rewrite_metadata(bag_dir: Path, info: dict[str, object]) -> None:
    meta_path = bag_dir / METADATA_FILE
    if meta_path.exists():
        os.replace(meta_path, _backup_name(meta_path))
    write_metadata_file(bag_dir, info)


def recover_bag(directory: str | os.PathLike[str]) -> RecoveryReport:
    """Make an interrupted bag readable again.

    Parameters
    ----------
    directory : str or Path
        The bag directory.

    Returns
    -------
    RecoveryReport
        Messages per topic in the bag afterwards and what was done. A bag that
        :func:`~fso_ros.bag.read_bag` already reads is left untouched
        (``action="none"``).

    Raises
    ------
    BagError
        If the directory holds no MCAP file, several, or one whose start (magic
        and header) is unreadable.
    """
    bag_dir = bag_directory(directory)
    if (bag_dir / METADATA_FILE).is_file():
        try:
            data = read_bag(bag_dir)
        except BagError:
            pass
        else:
            counts = {name: len(t) for name, t in data.topics.items()}
            path = bag_dir / Path(data.metadata["relative_file_paths"][0]).name
            size = path.stat().st_size
            return RecoveryReport(
                messages_recovered=counts,
                total=sum(counts.values()),
                lost_window_note="the bag is complete; nothing was lost and nothing was changed",
                action="none",
                mcap_path=path,
                bytes_kept=size,
                bytes_total=size,
            )

    path = _find_mcap(bag_dir)
    scan = _scan(path)
    channels, counts_by_id = _topics_of(scan)
    counts_by_topic: dict[str, int] = {}
    for channel, _type, _schema in channels:
        count = counts_by_id.get(channel.id, 0)
        counts_by_topic[channel.topic] = counts_by_topic.get(channel.topic, 0) + count
    logs = [b.log_time for b in scan.blocks if len(b.log_time)]
    start = min(int(x.min()) for x in logs) if logs else 0
    end = max(int(x.max()) for x in logs) if logs else 0
    total = sum(counts_by_topic.values())

    if scan.stop_reason is None and _complete_file(path):
        # The MCAP was finished; only metadata.yaml is missing or wrong.
        _rewrite_metadata(bag_dir, _metadata_for(path.name, channels, counts_by_topic, start, end))
        return RecoveryReport(
            messages_recovered=counts_by_topic,
            total=total,
            lost_window_note=(
                "the MCAP file was complete; only metadata.yaml was rewritten, no message was lost"
            ),
            action="metadata",
            mcap_path=path,
            bytes_kept=scan.file_size,
            bytes_total=scan.file_size,
        )

    tmp = path.with_name(f".{path.name}.recovering")
    if tmp.exists():
        tmp.unlink()
    info = _metadata_for(path.name, channels, counts_by_topic, start, end)
    writer = _McapFile(tmp, chunk_size=DEFAULT_CHUNK_SIZE)
    try:
        new_ids = {
            channel.id: writer._add_channel(
                channel.topic,
                type_name,
                schema,
                channel.metadata.get("offered_qos_profiles", ""),
                channel.metadata.get("topic_type_hash", ""),
            )
            for channel, type_name, schema in channels
        }
        lut = np.zeros(65536, dtype=np.uint16)
        for old, new in new_ids.items():
            lut[old] = new
        for block in scan.blocks:
            writer._write_block(lut[block.channel_id], block.log_time, block.publish_time, block.value)
        writer._finish_file(dump_yaml(info))
    except BaseException:
        writer._file.close()
        tmp.unlink(missing_ok=True)
        raise
    original = _backup_name(path)
    os.replace(path, original)
    os.replace(tmp, path)
    _rewrite_metadata(bag_dir, info)

    largest = max((c.uncompressed_size for c in scan.chunks), default=0)
    per_chunk = math.ceil(largest / _mcap.FLOAT64_RECORD_SIZE)
    lost_bytes = scan.file_size - scan.good_until
    reason = scan.stop_reason or "the summary or footer after the data is cut or damaged"
    dropped = (
        f"the last {lost_bytes} bytes were dropped ({reason})"
        if lost_bytes
        else f"nothing was dropped ({reason})"
    )
    note = (
        f"kept {total} messages from the first {scan.good_until} of {scan.file_size} bytes "
        f"({len(scan.chunks)} complete chunks); {dropped}. Messages still in the writer's "
        f"unfinished chunk when it stopped are lost: up to {max(per_chunk - 1, 0)} Float64 "
        f"messages at this file's chunk size"
    )
    return RecoveryReport(
        messages_recovered=counts_by_topic,
        total=total,
        lost_window_note=note,
        action="rebuilt",
        mcap_path=path,
        original_path=original,
        bytes_kept=scan.good_until,
        bytes_total=scan.file_size,
        stop_reason=scan.stop_reason,
    )
