"""
Clean stops: every node exits 0, without a traceback, on SIGINT, SIGTERM and a double SIGINT.

A terminal's Ctrl-C under ``ros2 launch`` signals the whole process group, and launch
forwards SIGINT to each node as well: every node gets SIGINT twice, the second one while
it shuts down. ``ros2 launch`` and the launcher stop a node with SIGINT, a supervisor or
``docker stop`` with SIGTERM. Each case runs the whole graph (the nodes talk to each other,
so callbacks are running when the signal comes) on a private ROS domain, under both
executors, for the repeated signals with the PC's nodes and the recorder in one process
(``node_group``, as ``--host pc`` runs them); the recorder's bag must then be finished:
``metadata.yaml`` and the MCAP summary and footer written, so that ``rosbags`` reads it.
"""

import os
from pathlib import Path
import signal
import subprocess
import sys
import threading
import time

from bounds import within
from graph_helpers import (
    assert_gone, domain_id, environment, kill_tree, Observer, python_module, started_pids)
from mcap.reader import make_reader
import pytest
from rosbags.highlevel import AnyReader

from wmr_backstepping.config.graphs import GRAPHS
from wmr_backstepping.config.resources import find_config
from wmr_backstepping.nodes.process import DESTROY_LIMIT
from wmr_backstepping.tools import launcher
from wmr_backstepping.tools.launcher import (
    blocked_start, node_command, recorder_command)
import yaml

#: Every executable that runs a node, each with the arguments it needs to start here. The
#: bridge runs on ``loop://`` (no hardware) in its own namespace, beside the plant; it uses
#: a guard condition, which the events executor refuses (see the test of that refusal).
NODES = {
    'trajectory_generator': [],
    'kinematic_controller': [],
    'dynamic_controller': [],
    'sim_plant': [],
    'arduino_bridge': ['-p', 'port:=loop://', '-r', '__ns:=/hw'],
    # In its own namespace, driven by the plant's odom: its timer runs when the signal comes.
    'excitation': ['-r', '__ns:=/ex', '-r', 'odom:=/odom'],
    'recorder': [],
}

#: Nodes that cannot run under the events executor.
NOT_EVENTS = ('arduino_bridge',)

#: How a node is stopped: the signals sent, with the pause before each [s].
STOPS = {
    'sigint': [(0.0, signal.SIGINT)],
    'sigterm': [(0.0, signal.SIGTERM)],
    # A terminal's Ctrl-C under ros2 launch: directly, then forwarded by launch.
    'sigint_twice': [(0.0, signal.SIGINT), (0.05, signal.SIGINT)],
    # Signals all through the shutdown: an impatient user, then a supervisor's SIGTERM.
    'sigint_burst': [(0.0, signal.SIGINT), (0.005, signal.SIGINT), (0.01, signal.SIGINT),
                     (0.02, signal.SIGTERM), (0.1, signal.SIGINT), (0.2, signal.SIGINT)],
}

EXECUTORS = ('single_threaded', 'events')

#: The stops whose graph runs these nodes in one process (node_group), as ``wmr_launch
#: --host pc`` and ``host:=pc`` do: the same signals, a whole group to stop.
GROUPED_STOPS = ('sigint_twice', 'sigint_burst')
GROUP = ('trajectory_generator', 'kinematic_controller', 'dynamic_controller', 'recorder')

#: Topics of the recorded paper scenario that the bag must hold (the recorder subscribes to
#: each once it has seen its publisher: the stop waits for that).
GRAPH_TOPICS = ('/odom', '/cmd_vel', '/velocity_reference', '/force_estimate', '/clock')

#: Words that must never appear in a node's output on a stop.
FORBIDDEN = ('Traceback', 'KeyboardInterrupt', 'FATAL', 'Error occurred at')

#: Start-up of the whole graph on two busy cores, and its stop [s].
UP_TIMEOUT = 40.0
STOP_TIMEOUT = 20.0


