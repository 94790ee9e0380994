"""The loop's rules, free of ROS: the CDR codec of its messages, sample stamps, topic names
and the actuation delay line. Nodes, bags and the application build on these."""
