"""``metadata.yaml`` of a rosbag2 bag directory: the layout of ``rosbag2_storage/yaml.hpp`` (Jazzy, version 9)."""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping, Sequence

import yaml

from fso_ros.bag.qos import LOADER, QosProfile, dump_yaml, parse_qos_profiles
from fso_ros.errors import BagError

METADATA_FILE = "metadata.yaml"
METADATA_VERSION = 9
FLOAT64_TYPE = "std_msgs/msg/Float64"
#: Schema text of std_msgs/msg/Float64 (encoding ``ros2msg``).
FLOAT64_SCHEMA = b"float64 data"
#: REP-2011 type hash of std_msgs/msg/Float64 in Jazzy (share/std_msgs/msg/Float64.json).
FLOAT64_TYPE_HASH = "RIHS01_705ba9c3d1a09df43737eb67095534de36fd426c0587779bda2bc51fe790182a"


@dataclass(frozen=True)
class TopicRecord:
    """One entry of ``topics_with_message_count``."""

    name: str
    type: str
    serialization_format: str
    qos: tuple[QosProfile, ...]
    type_description_hash: str
    message_count: int


@dataclass(frozen=True)
class ParsedMetadata:
    """A validated ``metadata.yaml``; ``files``: (path, starting_time_ns, duration_ns, message_count) per entry."""

    raw: dict[str, Any]
    version: int
    relative_file_paths: tuple[str, ...]
    topics: dict[str, TopicRecord]
    message_count: int
    starting_time_ns: int
    duration_ns: int
    files: tuple[tuple[str, int, int, int], ...]
    ros_distro: str


def build_metadata(file_name: str, topics: Sequence[TopicRecord], start_ns: int, end_ns: int,
                   custom_data: Mapping[str, str] | None = None) -> dict[str, Any]:
    """The ``rosbag2_bagfile_information`` mapping of a one-file MCAP bag whose messages span ``start..end`` ns."""
    total = sum(t.message_count for t in topics)
    start, duration = {"nanoseconds_since_epoch": int(start_ns)}, {"nanoseconds": int(end_ns - start_ns)}
    return {
        "version": METADATA_VERSION, "storage_identifier": "mcap", "duration": duration, "starting_time": start,
        "message_count": total,
        "topics_with_message_count": [
            {"topic_metadata": {"name": t.name, "type": t.type, "serialization_format": t.serialization_format,
                                "offered_qos_profiles": [q.to_rosbag2_dict() for q in t.qos],
                                "type_description_hash": t.type_description_hash},
             "message_count": t.message_count} for t in topics],
        "compression_format": "", "compression_mode": "", "relative_file_paths": [file_name],
        "files": [{"path": file_name, "starting_time": dict(start), "duration": dict(duration), "message_count": total}],
        "custom_data": dict(custom_data) if custom_data else None, "ros_distro": "jazzy",
    }


def metadata_file_text(info: Mapping[str, Any]) -> str:
    """Text of ``metadata.yaml``."""
    return dump_yaml({"rosbag2_bagfile_information": dict(info)})


def backup_name(path: Path) -> Path:
    """``<path>.orig`` (or ``.orig1``, ``.orig2``, ... if taken): where recovery keeps an original."""
    candidate, n = path.with_name(path.name + ".orig"), 1
    while candidate.exists():
        candidate, n = path.with_name(f"{path.name}.orig{n}"), n + 1
    return candidate


def write_metadata_file(directory: Path, info: Mapping[str, Any], keep_old: bool = False) -> None:
    """Write ``metadata.yaml`` atomically (temporary file, fsync, rename, fsync of the directory).

    ``keep_old``: an existing one is renamed to :func:`backup_name` first. Raises a one-line
    :class:`~fso_ros.errors.BagError` if it cannot; the temporary file is then removed.
    """
    path, tmp = directory / METADATA_FILE, directory / f".{METADATA_FILE}.tmp"
    try:
        with open(tmp, "w", encoding="utf-8") as stream:
            stream.write(metadata_file_text(info))
            stream.flush()
            os.fsync(stream.fileno())
        if keep_old and path.exists():
            os.replace(path, backup_name(path))
        os.replace(tmp, path)
    except OSError as exc:
        try:
            tmp.unlink(missing_ok=True)  # no half-written file left behind (a full disk)
        except OSError:
            pass  # not a file (a directory in the way): nothing of ours to remove
        raise BagError(f"cannot write {path}: {exc.strerror or exc}") from None
    try:
        fd = os.open(directory, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)
    except OSError:
        pass


def _get(node: Any, key: str, where: str, kind: type | tuple[type, ...] = object, what: str = "") -> Any:
    """``node[key]``, which must exist and be of ``kind`` (``int``: in [0, 2**63)), else BagError naming it."""
    if not isinstance(node, dict) or key not in node:
        raise BagError(f"metadata.yaml: {where} must be a mapping" if not isinstance(node, dict) else
                       f"metadata.yaml: {where} lacks {key!r}")
    value, here = node[key], f"{where}.{key}".removeprefix("rosbag2_bagfile_information.")
    ok = isinstance(value, kind) and not (kind is int and (isinstance(value, bool) or not 0 <= value < 2**63))
    if not ok:
        raise BagError(f"metadata.yaml: {here} must be {what or 'an integer in [0, 2**63)'}, got {value!r}")
    return value


