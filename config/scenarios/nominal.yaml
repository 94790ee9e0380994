# The arm as in config/robots: nothing changed.
plant_sim:
  ros__parameters:
    payload_mass: 0.0
