"""
What the launch files share: nodes built from the evaluated arguments, exits that end them.

Imported only by ``launch/*.launch.py`` (it needs ``launch`` and ``launch_ros``); the
graphs themselves (nodes, default files, what each offers) are ``config/graphs.py``'s. Given
arguments override the parameter file in a section keyed by the node's full name, a node
that fails ends the launch with a non-zero status, and a missing ``params_file`` is refused
before any node starts.
"""

import os
import signal
import sys
import tempfile
import threading
from typing import Dict, Optional, Sequence, Tuple

from ament_index_python.packages import get_package_share_directory, PackageNotFoundError
from launch.actions import DeclareLaunchArgument, EmitEvent, LogInfo, RegisterEventHandler
from launch.conditions import IfCondition
from launch.event_handlers import OnProcessExit
from launch.events import Shutdown
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node
from wmr_backstepping.config.graphs import Graph
from wmr_backstepping.config.parameters import ConfigError
from wmr_backstepping.runtime.engine import ENGINES
import yaml

PACKAGE = 'wmr_backstepping'
RSP = 'robot_state_publisher'


def _params_file(context, argument: str = 'params_file') -> str:
    """Return a parameter file argument's absolute path, refusing one that cannot be read."""
    path = os.path.abspath(os.path.expanduser(LaunchConfiguration(argument).perform(
        context)))
    if not os.path.isfile(path) or not os.access(path, os.R_OK):
        raise RuntimeError('{} {} is not a readable file: no node started'.format(
            argument, path))
    return path


def _extra_params(context) -> list:
    """
    Return ``extra_params_file``'s absolute path as a list, empty when not given.

    A name alone is a file of the package's ``config/`` (``wifi_qos.yaml``).
    """
    name = LaunchConfiguration('extra_params_file').perform(context)
    if not name:
        return []
    if os.path.sep not in name and not os.path.exists(name):
        name = os.path.join(get_package_share_directory(PACKAGE), 'config', name)
        context.launch_configurations['extra_params_file'] = name
    return [_params_file(context, 'extra_params_file')]


def _overrides(context, node: str, overrides: Dict[str, Tuple[str, str]]) -> list:
    """
    Return what follows the parameter file for a node: the launch arguments given for it.

    The arguments go in a dictionary, which launch_ros writes as one more file keyed by the
    node's full name: a section of its own, after the file's ``/**/<node>``, so it wins (rcl
    merges a node's matching sections in the order they first appear; a later ``/**``
    section would lose). launch_ros uses the full name only when both the name and the
    namespace are given: hence the namespace is always a string, even empty.
    """
    values = {}
    for argument, (target, parameter) in overrides.items():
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


def _robot_count(context) -> int:
    """Return the ``robots`` launch argument, refusing what is not a count."""
    text = LaunchConfiguration('robots').perform(context)
    if not text.isdigit() or int(text) < 1:
        raise RuntimeError('robots must be a whole number >= 1 (got {!r}): no node '
                           'started'.format(text))
    return int(text)


def _robot_layout(params_file: str, nodes: Sequence[str], plant: str, namespace: str,
                  count: int) -> list:
    """
    Lay out a multi-robot run: one plant for all, each robot's other nodes in its namespace.

    The same parameters as ``wmr_launch sim --robots N`` (``robot_sections``): each robot
    in its own place, the plant simulating them all under one ``/clock``.
    """
    from wmr_backstepping.config.scenario import read_parameter_file
    from wmr_backstepping.tools.launcher import robot_sections, write_robot_files

    sections = robot_sections(read_parameter_file(params_file), {}, count)
    prefix = '/' + namespace if namespace else ''
    # The robots' sections are keyed /robotK/<node>: under a namespace, /<ns>/robotK/<node>.
    sections = {(prefix + key if key.startswith('/') else key): values
                for key, values in sections.items()}
    files = write_robot_files({}, sections, tempfile.mkdtemp(prefix='wmr_launch_robots_'))
    layout = [(plant, namespace, files)]
    for robot in sections[plant]['robots']:
        robot_namespace = (namespace + '/' if namespace else '') + robot
        layout += [(name, robot_namespace, files) for name in nodes if name != plant]
    return layout


