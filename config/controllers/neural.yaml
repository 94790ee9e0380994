# Decentralized neural block controllers, one node per joint: RHONN identifier (18) trained by
# an EKF (4)-(6), block control (19)-(25) with the bound (24). Each node reads only its section.
#
# How these were chosen (README, "Tuning the neural controller"):
# - S = tanh(beta x) with a small beta: S(0) = 0 as the paper's f(0) = 0 assumes, and in its
#   near-linear range w . S can equal the identity with constant weights. The curvature of a
#   steeper S (beta = 0.03: 2x the elbow error; beta = 1: 70x) shows up as weight lag.
# - Only q*beta^2 and p0*beta^2 matter while beta |x| << 1: hence the large-looking q, p0.
# - w1' = T makes block 1 the kinematics q(k+1) = q + T dq. w2' is the joint's input gain
#   T (M^-1)_ii, over-estimated on purpose (x2.2 shoulder, x1.6 elbow): a loop gain g < 1
#   keeps the sampled loop clear of the chattering mode near z = -1 with differenced velocity.
# - k2 = 0 is the paper's (25) (dead-beat sliding manifold); k1 sets the position block.
# - Initial weights = the identity (1/beta on the S(chi1) of block 1 and the S(chi2) of
#   block 2): the identifier starts as the kinematic model; zero also works (the EKF learns
#   them in a few samples) but gives a larger start-up torque.
shoulder_controller:
  ros__parameters:
    joint: shoulder
    controller_type: neural
    tau_max: 150.0              # N m, the DM1200-A limit (config/robots/itl_2dof.yaml)
    activation: tanh
    beta: 0.001
    block1_terms: ["S(chi1)"]
    block2_terms: ["S(chi1)", "S(chi2)"]
    w1_prime: 0.0025            # T
    w2_prime: 0.0025            # 1.0 T  (true T (M^-1)_11: 0.445-0.459 T)
    w1_initial: [1000.0]
    w2_initial: [0.0, 1000.0]
    ekf1: {p0: 900000.0, q: 0.01, r: 1.0e-6, eta: 1.0}
    ekf2: {p0: 900000.0, q: 1500.0, r: 0.01, eta: 1.0}
    k1: 0.6
    k2: 0.0
elbow_controller:
  ros__parameters:
    joint: elbow
    controller_type: neural
    tau_max: 15.0               # N m, the DM1015-B limit
    activation: tanh
    beta: 0.001
    block1_terms: ["S(chi1)"]
    block2_terms: ["S(chi1)", "S(chi2)"]
    w1_prime: 0.0025            # T
    w2_prime: 0.04375           # 17.5 T (true T (M^-1)_22: 9.83-11.34 T)
    w1_initial: [1000.0]
    w2_initial: [0.0, 1000.0]
    ekf1: {p0: 900000.0, q: 0.005, r: 1.0e-6, eta: 1.0}
    ekf2: {p0: 900000.0, q: 50.0, r: 0.01, eta: 1.0}
    k1: 0.65
    k2: 0.0
