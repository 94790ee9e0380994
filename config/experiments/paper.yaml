# The paper's experiment (section V.C): T = 2.5 ms, 20 s, from rest at q = 0, the
# identifier's initial state equal to the plant's. References with the (kT)^3 reading.
nbc:
  ros__parameters:
    name: paper
    robot: itl_2dof
    metrics_from: 0.5           # s: errors are counted from here on
    # what `nbc compare` runs by default: every controller on every scenario, gains unchanged
    compare_controllers: [neural, pid, computed_torque]
    compare_scenarios: [nominal, payload_1kg, payload_2kg, friction_x2, quantized]
/**:
  ros__parameters:
    sample_time: 0.0025
    # every reference generator: a window on every /clock tick (10 samples), published ahead,
    # 23 points: it covers the previews (k, k+1, k+2) of the next 10 samples with a slack of
    # 10; the controllers wake once per sample (docs/ros_interface.md, "reference windows")
    publish_period: 10
    preview_points: 23
    velocity_source: measured   # the controllers' chi2
plant_sim:
  ros__parameters:
    duration: 20.0
    substeps: 10
    initial_positions: [0.0, 0.0]
    initial_velocities: [0.0, 0.0]
    quantize_encoders: false
    clock_decimation: 10        # /clock every 25 ms of simulated time
    # a simulation arms itself at the start; a bridge to a real arm starts disarmed and waits
    # for ~/arm (docs/hardware_bridge.md, "Arming")
    auto_arm: true
shoulder_reference:
  ros__parameters:
    joint: shoulder
    type: paper
    b: 0.7853981633974483       # pi/4
    c: 0.17453292519943295      # pi/18
    d: -2.0
    omega: 5.0
elbow_reference:
  ros__parameters:
    joint: elbow
    type: paper
    b: 1.0471975511965976       # pi/3
    c: 2.181661564992912        # 25 pi/36
    d: -1.8
    omega: 1.0
