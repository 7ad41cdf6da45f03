# QoS for a lossy Wi-Fi link between the robot and the PC (README, "Robot and PC"): apply it
# after the scenario file on both hosts,
#   wmr_launch hardware --host robot --extra-params wifi_qos.yaml ...
#   wmr_launch hardware --host pc --extra-params wifi_qos.yaml ...
#   ros2 launch wmr_backstepping hardware.launch.py host:=pc extra_params_file:=wifi_qos.yaml
# Measured across two hosts at 5 % loss each way (docs/performance.md, "The robot and the
# PC"): the default (reliable, depth 10) holds a sample behind a lost one until it is sent
# again, odom -> cmd_vel p99 ~240 ms; with these the p99 stays at ~25 ms.
# - odom best_effort, depth 1: a lost odometry is not sent again; by the time a repair
#   would come the next one (20 ms later at 50 Hz) is there, and the controllers answer
#   the newest. A best_effort subscription also takes a reliable publisher, not the reverse:
#   every node on odom needs this file (the recorder adapts by itself).
# - cmd_vel reliable, depth 1: a lost command is sent again while it is still the newest
#   (fewer unanswered odometry), and depth 1 means never a queue of stale commands.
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
