"""Field recordings: MCAP files of the robot's camera streams."""
