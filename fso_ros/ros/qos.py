"""QoS profiles of the fso topics per mode, and their rosbag2 metadata form."""

from __future__ import annotations

from typing import Any

from rclpy.duration import Infinite
from rclpy.qos import DurabilityPolicy, HistoryPolicy, LivelinessPolicy, QoSProfile, ReliabilityPolicy

from fso_ros.errors import ParameterError


def fso_qos(depth: int = 1000) -> QoSProfile:
    """The QoS profile of every fso_ros topic (lockstep data, ``fso/sync``).

    * RELIABLE: the lockstep between plant, channel and controller cannot lose a sample.
    * TRANSIENT_LOCAL: a subscriber that matched late still receives the samples already
      published (up to ``depth``), so start-up order does not matter.
    * KEEP_LAST ``depth``: bounds the memory the writer keeps for late joiners and retransmissions.

    Liveliness (AUTOMATIC) and the durations (deadline, lifespan, lease: infinite, what Fast DDS
    uses for the defaults anyway) are spelled out so that :func:`qos_to_dict` writes the values in effect.

    :raises ParameterError: if ``depth`` is not an integer >= 1.
    """
    if isinstance(depth, bool) or not isinstance(depth, int) or depth < 1:
        raise ParameterError(f"parameter 'depth' must be an integer >= 1, got {depth!r}")
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth, reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL, liveliness=LivelinessPolicy.AUTOMATIC,
                      deadline=Infinite, lifespan=Infinite, liveliness_lease_duration=Infinite)


#: Depth of the real-time data profile: rclpy's ``qos_profile_sensor_data`` depth. The loop nodes
#: take every waiting sample each period and use the newest, so more than a few is never needed.
REALTIME_DEPTH = 5


def fso_realtime_qos(depth: int = REALTIME_DEPTH) -> QoSProfile:
    """QoS of the data topics in real-time mode: a conventional 1 kHz sensor stream.

    * BEST_EFFORT: a sample lost in transport is not resent. In real time a resent sample would
      arrive after the slot that needed it and be worthless (every node holds the newest input);
      best effort also spares the acknowledgement traffic of 8 topics at 1 kHz on a 2-core
      machine. A best-effort *or* reliable subscriber (``ros2 topic echo`` adapts) matches it.
    * VOLATILE: a late subscriber gets no backlog (``ros2 topic echo`` prints live samples).
    * KEEP_LAST ``depth`` (5, as ``qos_profile_sensor_data``).

    The recorder subscribes with :func:`fso_recorder_qos` and counts what it could not get.

    :raises ParameterError: if ``depth`` is not an integer >= 1.
    """
    profile = fso_qos(depth)
    profile.reliability = ReliabilityPolicy.BEST_EFFORT
    profile.durability = DurabilityPolicy.VOLATILE
    return profile


#: ``run.mode`` values and the data QoS of each.
_DATA_QOS = {"lockstep": fso_qos, "realtime": fso_realtime_qos}


def fso_data_qos(mode: str) -> QoSProfile:
    """QoS of the fso data topics in ``mode``: :func:`fso_qos` (lossless) in lockstep,
    :func:`fso_realtime_qos` in real time.

    :raises ParameterError: for an unknown mode.
    """
    if mode not in _DATA_QOS:
        raise ParameterError(f"parameter 'run.mode' must be one of {', '.join(map(repr, _DATA_QOS))}, got {mode!r}")
    return _DATA_QOS[mode]()


def fso_recorder_qos(mode: str) -> QoSProfile:
    """QoS of the recorder's subscriptions in ``mode``: the data profile (a transient-local reader
    would not match a volatile writer, a reliable reader not a best-effort one) with KEEP_ALL history.

    The DDS reader keeps every sample until the recorder takes it, so the writer's keep-last
    history never overwrites a sample this reader has not received; the cost is memory while it
    catches up. History is not part of QoS compatibility, so it matches every fso publisher.
    KEEP_ALL ignores the depth; lockstep keeps rclpy's default (10) that this profile always had.
    """
    profile = fso_qos(10) if mode == "lockstep" else fso_data_qos(mode)
    profile.history = HistoryPolicy.KEEP_ALL
    return profile


def fso_sync_qos(depth: int = 1) -> QoSProfile:
    """QoS of ``fso/sync`` (graph announcements and the shared epoch), whatever the data QoS:
    :func:`fso_qos`, so a node started later still receives every other node's last announcement,
    among them the epoch. Writers keep their last one (``depth`` 1); readers use a larger depth
    (announcements of many writers arrive together when a node joins)."""
    return fso_qos(depth)


def _duration_dict(duration: Any) -> dict[str, int]:
    ns = int(duration.nanoseconds)
    return {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}


def qos_to_dict(profile: QoSProfile) -> dict[str, Any]:
    """A plain dict of ``profile`` in the layout of rosbag2 metadata version 9
    (``offered_qos_profiles`` entries): policies as lower-case names (``keep_last``,
    ``reliable``, ``transient_local``, ``automatic``, ...), durations as ``{sec, nsec}``
    (infinite = ``{sec: 9223372036, nsec: 854775807}``, as rosbag2 writes it).

    Use the same dict for ``metadata.yaml`` and for the MCAP channel metadata: readers such as
    ``rosbags`` silently yield no message when the two disagree.
    """
    return {
        "history": profile.history.name.lower(), "depth": int(profile.depth),
        "reliability": profile.reliability.name.lower(), "durability": profile.durability.name.lower(),
        "deadline": _duration_dict(profile.deadline), "lifespan": _duration_dict(profile.lifespan),
        "liveliness": profile.liveliness.name.lower(),
        "liveliness_lease_duration": _duration_dict(profile.liveliness_lease_duration),
        "avoid_ros_namespace_conventions": bool(profile.avoid_ros_namespace_conventions),
    }
