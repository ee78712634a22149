"""fso_ros: emulation and robust H-infinity control of the beam-pointing loop of an FSO link.

The pure numerical core (:mod:`fso_ros.config`, :mod:`fso_ros.models`,
:mod:`fso_ros.synthesis`, :mod:`fso_ros.simulation`, :mod:`fso_ros.metrics`)
never imports rclpy; the ROS 2 layer (:mod:`fso_ros.nodes`, :mod:`fso_ros.launch`)
wraps the same step functions.
"""

from __future__ import annotations

__version__ = "0.1.0"
