"""``metadata.yaml`` of a rosbag2 bag directory (format version 9, ROS 2 Jazzy).

The layout of ``rosbag2_storage/yaml.hpp`` (Jazzy): ``rosbag2_bagfile_information`` with
``version``, ``storage_identifier: mcap``, ``duration: {nanoseconds}`` (last log time minus the
first), ``starting_time: {nanoseconds_since_epoch}``, ``message_count``,
``topics_with_message_count`` (``topic_metadata``: name, type, serialization_format,
``offered_qos_profiles`` as a YAML list, type_description_hash; and ``message_count``),
``compression_format``/``compression_mode`` (empty), ``relative_file_paths``, ``files`` (path,
starting_time, duration, message_count), ``custom_data`` and ``ros_distro``.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping, Sequence

import yaml

from fso_ros.bag.qos import LOADER, QosProfile, parse_qos_profiles
from fso_ros.errors import BagError

METADATA_FILE = "metadata.yaml"
METADATA_VERSION = 9
ROS_DISTRO = "jazzy"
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
class FileRecord:
    """One entry of ``files``."""

    path: str
    starting_time_ns: int
    duration_ns: int
    message_count: int


@dataclass(frozen=True)
class ParsedMetadata:
    """A validated ``metadata.yaml``."""

    raw: dict[str, Any]
    version: int
    relative_file_paths: tuple[str, ...]
    topics: dict[str, TopicRecord]
    message_count: int
    starting_time_ns: int
    duration_ns: int
    files: tuple[FileRecord, ...]
    ros_distro: str


def build_metadata(*, file_name: str, topics: Sequence[TopicRecord], starting_time_ns: int, duration_ns: int,
                   custom_data: Mapping[str, str] | None = None) -> dict[str, Any]:
    """The ``rosbag2_bagfile_information`` mapping of a one-file MCAP bag."""
    total = sum(t.message_count for t in topics)
    start, duration = {"nanoseconds_since_epoch": int(starting_time_ns)}, {"nanoseconds": int(duration_ns)}
    return {
        "version": METADATA_VERSION, "storage_identifier": "mcap", "duration": duration, "starting_time": start,
        "message_count": total,
        "topics_with_message_count": [
            {"topic_metadata": {"name": t.name, "type": t.type, "serialization_format": t.serialization_format,
                                "offered_qos_profiles": [q.to_rosbag2_dict() for q in t.qos],
                                "type_description_hash": t.type_description_hash},
             "message_count": t.message_count} for t in topics],
        "compression_format": "", "compression_mode": "", "relative_file_paths": [file_name],
        "files": [{"path": file_name, "starting_time": dict(start), "duration": dict(duration),
                   "message_count": total}],
        "custom_data": dict(custom_data) if custom_data else None, "ros_distro": ROS_DISTRO,
    }


class _Rosbag2Dumper(yaml.SafeDumper):
    """Block style like yaml-cpp: indented sequences, ``~`` for null."""

    def increase_indent(self, flow: bool = False, indentless: bool = False) -> None:
        super().increase_indent(flow, False)


_Rosbag2Dumper.add_representer(type(None), lambda d, _v: d.represent_scalar("tag:yaml.org,2002:null", "~"))


def dump_yaml(node: Any) -> str:
    """Dump a mapping in rosbag2's block layout."""
    return yaml.dump(node, Dumper=_Rosbag2Dumper, sort_keys=False, default_flow_style=False, width=1 << 16)


def metadata_file_text(info: Mapping[str, Any]) -> str:
    """Text of ``metadata.yaml``."""
    return dump_yaml({"rosbag2_bagfile_information": dict(info)})


def write_metadata_file(directory: Path, info: Mapping[str, Any]) -> Path:
    """Write ``metadata.yaml`` atomically (temporary file, fsync, rename, fsync of the directory).

    Raises :class:`~fso_ros.errors.BagError` if it cannot (the temporary file is removed).
    """
    path, tmp = directory / METADATA_FILE, directory / f".{METADATA_FILE}.tmp"
    try:
        with open(tmp, "w", encoding="utf-8") as stream:
            stream.write(metadata_file_text(info))
            stream.flush()
            os.fsync(stream.fileno())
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
    return path


def _get(mapping: Mapping[str, Any], key: str, where: str) -> Any:
    if key not in mapping:
        raise BagError(f"metadata.yaml: {where} lacks {key!r}")
    return mapping[key]


def _mapping(value: Any, where: str) -> Mapping[str, Any]:
    if not isinstance(value, dict):
        raise BagError(f"metadata.yaml: {where} must be a mapping")
    return value


