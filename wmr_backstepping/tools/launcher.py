"""
Start a graph without ``ros2 launch``: ``wmr_launch [GRAPH] [options]``.

Starts the same executables as the launch files as separate processes with one parameter
file, prefixes and forwards their logs, stops them all on Ctrl-C or when the run ends (the
plant or bridge exits; in the excitation graphs, the excitation node once it is done), and
leaves no process behind. ``sim`` and ``hardware`` are the closed loop (``sim.launch.py``,
``hardware.launch.py``); ``excite`` and ``excite-hardware`` drive the simulated or the real
robot open-loop for identification (``excite.launch.py``); ``planner`` is the simulated
robot in real time with the ``web_planner`` page (``config/planner.yaml``). ``--engine
mujoco`` simulates the robot in the MuJoCo physics engine (``sim`` and ``excite`` then run
``config/mujoco_circle.yaml`` and ``config/excite_mujoco.yaml`` unless ``--params``
names a file). ``--record
BAG`` records the run's topics with the ``recorder`` node. ``--single-process`` runs the
nodes in one process (``node_group``: one context, one DDS participant) instead.
``--robots N`` runs N robots: one ``sim_plant`` simulating them all (one ``/clock``,
lock-step across them) and, per robot, the controllers in namespace ``/robotK``, each robot
on the scenario shifted by ``ROBOT_SPACING``. ``--host robot`` and ``--host pc`` split a
hardware graph across the robot's computer (the bridge) and a PC (the rest), which find
each other over DDS; the PC's nodes (the recorder too) run in one process, so that what
the robot sends crosses the link once (``--separate-processes`` to run them apart).
"""

import argparse
import functools
import os
from pathlib import Path
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from typing import Dict, List, Optional, Sequence

from wmr_backstepping.config.graphs import GRAPHS, HOSTS
from wmr_backstepping.config.parameters import (
    ConfigError, merge_documents, overrides_document)
from wmr_backstepping.config.resources import find_config
from wmr_backstepping.config.scenario import node_values, read_parameter_file
from wmr_backstepping.config.specs import NODE_SPECS
from wmr_backstepping.runtime.engine import ENGINES
import yaml

#: The node through which the recorder subscribes (see nodes/recorder.py): a lock-step
#: plant waits for it, so the bag holds the run from t = 0.
RECORDER_TAP = '_recorder_tap'
#: What the recorder of a graph with ``sim_plant`` waits to find before it subscribes to any
#: topic (its ``wait_for_topics``): the topics published from the first instant. The plant
#: starts once the recorder takes odom, so every one of them is recorded from t = 0 (a
#: topic found after odom would miss its first instants).
_CLOSED_LOOP_TOPICS = ('reference', 'velocity_reference', 'cmd_vel', 'force_estimate', 'odom',
                       '/clock')
RECORDED_FROM_START = {
    'sim': _CLOSED_LOOP_TOPICS,
    'planner': _CLOSED_LOOP_TOPICS,
    'excite': ('cmd_vel', 'odom', '/clock'),
}

#: The nodes each robot of a multi-robot sim has in its namespace (the plant is shared).
ROBOT_NODES = GRAPHS['sim'].robot_nodes
#: Robot k (from 1) runs the scenario shifted by (k - 1) times this [m]: its own place.
ROBOT_SPACING = (4.0, 0.0)


def blocked_start() -> List[str]:
    """
    Return the prefix that starts a node with SIGINT and SIGTERM blocked, or [] without one.

    A stop that lands while a node's interpreter still starts (its site module, before any
    code of the package) prints a KeyboardInterrupt traceback, or a fatal error. Blocked,
    the signal waits until ``nodes/entry.py`` has its quiet stop in place and unblocks it.
    coreutils' ``env --block-signal`` (8.31 and later) does it; without it the nodes start
    as they are.
    """
    return list(_block_signal_prefix())


