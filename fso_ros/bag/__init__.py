"""Pure-Python rosbag2 MCAP bags of ``std_msgs/msg/Float64`` topics (no rclpy).

A bag is a rosbag2 directory, ``DIR/metadata.yaml`` + ``DIR/<name>_0.mcap``, readable by ``ros2 bag
info``/``play`` (Jazzy), the ``mcap`` library and ``rosbags``. :class:`BagWriter` writes one,
:func:`read_bag` / :func:`bag_info` read and check one, :func:`recover_bag` rebuilds one whose
recording was interrupted or damaged, :func:`replay_schedule` / :func:`merged_order` time a replay.
Every failure raises :class:`fso_ros.errors.BagError` (:class:`~fso_ros.errors.ParameterError` for a
bad argument).
"""

from __future__ import annotations

from fso_ros.bag._metadata import DEFAULT_QOS, QosProfile, parse_qos_profiles, qos_profiles_to_yaml
from fso_ros.bag.reader import BagData, TopicData, bag_info, read_bag
from fso_ros.bag.recover import RecoveryReport, recover_bag
from fso_ros.bag.schedule import MergedOrder, merged_order, replay_schedule
from fso_ros.bag.writer import DEFAULT_CHUNK_SIZE, BagWriter, loss_window, messages_per_chunk

__all__ = ["DEFAULT_CHUNK_SIZE", "DEFAULT_QOS", "BagData", "BagWriter", "MergedOrder", "QosProfile",
           "RecoveryReport", "TopicData", "bag_info", "loss_window", "merged_order", "messages_per_chunk",
           "parse_qos_profiles", "qos_profiles_to_yaml", "read_bag", "recover_bag", "replay_schedule"]
