"""
Start the graph without ``ros2 launch``: ``wmr_launch [sim|hardware] [options]``.

Starts the same executables as ``launch/sim.launch.py`` as separate processes with one
parameter file, prefixes and forwards their logs, stops them all on Ctrl-C or when the
scenario ends (the plant or bridge exits), and leaves no process behind. ``--single-process``
runs the nodes in this process on a multi-threaded executor instead.
"""

import argparse
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
from typing import Dict, List, Optional, Sequence

from wmr_backstepping.config.parameters import ConfigError
from wmr_backstepping.config.resources import find_config
from wmr_backstepping.config.scenario import node_values, read_parameter_file
from wmr_backstepping.config.specs import NODE_SPECS
import yaml

#: Nodes of each graph, the plant (whose exit ends the run) last.
GRAPHS: Dict[str, List[str]] = {
    'sim': ['trajectory_generator', 'kinematic_controller', 'dynamic_controller', 'sim_plant'],
    'hardware': ['trajectory_generator', 'kinematic_controller', 'dynamic_controller',
                 'arduino_bridge'],
}
DEFAULT_FILES = {'sim': 'paper_circle.yaml', 'hardware': 'hardware.yaml'}


def node_command(name: str, params_files: Sequence[str]) -> List[str]:
    """
    Return the command line that starts one node with parameter files.

    :param name: executable (module ``wmr_backstepping.nodes.<name>``)
    :param params_files: ROS 2 parameter files, later ones overriding earlier ones
    :returns: the argv
    """
    argv = [sys.executable, '-m', 'wmr_backstepping.nodes.' + name, '--ros-args',
            '-r', '__node:=' + name]
    for path in params_files:
        argv += ['--params-file', path]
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
                  extra: Sequence[List[str]] = ()) -> int:
    """
    Run nodes as separate processes until the last one (the plant) exits.

    :param names: executables; the last one ends the run when it exits
    :param params_files: parameter files for all
    :param extra: further commands to run alongside, as ``[name, argv...]``
    :returns: the plant's exit status (130 on Ctrl-C)
    """
    commands = [(name, node_command(name, params_files)) for name in names] + \
        [(item[0], list(item[1:])) for item in extra]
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
        plant = processes[names[-1]]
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
        stop_all(processes)
        for thread in threads:
            thread.join(timeout=2.0)
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    print('[wmr_launch] all processes stopped', flush=True)
    return status


def run_single_process(names: Sequence[str], params_files: Sequence[str]) -> int:
    """
    Run nodes in this process on a multi-threaded executor.

    :param names: node executables
    :param params_files: parameter files for all
    :returns: exit status
    """
    import importlib

    import rclpy
    from rclpy.executors import ExternalShutdownException, MultiThreadedExecutor

    from wmr_backstepping.nodes.common import ConfigError as NodeConfigError

    argv = ['wmr_launch', '--ros-args']
    for path in params_files:
        argv += ['--params-file', path]
    rclpy.init(args=argv)
    nodes = []
    executor = MultiThreadedExecutor(num_threads=4)
    status = 0
    try:
        for name in names:
            module = importlib.import_module('wmr_backstepping.nodes.' + name)
            nodes.append(module.NODE_CLASS())
        for node in nodes:
            executor.add_node(node)
        executor.spin()
    except NodeConfigError as exc:
        print('[wmr_launch] error: {}'.format(exc), file=sys.stderr)
        status = 2
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        executor.shutdown()
        for node in nodes:
            node.destroy_node()
        rclpy.try_shutdown()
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
    # The overrides file comes second: rcl merges a section key it has seen into that
    # section's place and appends a new one (the nodes then see what this checks).
    merged = dict(document)
    for node, values in overrides.items():
        section = merged.get(node)
        given = dict(section.get('ros__parameters') or {}) if isinstance(section, dict) else {}
        given.update(values)
        merged[node] = {'ros__parameters': given}
    for name in names:
        node_values(merged, name, NODE_SPECS[name])


def main(args: Optional[List[str]] = None) -> int:
    """
    Run the command line.

    :param args: arguments (``sys.argv[1:]`` when None)
    :returns: exit status
    """
    parser = argparse.ArgumentParser(prog='wmr_launch', description=__doc__.split('\n\n')[0])
    parser.add_argument('graph', nargs='?', choices=sorted(GRAPHS), default='sim')
    parser.add_argument('--params', help='parameter file (default: paper_circle.yaml for sim, '
                        'hardware.yaml for hardware)')
    parser.add_argument('--mode', help='dynamic_controller mode')
    parser.add_argument('--duration', type=float, help='scenario length [s] (sim)')
    parser.add_argument('--set', action='append', default=[], metavar='NODE:NAME:=VALUE',
                        help='override one parameter of one node')
    parser.add_argument('--single-process', action='store_true',
                        help='run all nodes in one process (multi-threaded executor)')
    options = parser.parse_args(args)
    names = GRAPHS[options.graph]
    try:
        params_file = options.params or str(find_config(DEFAULT_FILES[options.graph]))
        read_parameter_file(params_file)  # one clear line for a bad file, before starting
    except (ConfigError, FileNotFoundError) as exc:
        print('wmr_launch: error: {}'.format(exc), file=sys.stderr)
        return 2
    overrides: Dict[str, Dict[str, object]] = {}
    if options.mode:
        overrides.setdefault('dynamic_controller', {})['mode'] = options.mode
    if options.duration is not None:
        overrides.setdefault(names[-1], {})['duration'] = float(options.duration)
    for item in options.set:
        node, _, assignment = item.partition(':')
        name, _, text = assignment.partition(':=')
        if not name or not text:
            parser.error('--set takes NODE:NAME:=VALUE (got {!r})'.format(item))
        overrides.setdefault(node, {})[name] = yaml.safe_load(text)
    try:  # the nodes would refuse these one by one: refuse them here, before starting
        check_graph(read_parameter_file(params_file), overrides, names)
    except ConfigError as exc:
        print('wmr_launch: error: {}'.format(exc), file=sys.stderr)
        return 2
    with tempfile.TemporaryDirectory(prefix='wmr_launch_') as folder:
        params_files = [params_file] + write_overrides(overrides, folder)
        if options.single_process:
            return run_single_process(names, params_files)
        return run_processes(names, params_files)


if __name__ == '__main__':
    sys.exit(main())
