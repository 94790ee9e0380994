# An excitation run to tune an arm without a model: record it, then `nbc tune --from-bag BAG`
# (docs/robots.md, "Tuning from a bag"). Two excitations, both independent of the arm's state:
# - on the reference: every joint follows the experiment's reference (the workspace the
#   experiment will cover) with a chirp on top, 3 to 60 rad/s over the run, up on even joints
#   and down on odd ones, its acceleration taking at most 30 % of the joint's torque limit
#   (params/robot_experiment.py);
# - on the torque: a known multisine e(k) added to every joint controller's command, peak
#   excitation.fraction of its tau_max, each joint on its own share of the frequency lines
#   (core/excitation.py); the sum is clipped to tau_max. This is what the regression needs: the
#   arm's answer to a torque the closed loop did not choose.
# Run it with a controller you trust on the arm:
#
#   nbc run --plant ARM --scenario excitation --controller pid --duration 30 --out results/excite
#   nbc tune --from-bag results/excite/bag --out results/gains [--plant ARM to check them]
nbc:
  ros__parameters:
    excitation: true
/**:
  ros__parameters:
    excitation.fraction: 0.1
