"""What goes over the wire: every topic name (`topics`), the message types and their rosbag2
schemas (`messages`), organized PointCloud2 <-> numpy (`pointcloud`) and the fast CDR codecs
of the high-rate messages (`cdr`). The floor above the core: it imports no other part of
`wavebias_ros.ros`."""
