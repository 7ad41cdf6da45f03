# The paper's circle on a real robot (or the emulated Arduino), in real time: the same
# reference as paper_circle.yaml (circle centred at (0, 0), radius 2 m, period 40 s,
# counter-clockwise from (2, 0)), the robot starting at rest at (2.0, 3.0) with heading 0.
# Wall-clock time, no /clock; 50 Hz encoder reports from 600-pulse encoders (x4 quadrature)
# drive the loop, so control_period matches them and the dynamic gains are moderate.
# The emulated robot (wheel radius 0.035 m, track 0.20 m) has wheel-level PID speed loops,
# not the Pioneer's dynamics: its model is a 'custom' theta of ~0.1 s first-order velocity
# lags; the force estimator absorbs the mismatch. `wmr_launch hardware` starts it.
# Its excitation section drives the robot open-loop for identification instead
# (`wmr_launch excite-hardware --record BAG`, then `identify BAG`): docs/manual.md, "Bring up a robot".
# QoS of odom, cmd_vel and cmd_vel_applied, on every end of them (ROS 2's qos_overrides,
# which name the fully resolved topic: in a namespace, name its topics, docs/topics.md,
# section 8): best effort, depth 1. A control loop
# wants the newest sample only: a repair would come after the next one, and over a link
# every reliable reader acknowledges every sample (the PC's three readers of odom: 180
# kbit/s back to the robot at 50 Hz), while at depth 10 a reliable reader also holds every
# sample behind a lost one until its repair (odom -> cmd_vel p99 ~200-240 ms at 5 % loss
# each way against ~25 ms at depth 1: docs/topics.md, section 8). A viewer subscribes best
# effort too (`ros2 topic echo` adapts by itself, RViz: the display's Reliability Policy);
# the recorder adapts by itself. config/wifi_qos.yaml makes cmd_vel reliable for a lossy
# link with room to spare (fewer odometry unanswered, ~120 kbit/s more).
/**:
  ros__parameters:
    control_period: 0.02         # [s] 50 Hz: one encoder report per period
    use_sim_time: false          # real time: every node runs on the wall clock
    lock_step: false             # real time: answer each input at once
    # The loop latency the dynamic controller's gain/rate check accepts the gains for
    # (odometry out to its command at the wheels), and the limit the bridge holds the loop
    # to at run time: its gains diverge from ~0.12 s, clean links measure ~4 ms (p99), 5 %
    # loss ~25 ms. Beyond it the robot stops until commands come in time again.
    stability_command_latency: 0.08  # [s]

/**/trajectory_generator:
  ros__parameters:
    trajectory: circle
    center: [0.0, 0.0]
    radius: 2.0
    period: 40.0
    counter_clockwise: true
    start_angle: 0.0
    start_time: 0.0

/**/kinematic_controller:
  ros__parameters:
    input_timeout: 0.5
    a: 0.2
    kx: 1.0
    ky: 1.0
    lx: 0.4
    ly: 0.4
    qos_overrides:
      /odom:
        subscription: {reliability: best_effort, depth: 1}

/**/dynamic_controller:
  ros__parameters:
    mode: backstepping
    robot: custom
    theta: [0.1, 0.1, 0.0, 1.0, 0.0, 1.0]
    mass: 1.5
    inertia: 0.03
    k1: [20.0, 10.0]
    k2: [10.0, 5.0]
    gamma: [1.0, 1.0]            # low: the estimator sees 50 Hz quantized velocities
    filter_frequency: 20.0
    stability_measurement: encoder  # odom velocities are encoder differences over a period
    input_timeout: 0.2           # [s] ten periods without odom: send zero
    command_feedback: true       # step only while the bridge echoes its commands
                                 # (cmd_vel_applied): no wind-up before they reach the robot
    qos_overrides:
      /odom:
        subscription: {reliability: best_effort, depth: 1}
      /cmd_vel_applied:
        subscription: {reliability: best_effort, depth: 1}
      /cmd_vel:
        publisher: {reliability: best_effort, depth: 1}

/**/arduino_bridge:
  ros__parameters:
    port: /dev/ttyACM0           # or socket://<yun address>:<port> over Wi-Fi
    baud: 0                      # protocol default (115200 for wmr)
    protocol: wmr
    wheel_radius: 0.035
    wheel_separation: 0.20
    ticks_per_turn: 600
    quadrature_factor: 4
    sample_rate: 50.0
    cmd_vel_timeout: 0.5
    supervise_loop: true         # stop when the loop leaves stability_command_latency
    supervision_recover_time: 1.0  # [s] of timely commands before driving again
    initial_x: 2.0
    initial_y: 3.0
    initial_yaw: 0.0
    duration: 0.0                # run until stopped
    odom_tf_rate: 10.0           # [Hz] /tf and joint_states for a viewer; the loop takes
    joint_states_rate: 10.0      # odom at sample_rate (a thin link: docs/manual.md, "Robot and PC")
    cmd_vel_applied_rate: 10.0   # [Hz] the echo command_feedback needs within 0.2 s
    qos_overrides:
      /odom:
        publisher: {reliability: best_effort, depth: 1}
      /cmd_vel_applied:
        publisher: {reliability: best_effort, depth: 1}
      /cmd_vel:
        subscription: {reliability: best_effort, depth: 1}

/**/excitation:
  ros__parameters:
    signal: multisine
    offset: [0.3, 0.3]           # [m/s, rad/s] circling ~1 m radius: stays in a room,
                                 # and the u w and w^2 terms are excited
    amplitude: [0.2, 0.8]        # [m/s, rad/s] peak deviation
    band: [0.05, 2.0]            # [Hz] the wheel speed loops answer in ~0.1 s
    duration: 90.0               # [s]
    ramp_time: 2.0
    settle_time: 2.0
    seed: 1
    qos_overrides:
      /odom:
        subscription: {reliability: best_effort, depth: 1}
      /cmd_vel:
        publisher: {reliability: best_effort, depth: 1}
    linear:
      x:
        max_velocity: 0.8        # [m/s] the emulated robot's wheels top out at 0.875 m/s
    angular:
      z:
        max_velocity: 8.0        # [rad/s]

/**/web_planner:                 # when a page watches the robot
  ros__parameters:
    qos_overrides:
      /odom:
        subscription: {reliability: best_effort, depth: 1}
      /cmd_vel:
        subscription: {reliability: best_effort, depth: 1}
