# As on the real arm: encoder-quantized positions (1,024,000 and 655,360 counts/rev) and the
# velocity by backward difference of the quantized position (the paper's setup).
plant_sim:
  ros__parameters:
    quantize_encoders: true
    publish_velocity: false
/**:
  ros__parameters:
    velocity_source: difference   # every controller, computed torque included
