# An excitation run to tune an arm without a model: `nbc tune --from-bag BAG` (docs/robots.md,
# "Tuning from a bag"). Every joint follows its paper-like reference (the workspace the
# experiment will cover) with a chirp on top (3 to 60 rad/s, up on even joints and down on odd
# ones, small: see params/robot_experiment.py). Run it with a controller you trust on the arm
# (the PID of `nbc tune`, or your own), record the bag, tune from it.
#
#   nbc run --plant ARM --experiment excitation --controller pid --out results/excite
#   nbc tune --from-bag results/excite/bag --out results/gains [--plant ARM to check them]
nbc:
  ros__parameters:
    name: excitation
    metrics_from: 0.5
    generated_references: excitation
/**:
  ros__parameters:
    sample_time: 0.0025
    publish_period: 10
    preview_points: 23
    velocity_source: measured
plant_sim:
  ros__parameters:
    duration: 30.0
    substeps: 10
    quantize_encoders: false
    clock_decimation: 10
