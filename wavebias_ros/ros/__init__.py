"""ROS 2 glue for wavebias_ros: message helpers, PointCloud2 <-> numpy, rosbag2 MCAP bags,
isolated test graphs, bag replay and recording.

The physics core (``wavebias_ros/*.py``) never imports anything from here. Modules in this
subpackage import ROS message packages and, where they need it, ``rclpy``; nothing is
imported at package import time, so ``import wavebias_ros.ros`` is free.

Modules:

* `messages`   -- ``get_message('pkg/msg/Type')``, the rosbag2 ``ros2msg`` schema text,
  type hashes, ``builtin_interfaces/Time`` <-> int nanoseconds.
* `pointcloud` -- organized ``sensor_msgs/PointCloud2`` <-> dict of numpy arrays.
* `bag`        -- rosbag2-compatible MCAP `BagWriter` / `BagReader` (truncation tolerant).
* `graph`      -- isolated DDS graphs (`ros_context`, `spin_until`) for tests and tools.
* `replay`, `record` -- `Player` / `Recorder`, like ``ros2 bag play`` / ``ros2 bag record``.
* `replay_command` -- the ``wavebias replay`` sub-command.
"""