@functools.lru_cache(maxsize=None)
def _block_signal_prefix() -> tuple:
    """Return ``env --block-signal=INT,TERM`` when this machine's env has it (asked once)."""
    env = shutil.which('env')
    prefix = (env, '--block-signal=INT,TERM') if env else ()
    try:
        if prefix and subprocess.run(list(prefix) + ['true'], stdout=subprocess.DEVNULL,
                                     stderr=subprocess.DEVNULL, timeout=10).returncode == 0:
            return prefix
    except (OSError, subprocess.SubprocessError):
        pass
    return ()


def node_command(name: str, params_files: Sequence[str], namespace: str = '') -> List[str]:
    """
    Return the command line that starts one node with parameter files.

    :param name: executable (module ``wmr_backstepping.nodes.<name>``)
    :param params_files: ROS 2 parameter files, later ones overriding earlier ones
    :param namespace: the node's namespace (``/robot1``); '' = the root
    :returns: the argv; ``-P``: the current folder is not put on ``sys.path``, so a
        ``wmr_backstepping/`` folder there is never imported instead of the package
        (``PYTHONPATH`` still applies); the node starts in ``nodes/entry.py``, as its
        console script does, so a stop while it still imports ends it quietly, and after
        :func:`blocked_start`, so a stop while its interpreter starts waits for that
    """
    return _entry_command([name, '--ros-args', '-r', '__node:=' + name], params_files,
                          namespace)


def group_command(names: Sequence[str], params_files: Sequence[str],
                  namespace: str = '') -> List[str]:
    """
    Return the command line that starts nodes in one process (``node_group``).

    :param names: the node executables, in the order they are built and destroyed
    :param params_files: ROS 2 parameter files, later ones overriding earlier ones
    :param namespace: the nodes' namespace; '' = the root
    :returns: the argv (as :func:`node_command`'s, without a node rename)
    """
    return _entry_command(['node_group'] + list(names) + ['--ros-args'], params_files,
                          namespace)


def _entry_command(arguments: List[str], params_files: Sequence[str],
                   namespace: str) -> List[str]:
    argv = blocked_start() + [sys.executable, '-P', '-m', 'wmr_backstepping.nodes.entry'] + \
        arguments
    if namespace:
        argv += ['-r', '__ns:=' + namespace]
    for path in params_files:
        argv += ['--params-file', path]
    return argv


def recorder_command(params_files: Sequence[str], bag: Path,
                     wait_for_topics: Sequence[str] = ()) -> List[str]:
    """
    Return the recorder's entry for :func:`run_processes`.

    :param params_files: the run's parameter files (``use_sim_time`` comes from them)
    :param bag: bag folder to create
    :param wait_for_topics: the recorder's ``wait_for_topics`` (:data:`RECORDED_FROM_START`)
    :returns: ``[name, argv...]``
    """
    argv = ['recorder'] + node_command('recorder', params_files) + \
        ['-p', 'output:={}'.format(bag.resolve())]
    if wait_for_topics:
        argv += ['-p', 'wait_for_topics:=[{}]'.format(', '.join(wait_for_topics))]
    return argv


def write_overrides(overrides: Dict[str, Dict[str, object]], folder: str) -> List[str]:
    """
    Write per-node parameter overrides as a parameter file.

    :param overrides: node -> parameter -> value
    :param folder: where to write it
    :returns: [path] or [] when there is nothing to override
    """
    if not overrides:
        return []
    path = os.path.join(folder, 'overrides.yaml')
    document = {node: {'ros__parameters': values} for node, values in overrides.items()}
    with open(path, 'w', encoding='utf-8') as stream:
        yaml.safe_dump(document, stream)
    return [path]


def _forward(name: str, stream, width: int) -> None:
    for line in iter(stream.readline, ''):
        sys.stdout.write('[{:<{}}] {}'.format(name, width, line))
        sys.stdout.flush()
    stream.close()


