"""Recover a bag whose recording was interrupted (SIGKILL, crash, full disk) or damaged.

Such a bag has an MCAP file without Data End, summary or footer, maybe ending in a half-written
chunk or garbage, and no ``metadata.yaml``; or a finished file with damaged bytes.
:func:`recover_bag` never throws away what it could keep:

* it walks the data section (:func:`fso_ros.bag._mcap.scan`) and, past a record it cannot read,
  resynchronises on the next record that proves itself. Every message of every chunk whose CRC
  verifies is kept, even when the chunk's own opcode or length was damaged; what is skipped is reported;
* topic and type names are checked against the summary's copy (CRC-protected: it wins over a
  damaged data-section record) or, without one, against the channel's own CRC (``fso_ros_crc32``,
  written by :class:`~fso_ros.bag.BagWriter`) and ``metadata.yaml``; a name no copy confirms, or
  messages on a channel whose record is lost, end the recovery with BagError, the original untouched;
* the rebuilt bag is written by :class:`~fso_ros.bag.BagWriter` (channel metadata copied verbatim)
  into the work directory ``.recovering`` (removed on any failure, e.g. a full disk), then renamed
  into place, the original kept as ``<file>.orig``; with ``out=DIR`` it goes to that new directory
  and the original is not touched at all.
"""

from __future__ import annotations

import math
import mmap
import os
import shutil
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from mcap.records import Channel, Schema

from fso_ros.bag import _mcap
from fso_ros.bag._mcap import Found, Skipped
from fso_ros.bag._metadata import (FLOAT64_SCHEMA, FLOAT64_TYPE, FLOAT64_TYPE_HASH, METADATA_FILE, ParsedMetadata,
                                   TopicRecord, backup_name, build_metadata, parse_metadata_text, parse_qos_profiles,
                                   write_metadata_file)
from fso_ros.bag.reader import Summary, bag_directory, read_bag, read_mcap_file, read_summary
from fso_ros.bag.writer import BagWriter
from fso_ros.errors import BagError


