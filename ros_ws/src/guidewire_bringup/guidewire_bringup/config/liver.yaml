# Scenario "liver": the defaults of every node of the graph (ROS 2 parameter file). scripts/run_graph.sh starts the
# nodes with this file and overrides only what its options choose (condition -> motion, --seed, --rate-factor);
# see docs/architecture.md for the node graph. Units: the parameter descriptions (ros2 param describe).
guidewire_sim_node:
  ros__parameters:
    anatomy: liver
    motion: breathing
    wire: auto
    dt: 0.01
    rate_factor: 1.0
    max_catch_up_steps: 0
    max_catch_up_backlog: 0.5
    target: random
    seed: 0
    command_timeout: 0.5
    max_jammed_steps: 50
    fbg: true
    fbg_sensor: fbg-array
carm_sim_node:
  ros__parameters:
    use_sim_time: true
    anatomy: liver
    seed: 0
    motion: breathing
    rate_hz: 15.0
    lao_deg: 90.0
    cranial_deg: 0.0
    binning: 1
    contrast: false
    encoding: 32FC1
    noise: true
    dose_per_mm2: 400000.0
    noise_seed: 0
    threads: 1
fbg_shape_node:
  ros__parameters:
    use_sim_time: false
    sensor: fbg-array
    reconstruction: mechanics
    wire: liver
    reference_depth_mm: 6.0
    step_mm: 0.5
    max_pose_age: 0.05
fluoro_motion_node:
  ros__parameters:
    use_sim_time: false
    anatomy: liver
    seed: 0
    threads: 1
nav_policy_node:
  ros__parameters:
    use_sim_time: false
    anatomy: liver
    anatomy_seed: 0
    wire: auto
    dt: 0.01
    seed: 0
    threads: 1
