# The ITL 2-DOF arm loaded from its URDF (urdf/itl_2dof.urdf, generated from
# config/robots/itl_2dof.yaml by sim_plant.urdf) as any other arm is: the URDF gives masses,
# inertias, effort limits and <dynamics damping friction>; the encoders come from here. The
# plant equals the parameter table's to the bit (tested).
plant_sim:
  ros__parameters:
    robot_name: itl_2dof
    urdf_path: urdf/itl_2dof.urdf
    gravity: 9.81
    shoulder: {encoder_counts: 1024000}
    elbow: {encoder_counts: 655360}
    # the safety layer as in config/robots/itl_2dof.yaml (docs/hardware_bridge.md, "Safety
    # layer"): soft limits around the paper's trajectories (the URDF's own are +-2 pi rad and
    # 10 rad/s), the watchdog's damping about critically damped about the hanging pose, and,
    # without holding brakes and gravity-loaded, an E-stop that damps it to a stop (category 1)
    safety:
      position_min: [-1.5, -2.0]      # rad
      position_max: [1.5, 3.6]        # rad
      velocity_max: [3.0, 8.0]        # rad/s
      damping: [20.0, 2.0]            # N m s/rad
      estop_damping: true
