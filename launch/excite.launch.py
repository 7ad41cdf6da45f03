"""
Drive the robot open-loop for identification: the excitation node and the plant or bridge.

``ros2 launch wmr_backstepping excite.launch.py [target:=sim|hardware] [engine:=model|mujoco]
[params_file:=FILE] [port:=URL] [namespace:=NS] [record:=true] [bag:=DIR]``.

``target:=sim`` (default) runs ``sim_plant`` with ``config/excite_sim.yaml``, or with
``engine:=mujoco`` the robot in the MuJoCo physics engine with
``config/excite_mujoco.yaml``;
``target:=hardware`` runs ``arduino_bridge`` with ``config/hardware.yaml`` (its
``excitation`` section). The ``excitation`` node sends its multisine or PRBS on ``cmd_vel``,
brings the robot to rest and ends the launch; with ``record:=true`` the recorder's bag is
then finished, ready for ``identify BAG``. ``port`` and ``bag`` override the file only when
given. A node that exits non-zero (a refused parameter, an excitation beyond the robot's
limits) stops every node and makes ``ros2 launch`` exit non-zero.
"""

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, OpaqueFunction
from launch.substitutions import LaunchConfiguration

from wmr_backstepping.config.graphs import GRAPHS
from wmr_backstepping.launch_graph import (
    engine_argument, engine_params_file, graph_actions, graph_arguments)

#: target -> its graph
TARGETS = {'sim': GRAPHS['excite'], 'hardware': GRAPHS['excite-hardware']}
#: launch argument -> (node, parameter) it overrides when given (not empty).
OVERRIDES = {'port': ('arduino_bridge', 'port'), 'bag': ('recorder', 'output'),
             'engine': ('sim_plant', 'engine')}


def _actions(context) -> list:
    target = LaunchConfiguration('target').perform(context)
    if target not in TARGETS:
        raise RuntimeError('target must be one of {} (got {!r})'.format(
            ', '.join(sorted(TARGETS)), target))
    graph = TARGETS[target]
    if target == 'hardware' and LaunchConfiguration('engine').perform(context):
        raise RuntimeError('engine is what sim_plant simulates: target:=sim')
    engine_params_file(context, graph)
    return graph_actions(context, graph, OVERRIDES)


def generate_launch_description() -> LaunchDescription:
    """Build the launch description."""
    return LaunchDescription([
        DeclareLaunchArgument('target', default_value='sim',
                              description='sim (sim_plant) or hardware (arduino_bridge)'),
        DeclareLaunchArgument('params_file', default_value='',
                              description='ROS 2 parameter file configuring every node; '
                              'empty: excite_sim.yaml (sim), excite_mujoco.yaml (sim, '
                              'engine:=mujoco) or hardware.yaml (hardware)'),
        *engine_argument(),
        DeclareLaunchArgument('port', default_value='',
                              description="hardware: the robot's serial device, "
                              "socket://host:port or loop://; empty: the parameter file's"),
        *graph_arguments(),
        OpaqueFunction(function=_actions),
    ])
