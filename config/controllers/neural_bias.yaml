# The neural block controller with a richer regressor: a bias term "1" (the empty product of
# model (3)) in both blocks, and the logistic S(.) (docs/method.md, "The identifier") in its near-linear range
# (beta = 0.001: S(x) ~ 1/2 + beta x / 4). The bias lets the weights carry the offset S(0) = 1/2
# and the slowly varying part of gravity and coupling; initial weights make w . z the identity:
# -2/beta + (4/beta) S(x) ~ x. Everything else as config/controllers/neural.yaml.
shoulder_controller:
  ros__parameters:
    joint: shoulder
    controller_type: neural
    tau_max: 150.0
    activation: logistic
    beta: 0.001
    block1_terms: ["1", "S(chi1)"]
    block2_terms: ["1", "S(chi1)", "S(chi2)"]
    w1_prime: 0.0025
    w2_prime: 0.0025
    w1_initial: [-2000.0, 4000.0]
    w2_initial: [-2000.0, 0.0, 4000.0]
    ekf1: {p0: 900000.0, q: 0.01, r: 1.0e-6, eta: 1.0}
    ekf2: {p0: 900000.0, q: 1500.0, r: 0.01, eta: 1.0}
    k1: 0.6
    k2: 0.0
elbow_controller:
  ros__parameters:
    joint: elbow
    controller_type: neural
    tau_max: 15.0
    activation: logistic
    beta: 0.001
    block1_terms: ["1", "S(chi1)"]
    block2_terms: ["1", "S(chi1)", "S(chi2)"]
    w1_prime: 0.0025
    w2_prime: 0.04375
    w1_initial: [-2000.0, 4000.0]
    w2_initial: [-2000.0, 0.0, 4000.0]
    ekf1: {p0: 900000.0, q: 0.005, r: 1.0e-6, eta: 1.0}
    ekf2: {p0: 900000.0, q: 50.0, r: 0.01, eta: 1.0}
    k1: 0.65
    k2: 0.0
