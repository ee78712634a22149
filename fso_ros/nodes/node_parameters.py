"""Node-level parameters (not part of the scenario) of the nodes that have their own.

:class:`NodeParameter` and the parameter tables of ``mcap_recorder`` and ``bag_replay``
live here, with the parameters every node declares, not in those node modules, so that
:mod:`fso_ros.ros.args` can know every parameter name of the graph (a shared ``/**`` section
may hold any of them) without importing the nodes, and so that ``fso replay`` checks its
arguments against the replay's ranges without importing rclpy. No ROS import.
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


#: The node that announces the epoch unless ``sync.epoch_source`` names another.
DEFAULT_EPOCH_SOURCE = "transmitter_channel"

#: Parameters every fso_ros node declares besides the scenario.
COMMON_PARAMETERS = (
    NodeParameter("run_index", 0, "index of the run whose noise streams this node draws (simulation run j)"),
    NodeParameter("wait_for_start", False, "lockstep: hold the first sample until the epoch source announces "
                  "the start on fso/sync (the launcher sets it); a real-time node always waits for the epoch "
                  "unless it is the epoch source"),
    NodeParameter("stats_file", "", "write the run report (JSON) to this file when the run is done and at "
                  "shutdown"),
    NodeParameter("expected_subscribers", [""], "publish only once each topic has this many matched "
                  "subscriptions, as 'key=count' entries (e.g. 'beam_position=2'); until then samples are held "
                  "in order (the launcher sets it so that a late-matching recorder cannot miss the first samples)"),
    NodeParameter("sync.epoch_source", DEFAULT_EPOCH_SOURCE, "name of the node that announces the shared "
                  "sample epoch on fso/sync (every node of a graph must name the same one; the launcher names "
                  "itself)"),
)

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