def stop_all(processes: Dict[str, subprocess.Popen], grace: float = 5.0) -> None:
    """
    Stop processes: SIGINT, then SIGTERM, then SIGKILL, and reap them all.

    :param processes: name -> process
    :param grace: seconds allowed per stage
    """
    for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGKILL):
        alive = [p for p in processes.values() if p.poll() is None]
        if not alive:
            break
        for process in alive:
            try:
                os.killpg(process.pid, sig)
            except ProcessLookupError:
                pass
        deadline = time.monotonic() + grace
        while time.monotonic() < deadline and any(p.poll() is None for p in alive):
            time.sleep(0.05)
    for process in processes.values():
        try:
            process.wait(timeout=1.0)
        except subprocess.TimeoutExpired:
            pass


def child_environment(environment: Dict[str, str], terminal: bool) -> Dict[str, str]:
    """
    Return the nodes' environment: coloured logs on a terminal, plain text when redirected.

    The nodes write into pipes (this launcher prefixes their lines), so rcutils alone
    would never colour them; a log redirected to a file gets no escape codes.

    :param environment: this process's environment
    :param terminal: whether this launcher's output is a terminal
    :returns: the environment, ``RCUTILS_COLORIZED_OUTPUT`` set unless the user set it
    """
    result = dict(environment)
    result.setdefault('RCUTILS_COLORIZED_OUTPUT', '1' if terminal else '0')
    return result


def run_processes(names: Sequence[str], params_files: Sequence[str],
                  extra: Sequence[List[str]] = (),
                  namespaces: Optional[Sequence[str]] = None, group: bool = False) -> int:
    """
    Run nodes as separate processes (or in one) until the last one (the plant) exits.

    The run ends with the nodes stopped (SIGINT, then SIGTERM, then SIGKILL), then the extra
    commands.

    :param names: executables; the last one ends the run when it exits
    :param params_files: parameter files for all
    :param extra: further commands to run alongside, as ``[name, argv...]``
    :param namespaces: each node's namespace ('' = the root; None = all at the root); a
        namespaced node's log lines are prefixed ``robot1/<name>``
    :param group: all the nodes in one process, ``node_group`` (at the root), whose end
        ends the run
    :returns: the plant's exit status (130 on Ctrl-C)
    """
    namespaces = list(namespaces) if namespaces is not None else [''] * len(names)
    if group:
        nodes = [('node_group', group_command(names, params_files))]
    else:
        nodes = [((namespace.strip('/') + '/' if namespace else '') + name,
                  node_command(name, params_files, namespace))
                 for name, namespace in zip(names, namespaces)]
    commands = nodes + [(item[0], list(item[1:])) for item in extra]
    width = max(len(name) for name, _ in commands)
    processes: Dict[str, subprocess.Popen] = {}
    threads = []
    interrupted = threading.Event()

    def on_signal(signum, frame) -> None:
        interrupted.set()

    previous = {sig: signal.signal(sig, on_signal) for sig in (signal.SIGINT, signal.SIGTERM)}
    environment = child_environment(os.environ, sys.stdout.isatty())
    try:
        for name, argv in commands:
            process = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                       text=True, bufsize=1, start_new_session=True,
                                       env=environment)
            processes[name] = process
            print('[wmr_launch] started {} (pid {})'.format(name, process.pid), flush=True)
            thread = threading.Thread(target=_forward, args=(name, process.stdout, width),
                                      daemon=True)
            thread.start()
            threads.append(thread)
        plant = processes[nodes[-1][0]]
        while not interrupted.is_set():
            if plant.poll() is not None:
                break
            failed = [n for n, p in processes.items() if p.poll() not in (None, 0)]
            if failed:
                print('[wmr_launch] {} exited with status {}: stopping'.format(
                    failed[0], processes[failed[0]].returncode), flush=True)
                break
            time.sleep(0.05)
        status = 130 if interrupted.is_set() else 0
        for name, process in processes.items():
            if process.poll() not in (None, 0) and status == 0:
                status = process.returncode
    finally:
        # The nodes first, the extra commands (recorders) once the nodes are gone: a
        # recorder takes what the nodes sent before their stop, delivered while they stop.
        stop_all({name: processes[name] for name, _ in nodes if name in processes})
        stop_all(processes)
        for thread in threads:
            thread.join(timeout=2.0)
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    print('[wmr_launch] all processes stopped', flush=True)
    return status


