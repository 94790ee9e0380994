# A 2 kg point mass at the tip of the elbow link, unknown to every controller.
plant_sim:
  ros__parameters:
    payload_mass: 2.0
