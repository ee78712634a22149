"""QoS profiles as rosbag2 (Jazzy) records them in ``offered_qos_profiles``.

rosbag2 stores the offered QoS of each topic twice: in the MCAP channel metadata as a YAML
*string* (``YAML::Dump`` of a sequence of mappings) and in ``metadata.yaml`` (version 9) as the
same sequence written as a YAML *node*. From version 9 on the policies are the strings of
``rmw_qos_*_policy_to_str`` (``keep_last``, ``reliable``, ...); version 8 and older wrote the rmw
integer enums; both are parsed. Durations are ``{sec, nsec}``; Fast DDS reports unset ones as
``RMW_DURATION_INFINITE`` (``sec: 9223372036, nsec: 854775807``), what a Jazzy recording shows.
"""

from __future__ import annotations

from dataclasses import dataclass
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
#: Key order of one profile, as rosbag2's ``convert<rclcpp::QoS>::encode`` inserts them.
_KEYS = ("history", "depth", "reliability", "durability", "deadline", "lifespan", "liveliness",
         "liveliness_lease_duration", "avoid_ros_namespace_conventions")


def _policy(value: Any, field: str) -> str:
    """A policy given as rmw integer or string, as its string (``unknown`` if it is neither known)."""
    table = _POLICIES[field]
    if isinstance(value, int) and not isinstance(value, bool):
        return table.get(value, "unknown")
    if isinstance(value, str):
        return value.strip().lower() if value.strip().lower() in table.values() else "unknown"
    raise BagError(f"offered_qos_profiles: {field} must be a string or integer, got {value!r}")


def _duration(value: Any, field: str) -> tuple[int, int]:
    if not isinstance(value, Mapping):
        raise BagError(f"offered_qos_profiles: {field} must be a {{sec, nsec}} mapping")
    parts = (value.get("sec"), value.get("nsec"))
    for part, name in zip(parts, ("sec", "nsec")):
        if isinstance(part, bool) or not isinstance(part, int) or part < 0:
            raise BagError(f"offered_qos_profiles: {field}.{name} must be a non-negative integer")
    return int(parts[0]), int(parts[1])  # type: ignore[arg-type]


@dataclass(frozen=True)
class QosProfile:
    """One offered QoS profile of a recorded topic (the fields of ``rmw_qos_profile_t``).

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
        for field, table in _POLICIES.items():
            if getattr(self, field) not in table.values():
                raise ParameterError(f"QoS {field} {getattr(self, field)!r} is not one of "
                                     f"{sorted(set(table.values()))}")
        if isinstance(self.depth, bool) or not isinstance(self.depth, int) or self.depth < 0:
            raise ParameterError(f"QoS depth must be a non-negative integer, got {self.depth!r}")
        for field in _DURATIONS:
            value = getattr(self, field)
            if not (isinstance(value, tuple) and len(value) == 2
                    and all(isinstance(v, int) and not isinstance(v, bool) and v >= 0 for v in value)):
                raise ParameterError(f"QoS {field} must be a (sec, nsec) tuple of ints, got {value!r}")

    def to_rosbag2_dict(self) -> dict[str, Any]:
        """The mapping rosbag2 (metadata version 9) writes for this profile."""
        out = {key: getattr(self, key) for key in _KEYS}
        for key in _DURATIONS:
            out[key] = {"sec": out[key][0], "nsec": out[key][1]}
        return out

    def to_rosbag2_yaml(self) -> str:
        """``offered_qos_profiles`` of a topic offered with this profile only (the channel metadata string)."""
        return qos_profiles_to_yaml([self])

    @classmethod
    def from_rosbag2_dict(cls, item: Any) -> QosProfile:
        """Parse one profile mapping (version 9 strings or <= 8 integers); a bad one raises BagError."""
        if not isinstance(item, Mapping):
            raise BagError("offered_qos_profiles: each profile must be a mapping")
        missing = [key for key in _KEYS if key not in item]
        if missing:
            raise BagError(f"offered_qos_profiles: profile lacks {', '.join(missing)}")
        depth, avoid = item["depth"], item["avoid_ros_namespace_conventions"]
        if isinstance(depth, bool) or not isinstance(depth, int) or depth < 0:
            raise BagError(f"offered_qos_profiles: depth must be a non-negative integer, got {depth!r}")
        if not isinstance(avoid, bool):
            raise BagError("offered_qos_profiles: avoid_ros_namespace_conventions must be a boolean")
        fields: dict[str, Any] = {k: _policy(item[k], k) for k in _POLICIES}
        fields.update({k: _duration(item[k], k) for k in _DURATIONS})
        return cls(depth=depth, avoid_ros_namespace_conventions=avoid, **fields)


#: QoS of every fso_ros topic: reliable, transient local, keep last 1000.
DEFAULT_QOS = QosProfile()


def _scalar(value: Any) -> str:
    return ("true" if value else "false") if isinstance(value, bool) else str(value)


def qos_profiles_to_yaml(profiles: Sequence[QosProfile]) -> str:
    """Serialise profiles like rosbag2 Jazzy's ``serialize_rclcpp_qos_vector``.

    yaml-cpp's block style (``- key: value``, two-space indentation, no trailing newline); no
    profile gives ``""``, as rosbag2 writes for a topic without recorded publishers.
    """
    lines: list[str] = []
    for profile in profiles:
        for i, (key, value) in enumerate(profile.to_rosbag2_dict().items()):
            lead = "  " if i else "- "
            if isinstance(value, dict):
                lines.append(f"{lead}{key}:")
                lines.extend(f"    {k}: {_scalar(v)}" for k, v in value.items())
            else:
                lines.append(f"{lead}{key}: {_scalar(value)}")
    return "\n".join(lines)


def parse_qos_profiles(value: Any) -> tuple[QosProfile, ...]:
    """Parse ``offered_qos_profiles``: YAML text (MCAP, metadata <= 8) or the list of a version-9 file.

    ``""``, ``None`` and ``[]`` give no profile; anything not a list of profiles raises BagError.
    """
    if value is None or value == "" or value == []:
        return ()
    if isinstance(value, str):
        try:
            value = yaml.load(value, Loader=LOADER)
        except yaml.YAMLError as exc:
            first = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
            raise BagError(f"offered_qos_profiles is not valid YAML: {first}") from None
        if value is None:
            return ()
    if not isinstance(value, list):
        raise BagError("offered_qos_profiles must be a list of QoS profiles")
    return tuple(QosProfile.from_rosbag2_dict(item) for item in value)
