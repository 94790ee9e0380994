"""The 2-DOF direct-drive arm: parameters, URDF, Pinocchio model and the sampled plant."""
