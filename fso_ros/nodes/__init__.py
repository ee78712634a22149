"""The ROS 2 nodes of fso_ros, one thin file per node over the pure step functions."""
