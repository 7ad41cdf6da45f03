# The paper's experiment on a robot the model does not describe: the robot in the MuJoCo
# physics engine (sim_plant engine: mujoco, runtime/engine.py), the URDF's chassis on a
# floor, each wheel a DC motor under the wmr firmware's wheel speed loop (100 Hz, its
# gains), 600-pulse encoders (x4) and the odometry from them. The same circle as
# paper_circle.yaml (centred at (0, 0), radius 2 m, period 40 s, counter-clockwise from
# (2, 0)), the robot starting at rest at (2.0, 3.0) with heading 0, and at t = 50 s a force
# of -0.5 N along the heading and a torque of +0.02 N m on the chassis; 100 s in all.
# 50 Hz, one encoder report per period, in lock-step. The controllers' model is the one
# `identify` found on this robot (config/excite_mujoco.yaml), its lags slowed for the
# wheel loop's dead time (see the dynamic controller's section). `wmr_launch sim --engine
# mujoco` runs it (`ros2 launch wmr_backstepping sim.launch.py engine:=mujoco`),
# `simulate mujoco_circle.yaml` without ROS; docs/manual.md, "A robot the model does not
# describe", has the bring-up and its results.
/**:
  ros__parameters:
    control_period: 0.02         # [s] 50 Hz: one encoder report per period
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
    preview_steps: 1             # the next instant too: /clock comes every period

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
    robot: custom
    # th3..th6 as `identify` found them on this robot (fit u 92 %, w 87 % on held-out data).
    # Its lags th1, th2 it held at their floor (half a period: the wheel loop answers within
    # a sample), with a dead time of 0.037 s: the backstepping law inverts the lags it is
    # told, and with lags that short behind that dead time the gain/rate check refuses
    # every gain at 50 Hz. Told lags of 0.1 s, as hardware.yaml tells a wheel-PID robot's,
    # it accepts these gains with the dead time below.
    theta: [0.1, 0.1, -0.00255, 0.99773, -0.07961, 1.0097]
    mass: 1.72                   # [kg] the chassis, both wheels and the caster
    inertia: 0.03
    k1: [5.0, 2.5]
    k2: [10.0, 5.0]
    gamma: [0.8, 0.8]
    filter_frequency: 20.0
    stability_measurement: encoder   # odom velocities are encoder differences over a period
    stability_command_latency: 0.037  # [s] the identified dead time: the wheel loop's delay

/**/sim_plant:
  ros__parameters:
    use_sim_time: false          # it publishes /clock: its own time needs no subscription
    engine: mujoco               # the robot in the physics engine, not the model
    mass: 1.5                    # [kg] the chassis (the wheels and the caster add 0.22)
    initial_x: 2.0
    initial_y: 3.0
    initial_yaw: 0.0
    disturbance: step
    disturbance_start: 50.0
    disturbance_force: -0.5
    disturbance_torque: 0.02
    linear:
      x:
        max_velocity: 1.2        # [m/s] within the motors' 2.4 m/s at no load
    angular:
      z:
        max_velocity: 5.24       # [rad/s]
    duration: 100.0
    publish_clock: true
    clock_period: 0.02           # [s] /clock every period
    disturbance_period: 0.02     # [s] the true load every period, and at once when it changes
    joint_states_period: 0.02    # [s] wheel states at 50 Hz, as from the Arduino bridge
