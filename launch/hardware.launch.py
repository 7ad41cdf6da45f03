"""
Start the closed loop on the robot: trajectory, both controllers and the Arduino bridge.

``ros2 launch wmr_backstepping hardware.launch.py [params_file:=FILE] [port:=URL]
[mode:=MODE] [record:=true] [bag:=DIR]``. The same graph as ``sim.launch.py`` with
``arduino_bridge`` in place of ``sim_plant``: every node reads one parameter file and runs
on the wall clock; ``port`` is a serial device (``/dev/ttyACM0``) or ``socket://host:port``.
"""

import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, EmitEvent, RegisterEventHandler
from launch.conditions import IfCondition
from launch.event_handlers import OnProcessExit
from launch.events import Shutdown
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

PACKAGE = 'wmr_backstepping'


def generate_launch_description() -> LaunchDescription:
    """Build the launch description."""
    default_params = os.path.join(get_package_share_directory(PACKAGE), 'config',
                                  'hardware.yaml')
    params_file = LaunchConfiguration('params_file')
    mode = LaunchConfiguration('mode')

    def node(executable: str, extra=None) -> Node:
        parameters = [params_file] + ([extra] if extra else [])
        return Node(package=PACKAGE, executable=executable, name=executable, output='screen',
                    parameters=parameters, emulate_tty=True)

    bridge = node('arduino_bridge', {'port': LaunchConfiguration('port')})
    recorder = Node(package=PACKAGE, executable='recorder', name='recorder', output='screen',
                    parameters=[params_file, {'output': LaunchConfiguration('bag')}],
                    condition=IfCondition(LaunchConfiguration('record')))
    return LaunchDescription([
        DeclareLaunchArgument('params_file', default_value=default_params,
                              description='ROS 2 parameter file configuring every node'),
        DeclareLaunchArgument('port', default_value='/dev/ttyACM0',
                              description='serial device or socket://host:port of the robot'),
        DeclareLaunchArgument('mode', default_value='backstepping',
                              description='dynamic_controller mode'),
        DeclareLaunchArgument('record', default_value='false',
                              description='also record the topics to a rosbag2 MCAP bag'),
        DeclareLaunchArgument('bag', default_value='wmr_bag',
                              description='bag folder for record:=true'),
        node('trajectory_generator'),
        node('kinematic_controller'),
        node('dynamic_controller', {'mode': mode}),
        bridge,
        recorder,
        # The bridge ends the run (its duration parameter): end the launch with it.
        RegisterEventHandler(OnProcessExit(target_action=bridge,
                                           on_exit=[EmitEvent(event=Shutdown())])),
    ])