def _start(argv, domain, log_path, cwd):
    # faulthandler: a node that does not stop is sent SIGABRT, which prints every thread's
    # stack into its log (see _wait_all).
    env = dict(environment(domain), PYTHONFAULTHANDLER='1')
    with open(log_path, 'wb') as log:
        return subprocess.Popen(argv, env=env, stdout=log,
                                stderr=subprocess.STDOUT, cwd=str(cwd),
                                start_new_session=True)


def _text(path: Path) -> str:
    return path.read_text(encoding='utf-8', errors='replace')


def _records(log: str, topics) -> bool:
    """Tell whether the recorder's log says it records every one of these topics."""
    return all('recording {} ('.format(topic) in log for topic in topics)


def _report(processes, logs, statuses=None):
    return '\n'.join('--- {} ({})\n{}'.format(
        name, process.poll() if statuses is None else statuses[name], _text(logs[name])[-2000:])
        for name, process in processes.items())


def _wait_up(observer, processes, logs, nodes, recorder_log):
    """Wait until every node is in the graph and the recorder records odom."""
    wanted = set(nodes) | {'_recorder_tap'}
    deadline = time.monotonic() + UP_TIMEOUT
    while time.monotonic() < deadline:
        assert all(p.poll() is None for p in processes.values()), _report(processes, logs)
        names = set(observer.node.get_node_names())
        if wanted <= names and _records(_text(recorder_log), ['/odom']):
            return
        time.sleep(0.1)
    raise AssertionError('graph not up within {:.0f} s: {}\n{}'.format(
        UP_TIMEOUT, sorted(observer.node.get_node_names()), _report(processes, logs)))


def _send(processes, stop):
    for pause, signum in STOPS[stop]:
        time.sleep(pause)
        for process in processes.values():
            try:
                os.kill(process.pid, signum)
            except ProcessLookupError:
                pass


