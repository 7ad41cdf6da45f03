# Identification run on the simulated robot: the excitation node drives sim_plant open-loop
# through cmd_vel (a multisine on u_ref and w_ref around 0.3 m/s, 0.3 rad/s) while the
# recorder records cmd_vel and odom; `identify BAG` then estimates theta1..theta6 from the
# bag. The plant measures as a real robot does: 600-pulse encoders read every control
# period, velocity noise and a command latency of two periods. `wmr_launch excite --record
# BAG` runs it (`ros2 launch wmr_backstepping excite.launch.py record:=true`); add
# `--set sim_plant:robot:=khepera3` for another preset.
/**:
  ros__parameters:
    control_period: 0.005        # [s] 200 Hz, as the paper's experiment
    use_sim_time: true           # sim_plant owns time and publishes /clock
    lock_step: true              # each odom answered by the command of its instant

/**/excitation:
  ros__parameters:
    signal: multisine
    offset: [0.3, 0.3]           # [m/s, rad/s] circling ~1 m radius: stays in a room,
                                 # and the u w and w^2 terms are excited
    amplitude: [0.2, 0.8]        # [m/s, rad/s] peak deviation
    band: [0.05, 1.5]            # [Hz] the Pioneer's velocity lags are ~0.25 s (0.6 Hz)
    duration: 90.0               # [s]
    ramp_time: 2.0
    settle_time: 2.0
    seed: 1
    linear:
      x:
        max_velocity: 1.2        # [m/s] the Pioneer 3-DX's limits: the excitation stays within
    angular:
      z:
        max_velocity: 5.24       # [rad/s]

/**/sim_plant:
  ros__parameters:
    use_sim_time: false          # it publishes /clock: its own time needs no subscription
    robot: pioneer3dx_laser      # the true model the identification should find
    mass: 1.5
    inertia: 0.03
    disturbance: none
    integration_step: 0.001
    encoder_ticks: 600           # pulses per wheel turn, read every control period
    velocity_noise: [0.005, 0.01]
    command_latency: 0.01        # [s] two control periods
    seed: 3
    linear:
      x:
        max_velocity: 1.2        # [m/s]
    angular:
      z:
        max_velocity: 5.24       # [rad/s]
    duration: 0.0                # the excitation node ends the run
    publish_clock: true
    clock_period: 0.005
