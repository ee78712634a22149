"""The ROS layer's plumbing, one concern per module.

Pure (no rclpy; importable by the launcher and the tests without ROS): :mod:`.signals`,
:mod:`.realtime`, :mod:`.domain`, :mod:`.clock`, :mod:`.report`, :mod:`.args`. The others
need rclpy: :mod:`.qos`, :mod:`.spin`, :mod:`.subscriptions`, :mod:`.node` (``FsoNode``),
:mod:`.loops` (lockstep and real time), :mod:`.run` (``run_node``), :mod:`.help`.
This file imports nothing, so that importing a pure module never loads rclpy.
"""
