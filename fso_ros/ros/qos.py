"""QoS profiles of the fso topics per mode, and their rosbag2 metadata form."""

from __future__ import annotations

from typing import Any

from rclpy.duration import Infinite
from rclpy.qos import DurabilityPolicy, HistoryPolicy, LivelinessPolicy, QoSProfile, ReliabilityPolicy

from fso_ros.errors import ParameterError


def fso_qos(depth: int = 1000) -> QoSProfile:
    """The QoS profile of every fso_ros topic.

    * RELIABLE: the lockstep between plant, channel and controller cannot lose a sample.
    * TRANSIENT_LOCAL: a subscriber that matched late still receives the samples already
      published (up to ``depth``), so start-up order does not matter.
    * KEEP_LAST ``depth``: bounds the memory the writer keeps for late joiners and for
      retransmissions.

    Liveliness (AUTOMATIC) and the durations (deadline, lifespan, lease: infinite) are spelled
    out instead of left at "system default" so that :func:`qos_to_dict` writes the values in
    effect. They are what Fast DDS uses for the defaults anyway.

    :raises ParameterError: if ``depth`` is not an integer >= 1.
    """
    if isinstance(depth, bool) or not isinstance(depth, int) or depth < 1:
        raise ParameterError(f"parameter 'depth' must be an integer >= 1, got {depth!r}")
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=depth,
        reliability=ReliabilityPolicy.RELIABLE,
        durability=DurabilityPolicy.TRANSIENT_LOCAL,
        liveliness=LivelinessPolicy.AUTOMATIC,
        deadline=Infinite,
        lifespan=Infinite,
        liveliness_lease_duration=Infinite,
    )


def fso_lossless_qos() -> QoSProfile:
    """QoS of subscriptions that must not lose a sample even when their callbacks fall behind.

    Like :func:`fso_qos` but KEEP_ALL: the DDS reader keeps every sample until the
    application takes it and acknowledges at once, so the writer's keep-last-1000
    history never overwrites a sample this reader has not received. Used by the
    recorder and by the launcher's monitor; the cost is memory while they catch up.
    History is not part of QoS compatibility, so it matches every fso publisher.
    """
    return QoSProfile(
        history=HistoryPolicy.KEEP_ALL,
        reliability=ReliabilityPolicy.RELIABLE,
        durability=DurabilityPolicy.TRANSIENT_LOCAL,
        liveliness=LivelinessPolicy.AUTOMATIC,
        deadline=Infinite,
        lifespan=Infinite,
        liveliness_lease_duration=Infinite,
    )


#: Depth of the real-time data profile: rclpy's ``qos_profile_sensor_data`` depth. The loop nodes
#: take every waiting sample each period and use the newest, so more than a few is never needed.
REALTIME_DEPTH = 5


def fso_realtime_qos(depth: int = REALTIME_DEPTH) -> QoSProfile:
    """QoS of the data topics in real-time mode: a conventional 1 kHz sensor stream.

    * BEST_EFFORT: a sample lost in transport is not resent. In real time a resent sample
      would arrive after the slot that needed it and be worthless (every node holds the
      newest input); best effort also spares the acknowledgement traffic of 8 topics at 1 kHz
      on a 2-core machine. A best-effort *or* reliable subscriber (``ros2 topic echo``'s
      default adapts to the publisher) matches it.
    * VOLATILE: a late subscriber gets no backlog (``ros2 topic echo`` prints live samples,
      not up to a second of history as the lockstep profile made it do).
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
    """QoS of the recorder's subscriptions in ``mode``: KEEP_ALL, so that nothing that reaches
    the reader is overwritten before the recorder takes it; otherwise as the data profile
    (a transient-local reader would not match a volatile writer, a reliable reader not a
    best-effort one). Lockstep: :func:`fso_lossless_qos`."""
    if mode == "lockstep":
        return fso_lossless_qos()
    profile = fso_data_qos(mode)
    profile.history = HistoryPolicy.KEEP_ALL
    return profile


def fso_sync_qos(depth: int = 1) -> QoSProfile:
    """QoS of ``fso/sync`` (graph announcements and the shared epoch), whatever the data QoS.

    RELIABLE + TRANSIENT_LOCAL: a node started later still receives every other node's last
    announcement, among them the epoch. Writers keep their last one (``depth`` 1); readers use
    a larger depth (announcements of many writers arrive together when a node joins).
    """
    return fso_qos(depth)


def _duration_dict(duration: Any) -> dict[str, int]:
    ns = int(duration.nanoseconds)
    return {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}


def _policy_name(policy: Any) -> str:
    return str(policy.name).lower()


def qos_to_dict(profile: QoSProfile) -> dict[str, Any]:
    """A plain dict of ``profile`` in the layout of rosbag2 metadata version 9
    (``offered_qos_profiles`` entries): policies as lower-case names (``keep_last``,
    ``reliable``, ``transient_local``, ``automatic``, ...), durations as ``{sec, nsec}``
    (infinite = ``{sec: 9223372036, nsec: 854775807}``, as rosbag2 writes it).

    Use the same dict for ``metadata.yaml`` and for the MCAP channel metadata: readers such as
    ``rosbags`` silently yield no message when the two disagree.
    """
    return {
        "history": _policy_name(profile.history),
        "depth": int(profile.depth),
        "reliability": _policy_name(profile.reliability),
        "durability": _policy_name(profile.durability),
        "deadline": _duration_dict(profile.deadline),
        "lifespan": _duration_dict(profile.lifespan),
        "liveliness": _policy_name(profile.liveliness),
        "liveliness_lease_duration": _duration_dict(profile.liveliness_lease_duration),
        "avoid_ros_namespace_conventions": bool(profile.avoid_ros_namespace_conventions),
    }
