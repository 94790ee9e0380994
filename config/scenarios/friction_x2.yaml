# Viscous and Coulomb friction of both joints doubled, unknown to every controller.
plant_sim:
  ros__parameters:
    friction_scale: 2.0