def _ns(node: Any, key: str, inner: str, where: str) -> int:
    return int(_get(_get(node, key, where, dict, "a mapping"), inner, f"{where}.{key}", int))


def _topic(entry: Any, here: str) -> TopicRecord:
    there = f"{here}.topic_metadata"
    meta = _get(entry, "topic_metadata", here, dict, "a mapping")
    name = _get(meta, "name", there, str, "a string")
    try:
        qos = parse_qos_profiles(meta.get("offered_qos_profiles", ""))
    except BagError as exc:
        raise BagError(f"metadata.yaml: topic {name!r}: {exc}") from None
    return TopicRecord(name, _get(meta, "type", there, str, "a string"),
                       _get(meta, "serialization_format", there, str, "a string"), qos,
                       _get(meta, "type_description_hash", there, str, "a string")
                       if meta.get("type_description_hash") is not None else "",
                       _get(entry, "message_count", here, int))


def parse_metadata_text(text: str) -> ParsedMetadata:
    """Parse and validate the text of ``metadata.yaml``; BagError names the first problem, in one line."""
    try:
        doc = yaml.load(text, Loader=LOADER)
    except (yaml.YAMLError, ValueError, TypeError, RecursionError, OverflowError) as exc:
        lines = str(exc).splitlines()[:2] or [repr(exc)]
        raise BagError(f"metadata.yaml is not valid YAML: {type(exc).__name__}: {' '.join(lines)}") from None
    if not isinstance(doc, dict) or "rosbag2_bagfile_information" not in doc:
        raise BagError("metadata.yaml has no 'rosbag2_bagfile_information' mapping")
    where, info = "rosbag2_bagfile_information", doc["rosbag2_bagfile_information"]
    version = _get(info, "version", where, int, "a positive integer")
    if not 1 <= version <= METADATA_VERSION:
        raise BagError(f"metadata.yaml: version {version} is " + ("newer than the supported 9" if version else
                                                                   "not a positive integer"))
    storage = _get(info, "storage_identifier", where)
    if storage != "mcap":
        raise BagError(f"metadata.yaml: storage_identifier is {storage!r}; only 'mcap' bags are supported")
    for key in ("compression_format", "compression_mode"):
        value = info.get(key, "")
        if value not in ("", None) and not (key == "compression_mode" and str(value).lower() == "none"):
            raise BagError(f"metadata.yaml: {key} {value!r} is not supported (uncompressed bags only)")
    paths = tuple(_get(info, "relative_file_paths", where, list, "a non-empty list"))
    if not paths or not all(isinstance(p, str) for p in paths) or len(set(paths)) != len(paths):
        raise BagError("metadata.yaml: relative_file_paths must be a non-empty list of distinct file names")
    topics: dict[str, TopicRecord] = {}
    for i, entry in enumerate(_get(info, "topics_with_message_count", where, (list, type(None)), "a list") or []):
        record = _topic(entry, f"topics_with_message_count[{i}]")
        if record.name in topics:
            raise BagError(f"metadata.yaml: topic {record.name!r} is listed twice")
        topics[record.name] = record
    message_count = _get(info, "message_count", where, int)
    if sum(t.message_count for t in topics.values()) != message_count:
        raise BagError(f"metadata.yaml: message_count is {message_count} but its topics add up to "
                       f"{sum(t.message_count for t in topics.values())}")
    files = []
    if info.get("files") is not None:
        for i, entry in enumerate(_get(info, "files", where, list, "a list")):
            here = f"files[{i}]"
            files.append((_get(entry, "path", here, str, "a string"),
                          _ns(entry, "starting_time", "nanoseconds_since_epoch", here),
                          _ns(entry, "duration", "nanoseconds", here), _get(entry, "message_count", here, int)))
    if files and sorted(f[0] for f in files) != sorted(paths):
        raise BagError("metadata.yaml: files and relative_file_paths name different files")
    if info.get("custom_data") is not None and not isinstance(info["custom_data"], dict):
        raise BagError("metadata.yaml: custom_data must be a mapping")
    return ParsedMetadata(dict(info), version, paths, topics, message_count,
                          _ns(info, "starting_time", "nanoseconds_since_epoch", where),
                          _ns(info, "duration", "nanoseconds", where), tuple(files), str(info.get("ros_distro", "")))


def read_metadata_file(path: Path) -> ParsedMetadata:
    """Read and validate ``metadata.yaml`` (BagError if it cannot be read or is not valid)."""
    try:
        return parse_metadata_text(path.read_bytes().decode("utf-8"))
    except OSError as exc:
        raise BagError(f"cannot read {path}: {exc.strerror or exc}") from None
    except UnicodeDecodeError:
        raise BagError(f"{path} is not UTF-8 text") from None
    except BagError as exc:
        raise BagError(f"{path.parent}: {exc}") from None
