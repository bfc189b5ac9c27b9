"""Field recordings: MCAP files, rosbag2 directories and ROS 1 bags of the robot's camera streams."""
