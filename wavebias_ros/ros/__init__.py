"""The ROS 2 shell of wavebias_ros, in four floors (each imports only the floors below it
and the core):

* `wire`  -- topic names, message types and schemas, PointCloud2 <-> numpy, CDR codecs;
* `bag`   -- rosbag2 MCAP bags, processed-bag contents, scenario bags, replay and record;
* `nodes` -- the processors, the rclpy node shell, the suite, the executables;
* `tools` -- monitor, Foxglove bridge, fleet reprocessing.

The physics core (``wavebias_ros/*.py``) never imports anything from here. Nothing is
imported at package import time, so ``import wavebias_ros.ros`` is free.
"""
