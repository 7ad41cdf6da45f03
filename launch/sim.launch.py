"""
Start the simulated closed loop: trajectory, both controllers and the plant.

``ros2 launch wmr_backstepping sim.launch.py [params_file:=FILE] [mode:=MODE]
[namespace:=NS] [record:=true] [bag:=DIR] [robot_description:=false]``.

Every node reads the same parameter file; the plant owns time (``/clock``, global in any
namespace) and the others use sim time, as the file says. ``mode`` and ``bag`` override
the file only when given (a parameter file of their own, keyed by the node's full name,
after the file); left empty, the file's value stands. ``namespace`` puts every node in that
namespace (the shipped files' ``/**/<node>:`` sections match in any). With
``robot_description`` (default true) ``robot_state_publisher`` publishes ``urdf/wmr.urdf``
when that package is installed; otherwise one info line says it is skipped.

The plant ends the scenario (its ``duration`` parameter) and the launch with it. A node
that exits with a non-zero status (a refused parameter exits with 2) stops every node and
makes ``ros2 launch`` exit non-zero; a missing ``params_file`` is refused before any node
starts. When the launch's output is not a terminal (a pipe, a log file), the nodes log
without colour codes unless ``RCUTILS_COLORIZED_OUTPUT`` is set.
"""

import os
import sys

from ament_index_python.packages import get_package_share_directory, PackageNotFoundError
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, EmitEvent, LogInfo, OpaqueFunction
from launch.actions import RegisterEventHandler
from launch.conditions import IfCondition
from launch.event_handlers import OnProcessExit
from launch.events import Shutdown
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

PACKAGE = 'wmr_backstepping'
NODES = ('trajectory_generator', 'kinematic_controller', 'dynamic_controller', 'sim_plant')
#: The node whose exit ends the run.
PLANT = 'sim_plant'
#: launch argument -> (node, parameter) it overrides when given (not empty).
OVERRIDES = {'mode': ('dynamic_controller', 'mode'), 'bag': ('recorder', 'output')}
RSP = 'robot_state_publisher'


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


def _robot_state_publisher(params_file: str, **options):
    """Return robot_state_publisher publishing urdf/wmr.urdf, or None when not installed."""
    try:
        get_package_share_directory(RSP)
    except PackageNotFoundError:
        return None
    urdf = os.path.join(get_package_share_directory(PACKAGE), 'urdf', 'wmr.urdf')
    with open(urdf, encoding='utf-8') as stream:
        description = stream.read()
    # The file's /** section gives it use_sim_time.
    return Node(package=RSP, executable=RSP, name=RSP,
                parameters=[params_file, {'robot_description': description}], **options)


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
    actions = []
    if IfCondition(LaunchConfiguration('robot_description')).evaluate(context):
        publisher = _robot_state_publisher(params_file, **options)
        if publisher is None:
            actions.append(LogInfo(msg='robot_description: {} is not installed, not '
                                   'started'.format(RSP)))
        else:
            nodes[RSP] = publisher
    actions += [RegisterEventHandler(OnProcessExit(
        target_action=node, on_exit=_on_exit(name, name == PLANT)))
        for name, node in nodes.items()]
    return actions + list(nodes.values())


def generate_launch_description() -> LaunchDescription:
    """Build the launch description."""
    default_params = os.path.join(get_package_share_directory(PACKAGE), 'config',
                                  'paper_circle.yaml')
    return LaunchDescription([
        DeclareLaunchArgument('params_file', default_value=default_params,
                              description='ROS 2 parameter file configuring every node'),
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
        DeclareLaunchArgument('robot_description', default_value='true',
                              description='start robot_state_publisher with urdf/wmr.urdf '
                              '(when robot_state_publisher is installed)'),
        OpaqueFunction(function=_nodes),
    ])
