# Franka Emika Panda (7 joints), the URDF of example-robot-data (pip install example-robot-data).
# The URDF gives the masses, inertias and frames, each joint's effort limit (87 N m joints 1-4,
# 12 N m joints 5-7), velocity limit (2.175 / 2.61 rad/s), position limits and a small damping
# (0.003 N m s/rad, kept). What it lacks or what is changed here:
# - the fingers (prismatic panda_finger_joint1/2) take no part: locked, closed (0 m).
# - Coulomb friction: none in the URDF. ASSUMED 0.5 N m (joints 1-4) and 0.3 N m (joints 5-7),
#   the order of magnitude published identifications of the Panda report; not measured.
# - encoders: 2^20 counts/rev ASSUMED.
# - home: Franka's "ready" posture (q4 must stay below -0.0698 rad: 0 is outside its range).
# - brakes: every Panda joint has a holding brake, on until the arm is driven (holding_brake);
#   its engagement time is ASSUMED (brake_engage_time, the schema's 0.05 s).
plant_sim:
  ros__parameters:
    robot_name: panda
    urdf_path: package://example-robot-data/robots/panda_description/urdf/panda.urdf
    gravity: 9.81
    locked_joints: [panda_finger_joint1, panda_finger_joint2]
    locked_positions: [0.0, 0.0]
    payload_frame: panda_hand_tcp
    holding_brake: true
    home_positions: [0.0, -0.7853981633974483, 0.0, -2.356194490192345, 0.0, 1.5707963267948966, 0.7853981633974483]
    panda_joint1: {coulomb_friction: 0.5, encoder_counts: 1048576}
    panda_joint2: {coulomb_friction: 0.5, encoder_counts: 1048576}
    panda_joint3: {coulomb_friction: 0.5, encoder_counts: 1048576}
    panda_joint4: {coulomb_friction: 0.5, encoder_counts: 1048576}
    panda_joint5: {coulomb_friction: 0.3, encoder_counts: 1048576}
    panda_joint6: {coulomb_friction: 0.3, encoder_counts: 1048576}
    panda_joint7: {coulomb_friction: 0.3, encoder_counts: 1048576}
