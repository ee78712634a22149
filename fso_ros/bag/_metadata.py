"""rosbag2 (Jazzy) metadata: ``metadata.yaml`` (version 9, ``rosbag2_storage/yaml.hpp``) and QoS profiles.

rosbag2 stores the offered QoS of a topic as a YAML *string* in the MCAP channel metadata and as the
same sequence as a YAML *node* in ``metadata.yaml``. Version 9 writes the policies as the strings of
``rmw_qos_*_policy_to_str``, version 8 and older as rmw integer enums; both are parsed. Unset
durations are ``RMW_DURATION_INFINITE`` (``sec: 9223372036, nsec: 854775807``), as Fast DDS reports them.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any, Mapping, Sequence

import yaml

from fso_ros.errors import BagError, ParameterError

#: libyaml's safe loader when available (same results as yaml.safe_load, faster).
LOADER = getattr(yaml, "CSafeLoader", yaml.SafeLoader)
#: ``RMW_DURATION_INFINITE`` split as rosbag2 writes it.
INFINITE_DURATION: tuple[int, int] = (9223372036, 854775807)
#: The rmw enum values (metadata versions <= 8) -> strings, per policy (MANUAL_BY_NODE has no string form).
_POLICIES: dict[str, dict[int, str]] = {
    "history": {0: "system_default", 1: "keep_last", 2: "keep_all", 3: "unknown"},
    "reliability": {0: "system_default", 1: "reliable", 2: "best_effort", 3: "unknown", 4: "best_available"},
    "durability": {0: "system_default", 1: "transient_local", 2: "volatile", 3: "unknown", 4: "best_available"},
    "liveliness": {0: "system_default", 1: "automatic", 2: "unknown", 3: "manual_by_topic", 4: "unknown",
                   5: "best_available"},
}
_DURATIONS = ("deadline", "lifespan", "liveliness_lease_duration")


class _Rosbag2Dumper(yaml.SafeDumper):
    """yaml-cpp's block style, as rosbag2 writes: indented sequences, ``~`` for null."""

    def increase_indent(self, flow: bool = False, indentless: bool = False) -> None:
        super().increase_indent(flow, False)


_Rosbag2Dumper.add_representer(type(None), lambda d, _v: d.represent_scalar("tag:yaml.org,2002:null", "~"))


def dump_yaml(node: Any) -> str:
    """Dump ``node`` in rosbag2's block layout (keys in insertion order)."""
    return yaml.dump(node, Dumper=_Rosbag2Dumper, sort_keys=False, default_flow_style=False, width=1 << 16)


def _natural(value: Any) -> bool:
    return isinstance(value, int) and not isinstance(value, bool) and value >= 0


