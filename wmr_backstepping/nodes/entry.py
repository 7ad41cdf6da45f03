"""
The nodes' executables begin here: quiet stops from the first instant, then the node's main().

A node's imports (rclpy, numpy, the messages) take a second or more before its ``main()``
hands SIGINT and SIGTERM to :func:`~wmr_backstepping.nodes.common.run_node`; a Ctrl-C in
that time would end the process with a KeyboardInterrupt traceback. The console scripts
(``ros2 run``, ``ros2 launch``) and ``wmr_launch`` start every node through this module,
which imports nothing heavy: a stop before the node's own handling is in place ends the
process at once with status 0 (nothing had started). As a module:
``python -m wmr_backstepping.nodes.entry NODE [--ros-args ...]``.
"""

import importlib
import os
import signal
import sys
from typing import Callable

#: The node executables (modules of ``wmr_backstepping.nodes`` with a ``main()``).
NODES = ('trajectory_generator', 'kinematic_controller', 'dynamic_controller', 'sim_plant',
         'recorder', 'arduino_bridge', 'excitation', 'web_planner')

#: The signals that stop a node (as run_node's).
STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)


def _stop_while_starting(signum: int, frame) -> None:
    """End a node that is still importing: at once and quietly, nothing to clean up yet."""
    # Not an exception: one raised here can land in a weakref callback of the import
    # machinery, which prints and swallows it, and the node then starts as if never stopped.
    os._exit(0)


def run(name: str) -> None:
    """
    Run one node's ``main()``, stopping quietly on a signal until it handles them itself.

    :param name: the node (one of :data:`NODES`)
    :raises SystemExit: with the node's exit status
    """
    for signum in STOP_SIGNALS:
        signal.signal(signum, _stop_while_starting)
    importlib.import_module('wmr_backstepping.nodes.' + name).main()


def _console_script(name: str) -> Callable[[], None]:
    def main() -> None:
        run(name)

    main.__name__ = name
    main.__doc__ = 'Run the {} node.'.format(name)
    return main


trajectory_generator = _console_script('trajectory_generator')
kinematic_controller = _console_script('kinematic_controller')
dynamic_controller = _console_script('dynamic_controller')
sim_plant = _console_script('sim_plant')
recorder = _console_script('recorder')
arduino_bridge = _console_script('arduino_bridge')
excitation = _console_script('excitation')
web_planner = _console_script('web_planner')


if __name__ == '__main__':
    if len(sys.argv) < 2 or sys.argv[1] not in NODES:
        print('usage: python -m wmr_backstepping.nodes.entry NODE [--ros-args ...]; NODE one '
              'of: {}'.format(', '.join(NODES)), file=sys.stderr)
        sys.exit(2)
    node = sys.argv.pop(1)
    run(node)
