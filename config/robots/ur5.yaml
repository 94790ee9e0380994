# Universal Robots UR5 (6 joints), the URDF of example-robot-data (pip install example-robot-data).
# The URDF gives the masses, inertias and frames, and each joint's effort limit (150 / 150 / 150
# / 28 / 28 / 28 N m), velocity limit (3.15 / 3.2 rad/s) and position limits. What it lacks:
# - friction: its <dynamics> are empty. ASSUMED, not measured: Coulomb 3 % of the effort limit
#   and viscous 2 % of the effort limit per rad/s of the velocity limit, the order of magnitude
#   of a harmonic-drive joint of this size. Replace them with your arm's figures (nbc tune
#   --from-bag estimates them from a recorded excitation run, docs/robots.md).
# - encoders: 2^20 counts/rev ASSUMED (a 20-bit absolute encoder at the joint).
# - home: the posture experiments start from: upper arm up, forearm horizontal, tool down
#   (a common UR "home"); the paper-like references move every joint about it.
# - brakes: every UR joint has a holding brake, on until the arm is driven (holding_brake);
#   its engagement time is ASSUMED (brake_engage_time, the schema's 0.05 s).
plant_sim:
  ros__parameters:
    robot_name: ur5
    urdf_path: package://example-robot-data/robots/ur_description/urdf/ur5_robot.urdf
    gravity: 9.81
    payload_frame: tool0
    holding_brake: true
    home_positions: [0.0, -1.5707963267948966, 1.5707963267948966, -1.5707963267948966, -1.5707963267948966, 0.0]
    shoulder_pan_joint:  {coulomb_friction: 4.5, viscous_friction: 0.95, encoder_counts: 1048576}
    shoulder_lift_joint: {coulomb_friction: 4.5, viscous_friction: 0.95, encoder_counts: 1048576}
    elbow_joint:         {coulomb_friction: 4.5, viscous_friction: 0.95, encoder_counts: 1048576}
    wrist_1_joint:       {coulomb_friction: 0.84, viscous_friction: 0.175, encoder_counts: 1048576}
    wrist_2_joint:       {coulomb_friction: 0.84, viscous_friction: 0.175, encoder_counts: 1048576}
    wrist_3_joint:       {coulomb_friction: 0.84, viscous_friction: 0.175, encoder_counts: 1048576}
