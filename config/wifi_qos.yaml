# QoS for a lossy Wi-Fi link between the robot and the PC (docs/manual.md, "Robot and PC"): apply it
# after the scenario file on both hosts,
#   wmr_launch hardware --host robot --extra-params wifi_qos.yaml ...
#   wmr_launch hardware --host pc --extra-params wifi_qos.yaml ...
#   ros2 launch wmr_backstepping hardware.launch.py host:=pc extra_params_file:=wifi_qos.yaml
# Measured across two hosts at 5 % loss each way (docs/performance.md, "The robot and the
# PC"): at the nodes' default depth 10 a reliable reader holds every sample behind a lost one
# until its repair, odom -> cmd_vel p99 ~235 ms; at depth 1 there is nothing to wait for (the
# writer keeps only the newest sample) and the p99 is ~25 ms, reliable or best effort.
# hardware.yaml sets best effort, depth 1 on every end of the link's topics (the lean link:
# every reliable reader acknowledges every sample); this profile makes cmd_vel reliable again:
# - odom best_effort, depth 1 (as in hardware.yaml): a repair would come after the next
#   odometry (20 ms later at 50 Hz), which the controllers answer anyway; a lost one is a
#   period without an answer, and no repair takes air time.
# - cmd_vel reliable, depth 1: a lost command is sent again while it is still the newest, so
#   fewer odometry go unanswered (9.5 % against 12 % best effort), at the same latency; depth
#   1 never queues old commands. It costs a heartbeat from the PC and an acknowledgement from
#   the robot per command, about 120 kbit/s together at 50 Hz: for a link with room to spare.
# Every end of cmd_vel needs this file: a reliable subscription matches no best_effort
# publisher (a viewer subscribes best effort and takes either; the recorder adapts by itself).
# ROS 2's qos_overrides name the fully resolved topic: for nodes in a namespace, name its
# topics (/robot1/cmd_vel).

/**/arduino_bridge:
  ros__parameters:
    qos_overrides:
      /cmd_vel:
        subscription: {reliability: reliable, depth: 1}

/**/dynamic_controller:
  ros__parameters:
    qos_overrides:
      /cmd_vel:
        publisher: {reliability: reliable, depth: 1}

/**/excitation:
  ros__parameters:
    qos_overrides:
      /cmd_vel:
        publisher: {reliability: reliable, depth: 1}
