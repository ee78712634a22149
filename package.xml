<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>fso_ros</name>
  <version>0.1.0</version>
  <description>Emulation of the active beam-pointing loop of a free-space optical link and its robust H-infinity controller (N'Doye et al.), as a ROS 2 node graph with MCAP recording, replay and analysis.</description>
  <maintainer email="fso_ros@example.com">fso_ros developers</maintainer>
  <license>Apache-2.0</license>

  <!-- ROS packages -->
  <exec_depend>rclpy</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>ament_index_python</exec_depend>

  <!-- Python libraries with a rosdep key (rosdistro rosdep/python.yaml) -->
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>python3-numba</exec_depend>
  <!-- cvxpy has only a pip key in rosdep -->
  <exec_depend>python3-cvxpy-pip</exec_depend>
  <!-- Clarabel (the SDP solver, called through cvxpy) has no rosdep key at all: this pip-style key
       must be provided by a local rosdep source or installed by hand (pip install clarabel);
       requirements.txt pins the tested versions of every Python dependency. -->
  <exec_depend>python3-clarabel-pip</exec_depend>

  <test_depend>python3-pytest</test_depend>
  <test_depend>python3-psutil</test_depend>
  <test_depend>python3-hypothesis</test_depend>
  <!-- The package writes and reads MCAP itself; the tests cross-check its files with the mcap
       library (no rosdep key: pip-style key as above) and rosbags (pip key in rosdep). -->
  <test_depend>python3-mcap-pip</test_depend>
  <test_depend>python3-rosbags-pip</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
