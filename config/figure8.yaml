# Martins et al.'s benchmark: figure-8 x = R sin(2 w t), y = R cos(w t) - R with R = 1 m and
# w = 0.25 rad/s, 200 s, Pioneer 3-DX (with laser), robot starting at rest at the origin
# heading along x. Moderate gains at 100 Hz; no disturbance.
/**:
  ros__parameters:
    control_period: 0.01
    use_sim_time: true
    executor: events  # C++ events executor: ~3x cheaper per message (lock-step speed)
    lock_step: true   # plant and controllers: every instant answered by its own inputs

/**/trajectory_generator:
  ros__parameters:
    trajectory: figure8
    radius: 1.0
    omega: 0.25
    center: [0.0, 0.0]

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
    k1: [20.0, 10.0]
    k2: [10.0, 5.0]
    gamma: [20.0, 20.0]
    filter_frequency: 40.0

/**/sim_plant:
  ros__parameters:
    use_sim_time: false          # it publishes /clock: its own time needs no subscription
    robot: pioneer3dx_laser
    initial_x: -0.2
    initial_y: 0.0
    initial_yaw: 0.0
    disturbance: none
    duration: 200.0
