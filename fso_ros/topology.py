"""The node graph's topology, in one place: nodes, topics, who publishes and who subscribes.

Pure data (no ROS import): the nodes (:mod:`fso_ros.ros.node`), the launcher
(:mod:`fso_ros.launch`: which endpoints the complete graph must show before it starts) and the
analysis (:mod:`fso_ros.analysis`: which bag topic plays which role) read it from here.

Topic names are relative (``fso/...``), so ``--ros-args -r __ns:=/rig1`` namespaces the whole
graph; a bag records them absolute (``/fso/...``, possibly under a namespace).
"""

from __future__ import annotations

from typing import Sequence

#: Topic key -> relative topic name of the graph's ``std_msgs/msg/Float64`` data topics (in the
#: recorder's channel order).
TOPICS: dict[str, str] = {
    "beam_position": "fso/beam_position",
    "aperture_position": "fso/aperture_position",
    "pointing_error": "fso/pointing_error",
    "irradiance": "fso/irradiance",
    "feedback_beam_position": "fso/feedback/beam_position",
    "feedback_aperture_position": "fso/feedback/aperture_position",
    "feedback_delivered": "fso/feedback/delivered",
    "feedback_sample_slot": "fso/feedback/sample_slot",
    "control": "fso/control",
}

#: Graph announcements and the shared epoch (std_msgs/msg/String, JSON): every node publishes and
#: subscribes, and so does the launcher's monitor node.
SYNC_TOPIC = "fso/sync"

#: The four nodes of the loop, in start order (beam, aperture, detector and feedback link, controller).
LOOP_NODES = ("transmitter_channel", "receiving_aperture", "photodetector_feedback", "hinf_controller")
#: The recorder (subscribes to every data topic) and the replay (publishes a bag's recorded topics).
RECORDER = "mcap_recorder"
REPLAY = "bag_replay"
#: Every node executable of the package (also the node names a parameter file may have sections for).
NODE_NAMES = (*LOOP_NODES, RECORDER, REPLAY)
#: Name of the launcher's own node: the epoch source of the graphs it starts.
MONITOR_NODE = "fso_launch_monitor"

#: Node -> (publishes, subscribes in lockstep, subscribes in real time), as keys of :data:`TOPICS`.
#: ``feedback_delivered`` exists only in lockstep with a lossy feedback link (the controller's step
#: clock), ``feedback_sample_slot`` only in real time (the slot each relayed measurement was taken
#: in); the aperture listens to the control only as lockstep's step clock.
NODE_TOPICS: dict[str, tuple[tuple[str, ...], tuple[str, ...], tuple[str, ...]]] = {
    "transmitter_channel": (("beam_position",), ("control",), ("control",)),
    "receiving_aperture": (("aperture_position",), ("control",), ()),
    "photodetector_feedback": (("pointing_error", "irradiance", "feedback_beam_position",
                                "feedback_aperture_position", "feedback_delivered", "feedback_sample_slot"),
                               ("beam_position", "aperture_position"), ("beam_position", "aperture_position")),
    "hinf_controller": (("control",), ("feedback_beam_position", "feedback_aperture_position", "feedback_delivered"),
                        ("feedback_beam_position", "feedback_aperture_position", "feedback_sample_slot")),
    RECORDER: ((), tuple(TOPICS), tuple(TOPICS)),
    REPLAY: ((), (), ()),  # publishes what the bag holds
}

#: Role -> absolute topic-name suffix (``"/" + TOPICS[role]``), in the order an analysis reports the
#: roles: the loop's signals, the control, then the feedback relays.
TOPIC_SUFFIXES: dict[str, str] = {role: "/" + TOPICS[role] for role in (
    "beam_position", "aperture_position", "pointing_error", "irradiance", "control", "feedback_beam_position",
    "feedback_aperture_position", "feedback_delivered", "feedback_sample_slot")}


def topic_exists(key: str, mode: str, lossy_feedback: bool) -> bool:
    """Whether the graph of ``mode`` (``'lockstep'`` or ``'realtime'``) carries data topic ``key``.

    ``lossy_feedback``: the feedback link can lose samples (not ``feedback.ideal``).
    """
    if key == "feedback_delivered":
        return mode == "lockstep" and lossy_feedback
    if key == "feedback_sample_slot":
        return mode != "lockstep"
    return key in TOPICS


def node_subscriptions(node: str, mode: str) -> tuple[str, ...]:
    """The data topics (keys) ``node`` subscribes to in ``mode``."""
    _, lockstep, realtime = NODE_TOPICS[node]
    return lockstep if mode == "lockstep" else realtime


def expected_endpoints(mode: str, lossy_feedback: bool, nodes: Sequence[str] = LOOP_NODES,
                       monitor: bool = True) -> dict[str, tuple[int, int]]:
    """Absolute topic name -> (publishers, subscriptions) a complete graph of ``nodes`` shows.

    Parameters
    ----------
    mode : str
        ``'lockstep'`` or ``'realtime'``.
    lossy_feedback : bool
        Whether the feedback link can lose samples.
    nodes : sequence of str
        The nodes of the graph (:data:`LOOP_NODES`, plus :data:`RECORDER` when it records).
    monitor : bool
        Whether the launcher's monitor node also announces on :data:`SYNC_TOPIC`.

    Returns
    -------
    dict
        Every data topic the graph carries, and :data:`SYNC_TOPIC` (every node announces and
        listens).
    """
    names = tuple(nodes)
    out: dict[str, tuple[int, int]] = {}
    for key, name in TOPICS.items():
        if not topic_exists(key, mode, lossy_feedback):
            continue
        publishers = sum(key in NODE_TOPICS[n][0] for n in names)
        subscribers = sum(key in node_subscriptions(n, mode) for n in names)
        if publishers or subscribers:
            out["/" + name] = (publishers, subscribers)
    out["/" + SYNC_TOPIC] = (len(names) + (1 if monitor else 0), len(names))
    return out
