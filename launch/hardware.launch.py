"""
Start the closed loop on the robot: trajectory, both controllers and the Arduino bridge.

``ros2 launch wmr_backstepping hardware.launch.py [params_file:=FILE] [port:=URL]
[mode:=MODE] [namespace:=NS] [record:=true] [bag:=DIR]``.

The same graph as ``sim.launch.py`` with ``arduino_bridge`` in place of ``sim_plant``:
every node reads one parameter file and runs on the wall clock. ``port`` (a serial device
such as ``/dev/ttyACM0``, ``socket://host:port``, ``loop://``), ``mode`` and ``bag``
override the file only when given (a parameter file of their own, keyed by the node's
full name, after the file); left empty, the file's value stands. ``namespace`` puts every node
in that namespace (the shipped files' ``/**/<node>:`` sections match in any).

The bridge ends the run (its ``duration`` parameter) and the launch with it. A node that
exits with a non-zero status (a refused parameter exits with 2) stops every node and makes
``ros2 launch`` exit non-zero; a missing ``params_file`` is refused before any node
starts. When the launch's output is not a terminal (a pipe, a log file), the nodes log
without colour codes unless ``RCUTILS_COLORIZED_OUTPUT`` is set.
"""

import os
import sys

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, EmitEvent, OpaqueFunction
from launch.actions import RegisterEventHandler
from launch.conditions import IfCondition
from launch.event_handlers import OnProcessExit
from launch.events import Shutdown
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

PACKAGE = 'wmr_backstepping'
NODES = ('trajectory_generator', 'kinematic_controller', 'dynamic_controller',
         'arduino_bridge')
#: The node whose exit ends the run.
BRIDGE = 'arduino_bridge'
#: launch argument -> (node, parameter) it overrides when given (not empty).
OVERRIDES = {'mode': ('dynamic_controller', 'mode'), 'port': (BRIDGE, 'port'),
             'bag': ('recorder', 'output')}


def _params_file(context) -> str:
    """Return the parameter file's absolute path, refusing one that cannot be read."""
    path = os.path.abspath(os.path.expanduser(LaunchConfiguration('params_file').perform(
        context)))
    if not os.path.isfile(path) or not os.access(path, os.R_OK):
        raise RuntimeError('params_file {} is not a readable file: no node started'.format(
            path))
    return path


def _overrides(context, node: str) -> list:
    """
    Return what follows the parameter file for a node: the launch arguments given for it.

    The arguments go in a dictionary, which launch_ros writes as one more file keyed by the
    node's full name: a section of its own, after the file's ``/**/<node>``, so it wins (rcl
    merges a node's matching sections in the order they first appear; a later ``/**``
    section would lose). launch_ros uses the full name only when both the name and the
    namespace are given: hence the namespace is always a string, even empty.
    """
    values = {}
    for argument, (target, parameter) in OVERRIDES.items():
        value = LaunchConfiguration(argument).perform(context)
        if target == node and value:
            values[parameter] = value
    return [values] if values else []


def _on_exit(name: str, ends_run: bool):
    """
    Return the exit handler of one node.

    :param name: the node
    :param ends_run: a clean exit of this node ends the launch
    """
    def handle(event, context):
        status = event.returncode
        # A signal while the launch stops (a terminal's Ctrl-C reaches every process, and
        # launch sends SIGINT again) is no failure of the node; launch logs it anyway.
        if status > 0 or (status < 0 and not context.is_shutdown):
            # An exception is what makes LaunchService.run() (and so ros2 launch) return
            # non-zero; it also shuts every other process down.
            raise RuntimeError('{} exited with status {}: stopping the launch'.format(
                name, status))
        if ends_run:
            return [EmitEvent(event=Shutdown(reason='{} finished'.format(name)))]
        return None

    return handle


def _nodes(context) -> list:
    """Build the nodes, and their exit handlers, from the evaluated launch arguments."""
    params_file = _params_file(context)
    options = {'namespace': LaunchConfiguration('namespace').perform(context),
               'output': 'screen', 'emulate_tty': True}
    if not sys.stdout.isatty() and 'RCUTILS_COLORIZED_OUTPUT' not in os.environ:
        options['additional_env'] = {'RCUTILS_COLORIZED_OUTPUT': '0'}
    names = list(NODES)
    if IfCondition(LaunchConfiguration('record')).evaluate(context):
        names.append('recorder')
    nodes = {name: Node(package=PACKAGE, executable=name, name=name,
                        parameters=[params_file] + _overrides(context, name), **options)
             for name in names}
    handlers = [RegisterEventHandler(OnProcessExit(
        target_action=node, on_exit=_on_exit(name, name == BRIDGE)))
        for name, node in nodes.items()]
    return handlers + list(nodes.values())


def generate_launch_description() -> LaunchDescription:
    """Build the launch description."""
    default_params = os.path.join(get_package_share_directory(PACKAGE), 'config',
                                  'hardware.yaml')
    return LaunchDescription([
        DeclareLaunchArgument('params_file', default_value=default_params,
                              description='ROS 2 parameter file configuring every node'),
        DeclareLaunchArgument('port', default_value='',
                              description='serial device, socket://host:port or loop:// of '
                              "the robot; empty: the parameter file's (/dev/ttyACM0 in "
                              'hardware.yaml)'),
        DeclareLaunchArgument('mode', default_value='',
                              description='dynamic_controller mode (backstepping, '
                              'inverse_dynamics, adaptive_inverse_dynamics, kinematic); '
                              "empty: the parameter file's"),
        DeclareLaunchArgument('namespace', default_value='',
                              description='namespace of every node; empty: none'),
        DeclareLaunchArgument('record', default_value='false',
                              description='also record the topics to a rosbag2 MCAP bag'),
        DeclareLaunchArgument('bag', default_value='',
                              description='bag folder for record:=true; empty: the parameter '
                              "file's recorder output, else rosbag2_<date>-<time>"),
        OpaqueFunction(function=_nodes),
    ])
