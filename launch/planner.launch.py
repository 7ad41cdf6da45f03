"""
Start the simulated robot in real time with the web planner's page.

``ros2 launch wmr_backstepping planner.launch.py [params_file:=FILE] [mode:=MODE]
[namespace:=NS] [record:=true] [bag:=DIR]``.

The graph of ``sim.launch.py`` with ``config/planner.yaml`` (real time, the robot at
(2, 3) on the paper's circle, no scheduled disturbance) and ``web_planner``, which logs the
URL of its page (``http://127.0.0.1:8080/`` by default). Plans come from the page, RViz's
"2D Goal Pose" and "Publish Point" tools, or ``plan`` messages; the run lasts until
Ctrl-C (the plant's ``duration`` is 0).
"""

from launch import LaunchDescription
from launch.actions import OpaqueFunction

from wmr_backstepping.config.graphs import GRAPHS
from wmr_backstepping.launch_graph import (
    default_params_file, graph_actions, parameter_file_argument, shared_arguments)

GRAPH = GRAPHS['planner']
#: launch argument -> (node, parameter) it overrides when given (not empty).
OVERRIDES = {'mode': ('dynamic_controller', 'mode'), 'bag': ('recorder', 'output')}


def _actions(context) -> list:
    return graph_actions(context, GRAPH, OVERRIDES)


def generate_launch_description() -> LaunchDescription:
    """Build the launch description."""
    return LaunchDescription([
        *parameter_file_argument(default_params_file(GRAPH)),
        *shared_arguments(),
        OpaqueFunction(function=_actions),
    ])
