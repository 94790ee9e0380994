# The paper's experiment on the ROS graph (docs/ros_interface.md): the plant simulator, one
# reference generator per joint and either one decentralized controller per joint (neural or
# pid) or the centralized computed-torque baseline.
#
#   ros2 launch neural_block_control paper_experiment.launch.yaml controller:=pid mode:=realtime
#   ros2 launch neural_block_control paper_experiment.launch.yaml plant:=udp_bridge mode:=realtime \
#       robot_file:=my_arm.yaml    (your arm behind a bridge: it waits, disarmed, for ~/arm)
#
# Parameter files are layered as experiment.compose does (later wins): robot, controller,
# experiment, scenario, after config/wildcards_first.yaml (an empty `/**` section, so that a
# node's own entries win over `/**` ones in rclpy as in compose: docs/ros_interface.md). `nbc run` interprets this same file (neural_block_control/app/launch_file.py)
# and appends its merged parameters.yaml to every node.
launch:
- arg: {name: controller, default: neural, description: "neural | pid | computed_torque"}
- arg: {name: mode, default: lockstep, description: "lockstep | realtime"}
- arg: {name: robot, default: itl_2dof, description: "config/robots/<robot>.yaml"}
- arg: {name: experiment, default: paper, description: "config/experiments/<experiment>.yaml"}
- arg: {name: scenario, default: nominal, description: "config/scenarios/<scenario>.yaml"}
- arg: {name: controllers_use_sim_time, default: "true", description: "false: the joint controllers (which read no clock: they stamp with the state's stamp) do not subscribe to /clock; their logs are then stamped in system time"}
- arg: {name: background_nice, default: "10", description: "niceness of the reference generators in lockstep (they publish ahead, so they can yield the CPU to the loop; in realtime they run at SCHED_FIFO thread_priority, as the loop does)"}
- arg: {name: plant, default: plant_sim, description: "the plant side, run as the node plant_sim: plant_sim (the simulated arm), udp_bridge or ros2_control_bridge (your arm: realtime only, mode:=realtime; it starts disarmed, arm it with ~/arm; docs/hardware_bridge.md)"}
- arg: {name: robot_file, default: "$(find-pkg-share neural_block_control)/config/robots/$(var robot).yaml"}
- arg: {name: controller_file, default: "$(find-pkg-share neural_block_control)/config/controllers/$(var controller).yaml"}
- arg: {name: experiment_file, default: "$(find-pkg-share neural_block_control)/config/experiments/$(var experiment).yaml"}
- arg: {name: scenario_file, default: "$(find-pkg-share neural_block_control)/config/scenarios/$(var scenario).yaml"}

- node:
    pkg: neural_block_control
    exec: $(var plant)
    name: plant_sim
    param:
    - &order {from: "$(find-pkg-share neural_block_control)/config/wildcards_first.yaml"}
    - &robot {from: "$(var robot_file)"}
    - &controller {from: "$(var controller_file)"}
    - &experiment {from: "$(var experiment_file)"}
    - &scenario {from: "$(var scenario_file)"}
    - {name: mode, value: "$(var mode)"}

- node:
    pkg: neural_block_control
    exec: reference_generator
    name: shoulder_reference
    launch-prefix: "nice -n $(var background_nice)"
    param: [*order, *robot, *controller, *experiment, *scenario, {name: mode, value: "$(var mode)"}, {name: use_sim_time, value: true}]

- node:
    pkg: neural_block_control
    exec: reference_generator
    name: elbow_reference
    launch-prefix: "nice -n $(var background_nice)"
    param: [*order, *robot, *controller, *experiment, *scenario, {name: mode, value: "$(var mode)"}, {name: use_sim_time, value: true}]

- node:
    pkg: neural_block_control
    exec: joint_controller
    name: shoulder_controller
    unless: "$(eval '\"$(var controller)\" == \"computed_torque\"')"
    param:
    - *order
    - *robot
    - *controller
    - *experiment
    - *scenario
    - {name: mode, value: "$(var mode)"}
    - {name: use_sim_time, value: "$(var controllers_use_sim_time)"}

- node:
    pkg: neural_block_control
    exec: joint_controller
    name: elbow_controller
    unless: "$(eval '\"$(var controller)\" == \"computed_torque\"')"
    param:
    - *order
    - *robot
    - *controller
    - *experiment
    - *scenario
    - {name: mode, value: "$(var mode)"}
    - {name: use_sim_time, value: "$(var controllers_use_sim_time)"}

- node:
    pkg: neural_block_control
    exec: computed_torque_controller
    name: computed_torque_controller
    if: "$(eval '\"$(var controller)\" == \"computed_torque\"')"
    param:
    - *order
    - *robot
    - *controller
    - *experiment
    - *scenario
    - {name: mode, value: "$(var mode)"}
    - {name: use_sim_time, value: true}
