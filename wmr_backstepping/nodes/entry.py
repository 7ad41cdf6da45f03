"""
The nodes' executables begin here: quiet stops from the first instant, then the node's main().

A node's imports (rclpy, numpy, the messages) take a second or more before its ``main()``
hands SIGINT and SIGTERM to :func:`~wmr_backstepping.nodes.process.run_node`; a Ctrl-C in
that time would end the process with a KeyboardInterrupt traceback. The console scripts
(``ros2 run``, ``ros2 launch``) and ``wmr_launch`` start every node through this module,
which imports nothing heavy: a stop before the node's own handling is in place ends the
process at once with status 0 (nothing had started). Importing this module installs that
stop (it is an entry point only, imported by nothing else). As a module:
``python -m wmr_backstepping.nodes.entry NODE [--ros-args ...]``.
"""

# The quiet stop is in place before anything else is imported: only the interpreter's own
# start-up (its site module) and the console script's first line come before it. _signal is
# built in and loads at once; the signal module (enum) and typing take milliseconds, in
# which a Ctrl-C would raise KeyboardInterrupt.
import _signal
import os


def _stop_while_starting(signum: int, frame) -> None:
    """End a node that is still importing: at once and quietly, nothing to clean up yet."""
    # Not an exception: one raised here can land in a weakref callback of the import
    # machinery, which prints and swallows it, and the node then starts as if never stopped.
    os._exit(0)


#: The signals that stop a node (as run_node's).
STOP_SIGNALS = (_signal.SIGINT, _signal.SIGTERM)

for _signum in STOP_SIGNALS:
    _signal.signal(_signum, _stop_while_starting)
# wmr_launch starts the nodes with both blocked (tools/launcher.blocked_start), so that
# one sent while the interpreter itself started is delivered here, to the quiet stop.
if hasattr(_signal, 'pthread_sigmask'):
    _signal.pthread_sigmask(_signal.SIG_UNBLOCK, STOP_SIGNALS)

import importlib  # noqa: E402, I100 (after the handlers, above)
import sys  # noqa: E402
from typing import Callable  # noqa: E402

#: The node executables (modules of ``wmr_backstepping.nodes`` with a ``main()``).
NODES = ('trajectory_generator', 'kinematic_controller', 'dynamic_controller', 'sim_plant',
         'recorder', 'arduino_bridge', 'excitation', 'web_planner', 'node_group')


def run(name: str) -> None:
    """
    Run one node's ``main()``; until it handles signals itself, the import's quiet stop holds.

    :param name: the node (one of :data:`NODES`)
    :raises SystemExit: with the node's exit status
    """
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
node_group = _console_script('node_group')


if __name__ == '__main__':
    if len(sys.argv) < 2 or sys.argv[1] not in NODES:
        print('usage: python -m wmr_backstepping.nodes.entry NODE [--ros-args ...]; NODE one '
              'of: {}'.format(', '.join(NODES)), file=sys.stderr)
        sys.exit(2)
    node = sys.argv.pop(1)
    run(node)