def _launch_has_the_signal(signum: int, frame) -> None:
    """Stand in for KeyboardInterrupt: launch hears of SIGINT through its wakeup fd."""


def quiet_sigint() -> None:
    """
    Leave a Ctrl-C in the launch process to launch's own handling.

    ``ros2 launch`` learns of SIGINT through ``signal.set_wakeup_fd`` and stops every node,
    but keeps Python's own handler, which raises KeyboardInterrupt in whatever task is
    running: a second Ctrl-C (a terminal's, after launch forwarded the first) can end the
    task that escalates a node's stop, and launch then waits for ever once every node has
    ended. A handler that does nothing keeps the wakeup and ends nothing. Main thread only
    (where launch evaluates this file); a handler someone else set is kept.
    """
    if threading.current_thread() is threading.main_thread() and \
            signal.getsignal(signal.SIGINT) is signal.default_int_handler:
        signal.signal(signal.SIGINT, _launch_has_the_signal)


def _group_overrides(context, names: Sequence[str], namespace: str,
                     overrides: Dict[str, Tuple[str, str]]) -> list:
    """
    Return a parameter file of the launch arguments given for a group's nodes, or none.

    Each node's values in a section keyed by its full name, as :func:`_overrides` gives a
    node of its own (a dictionary would reach every node of the group).
    """
    prefix = '/' + namespace if namespace else ''
    document = {}
    for name in names:
        for values in _overrides(context, name, overrides):
            document['{}/{}'.format(prefix, name)] = {'ros__parameters': values}
    if not document:
        return []
    handle, path = tempfile.mkstemp(prefix='wmr_launch_group_', suffix='.yaml')
    with os.fdopen(handle, 'w', encoding='utf-8') as stream:
        yaml.safe_dump(document, stream)
    return [path]


def default_params_file(graph: Graph, engine: str = '') -> str:
    """Return the installed path of a graph's default parameter file (for an engine)."""
    return os.path.join(get_package_share_directory(PACKAGE), 'config',
                        graph.scenario_file(engine))


def engine_params_file(context, graph: Graph) -> None:
    """
    Give ``params_file`` its default when it is empty: the graph's file for ``engine``.

    :raises RuntimeError: the graph has no file for that engine
    """
    if LaunchConfiguration('params_file').perform(context):
        return
    try:
        path = default_params_file(graph, LaunchConfiguration('engine').perform(context))
    except ConfigError as exc:
        raise RuntimeError(str(exc)) from None
    context.launch_configurations['params_file'] = path


def engine_argument() -> list:
    """Declare ``engine``: what sim_plant simulates."""
    return [DeclareLaunchArgument(
        'engine', default_value='', choices=['', *ENGINES],
        description="sim_plant's engine: model (the De La Cruz model) or mujoco (the robot "
        "in the MuJoCo physics engine); with no params_file it picks the engine's "
        "scenario file; empty: the parameter file's")]


