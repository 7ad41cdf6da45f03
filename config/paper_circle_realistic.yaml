# The paper's experiment (paper_circle.yaml: Pioneer 3-DX with laser, a = 0.2 m, circle of
# radius 2 m and period 40 s, -0.5 N and +0.02 N m from t = 50 s, 100 s) on a realistic
# robot: 600-pulse wheel encoders read at the control rate (the velocity is the encoder
# difference over the last 5 ms, about 1.5 counts at 0.31 m/s), velocity noise, a command
# latency of two control periods and the Pioneer's actuator limits; and a controller that
# believes the parameters identified from a recording of this plant, not the exact ones.
# `simulate paper_circle_realistic.yaml`, `compare --params paper_circle_realistic.yaml`,
# `demo --params paper_circle_realistic.yaml`, `compare --sweep 20`.
#
# Gains. The paper's gains (k1 [120, 14], k2 [75, 2], gamma [5, 5]) are for an exact model:
# with this latency and measurement their sampled loop has spectral radius 1.51 and the
# start-up check refuses them (with k1 [40, 10], k2 [20, 3], gamma [2, 2]: 1.03, refused
# too; both diverge when run unchecked without actuator limits). k1 [20, 10], k2 [20, 10],
# gamma [2, 2] were chosen with the extended check and the simulator: accepted with
# spectral radius 0.977 (identified and true model), stable up to 1.5x all gains and 2.6x
# gamma on a model 5-20 % off (margin for the +-20 % model errors of the robustness
# sweep), and among the sets tried the lowest distance error after the disturbance for
# that margin (0.9 mm RMS; k2 [10, 5] gave 0.95 mm, gamma 3 rings near the limit). The
# error left is the 600-pulse quantization. The baselines keep their default gains
# (k_id [10, 10], gamma_id [5, 5]), which the check accepts here.
/**:
  ros__parameters:
    control_period: 0.005        # [s] 200 Hz, as the paper
    use_sim_time: true           # sim_plant owns time and publishes /clock
    executor: events
    lock_step: true

/**/trajectory_generator:
  ros__parameters:
    trajectory: circle
    center: [0.0, 0.0]
    radius: 2.0
    period: 40.0
    counter_clockwise: true
    start_angle: 0.0
    start_time: 0.0
    preview_steps: 4             # covers the 20 ms clock step

/**/kinematic_controller:
  ros__parameters:
    a: 0.2
    kx: 1.0
    ky: 1.0
    lx: 0.4
    ly: 0.4

/**/dynamic_controller:
  ros__parameters:
    mode: backstepping
    # The parameters an identification gives: `wmr_launch excite --record BAG` (the
    # excitation node on this plant, config/excite_sim.yaml: 90 s of multisine, the same
    # encoders, noise and latency), then `identify BAG`. The plant is pioneer3dx_laser
    # [0.2604, 0.2509, -0.000499, 0.9965, 0.00263, 1.0768]: th1, th2, th4, th6 within
    # 0.3 %; th3 and th5, a hundred times smaller, are what the noise leaves of them.
    # (compare --sweep draws models +-20 % off instead: docs/manual.md, "Realistic conditions and robustness".)
    robot: custom
    theta: [0.259737796, 0.250259217, 0.000179072215, 0.996636925, -0.00415885702, 1.07880028]
    mass: 1.5
    inertia: 0.03
    k1: [20.0, 10.0]
    k2: [20.0, 10.0]
    gamma: [2.0, 2.0]
    filter_frequency: 20.0
    # What the start-up check must know of the loop (must match sim_plant below; the pure
    # simulator takes them from the plant and refuses a file where they disagree).
    stability_command_latency: 0.01
    stability_measurement: encoder

/**/sim_plant:
  ros__parameters:
    use_sim_time: false          # it publishes /clock: its own time needs no subscription
    robot: pioneer3dx_laser      # the true robot
    mass: 1.5
    inertia: 0.03
    initial_x: 2.0
    initial_y: 3.0
    initial_yaw: 0.0
    disturbance: step
    disturbance_start: 50.0
    disturbance_force: -0.5
    disturbance_torque: 0.02
    integration_step: 0.001
    encoder_ticks: 600           # the paper's encoders, read every control period
    velocity_noise: [0.005, 0.01]  # [m/s, rad/s] on top of the quantization
    command_latency: 0.01        # [s] two control periods (serial link + firmware)
    seed: 11
    linear:                      # Pioneer 3-DX actuator limits (as paper_circle.yaml)
      x:
        max_velocity: 1.2        # [m/s]
    angular:
      z:
        max_velocity: 5.24       # [rad/s] 300 deg/s
    duration: 100.0
    publish_clock: true
    clock_period: 0.02           # [s] /clock at 50 Hz (the preview's 4 instants span it)
    disturbance_period: 0.02
    joint_states_period: 0.02
