"""
Start the closed loop on the robot: trajectory, both controllers and the Arduino bridge.

``ros2 launch wmr_backstepping hardware.launch.py [params_file:=FILE] [port:=URL]
[mode:=MODE] [host:=all|robot|pc] [extra_params_file:=FILE] [namespace:=NS] [record:=true]
[bag:=DIR]``.

``host:=robot`` on the robot's computer and ``host:=pc`` on a PC split the graph across two
hosts (docs/manual.md, "Robot and PC"): the bridge on the robot, the rest on the PC; the PC's part
runs until Ctrl-C. ``extra_params_file:=wifi_qos.yaml`` applies the QoS profile for a
lossy Wi-Fi link on both.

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

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, OpaqueFunction
from launch.substitutions import LaunchConfiguration

from wmr_backstepping.config.graphs import GRAPHS, HOSTS
from wmr_backstepping.launch_graph import (
    default_params_file, graph_actions, parameter_file_argument, shared_arguments)

GRAPH = GRAPHS['hardware']
#: launch argument -> (node, parameter) it overrides when given (not empty).
OVERRIDES = {'mode': ('dynamic_controller', 'mode'), 'port': ('arduino_bridge', 'port'),
             'bag': ('recorder', 'output')}


def _actions(context) -> list:
    # host:=robot on the robot's computer (the bridge), host:=pc on the PC (the rest).
    # The PC's nodes in one process: one participant, so the robot's topics cross the link
    # once (docs/manual.md, "Robot and PC").
    host = LaunchConfiguration('host').perform(context)
    return graph_actions(context, GRAPH, OVERRIDES, nodes=GRAPH.on_host(host),
                         group=host == 'pc')


def generate_launch_description() -> LaunchDescription:
    """Build the launch description."""
    return LaunchDescription([
        *parameter_file_argument(default_params_file(GRAPH)),
        DeclareLaunchArgument('port', default_value='',
                              description='serial device, socket://host:port or loop:// of '
                              "the robot; empty: the parameter file's (/dev/ttyACM0 in "
                              'hardware.yaml)'),
        DeclareLaunchArgument('host', default_value='all', choices=list(HOSTS),
                              description="the robot and the PC as two hosts: 'robot' "
                              "starts the bridge only, 'pc' everything else; 'all' both"),
        *shared_arguments(),
        OpaqueFunction(function=_actions),
    ])
