"""The math of the package, free of ROS: activation, regressor, EKF, identifier, control law,
references, velocity estimation and metrics. Nodes and the CLI are thin layers over this."""
