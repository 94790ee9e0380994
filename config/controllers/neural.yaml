# Decentralized neural block controllers, one node per joint: RHONN identifier (18) trained by
# an EKF (4)-(6), block control (19)-(25) with the bound (24). Each node reads only its section.
# Tuning notes: README "Tuning". w1' = T makes block 1 the kinematic q(k+1) = q + T dq;
# w2' = T (M^-1)_ii at the nominal posture is each joint's own input gain.
shoulder_controller:
  ros__parameters:
    joint: shoulder
    controller_type: neural
    tau_max: 150.0              # N m, the DM1200-A limit (config/robots/itl_2dof.yaml)
    activation: tanh
    beta: 0.03
    block1_terms: ["S(chi1)"]
    block2_terms: ["S(chi1)", "S(chi2)"]
    w1_prime: 0.0025
    w2_prime: 0.001125
    w1_initial: [0.0]
    w2_initial: [0.0]
    ekf1: {p0: 1000.0, q: 0.01, r: 1.0e-6, eta: 1.0}
    ekf2: {p0: 1000.0, q: 0.001, r: 0.01, eta: 1.0}
    k1: 0.5
    k2: 0.6
elbow_controller:
  ros__parameters:
    joint: elbow
    controller_type: neural
    tau_max: 15.0               # N m, the DM1015-B limit
    activation: tanh
    beta: 0.03
    block1_terms: ["S(chi1)"]
    block2_terms: ["S(chi1)", "S(chi2)"]
    w1_prime: 0.0025
    w2_prime: 0.027
    w1_initial: [0.0]
    w2_initial: [0.0]
    ekf1: {p0: 1000.0, q: 0.01, r: 1.0e-6, eta: 1.0}
    ekf2: {p0: 1000.0, q: 0.001, r: 0.01, eta: 1.0}
    k1: 0.5
    k2: 0.6
