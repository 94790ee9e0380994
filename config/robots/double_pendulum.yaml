# A published 2-DOF vertical arm that is not the ITL arm: the double pendulum of
# example-robot-data (double_pendulum_description/urdf/double_pendulum.urdf; links of 0.27 and
# 0.33 kg, both joints about x, q = 0 upright, q1 = pi hanging down). The URDF gives the
# masses, inertias, frames and a damping of 0.05 N m s/rad per joint (kept); its <limit> tags
# are all zero (lower = upper = effort = velocity = 0), i.e. it has no actuator. ASSUMED here:
# - an actuator of the Dynamixel XM430-W350 class on each joint: 4.1 N m (its datasheet stall
#   torque at 12 V) and 4.8 rad/s (46 rev/min no-load speed);
# - Coulomb friction 0.02 N m per joint (a small geared servo back-driven; not measured);
# - position ranges of +-90 deg about the hanging posture for the shoulder and +-150 deg for
#   the elbow (cables; the URDF gives none);
# - encoders of 4096 counts/rev (the XM430's 12-bit contactless encoder).
plant_sim:
  ros__parameters:
    robot_name: double_pendulum
    urdf_path: package://example-robot-data/robots/double_pendulum_description/urdf/double_pendulum.urdf
    gravity: 9.81
    payload_frame: link2
    home_positions: [3.141592653589793, 0.0]
    joint1: {effort_limit: 4.1, velocity_limit: 4.8, coulomb_friction: 0.02, position_lower: 1.5707963267948966, position_upper: 4.71238898038469, encoder_counts: 4096}
    joint2: {effort_limit: 4.1, velocity_limit: 4.8, coulomb_friction: 0.02, position_lower: -2.6179938779914944, position_upper: 2.6179938779914944, encoder_counts: 4096}
