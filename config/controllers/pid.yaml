# Decentralized PID baseline on the same per-joint interface (what a ros2_control
# pid_controller user would run). Tuning: pole placement (s + wn)^3 on each joint's nominal
# decoupled inertia J (kp = 3 J wn^2, ki = J wn^3, kd = 3 J wn); see README "Tuning".
shoulder_controller:
  ros__parameters:
    joint: shoulder
    controller_type: pid
    tau_max: 150.0
    pid: {kp: 42240.0, ki: 1126400.0, kd: 528.0, derivative_filter: 0.002, antiwindup_time: 0.05}
elbow_controller:
  ros__parameters:
    joint: elbow
    controller_type: pid
    tau_max: 15.0
    pid: {kp: 1785.6, ki: 47616.0, kd: 22.32, derivative_filter: 0.002, antiwindup_time: 0.05}
