# A 2 kg point mass at the tip of the elbow link, unknown to every controller. The paper's
# elbow trajectory then needs up to 15.9 N m (inverse dynamics) against the 15 N m limit: no
# controller can track it there (see README); payload_1kg is the feasible variant.
plant_sim:
  ros__parameters:
    payload_mass: 2.0
