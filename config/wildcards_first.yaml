# The first parameter file of every node a launch file starts: an empty `/**` section, so that
# in every later file a node's own entries win over `/**` ones, as experiment.compose layers
# them (and as rclcpp resolves them).
#
# rclpy applies the node entries of all its parameter files in the order they first appear
# (ros2/rclpy, rclpy/src/rclpy/node.cpp, _populate_node_parameters_from_rcl_params): without
# this file the robot file, which names plant_sim and not `/**`, came first, and a `/**` value
# in any later file replaced plant_sim's own (docs/ros_interface.md, "Parameters").
/**:
  ros__parameters: {}
