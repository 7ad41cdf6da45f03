# The paper's circle with a realistic measurement and actuation path, for the lock-step
# determinism test: 2400-pulse encoders read at the control rate, velocity noise from a
# seeded generator, 10 ms command latency and actuator limits. The paper's gains are for an
# exact model and ring here, so the velocity loop has moderate gains (issue-tracker note:
# k1 [20, 10], k2 [10, 5], gamma [1, 1]). 12 s, the disturbance at 8 s: the graph's
# every kind of instant (the start, the converging, the step) in as few as the test needs.
/**:
  ros__parameters:
    control_period: 0.005
    use_sim_time: true
    executor: events
    lock_step: true

/**/trajectory_generator:
  ros__parameters:
    trajectory: circle
    radius: 2.0
    period: 40.0
    preview_steps: 4

/**/kinematic_controller:
  ros__parameters:
    a: 0.2

/**/dynamic_controller:
  ros__parameters:
    mode: backstepping
    robot: pioneer3dx_laser
    k1: [20.0, 10.0]
    k2: [10.0, 5.0]
    gamma: [1.0, 1.0]
    stability_command_latency: 0.01  # the plant's: the start-up check sees the delayed loop
    stability_measurement: encoder

/**/sim_plant:
  ros__parameters:
    use_sim_time: false          # it publishes /clock: its own time needs no subscription
    robot: pioneer3dx_laser
    initial_x: 2.0
    initial_y: 3.0
    disturbance: step
    disturbance_start: 8.0
    disturbance_force: -0.5
    disturbance_torque: 0.02
    duration: 12.0
    clock_period: 0.02
    encoder_ticks: 2400
    velocity_noise: [0.005, 0.01]
    seed: 7
    command_latency: 0.01
    linear:
      x:
        max_velocity: 1.0
    angular:
      z:
        max_velocity: 2.0
