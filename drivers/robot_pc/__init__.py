"""What runs on HIRO's own PC, under its ROS 1, rather than on ours: the hand relay."""
