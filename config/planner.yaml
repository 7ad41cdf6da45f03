# The web planner (issue #14): the simulated robot in real time, watched and planned from a
# browser (`web_planner`, http://127.0.0.1:8080/). sim_plant runs on the wall clock
# (lock_step: false: it advances one control period per steady-clock tick) and owns time
# (publish_clock: the other nodes use sim time, which then follows the wall clock), so a
# plan's stamps and the generator's clock agree. The reference starts as the paper's circle
# (radius 2 m, period 40 s) with the robot at rest at (2, 3); a plan clicked on the page
# replaces it. No scheduled disturbance: the page's push applies one by hand. 50 Hz with
# moderate dynamic gains, as config/hardware.yaml: the graph keeps up with the wall clock on
# two cores beside a browser (at 100 Hz with G = 20 the commands chattered under that
# load). Runs until stopped.
/**:
  ros__parameters:
    control_period: 0.02         # [s] 50 Hz
    use_sim_time: true           # sim_plant publishes /clock
    lock_step: false             # real time: the plant runs on the wall clock

/**/trajectory_generator:
  ros__parameters:
    trajectory: circle
    center: [0.0, 0.0]
    radius: 2.0
    period: 40.0
    counter_clockwise: true
    start_angle: 0.0
    start_time: 0.0
    preview_steps: 1             # the next instant too

/**/kinematic_controller:
  ros__parameters:
    a: 0.2
    kx: 1.0
    ky: 1.0
    lx: 0.4
    ly: 0.4
    input_timeout: 0.5

/**/dynamic_controller:
  ros__parameters:
    mode: backstepping
    robot: pioneer3dx_laser
    mass: 1.5
    inertia: 0.03
    k1: [20.0, 10.0]
    k2: [10.0, 5.0]
    gamma: [5.0, 5.0]
    filter_frequency: 20.0
    input_timeout: 0.5

/**/sim_plant:
  ros__parameters:
    use_sim_time: false          # it publishes /clock: its own time needs no subscription
    robot: pioneer3dx_laser
    mass: 1.5
    inertia: 0.03
    initial_x: 2.0
    initial_y: 3.0
    initial_yaw: 0.0
    disturbance: none            # the page's push is the disturbance
    integration_step: 0.001
    linear:
      x:
        max_velocity: 1.2        # [m/s]
    angular:
      z:
        max_velocity: 5.24       # [rad/s]
    duration: 0.0                # run until stopped
    publish_clock: true
    clock_period: 0.02           # [s] /clock at 50 Hz
    disturbance_period: 0.05     # [s] the true load (push included) at 20 Hz, and on change
    joint_states_period: 0.05

/**/web_planner:
  ros__parameters:
    host: 127.0.0.1              # loopback: only this machine's browsers
    port: 8080
    update_rate: 20.0            # [Hz] snapshots to each page
    a: 0.2                       # the kinematic controller's a
    controller_node: dynamic_controller
