"""``<node> --help``: usage, topics with their QoS per mode, parameters (printed without starting ROS)."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any

from fso_ros import config
from fso_ros.nodes.node_parameters import COMMON_PARAMETERS
from fso_ros.ros.args import QOS_OVERRIDES_PREFIX, ROS_OWN_PARAMETERS
from fso_ros.ros.node import FsoNode
from fso_ros.ros.qos import fso_data_qos, fso_sync_qos, qos_to_dict
from fso_ros.topology import NODE_TOPICS, SYNC_TOPIC, TOPICS


def _qos_text(profile: Any) -> str:
    d = qos_to_dict(profile)
    return f"{d['reliability']}, {d['durability']}, {d['history']} {d['depth']}".replace("_", "-")


def node_help(factory: Any) -> str:
    """The ``--help`` text of a node class: usage, topics with their QoS per mode, parameters."""
    cls: type[FsoNode] = factory if isinstance(factory, type) and issubclass(factory, FsoNode) else FsoNode
    module = sys.modules[cls.__module__]
    name = Path(getattr(module, "__file__", None) or "fso_ros").stem  # the executable's name, also under -m
    doc = (module.__doc__ or "").strip().split("\n\n")[0]
    lines = [f"usage: {name} [-h] [--ros-args [--params-file FILE] [-p NAME:=VALUE ...] [-r __ns:=/NS]]", ""]
    if doc:
        lines += [doc, ""]
    lines += ["Start as a ROS 2 user would, e.g. (the epoch source, transmitter_channel by default, sets the",
              "sample clock of every node started after it):",
              f"  ros2 run fso_ros {name} --ros-args --params-file $(ros2 pkg prefix fso_ros)/share/fso_ros/"
              "config/paper.yaml -p run.mode:=realtime", ""]
    lock, rt = _qos_text(fso_data_qos("lockstep")), _qos_text(fso_data_qos("realtime"))
    lines += [f"Topics (std_msgs/msg/Float64, relative names; QoS lockstep: {lock}; realtime: {rt}):"]
    pubs, subs_lock, subs_rt = NODE_TOPICS.get(name, ((), (), ()))
    if name == "bag_replay":
        lines.append("  publishes:  the recorded topics of the bag (parameter 'topics'), lockstep/realtime QoS")
    for label, keys in (("publishes", pubs), ("subscribes (lockstep)", subs_lock), ("subscribes (realtime)", subs_rt)):
        if keys:
            lines.append(f"  {label}: " + ", ".join(TOPICS[k] for k in keys))
    lines += [f"  {SYNC_TOPIC} (std_msgs/msg/String, JSON; {_qos_text(fso_sync_qos())}): published and subscribed:"
              " mode, sample period and the epoch", ""]
    lines += ["Parameters (all read-only at run time; unknown names stop the node with exit code 2):",
              "  scenario (the same on every node, e.g. config/paper.yaml's '/**' section):"]
    lines += [f"    {spec.name} ({spec.kind}, default {spec.default!r}): {spec.description}"
              + (f" [{spec.unit}]" if spec.unit else "") + f"; allowed: {spec.range_text()}"
              for spec in config.PARAMETERS.values()]
    lines += ["    (real time: run.steps bounds a run only when given with -p, as the launcher does; a node "
              "started by hand runs until stopped)", "  node:"]
    lines += [f"    {param.name} (default {param.default!r}): {param.description}"
              for param in COMMON_PARAMETERS + cls.node_parameters]
    if cls.output_parameters:
        lines.append("  outputs (read-only, set at start-up; ros2 param get):")
        lines += [f"    {out_name}: {description}" for out_name, description in cls.output_parameters]
    lines.append("  also rclpy's own: " + ", ".join(ROS_OWN_PARAMETERS) + f", {QOS_OVERRIDES_PREFIX}*")
    return "\n".join(lines)
