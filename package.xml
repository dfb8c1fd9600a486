<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>wavebias_ros</name>
  <version>0.1.0</version>
  <description>Real-time correction of wave-induced biases in ADCP current profiles measured from small moving platforms (ROS 2 Jazzy).</description>
  <maintainer email="wavebias@example.org">wavebias_ros developers</maintainer>
  <license>BSD-3-Clause</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>nav_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-rich</exec_depend>
  <!-- from pip (see README): zstandard and lz4 (the bags' chunks; no rosdep keys in ros/rosdistro's
       rosdep/python.yaml), foxglove-sdk (wavebias bridge), pyarrow (the fleet summary) -->

  <test_depend>python3-pytest</test_depend>
  <test_depend>python3-hypothesis</test_depend>
  <test_depend>python3-websockets</test_depend>
  <!-- and, from pip: mcap and filterpy (the tests' oracles), rosbags, pytest-timeout, pillow,
       xarray, dask (requirements-test.txt) -->

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