def check_graph(document: Dict[str, object], overrides: Dict[str, Dict[str, object]],
                names: Sequence[str]) -> None:
    """
    Check every node's parameters as the node will: names, types and values.

    :param document: the parameter file
    :param overrides: node -> parameter -> value (``--set``, ``--mode``, ``--duration``)
    :param names: the nodes of the graph
    :raises ConfigError: what the first node to refuse would say, naming it
    """
    unknown = sorted(set(overrides) - set(names))
    if unknown:
        raise ConfigError('--set names no node of this graph: {} (nodes: {})'.format(
            ', '.join(unknown), ', '.join(names)))
    merged = merge_documents([document, overrides_document(overrides)])
    for name in names:
        node_values(merged, name, NODE_SPECS[name])


def robot_names(count: int) -> List[str]:
    """
    Return the names (and namespaces) of ``count`` robots.

    :param count: how many robots
    :returns: ``robot1`` ... ``robotN``
    """
    return ['robot{}'.format(k) for k in range(1, count + 1)]


def _node_section(document: Dict[str, object], overrides: Dict[str, Dict[str, object]],
                  name: str) -> Dict[str, object]:
    """Return one node's values of the file with ``--set`` applied (as the node sees them)."""
    return node_values(merge_documents([document, overrides_document(overrides)]), name,
                       NODE_SPECS[name])


def robot_sections(document: Dict[str, object], overrides: Dict[str, Dict[str, object]],
                   count: int) -> Dict[str, Dict[str, object]]:
    """
    Return the parameters that put each robot in its own place, by parameter file key.

    Robot k runs the scenario shifted by (k - 1) ``ROBOT_SPACING``: the plant's initial
    pose and the trajectory (circle and figure-8 centre, line start, waypoints) move
    together, so every robot tracks the same experiment. The plant gets ``robots`` and
    ``initial_poses`` (unless ``--set`` gives these); each robot's generator a section
    ``/robotK/trajectory_generator``: a key new to the files, so rcl applies it after the
    shared ``/**/trajectory_generator``.

    :param document: the parameter file
    :param overrides: node -> parameter -> value (``--set``)
    :param count: how many robots
    :returns: key -> parameter -> value
    :raises ConfigError: ``--set`` gives the plant's ``robots``
    """
    plant = _node_section(document, overrides, 'sim_plant')
    generator = _node_section(document, overrides, 'trajectory_generator')
    names = robot_names(count)
    sections: Dict[str, Dict[str, object]] = {'sim_plant': {'robots': names}}
    poses: List[float] = []
    for k, name in enumerate(names):
        dx, dy = k * ROBOT_SPACING[0], k * ROBOT_SPACING[1]
        poses += [plant['initial_x'] + dx, plant['initial_y'] + dy, plant['initial_yaw']]
        waypoints = list(generator['waypoints'])
        shifted = [value + (dx if i % 2 == 0 else dy) for i, value in enumerate(waypoints)]
        sections['/{}/trajectory_generator'.format(name)] = {
            'center': [generator['center'][0] + dx, generator['center'][1] + dy],
            'start': [generator['start'][0] + dx, generator['start'][1] + dy],
            'waypoints': shifted}
    if 'robots' in overrides.get('sim_plant', {}):
        raise ConfigError('sim_plant: robots is set by --robots (robot1 ... robotN, the '
                          "controllers' namespaces): do not --set it")
    if 'initial_poses' not in overrides.get('sim_plant', {}):
        sections['sim_plant']['initial_poses'] = poses
    return sections


