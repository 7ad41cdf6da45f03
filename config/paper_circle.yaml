# The paper's experiment (Backstepping controller with force estimator applied for mobile
# robot): Pioneer 3-DX (with laser) model, point h at a = 0.2 m, robot base starting at rest
# at (2.0, 3.0) with heading 0, reference circle centred at (0, 0), radius 2 m, period 40 s,
# counter-clockwise from (2, 0) at t = 0, the paper's dynamic gains, and at t = 50 s a
# constant force of -0.5 N along the heading and a torque of +0.02 N m; 100 s in all.
# Noise-free. One file configures every node (ros2 launch / the no-launch starter) and the
# pure simulator (`simulate paper_circle.yaml`).
/**:
  ros__parameters:
    control_period: 0.005        # [s] 200 Hz: the paper's gains need <= 5 ms (docs/derivation.md)
    use_sim_time: true           # sim_plant owns time and publishes /clock
    executor: events             # C++ events executor: ~3x cheaper per message (lock-step speed)
    lock_step: true              # plant and controllers: every instant answered by its own inputs

/**/trajectory_generator:
  ros__parameters:
    trajectory: circle
    center: [0.0, 0.0]
    radius: 2.0
    period: 40.0
    counter_clockwise: true
    start_angle: 0.0
    start_time: 0.0
    preview_steps: 4             # the next 4 instants too: covers a 20 ms clock step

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
    robot: pioneer3dx_laser
    mass: 1.5
    inertia: 0.03
    k1: [120.0, 14.0]            # the paper's K1u, K1w
    k2: [75.0, 2.0]              # the paper's K2u, K2w
    gamma: [5.0, 5.0]            # estimator gain (the paper's beta, not given there)
    filter_frequency: 20.0

/**/sim_plant:
  ros__parameters:
    use_sim_time: false          # it publishes /clock: its own time needs no subscription
    robot: pioneer3dx_laser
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
    linear:                      # Pioneer 3-DX actuator limits (the run needs < 0.6 m/s, 1.2 rad/s)
      x:
        max_velocity: 1.2        # [m/s]
    angular:
      z:
        max_velocity: 5.24       # [rad/s] 300 deg/s
    duration: 100.0
    publish_clock: true
    clock_period: 0.02           # [s] /clock at 50 Hz (the preview's 4 instants span it)
    disturbance_period: 0.02     # [s] the true load at 50 Hz, and at once when it changes
    joint_states_period: 0.02    # [s] wheel states at 50 Hz, as from the Arduino bridge
