"""ROS bag export of drives: rosbag2 (mcap or sqlite3 storage) and ROS 1 bags."""
