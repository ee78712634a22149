"""QoS profiles as rosbag2 (Jazzy) records them in ``offered_qos_profiles``.

rosbag2 stores the QoS offered by the publishers of each topic twice:

* in the MCAP channel metadata under the key ``offered_qos_profiles``, as a YAML
  *string* (``YAML::Dump`` of a sequence of mappings), and
* in ``metadata.yaml`` (format version 9) under
  ``topics_with_message_count[].topic_metadata.offered_qos_profiles``, as the same
  sequence written as a YAML *node* (a list of mappings, not a string).

From version 9 on (Jazzy) the policies are written as the strings of
``rmw_qos_*_policy_to_str`` (``keep_last``, ``reliable``, ``transient_local``,
``automatic``, ...); version 8 and older wrote the integer enum values. Both are
accepted when parsing. Durations are ``{sec, nsec}`` mappings; Fast DDS reports
the unset deadline/lifespan/lease as ``RMW_DURATION_INFINITE``
(``sec: 9223372036, nsec: 854775807``), which is what a Jazzy recording shows.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Mapping, Sequence

import yaml

from fso_ros.errors import BagError, ParameterError

#: libyaml's safe loader when available (same results as yaml.safe_load, faster).
_LOADER = getattr(yaml, "CSafeLoader", yaml.SafeLoader)

#: ``RMW_DURATION_INFINITE`` split as rosbag2 writes it.
INFINITE_DURATION: tuple[int, int] = (9223372036, 854775807)

#: Integer values of the rmw enums (used by metadata versions <= 8) -> strings.
_HISTORY = {0: "system_default", 1: "keep_last", 2: "keep_all", 3: "unknown"}
_RELIABILITY = {
    0: "system_default",
    1: "reliable",
    2: "best_effort",
    3: "unknown",
    4: "best_available",
}
_DURABILITY = {
    0: "system_default",
    1: "transient_local",
    2: "volatile",
    3: "unknown",
    4: "best_available",
}
_LIVELINESS = {
    0: "system_default",
    1: "automatic",
    2: "unknown",  # MANUAL_BY_NODE: deprecated, has no string form in rmw
    3: "manual_by_topic",
    4: "unknown",
    5: "best_available",
}

#: Key order of one profile, as rosbag2's ``convert<rclcpp::QoS>::encode`` inserts them.
_KEYS = (
    "history",
    "depth",
    "reliability",
    "durability",
    "deadline",
    "lifespan",
    "liveliness",
    "liveliness_lease_duration",
    "avoid_ros_namespace_conventions",
)


def _policy(value: Any, table: Mapping[int, str], field: str) -> str:
    """Normalise a policy given as rmw integer or string to its string form."""
    if isinstance(value, bool):
        raise BagError(f"offered_qos_profiles: {field} must be a string or integer, got {value!r}")
    if isinstance(value, int):
        return table.get(value, "unknown")
    if isinstance(value, str):
        text = value.strip().lower()
        return text if text in table.values() else "unknown"
    raise BagError(f"offered_qos_profiles: {field} must be a string or integer, got {value!r}")


def _duration(value: Any, field: str) -> tuple[int, int]:
    """Parse a ``{sec, nsec}`` mapping into a tuple of non-negative ints."""
    if not isinstance(value, Mapping):
        raise BagError(f"offered_qos_profiles: {field} must be a {{sec, nsec}} mapping")
    sec, nsec = value.get("sec"), value.get("nsec")
    for part, name in ((sec, "sec"), (nsec, "nsec")):
        if isinstance(part, bool) or not isinstance(part, int) or part < 0:
            raise BagError(f"offered_qos_profiles: {field}.{name} must be a non-negative integer")
    return int(sec), int(nsec)  # type: ignore[arg-type]


@dataclass(frozen=True)
class QosProfile:
    """One offered QoS profile of a recorded topic.

    Parameters
    ----------
    history : str
        ``keep_last``, ``keep_all``, ``system_default`` or ``unknown``.
    depth : int
        History depth (meaningful for ``keep_last``).
    reliability : str
        ``reliable``, ``best_effort``, ``best_available``, ``system_default`` or ``unknown``.
    durability : str
        ``transient_local``, ``volatile``, ``best_available``, ``system_default`` or
        ``unknown``.
    deadline, lifespan, liveliness_lease_duration : tuple of int
        ``(sec, nsec)``; the default is ``RMW_DURATION_INFINITE``.
    liveliness : str
        ``automatic``, ``manual_by_topic``, ``best_available``, ``system_default`` or
        ``unknown``.
    avoid_ros_namespace_conventions : bool
        As in ``rmw_qos_profile_t``.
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
        for field, table in (
            ("history", _HISTORY),
            ("reliability", _RELIABILITY),
            ("durability", _DURABILITY),
            ("liveliness", _LIVELINESS),
        ):
            if getattr(self, field) not in table.values():
                raise ParameterError(
                    f"QoS {field} {getattr(self, field)!r} is not one of "
                    f"{sorted(set(table.values()))}"
                )
        if isinstance(self.depth, bool) or not isinstance(self.depth, int) or self.depth < 0:
            raise ParameterError(f"QoS depth must be a non-negative integer, got {self.depth!r}")
        for field in ("deadline", "lifespan", "liveliness_lease_duration"):
            value = getattr(self, field)
            if (
                not isinstance(value, tuple)
                or len(value) != 2
                or not all(isinstance(v, int) and not isinstance(v, bool) and v >= 0 for v in value)
            ):
                raise ParameterError(f"QoS {field} must be a (sec, nsec) tuple of ints, got {value!r}")

    def to_rosbag2_dict(self) -> dict[str, Any]:
        """Return the mapping rosbag2 (metadata version 9) writes for this profile."""
        return {
            "history": self.history,
            "depth": self.depth,
            "reliability": self.reliability,
            "durability": self.durability,
            "deadline": {"sec": self.deadline[0], "nsec": self.deadline[1]},
            "lifespan": {"sec": self.lifespan[0], "nsec": self.lifespan[1]},
            "liveliness": self.liveliness,
            "liveliness_lease_duration": {
                "sec": self.liveliness_lease_duration[0],
                "nsec": self.liveliness_lease_duration[1],
            },
            "avoid_ros_namespace_conventions": self.avoid_ros_namespace_conventions,
        }

    def to_rosbag2_yaml(self) -> str:
        """Return ``offered_qos_profiles`` for a topic offered with this profile only.

        This is the string rosbag2 Jazzy stores in the MCAP channel metadata
        (``serialize_rclcpp_qos_vector`` = ``YAML::Dump`` of a one-element sequence).
        """
        return qos_profiles_to_yaml([self])

    @classmethod
    def from_rosbag2_dict(cls, item: Any) -> QosProfile:
        """Parse one profile mapping (metadata version 9 strings or <= 8 integers).

        Raises
        ------
        BagError
            If the mapping lacks a key or a value has the wrong type.
        """
        if not isinstance(item, Mapping):
            raise BagError("offered_qos_profiles: each profile must be a mapping")
        missing = [key for key in _KEYS if key not in item]
        if missing:
            raise BagError(f"offered_qos_profiles: profile lacks {', '.join(missing)}")
        depth = item["depth"]
        if isinstance(depth, bool) or not isinstance(depth, int) or depth < 0:
            raise BagError(f"offered_qos_profiles: depth must be a non-negative integer, got {depth!r}")
        avoid = item["avoid_ros_namespace_conventions"]
        if not isinstance(avoid, bool):
            raise BagError("offered_qos_profiles: avoid_ros_namespace_conventions must be a boolean")
        return cls(
            history=_policy(item["history"], _HISTORY, "history"),
            depth=depth,
            reliability=_policy(item["reliability"], _RELIABILITY, "reliability"),
            durability=_policy(item["durability"], _DURABILITY, "durability"),
            deadline=_duration(item["deadline"], "deadline"),
            lifespan=_duration(item["lifespan"], "lifespan"),
            liveliness=_policy(item["liveliness"], _LIVELINESS, "liveliness"),
            liveliness_lease_duration=_duration(
                item["liveliness_lease_duration"], "liveliness_lease_duration"
            ),
            avoid_ros_namespace_conventions=avoid,
        )


