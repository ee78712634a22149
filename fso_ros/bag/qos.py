"""QoS profiles as rosbag2 (Jazzy) records them in ``offered_qos_profiles``.

rosbag2 stores the offered QoS of a topic as a YAML *string* in the MCAP channel metadata and as the
same sequence as a YAML *node* in ``metadata.yaml``. Version 9 writes the policies as the strings of
``rmw_qos_*_policy_to_str``, version 8 and older as rmw integer enums; both are parsed. Unset
durations are ``RMW_DURATION_INFINITE`` (``sec: 9223372036, nsec: 854775807``), as Fast DDS reports them.
"""

from __future__ import annotations

from dataclasses import dataclass, fields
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
            raise BagError(f"offered_qos_profiles is not valid YAML: {(str(exc).splitlines() or [repr(exc)])[0]}") from None
    if value is None or value == []:
        return ()
    if not isinstance(value, list):
        raise BagError("offered_qos_profiles must be a list of QoS profiles")
    return tuple(QosProfile.from_rosbag2_dict(item) for item in value)
