# QoS for a lossy Wi-Fi link between the robot and the PC (docs/manual.md, "Robot and PC"): apply it
# after the scenario file on both hosts,
#   wmr_launch hardware --host robot --extra-params wifi_qos.yaml ...
#   wmr_launch hardware --host pc --extra-params wifi_qos.yaml ...
#   ros2 launch wmr_backstepping hardware.launch.py host:=pc extra_params_file:=wifi_qos.yaml
# Measured across two hosts at 5 % loss each way (docs/performance.md, "The robot and the
# PC"): at the nodes' default depth 10 a reliable reader holds every sample behind a lost one
# until its repair, odom -> cmd_vel p99 ~235 ms; at depth 1 there is nothing to wait for (the
# writer keeps only the newest sample) and the p99 is ~25 ms, reliable or best effort.
# hardware.yaml sets best effort, depth 1 on both topics (the lean link: every reliable
# reader acknowledges every sample); this profile makes cmd_vel reliable again:
# - odom best_effort, depth 1 (as in hardware.yaml): a repair would come after the next
#   odometry (20 ms later at 50 Hz), which the controllers answer anyway; a lost one is a
#   period without an answer, and no repair takes air time.
# - cmd_vel reliable, depth 1: a lost command is sent again while it is still the newest, so
#   fewer odometry go unanswered (9.5 % against 12 % best effort), at the same latency; depth
#   1 never queues old commands. It costs a heartbeat from the PC and an acknowledgement from
#   the robot per command, about 120 kbit/s together at 50 Hz: for a link with room to spare.
# Every node on these topics needs this file: a reliable subscription matches no
# best_effort publisher (the recorder adapts by itself).

/**/arduino_bridge:
  ros__parameters:
    odom_reliability: best_effort
    odom_depth: 1
    cmd_vel_reliability: reliable
    cmd_vel_depth: 1

/**/kinematic_controller:
  ros__parameters:
    odom_reliability: best_effort
    odom_depth: 1

/**/dynamic_controller:
  ros__parameters:
    odom_reliability: best_effort
    odom_depth: 1
    cmd_vel_reliability: reliable
    cmd_vel_depth: 1

/**/excitation:
  ros__parameters:
    odom_reliability: best_effort
    odom_depth: 1
    cmd_vel_reliability: reliable
    cmd_vel_depth: 1

/**/web_planner:
  ros__parameters:
    odom_reliability: best_effort
    odom_depth: 1
    cmd_vel_reliability: best_effort   # a viewer: takes either publisher
    cmd_vel_depth: 1
