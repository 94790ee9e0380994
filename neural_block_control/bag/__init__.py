"""Bags of a run (rosbag2, metadata version 9, MCAP storage), without ROS: writing
(writer), reading (reader), repairing a killed writer's bag (repair), decoding the run's
topics into the run's series of loop/series.py (the bytes decoded by loop/codec.py, as
in the nodes; loader), and the analysis tools on top (report, identify).
The ROS nodes (nodes/recorder_node.py, nodes/player_node.py) are thin adapters over these."""