def _int(value: Any, where: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < 0 or value > 2**63 - 1:
        raise BagError(f"metadata.yaml: {where} must be an integer in [0, 2**63), got {value!r}")
    return value


def _str(value: Any, where: str) -> str:
    if not isinstance(value, str):
        raise BagError(f"metadata.yaml: {where} must be a string, got {value!r}")
    return value


def _ns(mapping: Mapping[str, Any], key: str, inner: str, where: str) -> int:
    node = _mapping(_get(mapping, key, where), f"{where}.{key}")
    return _int(_get(node, inner, f"{where}.{key}"), f"{where}.{key}.{inner}")


def _topic(entry: Any, here: str) -> TopicRecord:
    entry = _mapping(entry, here)
    there = f"{here}.topic_metadata"
    tmeta = _mapping(_get(entry, "topic_metadata", here), there)
    name = _str(_get(tmeta, "name", there), f"{there}.name")
    try:
        qos = parse_qos_profiles(tmeta.get("offered_qos_profiles", ""))
    except BagError as exc:
        raise BagError(f"metadata.yaml: topic {name!r}: {exc}") from None
    type_hash = tmeta.get("type_description_hash", "")
    return TopicRecord(
        name=name, type=_str(_get(tmeta, "type", there), f"{there}.type"),
        serialization_format=_str(_get(tmeta, "serialization_format", there), f"{there}.serialization_format"),
        qos=qos, type_description_hash="" if type_hash is None else _str(type_hash, f"{there}.type_description_hash"),
        message_count=_int(_get(entry, "message_count", here), f"{here}.message_count"))


def parse_metadata_text(text: str) -> ParsedMetadata:
    """Parse and validate the text of ``metadata.yaml``; BagError names the first problem, in one line."""
    try:
        doc = yaml.load(text, Loader=LOADER)
    except yaml.YAMLError as exc:
        lines = str(exc).splitlines()
        raise BagError(f"metadata.yaml is not valid YAML: {' '.join(lines[:2]) if lines else repr(exc)}") from None
    except (ValueError, TypeError, RecursionError, OverflowError) as exc:
        raise BagError(f"metadata.yaml is not valid YAML: {type(exc).__name__}: {exc}") from None
    where = "rosbag2_bagfile_information"
    if not isinstance(doc, dict) or where not in doc:
        raise BagError("metadata.yaml has no 'rosbag2_bagfile_information' mapping")
    info = _mapping(doc[where], where)
    version = _get(info, "version", where)
    if isinstance(version, bool) or not isinstance(version, int) or version < 1:
        raise BagError(f"metadata.yaml: version must be a positive integer, got {version!r}")
    if version > METADATA_VERSION:
        raise BagError(f"metadata.yaml: version {version} is newer than the supported {METADATA_VERSION}")
    storage = _get(info, "storage_identifier", where)
    if storage != "mcap":
        raise BagError(f"metadata.yaml: storage_identifier is {storage!r}; only 'mcap' bags are supported")
    for key in ("compression_format", "compression_mode"):
        value = info.get(key, "")
        if value not in ("", None) and not (key == "compression_mode" and str(value).lower() == "none"):
            raise BagError(f"metadata.yaml: {key} {value!r} is not supported (uncompressed bags only)")
    paths = _get(info, "relative_file_paths", where)
    if not isinstance(paths, list) or not paths:
        raise BagError("metadata.yaml: relative_file_paths must be a non-empty list")
    file_paths = tuple(_str(p, "relative_file_paths[]") for p in paths)
    if len(set(file_paths)) != len(file_paths):
        raise BagError("metadata.yaml: relative_file_paths lists a file twice")
    raw_topics = _get(info, "topics_with_message_count", where)
    if not isinstance(raw_topics, (list, type(None))):
        raise BagError("metadata.yaml: topics_with_message_count must be a list")
    topics: dict[str, TopicRecord] = {}
    for i, entry in enumerate(raw_topics or []):
        record = _topic(entry, f"topics_with_message_count[{i}]")
        if record.name in topics:
            raise BagError(f"metadata.yaml: topic {record.name!r} is listed twice")
        topics[record.name] = record
    message_count = _int(_get(info, "message_count", where), "message_count")
    counted = sum(t.message_count for t in topics.values())
    if counted != message_count:
        raise BagError(f"metadata.yaml: message_count is {message_count} but its topics add up to {counted}")
    files: list[FileRecord] = []
    raw_files = info.get("files")
    if raw_files is not None:
        if not isinstance(raw_files, list):
            raise BagError("metadata.yaml: files must be a list")
        for i, entry in enumerate(raw_files):
            here = f"files[{i}]"
            entry = _mapping(entry, here)
            files.append(FileRecord(
                path=_str(_get(entry, "path", here), f"{here}.path"),
                starting_time_ns=_ns(entry, "starting_time", "nanoseconds_since_epoch", here),
                duration_ns=_ns(entry, "duration", "nanoseconds", here),
                message_count=_int(_get(entry, "message_count", here), f"{here}.message_count")))
        if sorted(f.path for f in files) != sorted(file_paths):
            raise BagError("metadata.yaml: files and relative_file_paths name different files")
    custom = info.get("custom_data")
    if custom is not None and not isinstance(custom, dict):
        raise BagError("metadata.yaml: custom_data must be a mapping")
    distro = info.get("ros_distro", "")
    return ParsedMetadata(
        raw=dict(info), version=version, relative_file_paths=file_paths, topics=topics, message_count=message_count,
        starting_time_ns=_ns(info, "starting_time", "nanoseconds_since_epoch", where),
        duration_ns=_ns(info, "duration", "nanoseconds", where), files=tuple(files),
        ros_distro=distro if isinstance(distro, str) else str(distro))


def read_metadata_file(path: Path) -> ParsedMetadata:
    """Read and validate ``metadata.yaml`` (BagError if it cannot be read or is not valid)."""
    try:
        text = path.read_bytes().decode("utf-8")
    except OSError as exc:
        raise BagError(f"cannot read {path}: {exc.strerror or exc}") from None
    except UnicodeDecodeError:
        raise BagError(f"{path} is not UTF-8 text") from None
    try:
        return parse_metadata_text(text)
    except BagError as exc:
        raise BagError(f"{path.parent}: {exc}") from None
