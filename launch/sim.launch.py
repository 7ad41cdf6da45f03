"""
Start the simulated closed loop: trajectory, both controllers and the plant.

``ros2 launch wmr_backstepping sim.launch.py [params_file:=FILE] [engine:=model|mujoco]
[mode:=MODE] [namespace:=NS] [robots:=N] [record:=true] [bag:=DIR]
[robot_description:=false]``.

``engine:=mujoco`` simulates the robot in the MuJoCo physics engine instead of the model
and, with no ``params_file``, runs ``config/mujoco_circle.yaml`` (else
``config/paper_circle.yaml``). Every node reads the same parameter file; the plant owns
time (``/clock``, global in any namespace) and the others use sim time, as the file says.
``mode``, ``engine`` and ``bag`` override the file only when given (a parameter file of
their own, keyed by the node's full name, after the file); left empty, the file's value
stands. ``namespace`` puts every node in that namespace (the shipped files'
``/**/<node>:`` sections match in any). With
``robot_description`` (default true) ``robot_state_publisher`` publishes ``urdf/wmr.urdf``
when that package is installed; otherwise one info line says it is skipped.

The plant ends the scenario (its ``duration`` parameter) and the launch with it. A node
that exits with a non-zero status (a refused parameter exits with 2) stops every node and
makes ``ros2 launch`` exit non-zero; a missing ``params_file`` is refused before any node
starts. When the launch's output is not a terminal (a pipe, a log file), the nodes log
without colour codes unless ``RCUTILS_COLORIZED_OUTPUT`` is set.
"""

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, OpaqueFunction

from wmr_backstepping.config.graphs import GRAPHS
from wmr_backstepping.launch_graph import (
    engine_argument, engine_params_file, graph_actions, shared_arguments)

GRAPH = GRAPHS['sim']
#: launch argument -> (node, parameter) it overrides when given (not empty).
OVERRIDES = {'mode': ('dynamic_controller', 'mode'), 'bag': ('recorder', 'output'),
             'engine': ('sim_plant', 'engine')}


def _actions(context) -> list:
    engine_params_file(context, GRAPH)
    return graph_actions(context, GRAPH, OVERRIDES)


def generate_launch_description() -> LaunchDescription:
    """Build the launch description."""
    return LaunchDescription([
        DeclareLaunchArgument('params_file', default_value='',
                              description='ROS 2 parameter file configuring every node; '
                              'empty: {} ({} with engine:=mujoco)'.format(
                                  GRAPH.scenario_file(), GRAPH.scenario_file('mujoco'))),
        *engine_argument(),
        *shared_arguments(),
        DeclareLaunchArgument('robots', default_value='1',
                              description='robots to simulate: one plant for all under one '
                              '/clock, robot k (robot1 ...) with its controllers in the '
                              'namespace robotk, on the circle shifted by 4 (k - 1) m in x'),
        DeclareLaunchArgument('robot_description', default_value='true',
                              description='start robot_state_publisher with urdf/wmr.urdf '
                              '(when robot_state_publisher is installed)'),
        OpaqueFunction(function=_actions),
    ])