#: QoS of every fso_ros topic: reliable, transient local, keep last 1000.
DEFAULT_QOS = QosProfile()


def _scalar(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    return str(value)


def qos_profiles_to_yaml(profiles: Sequence[QosProfile]) -> str:
    """Serialise profiles like rosbag2 Jazzy's ``serialize_rclcpp_qos_vector``.

    The layout is yaml-cpp's block style (``- key: value`` entries, two-space
    indentation, no trailing newline); an empty list gives ``""`` like rosbag2
    does for a topic without recorded publishers.

    Parameters
    ----------
    profiles : sequence of QosProfile
        The offered profiles, one per publisher.

    Returns
    -------
    str
        The YAML text.
    """
    if not profiles:
        return ""
    lines: list[str] = []
    for profile in profiles:
        first = True
        for key, value in profile.to_rosbag2_dict().items():
            lead = "- " if first else "  "
            first = False
            if isinstance(value, dict):
                lines.append(f"{lead}{key}:")
                lines.extend(f"    {k}: {_scalar(v)}" for k, v in value.items())
            else:
                lines.append(f"{lead}{key}: {_scalar(value)}")
    return "\n".join(lines)


def parse_qos_profiles(value: Any) -> tuple[QosProfile, ...]:
    """Parse ``offered_qos_profiles`` given as YAML text (MCAP, metadata <= 8) or a list.

    Parameters
    ----------
    value : str or list or None
        The channel metadata string, or the list node of a version-9 ``metadata.yaml``.

    Returns
    -------
    tuple of QosProfile
        The profiles; empty for ``""``/``None``/``[]``.

    Raises
    ------
    BagError
        If the text is not YAML or does not describe a list of profiles.
    """
    if value is None or value == "" or value == []:
        return ()
    if isinstance(value, str):
        try:
            value = yaml.load(value, Loader=_LOADER)
        except yaml.YAMLError as exc:
            first = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
            raise BagError(f"offered_qos_profiles is not valid YAML: {first}") from None
        if value is None:
            return ()
    if not isinstance(value, list):
        raise BagError("offered_qos_profiles must be a list of QoS profiles")
    return tuple(QosProfile.from_rosbag2_dict(item) for item in value)
