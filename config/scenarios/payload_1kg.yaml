# A 1 kg point mass at the tip of the elbow link, unknown to every controller. Unlike 2 kg
# (which needs up to 15.9 N m at the elbow on the paper's trajectory, over its 15 N m limit),
# the reference stays within the actuators' bounds: peak 10.2 N m.
plant_sim:
  ros__parameters:
    payload_mass: 1.0
