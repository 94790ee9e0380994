# The neural block controllers for an arm whose torque acts late: the delay-aware law
# (docs/delay.md). expected_delay is the time from a sample instant until its command acts:
# 2.5 ms, one sample, as behind ros2_control; set it to your loop's delay (nbc run
# --expected-delay auto|SECONDS, or --set '<joint>_controller.expected_delay=...').
# Everything not set here is as config/controllers/neural.yaml. How these were chosen
# (docs/delay.md, "Gains for the delay"):
# - w2' = 1.1 x the joint's input gain T (M^-1)_ii (shoulder 0.46 T, elbow 10.4 T): the law
#   predicts the state one delay ahead with the torques already sent, so w2' must be close
#   to the true gain (the paper's gains over-estimate it on purpose, 2.2x and 1.7x, which
#   mispredicts by (w2' - true) u);
# - k2 = 0.5 (23) instead of the dead-beat (25): the velocity block converges in a few
#   samples, which keeps the loop clear of chattering when the delay is up to ~1 ms longer
#   than expected; k1 = 0.7;
# - block-2 learning 3x faster (q), the velocity observed with gain 0.5 (docs/delay.md [D8]).
shoulder_controller:
  ros__parameters:
    joint: shoulder
    controller_type: neural
    tau_max: 150.0
    activation: tanh
    beta: 0.001
    block1_terms: ["S(chi1)"]
    block2_terms: ["S(chi1)", "S(chi2)"]
    w1_prime: 0.0025            # T
    w2_prime: 0.001265          # 0.506 T = 1.1 x 0.46 T
    w1_initial: [1000.0]
    w2_initial: [0.0, 1000.0]
    ekf1: {p0: 900000.0, q: 0.01, r: 1.0e-6, eta: 1.0}
    ekf2: {p0: 900000.0, q: 4500.0, r: 0.01, eta: 1.0}
    k1: 0.7
    k2: 0.5
    expected_delay: 0.0025
    velocity_observer_gain: 0.5
elbow_controller:
  ros__parameters:
    joint: elbow
    controller_type: neural
    tau_max: 15.0
    activation: tanh
    beta: 0.001
    block1_terms: ["S(chi1)"]
    block2_terms: ["S(chi1)", "S(chi2)"]
    w1_prime: 0.0025            # T
    w2_prime: 0.0286            # 11.44 T = 1.1 x 10.4 T
    w1_initial: [1000.0]
    w2_initial: [0.0, 1000.0]
    ekf1: {p0: 900000.0, q: 0.005, r: 1.0e-6, eta: 1.0}
    ekf2: {p0: 900000.0, q: 150.0, r: 0.01, eta: 1.0}
    k1: 0.7
    k2: 0.5
    expected_delay: 0.0025
    velocity_observer_gain: 0.5

# what the gains are made for: an arm whose joints this file has no sections for gets gains
# derived for the same delay (docs/robots.md, "Gains for a delay")
nbc:
  ros__parameters:
    tuned_for_delay: 0.0025