def write_robot_files(overrides: Dict[str, Dict[str, object]],
                      sections: Dict[str, Dict[str, object]], folder: str) -> List[str]:
    """
    Write the parameter files of a multi-robot run, after the scenario file.

    The robots' nodes live in namespaces: ``--set`` for them becomes a ``/**/<node>``
    section (the files' own key), the plant's stays ``sim_plant``; then each robot's own
    sections, which rcl applies last.

    :param overrides: node -> parameter -> value (``--set``, ``--mode``, ``--duration``)
    :param sections: what :func:`robot_sections` returns
    :param folder: where to write them
    :returns: the paths, in order
    """
    shared = {('/**/' + node if node in ROBOT_NODES else node): values
              for node, values in overrides.items()}
    path = os.path.join(folder, 'robots.yaml')
    document = {key: {'ros__parameters': values} for key, values in sections.items()}
    with open(path, 'w', encoding='utf-8') as stream:
        yaml.safe_dump(document, stream, sort_keys=False)
    return write_overrides(shared, folder) + [path]


def main(args: Optional[List[str]] = None) -> int:
    """
    Run the command line.

    :param args: arguments (``sys.argv[1:]`` when None)
    :returns: exit status
    """
    parser = argparse.ArgumentParser(prog='wmr_launch', description=__doc__.split('\n\n')[0])
    parser.add_argument('graph', nargs='?', choices=sorted(GRAPHS), default='sim')
    parser.add_argument('--params', help='parameter file (default: {})'.format(', '.join(
        '{} for {}'.format(graph.default_file, name) for name, graph in sorted(GRAPHS.items()))))
    parser.add_argument('--extra-params', action='append', default=[], metavar='FILE',
                        help='a parameter file applied after --params (repeatable), e.g. '
                        'wifi_qos.yaml: the QoS profile for a Wi-Fi link')
    parser.add_argument('--engine', choices=ENGINES,
                        help='what sim_plant simulates: model (the De La Cruz model) or '
                        'mujoco (the robot in the MuJoCo physics engine); without --params '
                        "it runs the engine's file ({})".format(', '.join(
                            '{} for {}'.format(graph.scenario_file('mujoco'), name)
                            for name, graph in sorted(GRAPHS.items()) if graph.engine_files)))
    parser.add_argument('--mode', help='dynamic_controller mode')
    parser.add_argument('--duration', type=float, help='run length [s] (of the plant, the '
                        'bridge or the excitation: the last node of the graph)')
    parser.add_argument('--record', metavar='BAG', help='also record the topics into this new '
                        'bag folder (the recorder node)')
    parser.add_argument('--set', action='append', default=[], metavar='NODE:NAME:=VALUE',
                        help='override one parameter of one node')
    parser.add_argument('--host', choices=HOSTS, default='all',
                        help="the robot and the PC as two hosts: 'robot' starts only the "
                        "bridge (on the robot's computer), 'pc' everything else (ended by "
                        "Ctrl-C unless the graph's last node is there); default: all")
    layout = parser.add_mutually_exclusive_group()
    layout.add_argument('--single-process', action='store_true',
                        help='run all nodes (the recorder too) in one process, one DDS '
                        'participant (node_group); the default of --host pc, where the '
                        "robot's topics then cross the link once")
    layout.add_argument('--separate-processes', action='store_true',
                        help='run each node in a process of its own (the default but for '
                        '--host pc)')
    parser.add_argument('--robots', type=int, default=1, metavar='N',
                        help='sim: N robots, one plant (one /clock) and per robot the '
                        'controllers in namespace /robotK, each shifted by {} m'.format(
                            ROBOT_SPACING))
    options = parser.parse_args(args)
    graph = GRAPHS[options.graph]
    try:
        names = graph.on_host(options.host)
    except ConfigError as exc:
        parser.error(str(exc))
    if options.robots < 1:
        parser.error('--robots must be at least 1')
    grouped = options.single_process or (options.host == 'pc' and not
                                         options.separate_processes)
    if options.robots > 1 and (not graph.robots or options.single_process):
        parser.error('--robots N > 1 needs the sim graph in separate processes')
    if options.record and grouped and graph.ends_run in names:
        parser.error('--record in one process with {0}: the end of {0} would end the '
                     'recorder before its last samples; record with each node in its own '
                     'process'.format(graph.ends_run))
    if options.record and os.path.exists(options.record):
        parser.error('--record {}: exists already (the recorder never overwrites a '
                     'bag)'.format(options.record))
    if options.engine and 'sim_plant' not in graph.nodes:
        parser.error('--engine is what sim_plant simulates: the {} graph has none'.format(
            options.graph))
    try:
        params_file = options.params or str(find_config(graph.scenario_file(
            options.engine or '')))
        extra_files = [path if os.path.exists(path) else str(find_config(path))
                       for path in options.extra_params]
        for path in [params_file] + extra_files:  # one clear line for a bad file
            read_parameter_file(path)
    except (ConfigError, FileNotFoundError) as exc:
        print('wmr_launch: error: {}'.format(exc), file=sys.stderr)
        return 2
    overrides: Dict[str, Dict[str, object]] = {}
    if options.mode:
        overrides.setdefault('dynamic_controller', {})['mode'] = options.mode
    if options.engine:
        overrides.setdefault('sim_plant', {})['engine'] = options.engine
    if options.duration is not None:
        if graph.ends_run not in names:
            parser.error('--duration is the run length of {}, which --host {} does not '
                         'start'.format(graph.ends_run, options.host))
        overrides.setdefault(names[-1], {})['duration'] = float(options.duration)
    for item in options.set:
        node, _, assignment = item.partition(':')
        name, _, text = assignment.partition(':=')
        if not name or not text:
            parser.error('--set takes NODE:NAME:=VALUE (got {!r})'.format(item))
        overrides.setdefault(node, {})[name] = yaml.safe_load(text)
    if options.record and 'sim_plant' in names:
        # Lock-step time starts once the recorder takes odom: the bag has t = 0.
        overrides.setdefault('sim_plant', {}).setdefault('wait_for_nodes', [RECORDER_TAP])
    try:  # the nodes would refuse these one by one: refuse them here, before starting
        document = merge_documents([read_parameter_file(path)
                                    for path in [params_file] + extra_files])
        check_graph(document, overrides, names)
        sections = robot_sections(document, overrides, options.robots) \
            if options.robots > 1 else {}
    except ConfigError as exc:
        print('wmr_launch: error: {}'.format(exc), file=sys.stderr)
        return 2
    if options.record:  # the recorder makes the bag folder, not its parents
        os.makedirs(os.path.dirname(os.path.abspath(options.record)), exist_ok=True)
    with tempfile.TemporaryDirectory(prefix='wmr_launch_') as folder:
        if sections:
            robots = robot_names(options.robots)
            files = [params_file] + extra_files + write_robot_files(overrides, sections,
                                                                    folder)
            return run_processes(
                [node for _ in robots for node in ROBOT_NODES] + [names[-1]], files,
                _recorder(options.record, files),
                namespaces=['/' + robot for robot in robots for _ in ROBOT_NODES] + [''])
        if grouped:
            if options.record:  # one of the group: its bag in its own file section
                names = names + ['recorder']
                overrides.setdefault('recorder', {})['output'] = os.path.abspath(
                    options.record)
                if options.graph in RECORDED_FROM_START:
                    overrides['recorder']['wait_for_topics'] = list(
                        RECORDED_FROM_START[options.graph])
            return run_processes(names, [params_file] + extra_files + write_overrides(
                overrides, folder), group=True)
        params_files = [params_file] + extra_files + write_overrides(overrides, folder)
        return run_processes(names, params_files, _recorder(
            options.record, params_files, RECORDED_FROM_START.get(options.graph, ())))


def _recorder(bag: Optional[str], params_files: Sequence[str],
              wait_for_topics: Sequence[str] = ()) -> List[List[str]]:
    """Return the recorder's entry when recording, else none."""
    return [recorder_command(params_files, Path(bag), wait_for_topics)] if bag else []


if __name__ == '__main__':
    sys.exit(main())
