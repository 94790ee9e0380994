# Decentralized PID retuned for an actuation delay of 2.5 ms (command k acts from
# k T + 0.0025 s, the previous torque until then), by the rule of config/controllers/pid.yaml
# with the delay in its loop model (docs/delay.md, "A PID that is fair under delay"):
# - (s + wn)^3 on J = M_ii at q2 = pi/2 (2.3516, 0.1019 kg m^2):
#   kp = 3 J wn^2, ki = J wn^3, kd = 3 J wn; derivative filter T/5; anti-windup sqrt(3)/wn;
# - wn = 30.4 rad/s: the largest for which the coupled sampled loop, the delay in it,
#   keeps a 6 dB gain margin over q2 in [-1.13, 3.23] rad (T = 0.0025 s;
#   69 rad/s without the delay). Written by tools/tune_pid.py --delay 0.0025.
shoulder_controller:
  ros__parameters:
    joint: shoulder
    controller_type: pid
    tau_max: 150
    pid: {kp: 6519.69, ki: 66066.2, kd: 214.463, derivative_filter: 0.0005, antiwindup_time: 0.05698}
elbow_controller:
  ros__parameters:
    joint: elbow
    controller_type: pid
    tau_max: 15
    pid: {kp: 282.625, ki: 2863.94, kd: 9.29688, derivative_filter: 0.0005, antiwindup_time: 0.05698}

# what the gains are made for: an arm whose joints this file has no sections for gets gains
# derived for the same delay (docs/robots.md, "Gains for a delay")
nbc:
  ros__parameters:
    tuned_for_delay: 0.0025