def graph_actions(context, graph: Graph, overrides: Dict[str, Tuple[str, str]],
                  nodes: Optional[Sequence[str]] = None, group: bool = False) -> list:
    """
    Build the nodes and their exit handlers from the evaluated launch arguments.

    The launch arguments it reads: ``params_file``, ``namespace``, ``record``, those of
    ``overrides`` and, where the graph offers them, ``robot_description`` (starts
    ``robot_state_publisher`` with ``urdf/wmr.urdf``) and ``robots`` (N robots under one
    plant, each robot's other nodes in the namespace ``robotK``).

    :param context: the launch context (of an ``OpaqueFunction``)
    :param graph: the graph (``config/graphs.py``); its last node's clean exit ends the
        launch
    :param overrides: launch argument -> (node, parameter) it sets when given (not empty)
    :param nodes: the graph's nodes this host starts (all of them by default)
    :param group: the nodes (and the recorder) in one process, ``node_group``: one DDS
        participant, so that what crosses a network link crosses it once
    :returns: the actions
    """
    nodes = graph.nodes if nodes is None else nodes
    ends_run, robot_description = graph.ends_run, graph.robot_description
    quiet_sigint()
    params_file = _params_file(context)
    extra = _extra_params(context)
    namespace = LaunchConfiguration('namespace').perform(context).strip('/')
    options = {'output': 'screen', 'emulate_tty': True}
    if not sys.stdout.isatty() and 'RCUTILS_COLORIZED_OUTPUT' not in os.environ:
        options['additional_env'] = {'RCUTILS_COLORIZED_OUTPUT': '0'}
    count = _robot_count(context) if graph.robots else 1
    # (node name, namespace, extra parameter files) of each node to start
    layout = [(name, namespace, []) for name in nodes]
    if count > 1:
        layout = _robot_layout(params_file, nodes, ends_run, namespace, count)
    if IfCondition(LaunchConfiguration('record')).evaluate(context):
        layout.append(('recorder', namespace, []))
    started = {}
    if group:
        names = [name for name, _, _ in layout]
        started['node_group'] = Node(
            package=PACKAGE, executable='node_group', arguments=names,
            namespace='/' + namespace if namespace else '',
            parameters=[params_file] + extra + _group_overrides(context, names, namespace,
                                                                overrides),
            **options)
        layout = []
        ends_run = 'node_group' if ends_run in names else ends_run
    for name, node_namespace, files in layout:
        label = node_namespace.rsplit('/', 1)[-1] + '/' + name if node_namespace != namespace \
            else name
        started[label] = Node(
            package=PACKAGE, executable=name, name=name,
            namespace='/' + node_namespace if node_namespace else '',
            parameters=[params_file] + extra + files + _overrides(context, name, overrides),
            **options)
    options['namespace'] = '/' + namespace if namespace else ''
    actions = []
    if robot_description and \
            IfCondition(LaunchConfiguration('robot_description')).evaluate(context):
        publisher = _robot_state_publisher(params_file, **options)
        if publisher is None:
            actions.append(LogInfo(msg='robot_description: {} is not installed, not '
                                   'started'.format(RSP)))
        else:
            started[RSP] = publisher
    actions += [RegisterEventHandler(OnProcessExit(
        target_action=node, on_exit=_on_exit(name, name == ends_run)))
        for name, node in started.items()]
    return actions + list(started.values())


def parameter_file_argument(default_params: str) -> list:
    """
    Declare ``params_file``.

    :param default_params: the shipped scenario file of the launch
    :returns: the declaration, as a list to unpack
    """
    return [DeclareLaunchArgument('params_file', default_value=default_params,
                                  description='ROS 2 parameter file configuring every node')]


def shared_arguments() -> list:
    """Declare the arguments both closed-loop launch files take: mode, namespace, record, bag."""
    return [
        DeclareLaunchArgument('mode', default_value='',
                              description='dynamic_controller mode (backstepping, '
                              'inverse_dynamics, adaptive_inverse_dynamics, kinematic); '
                              "empty: the parameter file's"),
        *graph_arguments(),
    ]


def graph_arguments() -> list:
    """Declare the arguments every launch file takes: extra params, namespace, record, bag."""
    return [
        DeclareLaunchArgument('extra_params_file', default_value='',
                              description='a parameter file applied after params_file (a '
                              "name alone: the package's config/), e.g. wifi_qos.yaml; "
                              'empty: none'),
        DeclareLaunchArgument('namespace', default_value='',
                              description='namespace of every node; empty: none'),
        DeclareLaunchArgument('record', default_value='false',
                              description='also record the topics to a rosbag2 MCAP bag'),
        DeclareLaunchArgument('bag', default_value='',
                              description='bag folder for record:=true; empty: the parameter '
                              "file's recorder output, else rosbag2_<date>-<time>"),
    ]