@dataclass(frozen=True)
class RecoveryReport:
    """What :func:`recover_bag` did.

    ``action`` is ``"none"`` (the bag was complete), ``"metadata"`` (only ``metadata.yaml`` was
    rewritten from a complete MCAP) or ``"rebuilt"``; ``original_path`` is where the original was
    kept (rebuilt in place), ``out_dir`` the directory of a bag rebuilt elsewhere; ``bytes_kept`` the
    end of the last record of the original that was used; ``stop_reason`` why the scan ended before
    a Data End record; ``messages_dropped`` the messages per topic the original held (by its summary
    or ``metadata.yaml``) but the rebuilt bag does not, None when nothing tells (a cut file);
    ``skipped`` the byte ranges skipped, in file order; ``notes`` the repairs made.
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
    messages_dropped: dict[str, int] | None = None
    skipped: tuple[Skipped, ...] = ()
    notes: tuple[str, ...] = ()
    out_dir: Path | None = None


@dataclass(frozen=True)
class _Topic:
    channel: Channel
    type_name: str
    schema: bytes


def _distinct(copies: list[tuple[int, Any]]) -> list[tuple[int, Any]]:
    out: list[tuple[int, Any]] = []
    for offset, info in copies:
        if all(info != other for _, other in out):
            out.append((offset, info))
    return out


def _resolve(path: Path, found: Found, summary: Summary | None, meta: ParsedMetadata | None,
             counts: dict[int, int]) -> dict[int, _Topic]:
    """The channel table of the rebuilt file; every name checked against a second copy."""
    untouched = f"{path} was left untouched"
    out: dict[int, _Topic] = {}
    if summary is not None:
        # The summary lists every channel of the file: a data-section record it does not know is a
        # false match of the resynchronisation (or foreign), unless messages use it.
        unlisted = sorted(set(counts) - set(summary.channels))
        if unlisted:
            raise BagError(f"{path}: {counts[unlisted[0]]} messages of CRC-verified chunks are on channel "
                           f"{unlisted[0]}, which the summary does not list; {untouched}")
    for cid in sorted(summary.channels) if summary is not None else sorted(set(found.channels) | set(counts)):
        copies = _distinct(found.channels.get(cid, []))
        reference = summary.channels.get(cid) if summary else None
        verified: Schema | None = None
        if reference is not None:
            channel = reference
            found.notes.extend(f"the channel record at byte {offset} says {copy.topic!r}; the summary's "
                               f"CRC-checked copy says {reference.topic!r}, which was used"
                               for offset, copy in copies if copy != reference)
        else:
            # No summary: a record that carries our channel CRC must verify (with its schema).
            checked = []
            for offset, copy in copies:
                ok, schema = _verify(copy, found)
                if ok is False:
                    found.notes.append(f"the channel record at byte {offset} ({copy.topic!r}) fails its CRC")
                else:
                    checked.append((offset, copy, schema))
            if len(checked) > 1:
                raise BagError(f"{path}: channel {cid} is defined {len(checked)} different ways (at bytes "
                               f"{', '.join(str(c[0]) for c in checked)}) and no summary tells which is "
                               f"right; {untouched}")
            if not checked:
                if cid not in counts:
                    continue  # a damaged channel without messages: nothing is lost without it
                damage = (f"at byte {copies[0][0]} (it says {copies[0][1].topic!r}) fails its CRC" if copies
                          else "is damaged")
                raise BagError(f"{path}: {counts[cid]} messages of CRC-verified chunks are on channel {cid}, "
                               f"whose Channel record {damage} and has no copy in a summary; recovering "
                               f"would lose them, so {untouched}")
            channel, verified = checked[0][1], checked[0][2]
        type_name, schema_data = _schema_of(path, channel, found, summary, meta, verified)
        record = meta.topics.get(channel.topic) if meta is not None else None
        if meta is not None and (record is None or record.type != type_name):
            listed = "does not list it" if record is None else f"says {record.type!r}"
            if reference is None:
                raise BagError(f"{path}: channel {cid} names topic {channel.topic!r} ({type_name}) but "
                               f"metadata.yaml {listed} (it lists {sorted(meta.topics)}): the channel record "
                               f"is damaged or the metadata is not this file's; {untouched}")
            found.notes.append(f"metadata.yaml {listed} for {channel.topic!r}; the summary's CRC-checked copy was used")
        if type_name != FLOAT64_TYPE:
            raise BagError(f"{path}: topic {channel.topic!r} is {type_name or 'schemaless'!r}: recovery "
                           f"rebuilds {FLOAT64_TYPE} bags only; {untouched}")
        out[cid] = _Topic(channel, type_name, schema_data)
    return out


def _verify(channel: Channel, found: Found) -> tuple[bool | None, Schema | None]:
    """Check a channel record against its :data:`~fso_ros.bag._mcap.CHANNEL_CRC_KEY`.

    ``(True, schema)`` with the schema it verifies with (a schema record found, or the Float64
    schema this package writes if that record was lost), ``(False, None)`` if none verifies,
    ``(None, None)`` if the record carries no CRC (another writer's file: nothing to check).
    """
    expected = channel.metadata.get(_mcap.CHANNEL_CRC_KEY)
    if expected is None:
        return None, None
    candidates = [schema for _, schema in _distinct(found.schemas.get(channel.schema_id, []))]
    candidates.append(Schema(id=channel.schema_id, data=FLOAT64_SCHEMA, encoding="ros2msg", name=FLOAT64_TYPE))
    for schema in candidates:
        if _mcap.channel_crc(channel.topic, channel.message_encoding, schema, channel.metadata) == expected:
            return True, schema
    return False, None


def _schema_of(path: Path, channel: Channel, found: Found, summary: Summary | None, meta: ParsedMetadata | None,
               verified: Schema | None) -> tuple[str, bytes]:
    """The type name and schema of ``channel``: the one its CRC verified, the summary's, the one copy
    found, or (lost) Float64 if its type hash or metadata.yaml says so; else BagError."""
    sid, copies = channel.schema_id, _distinct(found.schemas.get(channel.schema_id, []))
    if verified is not None:
        if all(verified != copy for _, copy in copies):
            found.notes.append(f"the schema of {channel.topic!r} was lost or damaged; it was recreated as "
                               f"{verified.name} (the channel's CRC confirms it)")
        return verified.name, verified.data
    if summary is not None and sid in summary.schemas:
        schema = summary.schemas[sid]
        found.notes.extend(f"the schema record at byte {offset} was damaged; the summary's copy ({schema.name}) "
                           f"was used" for offset, copy in copies if copy != schema)
        return schema.name, schema.data
    if len(copies) == 1:
        return copies[0][1].name, copies[0][1].data
    record = meta.topics.get(channel.topic) if meta is not None else None
    if channel.metadata.get("topic_type_hash") == FLOAT64_TYPE_HASH or (record is not None
                                                                       and record.type == FLOAT64_TYPE):
        found.notes.append(f"the schema of {channel.topic!r} was lost; it was recreated as {FLOAT64_TYPE} "
                           f"(from the channel's type hash or metadata.yaml)")
        return FLOAT64_TYPE, FLOAT64_SCHEMA
    if not copies:
        raise BagError(f"{path}: the schema of topic {channel.topic!r} (id {sid}) is lost and nothing "
                       f"identifies its type; {path} was left untouched")
    raise BagError(f"{path}: schema {sid} is defined {len(copies)} different ways; {path} was left untouched")


def _find_mcap(bag_dir: Path, meta: ParsedMetadata | None) -> Path:
    if meta is not None and len(meta.relative_file_paths) == 1:
        candidate = bag_dir / Path(meta.relative_file_paths[0]).name
        if candidate.is_file():
            return candidate
    found = sorted(p for p in bag_dir.glob("*.mcap") if p.is_file())
    if len(found) != 1:
        raise BagError(f"{bag_dir}: nothing to recover (no .mcap file)" if not found else
                       f"{bag_dir}: {len(found)} .mcap files ({', '.join(p.name for p in found)}); "
                       f"fso bag recover handles single-file bags only")
    return found[0]


def _rebuild(work: Path, name: str, topics: dict[int, _Topic], blocks: list[_mcap.MessageBlock]) -> None:
    """Write the rebuilt bag into ``work``, a new or empty directory; on any failure leave it as it was."""
    existed, writer = work.exists(), None
    if existed and (not work.is_dir() or any(work.iterdir())):
        raise BagError(f"--out {work} is not empty (or not a directory); refusing to overwrite a bag")
    try:
        writer = BagWriter(work, name=name)
        lut = np.zeros(65536, dtype=np.uint16)
        for old, topic in topics.items():
            meta = topic.channel.metadata
            lut[old] = writer.add_channel(topic.channel.topic, topic.type_name, topic.schema,
                                          meta.get("offered_qos_profiles", ""), meta.get("topic_type_hash", ""))
        for block in blocks:
            writer.write_block(lut[block.channel_id], block.log_time, block.publish_time, block.value)
        writer.close()
    except BaseException as exc:
        if writer is not None:
            writer.abandon()
        if not existed:
            shutil.rmtree(work, ignore_errors=True)
        else:
            for leftover in work.iterdir():
                leftover.unlink()
        if isinstance(exc, BagError):
            raise BagError(f"{str(exc).split(';')[0]}; the partial rebuilt bag was removed and nothing else was "
                           f"changed (use --out DIR on a disk with room)") from None
        raise


def recover_bag(directory: str | os.PathLike[str], out: str | os.PathLike[str] | None = None) -> RecoveryReport:
    """Make an interrupted or damaged bag readable again.

    Parameters
    ----------
    directory : str or Path
        The bag directory.
    out : str or Path, optional
        Write the rebuilt bag to this new (or empty) directory instead, leaving ``directory``
        untouched (e.g. when its disk is full).

    Returns
    -------
    RecoveryReport
        Messages per topic kept and dropped, what was skipped and why, what was done. A bag that
        :func:`~fso_ros.bag.read_bag` already reads is left untouched (``action="none"``).

    Raises
    ------
    BagError
        If the directory holds no MCAP file, several, or one without anything verifiable; if a topic
        or type name cannot be confirmed, or messages of a verified chunk have no channel; if writing
        fails (the temporary file is removed). In every case the original is unchanged.
    """
    bag_dir = bag_directory(directory)
    out_dir = None if out is None else Path(out)
    meta = None
    if (bag_dir / METADATA_FILE).is_file():
        try:
            data = read_bag(bag_dir)
        except BagError:
            try:
                meta = parse_metadata_text((bag_dir / METADATA_FILE).read_text(encoding="utf-8"))
            except (BagError, OSError, UnicodeDecodeError):
                pass
        else:
            counts = {name: len(t) for name, t in data.topics.items()}
            path = bag_dir / Path(data.metadata["relative_file_paths"][0]).name
            size = path.stat().st_size
            return RecoveryReport(counts, sum(counts.values()), "the bag is complete; nothing was lost and nothing "
                                  "was changed", mcap_path=path, bytes_kept=size, bytes_total=size, messages_dropped={})
    path = _find_mcap(bag_dir, meta)
    try:
        with open(path, "rb") as stream:
            size = os.fstat(stream.fileno()).st_size
            if size == 0:
                raise BagError(f"{path} cannot be recovered: the file is empty")
            with mmap.mmap(stream.fileno(), 0, access=mmap.ACCESS_READ) as buf:
                try:  # a summary without a CRC proves nothing: it is used only when it has one
                    summary: Summary | None = read_summary(buf, size)  # type: ignore[arg-type]
                except _mcap.Corrupt:
                    summary = None
                summary = summary if summary is not None and summary.crc else None
                found = _mcap.scan(buf, summary.summary_start if summary is not None else size)
    except OSError as exc:
        raise BagError(f"cannot read {path}: {exc.strerror or exc}") from None
    if not found.blocks and not found.channels and (summary is None or not summary.channels):
        what = "not an MCAP file (bad magic)" if not found.magic_ok else found.stop_reason or "nothing found"
        raise BagError(f"{path} cannot be recovered: {what}; no channel record and no chunk whose CRC verifies")
    block = _mcap.concatenate(found.blocks)
    counts_by_id = {int(i): int(c) for i, c in zip(*np.unique(block.channel_id, return_counts=True))}
    topics = _resolve(path, found, summary, meta, counts_by_id)
    for cid in block.undecodable:
        raise BagError(f"{path}: topic {topics[cid].channel.topic!r} has messages that are not CDR "
                       f"{FLOAT64_TYPE}: recovery rebuilds {FLOAT64_TYPE} bags only; {path} was left untouched")
    counts_by_topic: dict[str, int] = {}
    records = []
    for cid, topic in topics.items():
        name, channel = topic.channel.topic, topic.channel
        counts_by_topic[name] = counts_by_topic.get(name, 0) + counts_by_id.get(cid, 0)
        try:
            qos = parse_qos_profiles(channel.metadata.get("offered_qos_profiles", ""))
        except BagError as exc:
            raise BagError(f"channel {name!r}: {exc}") from None
        records.append((name, topic.type_name, channel.message_encoding, qos,
                        channel.metadata.get("topic_type_hash", "")))
    start, end = (int(block.log_time.min()), int(block.log_time.max())) if len(block.log_time) else (0, 0)
    total = sum(counts_by_topic.values())
    info = build_metadata(path.name, [TopicRecord(*r, counts_by_topic[r[0]]) for r in records], start, end)
    common: dict[str, Any] = dict(
        messages_recovered=counts_by_topic, total=total, bytes_total=size, stop_reason=found.stop_reason,
        messages_dropped=_dropped(topics, counts_by_id, counts_by_topic, summary, meta),
        skipped=tuple(found.skipped), notes=tuple(found.notes))
    clean = found.stop_reason is None and not found.skipped and not found.notes
    if out_dir is None and clean and _complete_file(path):  # the MCAP was finished; only metadata.yaml is not
        write_metadata_file(bag_dir, info, keep_old=True)
        return RecoveryReport(lost_window_note="the MCAP file was complete; only metadata.yaml was rewritten, no "
                              "message was lost", action="metadata", mcap_path=path, bytes_kept=size, **common)
    original = None
    work = bag_dir / ".recovering" if out_dir is None else out_dir
    if out_dir is None:
        shutil.rmtree(work, ignore_errors=True)  # what an interrupted recovery left
    _rebuild(work, path.name, topics, found.blocks)
    if out_dir is None:  # only renames from here on: they need no space, so a full disk cannot leave a half-done bag
        original = backup_name(path)
        os.replace(path, original)
        os.replace(work / path.name, path)
        if (bag_dir / METADATA_FILE).exists():
            os.replace(bag_dir / METADATA_FILE, backup_name(bag_dir / METADATA_FILE))
        os.replace(work / METADATA_FILE, bag_dir / METADATA_FILE)
        work.rmdir()
    return RecoveryReport(lost_window_note=_note(found, total, size), action="rebuilt", mcap_path=work / path.name
                          if out_dir is not None else path, original_path=original, bytes_kept=found.good_until,
                          out_dir=out_dir, **common)


def _complete_file(path: Path) -> bool:
    """True if the MCAP has a valid footer and summary matching its data."""
    try:
        read_mcap_file(path, decode=True, progress=None)
    except BagError:
        return False
    return True


def _dropped(topics: dict[int, _Topic], counts_by_id: dict[int, int], counts_by_topic: dict[str, int],
             summary: Summary | None, meta: ParsedMetadata | None) -> dict[str, int] | None:
    """Messages per topic the original says it held but that were not kept (None: unknown)."""
    if summary is not None and summary.statistics is not None:
        held = summary.statistics.channel_message_counts
        out: dict[str, int] = {}
        for cid, topic in topics.items():
            name = topic.channel.topic
            out[name] = out.get(name, 0) + max(0, held.get(cid, 0) - counts_by_id.get(cid, 0))
        return out
    if meta is not None:
        return {name: max(0, rec.message_count - counts_by_topic.get(name, 0)) for name, rec in meta.topics.items()}
    return None


def _note(found: Found, total: int, size: int) -> str:
    parts = [f"kept {total} messages of {len(found.chunks)} chunks whose CRC verifies"]
    if found.skipped:
        parts.append("skipped " + "; ".join(f"bytes {s.offset}..{s.end} ({s.reason})" for s in found.skipped))
    lost_tail = size - found.good_until
    if found.stop_reason is not None and lost_tail and not (found.skipped and found.skipped[-1].end == size):
        parts.append(f"the last {lost_tail} bytes were dropped ({found.stop_reason})")
    if found.stop_reason is not None:
        per_chunk = math.ceil(max((c.key[6] for c in found.chunks), default=0) / _mcap.FLOAT64_RECORD_SIZE)
        parts.append(f"messages still in the writer's unfinished chunk when it stopped are lost: up to "
                     f"{max(per_chunk - 1, 0)} Float64 messages at this file's chunk size")
    return "; ".join(parts)
