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
    # no holding brakes, gravity-loaded: an E-stop damps it to a stop (stop category 1), as in
    # config/robots/itl_2dof.yaml (docs/hardware_bridge.md, "Safety layer")
    safety:
      estop_damping: true
