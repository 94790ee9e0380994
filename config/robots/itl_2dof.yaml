# The direct-drive 2-DOF vertical arm (shoulder DM1200-A, elbow DM1015-B), parameters as
# published by Reyes and Kelly, Mechatronics 11 (2001). SI units. q = 0 hangs straight down.
# ROS parameter-file form: read by plant_sim (and by nbc in-process); nested keys become
# dotted parameter names (shoulder.mass, ...).
plant_sim:
  ros__parameters:
    robot_name: itl_2dof
    urdf_file: itl_2dof.urdf          # in urdf/ (generated from this table: see sim_plant.urdf)
    joints: [shoulder, elbow]
    gravity: 9.81
    shoulder:
      mass: 23.902                    # kg
      length: 0.45                    # m
      com: 0.091                      # m, centre of mass from the joint axis
      inertia: 1.266                  # kg m^2, about the centre of mass
      viscous_friction: 2.288         # N m s/rad
      coulomb_friction: 7.17          # N m
      effort_limit: 150.0             # N m
      encoder_counts: 1024000         # counts/rev
    elbow:
      mass: 3.880
      length: 0.45
      com: 0.048
      inertia: 0.093
      viscous_friction: 0.175
      coulomb_friction: 1.734
      effort_limit: 15.0
      encoder_counts: 655360
    # the safety layer (docs/hardware_bridge.md): soft limits around the paper's trajectories
    # (shoulder 0 .. 0.96 rad, elbow -1.14 .. 3.23 rad, |dq| up to 1.0 and 4.8 rad/s) and the
    # watchdog's damping (about critically damped about the hanging pose)
    safety:
      position_min: [-1.5, -2.0]      # rad
      position_max: [1.5, 3.6]        # rad
      velocity_max: [3.0, 8.0]        # rad/s
      damping: [20.0, 2.0]            # N m s/rad
      # no holding brakes, gravity-loaded: an E-stop damps it to a stop (IEC 60204-1 category
      # 1) instead of dropping it at zero torque (held at (0.8, 0.6) rad: 0.83 rad/s at most
      # and still at 1.76 s, against a swing through the hanging pose at 2.16 rad/s)
      estop_damping: true
# The robot description the joint controllers read their joints' position and velocity limits
# from (<limit lower upper velocity>: the input guards, docs/robustness.md), when started by
# hand with this file; `nbc` fills them from the robot for any arm.
shoulder_controller:
  ros__parameters:
    urdf_file: itl_2dof.urdf
elbow_controller:
  ros__parameters:
    urdf_file: itl_2dof.urdf
