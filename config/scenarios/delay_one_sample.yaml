# Each torque command acts one sample (2.5 ms) after its sample instant, the previous torque
# until then: about what a controller behind ros2_control's read-update-write cycle sees
# (docs/delay.md). The paper's law chatters under it; config/controllers/neural_delay.yaml
# expects it. Combine with quantized for the paper's sensing:
#   nbc simulate --controller neural_delay --scenario quantized --scenario delay_one_sample
plant_sim:
  ros__parameters:
    actuation_delay: 0.0025
