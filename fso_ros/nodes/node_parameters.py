"""Node-level parameters (not part of the scenario) of the nodes that have their own.

:class:`NodeParameter` and the parameter tables of ``mcap_recorder`` and ``bag_replay``
live here, not in those node modules, so that :mod:`fso_ros.nodes.common` can know every
parameter name of the graph (a shared ``/**`` section may hold any of them) without
importing the node modules that import it (no import cycle), and so that ``fso replay``
checks its arguments against the replay's ranges without importing rclpy. No ROS import
at module level.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any


@dataclass(frozen=True)
class NodeParameter:
    """A node-level parameter (not part of the scenario): name, default (its type is the
    parameter's type) and description. Declared read-only."""

    name: str
    default: Any
    description: str

    @property
    def ros_type(self) -> int:
        """The ROS parameter type of the default."""
        from rcl_interfaces.msg import ParameterType

        value = self.default
        if isinstance(value, bool):
            return int(ParameterType.PARAMETER_BOOL)
        if isinstance(value, int):
            return int(ParameterType.PARAMETER_INTEGER)
        if isinstance(value, float):
            return int(ParameterType.PARAMETER_DOUBLE)
        if isinstance(value, str):
            return int(ParameterType.PARAMETER_STRING)
        if isinstance(value, list) and all(isinstance(v, str) for v in value):
            return int(ParameterType.PARAMETER_STRING_ARRAY)
        raise TypeError(f"parameter {self.name!r}: unsupported default {value!r}")


#: ``mcap_recorder``'s own parameters.
RECORDER_PARAMETERS = (
    NodeParameter("bag_dir", "", "bag directory to create (must not exist or be empty)"),
    NodeParameter("flush_period_s", 0.25, "seconds between flushes of the open chunk (bounds what a SIGKILL "
                  "can lose)"),
)

#: Allowed playback rates of ``bag_replay``: below 1e-3 a 10 s bag takes three hours, and 1e-300 never ends.
RATE_RANGE = (1e-3, 1e3)
#: More subscribers than any graph of this package has (the launcher's graphs need at most 3 per topic).
MAX_WAIT_SUBSCRIBERS = 1000

#: ``bag_replay``'s own parameters.
REPLAY_PARAMETERS = (
    NodeParameter("bag", "", "bag directory to replay"),
    NodeParameter("rate", 1.0, "playback rate (2 = twice as fast)"),
    NodeParameter("topics", [""], "topics to replay (default: all)"),
    NodeParameter("loop", False, "start over at the end"),
    NodeParameter("topic_prefix", "", "prefix added to every replayed topic name"),
    NodeParameter("wait_for_subscribers", 1, "start once every publisher has this many matched subscriptions "
                  "(0: start at once)"),
)
