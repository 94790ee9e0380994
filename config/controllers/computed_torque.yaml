# Centralized computed-torque controller on the nominal model (Pinocchio RNEA of the URDF):
# the model-based upper bound. Not decentralized: it reads /joint_states.
computed_torque_controller:
  ros__parameters:
    joints: [shoulder, elbow]
    kp: [6400.0, 6400.0]        # 1/s^2: outer loop (s + 80)^2
    kd: [160.0, 160.0]          # 1/s
    friction_compensation: true
    coulomb_velocity: 0.01
    tau_max: [150.0, 15.0]