def _wait_all(processes, timeout):
    deadline = time.monotonic() + timeout
    statuses = {}
    for name, process in processes.items():
        try:
            statuses[name] = process.wait(timeout=max(0.1, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            statuses[name] = 'still running after {:.0f} s'.format(timeout)
    for name, status in statuses.items():
        if isinstance(status, str):  # where it hangs, for the report
            processes[name].send_signal(signal.SIGABRT)
            try:
                processes[name].wait(timeout=5.0)
            except subprocess.TimeoutExpired:
                pass
    return statuses


def _assert_finished_bag(bag: Path):
    """Check that a bag was closed: metadata.yaml, MCAP summary, readable by rosbags."""
    assert (bag / 'metadata.yaml').is_file(), sorted(p.name for p in bag.iterdir())
    files = sorted(bag.glob('*.mcap'))
    assert len(files) == 1
    with open(files[0], 'rb') as handle:
        summary = make_reader(handle).get_summary()
    assert summary is not None and summary.statistics is not None
    with AnyReader([bag]) as reader:
        topics = {connection.topic for connection in reader.connections}
        count = sum(1 for _ in reader.messages())
    assert '/odom' in topics
    assert count == summary.statistics.message_count > 0
    return topics


@pytest.mark.parametrize('executor', EXECUTORS)
@pytest.mark.parametrize('stop', sorted(STOPS))
def test_every_node_stops_cleanly(tmp_path, executor, stop):
    offset = 80 + EXECUTORS.index(executor) * len(STOPS) + sorted(STOPS).index(stop)
    domain = domain_id(offset)
    bag = tmp_path / 'bag'
    observer = Observer(domain, 'signals_observer')
    processes, logs = {}, {}
    nodes = [name for name in NODES if executor != 'events' or name not in NOT_EVENTS]
    # process -> (module, its nodes)
    layout = {name: (name, [name]) for name in nodes}
    if stop in GROUPED_STOPS:
        layout = {name: entry for name, entry in layout.items() if name not in GROUP}
        layout['node_group'] = ('node_group', list(GROUP))
    recorder = next(name for name, (_, members) in layout.items() if 'recorder' in members)
    # The bag in the recorder's own file section: a -p reaches every node of a group, and
    # the others refuse a parameter they do not have.
    recorder_file = tmp_path / 'recorder.yaml'
    recorder_file.write_text(yaml.safe_dump({'/recorder': {'ros__parameters': {
        'output': str(bag)}}}))
    try:
        for name, (module, members) in layout.items():
            extra = [arg for member in members for arg in NODES[member]]
            argv = python_module('wmr_backstepping.nodes.' + module,
                                 *(members if module == 'node_group' else []), '--ros-args',
                                 '-p', 'executor:=' + executor, *extra)
            if 'recorder' in members:
                argv += ['--params-file', str(recorder_file)]
            logs[name] = tmp_path / (name + '.log')
            processes[name] = _start(argv, domain, logs[name], tmp_path)
        _wait_up(observer, processes, logs, nodes, logs[recorder])
        time.sleep(0.5)  # timers and subscriptions busy: callbacks run when the signal comes
        _send(processes, stop)
        statuses = _wait_all(processes, STOP_TIMEOUT)
    finally:
        for process in processes.values():
            kill_tree(process)
        observer.close()
    outputs = {name: _text(path) for name, path in logs.items()}
    report = _report(processes, logs, statuses)
    assert statuses == dict.fromkeys(processes, 0), report
    for name, output in outputs.items():
        assert not [word for word in FORBIDDEN if word in output], report
    assert 'closed {}'.format(bag) in outputs[recorder], report
    _assert_finished_bag(bag)


@pytest.mark.parametrize('signum', [signal.SIGINT, signal.SIGTERM])
def test_a_node_stopped_while_it_still_imports_ends_quietly(tmp_path, signum):
    # As ros2 run and ros2 launch start it: its console script. -X importtime reports each
    # import as it completes; the signal goes once numpy, which only the node module needs,
    # is in: a stop in the middle of the node's imports, before run_node handles signals.
    script = Path(sys.executable).with_name('dynamic_controller')
    process = subprocess.Popen([sys.executable, '-X', 'importtime', str(script)],
                               env=environment(domain_id(94)), stdout=subprocess.PIPE,
                               stderr=subprocess.PIPE, text=True, cwd=str(tmp_path),
                               start_new_session=True)
    guard = threading.Timer(UP_TIMEOUT, process.kill)  # in case numpy is never reported
    guard.start()
    try:
        for line in process.stderr:
            if line.split('|')[-1].strip() == 'numpy':
                process.send_signal(signum)
                break
        else:
            pytest.fail('the node never imported numpy: {}'.format(process.wait()))
        output, errors = process.communicate(timeout=30)
    finally:
        guard.cancel()
        kill_tree(process)
    errors = '\n'.join(line for line in errors.splitlines() if 'import time:' not in line)
    assert process.returncode == 0, errors
    assert not [word for word in FORBIDDEN if word in output + errors], errors
    assert output == '', output  # it ended before it logged anything


@pytest.mark.parametrize('signum', [signal.SIGINT, signal.SIGTERM])
def test_a_stop_during_the_interpreters_own_start_waits_for_the_quiet_stop(tmp_path, signum):
    # As wmr_launch starts a node (tools/launcher.blocked_start): the signal sent at once,
    # while the interpreter itself starts (before any code of the package runs), is held and
    # delivered once nodes/entry.py has its quiet stop in place: status 0, where Python's
    # own handling would end it with a KeyboardInterrupt or the signal's status.
    prefix = blocked_start()
    assert prefix, 'no env --block-signal (coreutils 8.31 or later) on this machine'
    script = Path(sys.executable).with_name('dynamic_controller')
    process = subprocess.Popen(prefix + [sys.executable, str(script)],
                               env=environment(domain_id(95)), stdout=subprocess.PIPE,
                               stderr=subprocess.PIPE, text=True, cwd=str(tmp_path),
                               start_new_session=True)
    try:
        # The moment env has made itself the interpreter (signals blocked by then): the
        # interpreter's start-up takes tens of milliseconds, this wait microseconds.
        cmdline = Path('/proc/{}/cmdline'.format(process.pid))
        started = [sys.executable.encode(), str(script).encode()]
        guard = time.monotonic() + UP_TIMEOUT  # liveness only
        while cmdline.read_bytes().split(b'\0')[:2] != started and process.poll() is None \
                and time.monotonic() < guard:
            pass
        process.send_signal(signum)
        output, errors = process.communicate(timeout=30)
    finally:
        kill_tree(process)
    assert process.returncode == 0, errors
    assert not [word for word in FORBIDDEN if word in output + errors], errors
    assert output == '', output


#: A node whose destruction hangs in C with the GIL held, as the deletion of a DDS participant
#: does when Fast DDS deadlocks (nodes/process.py, DestructionDeadline): no Python thread
#: runs meanwhile.
STUCK_STOP = """
import ctypes
from rclpy.node import Node
from wmr_backstepping.nodes.process import run_node


class StuckStop(Node):
    def __init__(self):
        super().__init__('stuck_stop')
        self.get_logger().info('up')

    def destroy_node(self):
        ctypes.PyDLL(None).sleep(60)
        super().destroy_node()


raise SystemExit(run_node(StuckStop, name='stuck_stop'))
"""


def test_a_node_whose_destruction_hangs_says_where_and_ends(tmp_path):
    process = subprocess.Popen([sys.executable, '-c', STUCK_STOP],
                               env=environment(domain_id(93)), stdout=subprocess.PIPE,
                               stderr=subprocess.STDOUT, text=True, cwd=str(tmp_path),
                               start_new_session=True)
    try:
        for line in process.stdout:  # up and spinning
            if 'up' in line:
                break
        signalled = time.monotonic()
        process.send_signal(signal.SIGINT)
        output, _ = process.communicate(timeout=30)
        ended = time.monotonic() - signalled
    finally:
        kill_tree(process)
    assert process.returncode == 0, output
    assert 'most recent call first' in output, output
    assert 'in destroy_node' in output, output  # where it hung
    assert 'Traceback' not in output, output
    # Ended by its deadline, long before the 60 s hang and the launchers' escalation at 5 s.
    assert ended >= DESTROY_LIMIT, ended
    assert within('signals.stuck_destruction_ended_after_limit_s', ended - DESTROY_LIMIT, 1.0)


def test_events_executor_refuses_a_node_with_guard_conditions(tmp_path):
    # The events executor of this rclpy supports no guard conditions, which the bridge's
    # I/O thread uses to wake the executor: one error line when it would start spinning
    # (after the node's own start-up log), not a traceback at the first spin.
    result = subprocess.run(python_module(
        'wmr_backstepping.nodes.arduino_bridge', '--ros-args', '-p', 'port:=loop://',
        '-p', 'executor:=events'), env=environment(domain_id(92)), capture_output=True,
        text=True, timeout=60, cwd=str(tmp_path))
    output = result.stdout + result.stderr
    assert result.returncode == 2, output
    assert not [word for word in FORBIDDEN if word in output], output
    errors = [line for line in output.splitlines() if 'error' in line.lower()]
    assert len(errors) == 1, output
    assert errors[0].startswith('[arduino_bridge] error: ')
    assert "'executor'" in errors[0] and 'guard condition' in errors[0] and \
        'single_threaded' in errors[0]


def test_ctrl_c_on_the_recorded_graph_in_one_process_group(tmp_path):
    """
    Stop the recorded paper scenario the way a terminal stops ``ros2 launch``.

    The nodes and the recorder share one process group; Ctrl-C sends SIGINT to the group
    and launch forwards another: each process gets two, 50 ms apart.
    """
    domain = domain_id(90)
    params = [str(find_config('paper_circle.yaml'))]
    bag = tmp_path / 'bag'
    commands = {name: node_command(name, params) for name in GRAPHS['sim'].nodes}
    recorder = recorder_command(params, bag)
    commands[recorder[0]] = recorder[1:]
    processes, logs = {}, {}
    group = None
    try:
        for name, argv in commands.items():
            logs[name] = tmp_path / (name + '.log')
            with open(logs[name], 'wb') as log:
                process = subprocess.Popen(
                    argv, env=environment(domain), stdout=log, stderr=subprocess.STDOUT,
                    cwd=str(tmp_path), process_group=0 if group is None else group)
            group = process.pid if group is None else group
            processes[name] = process
        deadline = time.monotonic() + UP_TIMEOUT
        while 'controllers connected' not in _text(logs['sim_plant']) or \
                not _records(_text(logs['recorder']), GRAPH_TOPICS):
            assert time.monotonic() < deadline, _text(logs['sim_plant'])[-2000:]
            assert all(p.poll() is None for p in processes.values()), {
                name: _text(path)[-1000:] for name, path in logs.items()}
            time.sleep(0.1)
        time.sleep(1.0)  # the lock-step loop running: odom, cmd_vel, /clock in flight
        os.killpg(group, signal.SIGINT)
        time.sleep(0.05)
        os.killpg(group, signal.SIGINT)
        statuses = _wait_all(processes, STOP_TIMEOUT)
    finally:
        for process in processes.values():
            if process.poll() is None:
                process.kill()
            process.wait(timeout=10)
    outputs = {name: _text(path) for name, path in logs.items()}
    report = _report(processes, logs, statuses)
    assert statuses == dict.fromkeys(processes, 0), report
    assert not [word for output in outputs.values() for word in FORBIDDEN if word in output], \
        report
    topics = _assert_finished_bag(bag)
    assert set(GRAPH_TOPICS) <= topics


def test_ctrl_c_on_the_demo(tmp_path):
    """SIGINT to the demo's process group: every node stops, the bag is finished."""
    domain = domain_id(91)
    out = tmp_path / 'out'
    argv = python_module('wmr_backstepping.tools.demo', '--duration', '300', '--out', str(out))
    log_path = tmp_path / 'demo.log'
    process = _start(argv, domain, log_path, tmp_path)
    try:
        deadline = time.monotonic() + UP_TIMEOUT
        while 'controllers connected' not in _text(log_path) or \
                not _records(_text(log_path), GRAPH_TOPICS):
            assert time.monotonic() < deadline and process.poll() is None, \
                _text(log_path)[-3000:]
            time.sleep(0.1)
        time.sleep(1.0)
        os.killpg(process.pid, signal.SIGINT)  # a terminal's Ctrl-C
        status = process.wait(timeout=STOP_TIMEOUT + 10)
    finally:
        kill_tree(process)
    output = _text(log_path)
    # The demo reports the interrupted run (130) and its nodes' output, prefixed.
    assert status == 130, output[-3000:]
    assert not [word for word in FORBIDDEN if word in output], output[-5000:]
    pids = started_pids(output)
    assert len(pids) == 5, output[-3000:]
    assert_gone(pids)
    assert '[recorder' in output and 'closed {}'.format(out / 'bag') in output, output[-3000:]
    topics = _assert_finished_bag(out / 'bag')
    assert set(GRAPH_TOPICS) <= topics


#: A stand-in node: notes its stop in the shared log, then takes a while to exit, as a node
#: waiting for its readers' acknowledgements does. The last one (the plant) ends the run.
_STAND_IN = """
import signal, sys, time
name, log = sys.argv[1], sys.argv[2]

def note(event):
    with open(log, 'a') as stream:
        stream.write('{} {}\\n'.format(name, event))

def stop(signum, frame):
    note('stopping')
    time.sleep(0.3)
    note('gone')
    sys.exit(0)

signal.signal(signal.SIGINT, stop)
note('up')
if name == 'plant':  # once the three others can take their stop
    while open(log).read().count(' up') < 4:
        time.sleep(0.01)
    sys.exit(0)
while True:
    signal.pause()
"""


def test_the_launcher_stops_the_recorder_after_the_nodes(tmp_path, monkeypatch):
    # What the nodes send while they stop reaches a recorder that is still there.
    log = tmp_path / 'events.log'
    monkeypatch.setattr(launcher, 'node_command', lambda name, files, namespace='': [
        sys.executable, '-c', _STAND_IN, name, str(log)])
    recorder = ['recorder', sys.executable, '-c', _STAND_IN, 'recorder', str(log)]
    # The plant ends by itself; the launcher then stops the others.
    status = launcher.run_processes(['generator', 'controller', 'plant'], [], [recorder])
    events = log.read_text().splitlines()
    assert status == 0, events
    recorder_stop = events.index('recorder stopping')
    for name in ('generator', 'controller'):
        assert events.index(name + ' gone') < recorder_stop, events
