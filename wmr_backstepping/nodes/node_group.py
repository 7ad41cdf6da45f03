"""
``node_group``: several of the package's nodes in one process, one DDS participant.

``ros2 run wmr_backstepping node_group trajectory_generator kinematic_controller
dynamic_controller recorder --ros-args --params-file FILE``. The nodes share one context,
hence one participant: a topic that crosses a network link (the robot's odometry) crosses
it once for all of them, where nodes in separate processes take one copy each. Parameter
files, remappings (``-r __ns:=``), the executor and the stop are those of a node run alone
(:func:`~wmr_backstepping.nodes.process.run_nodes`); a ``-p`` on the command line reaches
every node of the group, so give one node's parameters in a file section of its name. The
nodes are destroyed in the order given, after all have delivered their last samples:
list the recorder last.
"""

import importlib
import sys
from typing import Callable, List, Optional

import rclpy
from rclpy.node import Node

from wmr_backstepping.nodes.parameters import EXIT_CONFIG_ERROR
from wmr_backstepping.nodes.process import run_nodes

USAGE = ("usage: node_group NODE [NODE ...] [--ros-args ...]; NODE: one of the package's "
         'node executables (trajectory_generator, kinematic_controller, ...)')


def node_class(name: str) -> Callable[[], Node]:
    """
    Return the node class of one of the package's node executables.

    :param name: the executable, e.g. ``dynamic_controller``
    :returns: its module's ``NODE_CLASS``
    :raises ValueError: no node executable of that name
    """
    if name.isidentifier():
        path = 'wmr_backstepping.nodes.' + name
        try:
            module = importlib.import_module(path)
        except ModuleNotFoundError as exc:
            if exc.name != path:  # the node's own dependency is missing: say which
                raise
            module = None
        if hasattr(module, 'NODE_CLASS'):
            return module.NODE_CLASS
    raise ValueError('no such node: {}'.format(name))


def group_names(argv: List[str]) -> List[str]:
    """
    Return the nodes a command line names (its arguments before ``--ros-args``).

    :param argv: the command line, program name first
    :returns: the node names, in order
    :raises ValueError: none named, or one named twice
    """
    names = [arg for arg in rclpy.utilities.remove_ros_args(argv)[1:]
             if arg not in ('-h', '--help')]
    if not names:
        raise ValueError('name at least one node')
    twice = sorted({name for name in names if names.count(name) > 1})
    if twice:
        raise ValueError('a node runs once per group (named twice: {})'.format(
            ', '.join(twice)))
    return names


def main(args: Optional[List[str]] = None) -> None:
    """Run the named nodes in this process until SIGINT/SIGTERM."""
    argv = list(sys.argv if args is None else args)
    user_args = rclpy.utilities.remove_ros_args(argv)[1:]
    if '-h' in user_args or '--help' in user_args:
        print(__doc__.strip())
        print(USAGE)
        sys.exit(0)
    try:
        factories = [node_class(name) for name in group_names(argv)]
    except ValueError as exc:
        print('[node_group] error: {}'.format(exc), file=sys.stderr)
        print(USAGE, file=sys.stderr)
        sys.exit(EXIT_CONFIG_ERROR)
    sys.exit(run_nodes(factories, argv, 'node_group'))


if __name__ == '__main__':
    main()
