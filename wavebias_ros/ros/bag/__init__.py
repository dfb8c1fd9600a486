"""Bags: the rosbag2-compatible MCAP reader and writer with the rosbag2 metadata
(`bagfile`), what a processed bag holds as arrays (`processed`), the scenario bags
(`scenario`), the player (`replay`), the recorder (`record`) and the player's flow control
(`flow_control`). Imports the core and `wavebias_ros.ros.wire` only."""
