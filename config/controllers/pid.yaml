# Decentralized PID baseline on the same per-joint interface (what a ros2_control
# pid_controller user would run). Tuning rule (README, "Tuning the PID"):
# - pole placement (s + wn)^3 on each joint's inertia J = M_ii at q2 = pi/2
#   (J1 = 2.3516, J2 = 0.1019 kg m^2): kp = 3 J wn^2, ki = J wn^3, kd = 3 J wn;
# - derivative filter T/5 = 0.5 ms; back-calculation anti-windup sqrt(Ti Td) = sqrt(3)/wn;
# - wn = 69 rad/s for both joints: the largest for which the coupled two-joint sampled loop
#   stays stable with every gain doubled (6 dB gain margin) over the elbow's range of q2.
#   A per-joint margin would allow 96 rad/s, but the inertial coupling raises one mode's loop
#   gain 1.58x; wn = 100 keeps only 1.25x.
shoulder_controller:
  ros__parameters:
    joint: shoulder
    controller_type: pid
    tau_max: 150.0
    pid: {kp: 33588.9, ki: 772522.0, kd: 486.78, derivative_filter: 0.0005, antiwindup_time: 0.0251}
elbow_controller:
  ros__parameters:
    joint: elbow
    controller_type: pid
    tau_max: 15.0
    pid: {kp: 1455.44, ki: 33475.1, kd: 21.093, derivative_filter: 0.0005, antiwindup_time: 0.0251}
