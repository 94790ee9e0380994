# An excitation run to tune an arm without a model: record it, then `nbc tune --from-bag BAG`
# (docs/robots.md, "Tuning from a bag"). Every joint follows the experiment's reference (the
# workspace the experiment will cover) with a chirp on top: 3 to 60 rad/s over the run, up on
# even joints and down on odd ones, its acceleration taking at most 30 % of the joint's torque
# limit (params/robot_experiment.py). Run it with a controller you trust on the arm:
#
#   nbc run --plant ARM --scenario excitation --controller pid --duration 30 --out results/excite
#   nbc tune --from-bag results/excite/bag --out results/gains [--plant ARM to check them]
nbc:
  ros__parameters:
    excitation: true