@dataclass(frozen=True)
class QosProfile:
    """One offered QoS profile of a recorded topic (the fields of ``rmw_qos_profile_t``, in rosbag2's order).

    ``history``, ``reliability``, ``durability`` and ``liveliness`` are rmw policy strings (or
    ``unknown``); ``deadline``, ``lifespan`` and ``liveliness_lease_duration`` are ``(sec, nsec)``,
    by default ``RMW_DURATION_INFINITE``. A bad field raises :class:`~fso_ros.errors.ParameterError`.
    """

    history: str = "keep_last"
    depth: int = 1000
    reliability: str = "reliable"
    durability: str = "transient_local"
    deadline: tuple[int, int] = INFINITE_DURATION
    lifespan: tuple[int, int] = INFINITE_DURATION
    liveliness: str = "automatic"
    liveliness_lease_duration: tuple[int, int] = INFINITE_DURATION
    avoid_ros_namespace_conventions: bool = False

    def __post_init__(self) -> None:
        for name, table in _POLICIES.items():
            if getattr(self, name) not in table.values():
                raise ParameterError(f"QoS {name} {getattr(self, name)!r} is not one of {sorted(set(table.values()))}")
        if not _natural(self.depth):
            raise ParameterError(f"QoS depth must be a non-negative integer, got {self.depth!r}")
        for name in _DURATIONS:
            value = getattr(self, name)
            if not (isinstance(value, tuple) and len(value) == 2 and all(map(_natural, value))):
                raise ParameterError(f"QoS {name} must be a (sec, nsec) tuple of ints, got {value!r}")
        if not isinstance(self.avoid_ros_namespace_conventions, bool):
            raise ParameterError("QoS avoid_ros_namespace_conventions must be a boolean")

    def to_rosbag2_dict(self) -> dict[str, Any]:
        """The mapping rosbag2 (metadata version 9) writes for this profile."""
        out = {f.name: getattr(self, f.name) for f in fields(self)}
        return {k: {"sec": v[0], "nsec": v[1]} if k in _DURATIONS else v for k, v in out.items()}

    def to_rosbag2_yaml(self) -> str:
        """``offered_qos_profiles`` of a topic offered with this profile only (the channel metadata string)."""
        return qos_profiles_to_yaml([self])

    @classmethod
    def from_rosbag2_dict(cls, item: Any) -> QosProfile:
        """Parse one profile mapping (version 9 strings or <= 8 integers); a bad one raises BagError."""
        if not isinstance(item, Mapping):
            raise BagError("offered_qos_profiles: each profile must be a mapping")
        missing = [f.name for f in fields(cls) if f.name not in item]
        if missing:
            raise BagError(f"offered_qos_profiles: profile lacks {', '.join(missing)}")
        values = dict(item)
        for name, table in _POLICIES.items():  # an unknown policy is ``unknown``, as rosbag2 reads it
            value = values[name]
            if isinstance(value, str):
                values[name] = value.strip().lower() if value.strip().lower() in table.values() else "unknown"
            elif isinstance(value, int) and not isinstance(value, bool):
                values[name] = table.get(value, "unknown")
        for name in _DURATIONS:
            value = values[name]
            values[name] = (value.get("sec"), value.get("nsec")) if isinstance(value, Mapping) else value
        try:
            return cls(**{f.name: values[f.name] for f in fields(cls)})
        except ParameterError as exc:
            raise BagError(f"offered_qos_profiles: {str(exc).removeprefix('QoS ')}") from None


#: QoS of every fso_ros topic: reliable, transient local, keep last 1000.
DEFAULT_QOS = QosProfile()


def qos_profiles_to_yaml(profiles: Sequence[QosProfile]) -> str:
    """Serialise profiles like rosbag2 Jazzy's ``serialize_rclcpp_qos_vector``.

    yaml-cpp's block style (``- key: value``, two-space indentation, no trailing newline); no
    profile gives ``""``, as rosbag2 writes for a topic without recorded publishers.
    """
    return dump_yaml([p.to_rosbag2_dict() for p in profiles]).rstrip("\n") if profiles else ""


def parse_qos_profiles(value: Any) -> tuple[QosProfile, ...]:
    """Parse ``offered_qos_profiles``: YAML text (MCAP, metadata <= 8) or the list of a version-9 file.

    ``""``, ``None`` and ``[]`` give no profile; anything not a list of profiles raises BagError.
    """
    if isinstance(value, str):
        try:
            value = yaml.load(value, Loader=LOADER)
        except yaml.YAMLError as exc:
            first = (str(exc).splitlines() or [repr(exc)])[0]
            raise BagError(f"offered_qos_profiles is not valid YAML: {first}") from None
    if value is None or value == []:
        return ()
    if not isinstance(value, list):
        raise BagError("offered_qos_profiles must be a list of QoS profiles")
    return tuple(QosProfile.from_rosbag2_dict(item) for item in value)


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
        "files": [{"path": file_name, "starting_time": dict(start), "duration": dict(duration),
                   "message_count": total}],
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
    if not isinstance(value, kind) or (kind is int and (isinstance(value, bool) or not 0 <= node[key] < 2**63)):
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
