# Identification run on the robot in the MuJoCo physics engine (sim_plant engine: mujoco,
# runtime/engine.py): the URDF's robot on a floor, each wheel a DC motor under the wmr
# firmware's wheel speed loop, 600-pulse encoders (x4) and the odometry from them. The
# excitation node drives it open-loop through cmd_vel (a multisine on u_ref and w_ref
# around 0.3 m/s, 0.3 rad/s) while the recorder records cmd_vel and odom; `identify BAG`
# then estimates theta1..theta6 and the dead time. 50 Hz, as the firmware reports its
# encoders. `wmr_launch excite --engine mujoco --record BAG` runs it
# (`ros2 launch wmr_backstepping excite.launch.py engine:=mujoco record:=true`); the
# bring-up and what it found are in docs/manual.md, "A robot the model does not describe".
/**:
  ros__parameters:
    control_period: 0.02         # [s] 50 Hz: one encoder report per period
    use_sim_time: true           # sim_plant owns time and publishes /clock
    lock_step: true              # each odom answered by the command of its instant

/**/excitation:
  ros__parameters:
    signal: multisine
    offset: [0.3, 0.3]           # [m/s, rad/s] circling ~1 m radius: stays in a room,
                                 # and the u w and w^2 terms are excited
    amplitude: [0.2, 0.8]        # [m/s, rad/s] peak deviation
    band: [0.05, 2.0]            # [Hz] the wheel speed loops answer in ~0.05 s
    duration: 90.0               # [s]
    ramp_time: 2.0
    settle_time: 2.0
    seed: 1
    linear:
      x:
        max_velocity: 1.2        # [m/s] within the motors' 2.4 m/s at no load
    angular:
      z:
        max_velocity: 5.24       # [rad/s]

/**/sim_plant:
  ros__parameters:
    use_sim_time: false          # it publishes /clock: its own time needs no subscription
    engine: mujoco               # the robot in the physics engine, not the model
    mass: 1.5                    # [kg] the chassis (the wheels and the caster add 0.22)
    disturbance: none
    linear:
      x:
        max_velocity: 1.2        # [m/s]
    angular:
      z:
        max_velocity: 5.24       # [rad/s]
    duration: 0.0                # the excitation node ends the run
    publish_clock: true
    clock_period: 0.02
