"""
The real ``ros2`` command line on the package: ``ros2 launch``, ``ros2 run``, ``ros2 param``.

The CLI is a sourced ROS install's ``ros2`` on PATH, else the ros2-cli-kit's in this venv
(``make cli-kit``); with neither the module is not run. Each test has its own
ROS_DOMAIN_ID (graph_helpers.domain_id, offsets 60-79), starts ``ros2 launch`` in a new
session with its output on a pipe, stops it with SIGINT to the launch process (SIGTERM
would leave the nodes running) and kills whatever is left in ``finally``. Graph queries
(``ros2 param``, ``ros2 node``, ``ros2 topic``) go through a ``ros2 daemon`` that the test
starts in its domain and stops at its end; each query is repeated until it answers or a
deadline passes, as discovery takes seconds here.

Scenarios are short: the shipped paper_circle.yaml with a short ``duration``, real time
(``lock_step: false``, about half a core) where the graph only has to stay up while the
CLI reads it.
"""

import ast
from concurrent.futures import ThreadPoolExecutor
import os
from pathlib import Path
import re
import shutil
import signal
import socket
import subprocess
import sys
import textwrap
import threading
import time
from typing import Any, Callable, List, Optional
import urllib.request
import xml.etree.ElementTree as ElementTree

from graph_helpers import assert_gone, domain_id, environment, kill_tree
import pytest

from wmr_backstepping.config.parameters import node_parameters, resolve
from wmr_backstepping.config.specs import KINEMATIC_CONTROLLER, SIM_PLANT
import yaml

ROOT = Path(__file__).resolve().parent.parent
PACKAGE = 'wmr_backstepping'
#: A query of the graph is repeated until it answers, at most this long [s].
DEADLINE = 60.0
#: ros2 launch must be gone this long after SIGINT, or after a node failed [s].
STOP_TIMEOUT = 30.0
#: How long each launch of these tests gives its nodes to end after SIGINT before it
#: escalates to SIGTERM (launch's ``sigterm_timeout``, 5 s by default) [s]: three times the
#: p99 of a stop measured beside two CPU hogs (benchmarks/stress_stop.py, docs/performance.md,
#: Stopping), as every bound of the real-time tier; launch's 5 s is tighter than that.
SIGTERM_TIMEOUT = 10.0
#: A lock-step launch that ends by itself must end within this long [s]: a guard against a
#: hang, not a bound on speed (the excitation's 30 s took 28-100 s here, beside the
#: real-time tests and a busy process).
RUN_TIMEOUT = 300.0


def _find_ros2() -> Optional[str]:
    """Return the ros2 executable: a ROS install's on PATH, else the ros2-cli-kit's."""
    on_path = shutil.which('ros2')
    if on_path:
        return on_path
    kit = Path(sys.executable).parent / 'ros2'
    return str(kit) if kit.is_file() else None


ROS2 = _find_ros2()
if ROS2 is None:
    pytest.skip('not run: neither a ROS install nor the ros2-cli-kit (make cli-kit) provides '
                'ros2', allow_module_level=True)


def _spec(specs, name: str):
    return next(spec for spec in specs if spec.name == name)


def _installed(env: dict, package: str) -> bool:
    """Tell whether an ament package is installed under the environment's prefixes."""
    marker = Path('share', 'ament_index', 'resource_index', 'packages', package)
    return any((Path(prefix) / marker).is_file()
               for prefix in env['AMENT_PREFIX_PATH'].split(os.pathsep) if prefix)


def cli_environment(offset: int, folder: Path) -> dict:
    """
    Return the environment of one test's CLI processes.

    :param offset: the test's domain offset (60-79)
    :param folder: where ROS logs go
    """
    env = environment(domain_id(offset))
    env.setdefault('AMENT_PREFIX_PATH', sys.prefix)  # the venv's ament index
    env.pop('RCUTILS_COLORIZED_OUTPUT', None)
    env['ROS_LOG_DIR'] = str(folder / 'ros_log')
    return env


def ros2(env: dict, *args: str, timeout: float = 60.0) -> subprocess.CompletedProcess:
    """Run one ros2 command to its end; stdout and stderr together in ``stdout``."""
    return subprocess.run([ROS2, *args], env=env, stdin=subprocess.DEVNULL,
                          stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                          timeout=timeout)


def repeat_until(read: Callable[[], Any], done: Callable[[Any], bool],
                 deadline: float = DEADLINE) -> Any:
    """Read again every half second until ``done`` accepts the value or the deadline passes."""
    end = time.monotonic() + deadline
    while True:
        value = read()
        if done(value) or time.monotonic() > end:
            return value
        time.sleep(0.5)


def poll(env: dict, args: List[str], done: Callable[[subprocess.CompletedProcess], bool],
         deadline: float = DEADLINE) -> subprocess.CompletedProcess:
    """Repeat a ros2 command until ``done`` accepts its result or the deadline passes."""
    return repeat_until(lambda: ros2(env, *args), done, deadline)


def param_get(env: dict, node: str, name: str) -> str:
    """Return what ``ros2 param get`` prints for a parameter, once the node answers."""
    result = poll(env, ['param', 'get', node, name, '--timeout', '2'],
                  lambda r: r.returncode == 0 and 'value is:' in r.stdout)
    assert result.returncode == 0 and 'value is:' in result.stdout, result.stdout
    return result.stdout.split('value is:', 1)[1].strip()


def bag_counts(bag: Path) -> dict:
    """Return topic -> messages on disk of a bag being recorded ({} before its first bytes)."""
    from wmr_backstepping.bag.reader import BagError, BagReader
    if not bag.is_dir():
        return {}
    try:  # the open chunk is cut off: tolerant reading stops there
        return {name: info.message_count
                for name, info in BagReader(bag, tolerant=True).topics().items()}
    except BagError:  # no MCAP header yet
        return {}


class Daemon:
    """A ``ros2 daemon`` of one test's domain, stopped on exit."""

    def __init__(self, env: dict) -> None:
        self.env = env

    def __enter__(self) -> 'Daemon':
        result = ros2(self.env, 'daemon', 'start')
        assert result.returncode == 0, result.stdout
        return self

    def __exit__(self, *exc) -> None:
        ros2(self.env, 'daemon', 'stop')


class Launch:
    """
    One ``ros2 launch`` in its own session, its output read from a pipe.

    :param arguments: launch file and ``name:=value`` arguments
    :param env: its environment
    """

    def __init__(self, arguments: List[str], env: dict) -> None:
        self.process = subprocess.Popen(
            [ROS2, 'launch', PACKAGE, *arguments,
             'sigterm_timeout:={}'.format(SIGTERM_TIMEOUT)], env=env, stdin=subprocess.DEVNULL,
            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, start_new_session=True)
        self._chunks: List[bytes] = []
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        for line in iter(self.process.stdout.readline, b''):
            self._chunks.append(line)

    @property
    def raw(self) -> bytes:
        """Return the output so far, as bytes."""
        return b''.join(self._chunks)

    @property
    def output(self) -> str:
        """Return the output so far."""
        return self.raw.decode(errors='replace')

    def node_pids(self) -> List[int]:
        """Return the pids of the processes the launch reported starting."""
        return [int(pid) for pid in re.findall(r'process started with pid \[(\d+)\]',
                                               self.output)]

    def wait(self, timeout: float = STOP_TIMEOUT) -> int:
        """Wait for the launch to end by itself and return its exit status."""
        status = self.process.wait(timeout=timeout)
        self._reader.join(timeout=5.0)
        return status

    def stop(self) -> int:
        """Stop the launch with SIGINT (a Ctrl-C) and return its exit status."""
        if self.process.poll() is None:
            os.kill(self.process.pid, signal.SIGINT)
        return self.wait()

    def __enter__(self) -> 'Launch':
        return self

    def __exit__(self, *exc) -> None:
        kill_tree(self.process)
        try:  # nodes left behind by a launch that is gone: its process group
            os.killpg(self.process.pid, signal.SIGKILL)
        except (ProcessLookupError, PermissionError):
            pass
        self._reader.join(timeout=5.0)


def scenario_file(folder: Path, duration: float, real_time: bool = True,
                  changes: Optional[dict] = None) -> Path:
    """
    Write the shipped paper_circle.yaml with a shorter scenario.

    :param folder: where to write it
    :param duration: sim_plant's duration [s]
    :param real_time: lock_step false (light on the CPU) rather than as fast as possible
    :param changes: section -> parameter -> value, further changes
    :returns: the file
    """
    document = yaml.safe_load((ROOT / 'config' / 'paper_circle.yaml').read_text())
    document['/**/sim_plant']['ros__parameters']['duration'] = duration
    if real_time:
        document['/**']['ros__parameters']['lock_step'] = False
    for section, values in (changes or {}).items():
        document[section]['ros__parameters'].update(values)
    path = folder / 'scenario_{}.yaml'.format(len(list(folder.glob('scenario_*.yaml'))))
    path.write_text(yaml.safe_dump(document))
    return path


# -- one simulated graph with the default arguments, shared by the read-only queries --------

@pytest.fixture(scope='class')
def sim_graph(tmp_path_factory):
    """Run sim.launch.py with only a short real-time params_file, and a daemon."""
    folder = tmp_path_factory.mktemp('sim_graph')
    env = cli_environment(60, folder)
    params = scenario_file(folder, duration=180.0)
    with Daemon(env), Launch(['sim.launch.py', 'params_file:={}'.format(params)],
                             env) as launch:
        yield env, launch
        launch.stop()


class TestDefaultArguments:
    """Queries of one graph started without arguments (the class's own launch)."""

    def test_mode_without_argument_is_the_files(self, sim_graph):
        env, launch = sim_graph
        assert param_get(env, '/dynamic_controller', 'mode') == 'backstepping', launch.output

    def test_robot_state_publisher_runs_when_installed_else_one_info_line(self, sim_graph):
        env, launch = sim_graph
        param_get(env, '/sim_plant', 'initial_x')  # the graph is up
        skipped = launch.output.count('robot_state_publisher is not installed, not started')
        if _installed(env, 'robot_state_publisher'):
            assert skipped == 0
            description = param_get(env, '/robot_state_publisher', 'robot_description')
            assert '<robot name="wmr">' in description
        else:
            assert skipped == 1, launch.output
            assert 'robot_state_publisher-' not in launch.output  # no such process

    def test_param_describe_shows_the_range(self, sim_graph):
        env, _ = sim_graph
        spec = _spec(KINEMATIC_CONTROLLER, 'kx')
        param_get(env, '/kinematic_controller', 'kx')
        result = ros2(env, 'param', 'describe', '/kinematic_controller', 'kx')
        assert result.returncode == 0, result.stdout
        assert 'Type: double' in result.stdout
        assert spec.description in result.stdout
        low = re.search(r'Min value: (\S+)', result.stdout)
        high = re.search(r'Max value: (\S+)', result.stdout)
        assert low and high, 'no range advertised:\n' + result.stdout
        assert float(low.group(1)) == spec.min_value
        assert float(high.group(1)) == spec.max_value

    def test_param_set_refuses_with_the_reason_and_applies_a_good_value(self, sim_graph):
        env, _ = sim_graph
        assert float(param_get(env, '/kinematic_controller', 'kx')) == 1.0  # the file's
        refused = ros2(env, 'param', 'set', '/kinematic_controller', 'kx', '-1.0')
        assert 'Setting parameter failed' in refused.stdout and 'kx' in refused.stdout, \
            refused.stdout
        assert float(param_get(env, '/kinematic_controller', 'kx')) == 1.0
        # Not a range: the node's own check, whose reason lists the choices.
        refused = ros2(env, 'param', 'set', '/dynamic_controller', 'mode', 'bogus')
        assert 'Setting parameter failed' in refused.stdout, refused.stdout
        assert 'must be one of' in refused.stdout and 'kinematic' in refused.stdout, \
            refused.stdout
        assert param_get(env, '/dynamic_controller', 'mode') == 'backstepping'
        accepted = ros2(env, 'param', 'set', '/kinematic_controller', 'kx', '2.5')
        assert 'Set parameter successful' in accepted.stdout, accepted.stdout
        assert float(param_get(env, '/kinematic_controller', 'kx')) == 2.5


# -- launch arguments ----------------------------------------------------------------------

def test_mode_and_engine_arguments_reach_their_nodes(tmp_path):
    env = cli_environment(61, tmp_path)
    params = scenario_file(tmp_path, duration=120.0)
    with Daemon(env), Launch(['sim.launch.py', 'params_file:={}'.format(params),
                              'mode:=kinematic', 'engine:=mujoco'], env) as launch:
        assert param_get(env, '/dynamic_controller', 'mode') == 'kinematic', launch.output
        assert param_get(env, '/sim_plant', 'engine') == 'mujoco', launch.output
        # Only the given argument: the rest of the file stands.
        assert float(param_get(env, '/kinematic_controller', 'kx')) == 1.0
        assert launch.stop() == 0, launch.output
    assert 'mode kinematic' in launch.output


def test_the_engine_argument_picks_the_engines_file_when_none_is_given():
    from launch import LaunchContext

    from wmr_backstepping.config.graphs import GRAPHS
    from wmr_backstepping.launch_graph import engine_params_file

    for graph, engine, expected in (('sim', '', 'paper_circle.yaml'),
                                    ('sim', 'model', 'paper_circle.yaml'),
                                    ('sim', 'mujoco', 'mujoco_circle.yaml'),
                                    ('excite', 'mujoco', 'excite_mujoco.yaml')):
        context = LaunchContext()
        context.launch_configurations.update(params_file='', engine=engine)
        engine_params_file(context, GRAPHS[graph])
        chosen = Path(context.launch_configurations['params_file'])
        assert chosen.name == expected and chosen.is_file(), (graph, engine, chosen)
    context = LaunchContext()
    context.launch_configurations.update(params_file='mine.yaml', engine='mujoco')
    engine_params_file(context, GRAPHS['sim'])
    assert context.launch_configurations['params_file'] == 'mine.yaml'  # given: it stands
    context.launch_configurations.update(params_file='')
    with pytest.raises(RuntimeError, match='engine mujoco runs the graphs excite, sim'):
        engine_params_file(context, GRAPHS['planner'])


def test_hardware_port_argument_reaches_the_bridge_and_its_end_ends_the_launch(tmp_path):
    # loop:// opens but no MCU answers: the bridge keeps reconnecting until its duration,
    # then says the run never connected and exits 1, which ends the launch non-zero.
    env = cli_environment(62, tmp_path)
    env['RCUTILS_COLORIZED_OUTPUT'] = '1'  # the user's choice stands, even on a pipe
    document = yaml.safe_load((ROOT / 'config' / 'hardware.yaml').read_text())
    document['/**/arduino_bridge']['ros__parameters']['duration'] = 5.0
    params = tmp_path / 'hardware.yaml'
    params.write_text(yaml.safe_dump(document))
    # No graph query here: the bridge's 5 s would race it (the next test queries the bridge).
    with Launch(['hardware.launch.py', 'params_file:={}'.format(params), 'port:=loop://'],
                env) as launch:
        status = launch.wait(timeout=RUN_TIMEOUT)
        pids = launch.node_pids()
    assert status != 0, launch.output
    assert 'scenario not complete: the link to loop:// never connected in 5.0 s' in \
        launch.output, launch.output
    assert 'arduino_bridge exited with status 1: stopping the launch' in launch.output
    assert len(pids) == 4
    assert_gone(pids)
    assert 'link on loop://' in launch.output
    assert b'\x1b[' in launch.raw


def test_hardware_host_argument_splits_the_graph_and_takes_the_wifi_profile(tmp_path):
    # host:=pc: everything but the bridge, in one process (one DDS participant: the robot's
    # topics cross the link once), ended by Ctrl-C; host:=robot: the bridge alone.
    env = cli_environment(70, tmp_path)
    with Daemon(env), Launch(['hardware.launch.py', 'host:=pc', 'mode:=kinematic',
                              'extra_params_file:=wifi_qos.yaml'], env) as launch:
        assert param_get(env, '/dynamic_controller',
                         'qos_overrides./odom.subscription.reliability') == 'best_effort', \
            launch.output
        assert param_get(env, '/dynamic_controller', 'mode') == 'kinematic'
        assert param_get(env, '/dynamic_controller',
                         'qos_overrides./cmd_vel.publisher.depth') == '1'
        # The endpoints themselves (discovery carries no depth): best-effort odom readers.
        info = poll(env, ['topic', 'info', '--verbose', '/odom'],
                    lambda r: 'Subscription count: 2' in r.stdout).stdout
        assert info.count('Reliability: BEST_EFFORT') == 2, info
        assert float(param_get(env, '/dynamic_controller', 'input_timeout')) == 0.2
        expected = {'/trajectory_generator', '/kinematic_controller', '/dynamic_controller'}
        nodes = poll(env, ['node', 'list'], lambda r: expected <= set(r.stdout.split()))
        assert set(nodes.stdout.split()) == expected, nodes.stdout
        pids = launch.node_pids()
        assert launch.stop() == 0, launch.output
    assert len(pids) == 1 and 'node_group' in launch.output, launch.output
    assert 'arduino_bridge' not in launch.output, launch.output
    assert_gone(pids)
    with Daemon(env), Launch(['hardware.launch.py', 'host:=robot', 'port:=loop://'],
                             env) as launch:
        # The shipped file's bridge runs until stopped, here by Ctrl-C.
        assert param_get(env, '/arduino_bridge', 'port') == 'loop://', launch.output
        assert param_get(env, '/arduino_bridge',
                         'qos_overrides./odom.publisher.reliability') == 'best_effort'
        # Not an argument: the file's value.
        assert float(param_get(env, '/arduino_bridge', 'wheel_radius')) == 0.035
        pids = launch.node_pids()
        assert launch.stop() == 0, launch.output
    assert len(pids) == 1, launch.output
    assert 'kinematic_controller' not in launch.output, launch.output
    assert_gone(pids)


def _fake_robot_state_publisher(prefix: Path) -> None:
    """Install a stand-in robot_state_publisher (an rclpy node) under an ament prefix."""
    package = 'robot_state_publisher'
    index = prefix / 'share' / 'ament_index' / 'resource_index' / 'packages'
    index.mkdir(parents=True)
    (index / package).write_text('')
    (prefix / 'share' / package).mkdir(parents=True)
    executable = prefix / 'lib' / package / package
    executable.parent.mkdir(parents=True)
    executable.write_text('#!{}\n'.format(sys.executable) + textwrap.dedent("""\
        import signal

        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.node import Node
        from rclpy.signals import SignalHandlerOptions

        # A flag, not an exception: a KeyboardInterrupt raised while the executor is inside
        # a C++ call (taking /clock) comes out as a RuntimeError (exit 1); rclpy's own
        # handler shuts the context down from its signal thread, racing try_shutdown below.
        stop = []
        for number in (signal.SIGINT, signal.SIGTERM):
            signal.signal(number, lambda *_: stop.append(True))
        rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
        node = Node('robot_state_publisher',
                    automatically_declare_parameters_from_overrides=True)
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        while not stop:
            executor.spin_once(timeout_sec=0.1)
        node.destroy_node()
        rclpy.try_shutdown()
        """))
    executable.chmod(0o755)


def test_namespace_puts_every_node_in_it(tmp_path):
    env = cli_environment(65, tmp_path)
    prefix = tmp_path / 'prefix'
    _fake_robot_state_publisher(prefix)
    env['AMENT_PREFIX_PATH'] = '{}{}{}'.format(prefix, os.pathsep, env['AMENT_PREFIX_PATH'])
    params = scenario_file(tmp_path, duration=120.0)
    bag = tmp_path / 'bag'
    names = ['trajectory_generator', 'kinematic_controller', 'dynamic_controller',
             'sim_plant', 'recorder', 'robot_state_publisher']
    with Daemon(env), Launch(['sim.launch.py', 'params_file:={}'.format(params),
                              'namespace:=robot1', 'record:=true',
                              'bag:={}'.format(bag)], env) as launch:
        # The file's /**/sim_plant section applies in the namespace.
        assert float(param_get(env, '/robot1/sim_plant', 'initial_x')) == 2.0, launch.output
        expected = {'/robot1/' + name for name in names}
        nodes = poll(env, ['node', 'list'],
                     lambda r: expected <= set(r.stdout.split()))
        assert set(nodes.stdout.split()) == expected, nodes.stdout
        topics = {'/robot1/odom', '/robot1/cmd_vel', '/robot1/reference',
                  '/robot1/velocity_reference', '/robot1/joint_states', '/clock'}
        listed = poll(env, ['topic', 'list'], lambda r: topics <= set(r.stdout.split()))
        assert topics <= set(listed.stdout.split()), listed.stdout
        assert not {'/odom', '/robot1/clock'} & set(listed.stdout.split())  # /clock: global
        description = param_get(env, '/robot1/robot_state_publisher', 'robot_description')
        assert '<robot name="wmr">' in description
        assert launch.stop() == 0, launch.output
    assert 'not installed' not in launch.output
    assert (bag / 'metadata.yaml').is_file(), launch.output  # bag:= reached the recorder


# -- failures end the launch ---------------------------------------------------------------

def test_refused_parameter_stops_the_launch_with_an_error(tmp_path):
    spec = _spec(KINEMATIC_CONTROLLER, 'kx')
    env = cli_environment(63, tmp_path)
    params = scenario_file(tmp_path, duration=60.0, real_time=False, changes={
        '/**/kinematic_controller': {'kx': -1.0}})
    assert spec.validate(-1.0) is not None  # the spec refuses it
    with Launch(['sim.launch.py', 'params_file:={}'.format(params)], env) as launch:
        status = launch.wait(timeout=STOP_TIMEOUT)
        pids = launch.node_pids()
    assert status != 0, launch.output
    assert len(pids) == 4, launch.output
    assert_gone(pids)
    assert '[kinematic_controller] error: parameter' in launch.output
    assert 'kinematic_controller exited with status 2' in launch.output


def test_missing_params_file_is_refused_before_any_node(tmp_path):
    env = cli_environment(64, tmp_path)
    missing = tmp_path / 'missing.yaml'
    with Launch(['sim.launch.py', 'params_file:={}'.format(missing)], env) as launch:
        status = launch.wait(timeout=STOP_TIMEOUT)
    assert status != 0, launch.output
    assert launch.node_pids() == [], launch.output
    errors = [line for line in launch.output.splitlines() if 'ERROR' in line]
    assert len(errors) == 1 and str(missing) in errors[0], launch.output
    assert 'Traceback' not in launch.output


# -- the plant ends the run; logs through a pipe -------------------------------------------

def test_plant_ends_the_launch_and_piped_logs_have_no_colour_codes(tmp_path):
    env = cli_environment(66, tmp_path)
    params = scenario_file(tmp_path, duration=2.0, real_time=False)  # lock-step, as shipped
    with Launch(['sim.launch.py', 'params_file:={}'.format(params)], env) as launch:
        status = launch.wait(timeout=60.0)
    assert status == 0, launch.output
    assert 'scenario complete' in launch.output
    assert len(launch.node_pids()) == 4
    assert_gone(launch.node_pids())
    assert b'\x1b[' not in launch.raw, launch.output


def _both_recorded(counts: dict) -> bool:
    """Tell whether a bag's counts per topic hold more than 100 odom and cmd_vel each."""
    return min(counts.get('/odom', 0), counts.get('/cmd_vel', 0)) > 100


def test_a_terminal_ctrl_c_stops_every_node_cleanly_and_finishes_the_bag(tmp_path):
    # Ctrl-C in a terminal: SIGINT to the whole process group, and launch forwards another.
    env = cli_environment(68, tmp_path)
    params = scenario_file(tmp_path, duration=120.0)  # still running at the Ctrl-C
    bag = tmp_path / 'run'
    with Launch(['sim.launch.py', 'params_file:={}'.format(params), 'record:=true',
                 'bag:={}'.format(bag)], env) as launch:
        # The Ctrl-C comes once the bag on disk holds the loop's messages.
        recorded = repeat_until(lambda: bag_counts(bag), _both_recorded)
        assert _both_recorded(recorded), (recorded, launch.output)
        os.killpg(launch.process.pid, signal.SIGINT)
        status = launch.wait()
    output = launch.output
    assert status == 0, output
    for bad in ('Traceback', 'KeyboardInterrupt', 'FATAL'):
        assert bad not in output, output
    assert output.count('process has finished cleanly') == 5, output  # four nodes, recorder
    assert_gone(launch.node_pids())
    from rosbags.highlevel import AnyReader
    with AnyReader([bag]) as reader:  # metadata.yaml and the MCAP summary are there
        counts = {c.topic: c.msgcount for c in reader.connections}
    assert _both_recorded(counts), \
        (counts, [line for line in output.splitlines() if 'recorder' in line])


def test_excite_launch_records_a_bag_that_ros2_run_identify_turns_into_theta(tmp_path):
    # The bring-up recipe on the simulated robot: excite and record, then identify.
    env = cli_environment(69, tmp_path)
    document = yaml.safe_load((ROOT / 'config' / 'excite_sim.yaml').read_text())
    # What identification needs and no more (the launch route is under test here; the fit
    # through the graph is test_identification_graph's): 22 s of the shipped excitation
    # (identification takes 20 s at least), at 50 Hz, a robot's rate.
    document['/**/excitation']['ros__parameters']['duration'] = 22.0
    document['/**']['ros__parameters']['control_period'] = 0.02
    document['/**/sim_plant']['ros__parameters']['clock_period'] = 0.02
    params = tmp_path / 'excite.yaml'
    params.write_text(yaml.safe_dump(document))
    bag = tmp_path / 'excite_bag'
    with Launch(['excite.launch.py', 'params_file:={}'.format(params), 'record:=true',
                 'bag:={}'.format(bag)], env) as launch:
        status = launch.wait(timeout=RUN_TIMEOUT)
    output = launch.output
    assert status == 0, output
    assert 'excitation complete' in output, output
    assert output.count('process has finished cleanly') == 3, output  # plant, node, recorder
    assert_gone(launch.node_pids())
    theta = tmp_path / 'theta.yaml'
    result = ros2(env, 'run', PACKAGE, 'identify', str(bag), '--out', str(theta),
                  timeout=RUN_TIMEOUT)
    assert result.returncode == 0, result.stdout
    values = node_parameters(yaml.safe_load(theta.read_text()), 'dynamic_controller')
    assert values['robot'] == 'custom' and len(values['theta']) == 6, values
    assert values['theta'][0] == pytest.approx(0.2604, rel=0.1)  # the plant's th1


def test_planner_launch_serves_the_page_and_stops_cleanly(tmp_path):
    env = cli_environment(76, tmp_path)
    with socket.socket() as probe:
        probe.bind(('127.0.0.1', 0))
        port = probe.getsockname()[1]
    document = yaml.safe_load((ROOT / 'config' / 'planner.yaml').read_text())
    document['/**/web_planner']['ros__parameters']['port'] = port
    params = tmp_path / 'planner.yaml'
    params.write_text(yaml.safe_dump(document))
    url = 'http://127.0.0.1:{}/'.format(port)
    with Launch(['planner.launch.py', 'params_file:={}'.format(params)], env) as launch:
        deadline = time.monotonic() + DEADLINE
        while 'serving the planner on ' + url not in launch.output and \
                time.monotonic() < deadline and launch.process.poll() is None:
            time.sleep(0.2)
        assert 'serving the planner on ' + url in launch.output, launch.output
        with urllib.request.urlopen(url, timeout=10.0) as answer:
            page = answer.read().decode()
        assert answer.status == 200 and '<canvas' in page, page[:500]
        time.sleep(1.0)
        status = launch.stop()
    output = launch.output
    assert status == 0, output
    assert output.count('process has finished cleanly') == 5, output
    for bad in ('Traceback', 'KeyboardInterrupt', 'FATAL'):
        assert bad not in output, output
    assert_gone(launch.node_pids())


def test_robots_argument_runs_several_robots_under_one_plant(tmp_path):
    env = cli_environment(67, tmp_path)
    params = scenario_file(tmp_path, duration=2.0, real_time=False)
    with Launch(['sim.launch.py', 'params_file:={}'.format(params), 'robots:=2'],
                env) as launch:
        status = launch.wait(timeout=120.0)
    assert status == 0, launch.output
    assert 'scenario complete: 2.0 s simulated' in launch.output
    assert 'for 2 robots' in launch.output, launch.output
    assert len(launch.node_pids()) == 1 + 2 * 3  # one plant, three nodes per robot
    assert re.search(r'\[robot2\.kinematic_controller\]', launch.output), launch.output
    assert_gone(launch.node_pids())
    with Launch(['sim.launch.py', 'params_file:={}'.format(params), 'robots:=two'],
                env) as launch:
        assert launch.wait(timeout=60.0) != 0
    assert 'robots must be a whole number' in launch.output and not launch.node_pids()


# -- executables and the robot description -------------------------------------------------

def _executables() -> List[str]:
    """Return the console scripts that setup.py declares (its EXECUTABLES)."""
    tree = ast.parse((ROOT / 'setup.py').read_text())
    for node in tree.body:
        if isinstance(node, ast.Assign) and any(
                getattr(target, 'id', None) == 'EXECUTABLES' for target in node.targets):
            return [name for name, _ in ast.literal_eval(node.value)]
    raise AssertionError('setup.py has no EXECUTABLES')


def test_ros2_run_help_of_every_executable(tmp_path):
    env = cli_environment(67, tmp_path)
    names = _executables()
    assert 'sim_plant' in names and 'wmr_launch' in names

    def run_help(name: str) -> subprocess.CompletedProcess:
        return ros2(env, 'run', PACKAGE, name, '--help')

    with ThreadPoolExecutor(max_workers=2) as pool:
        results = dict(zip(names, pool.map(run_help, names)))
    failed = {name: result.stdout for name, result in results.items()
              if result.returncode != 0 or 'usage:' not in result.stdout.lower()}
    assert not failed, '\n'.join('{}:\n{}'.format(name, out) for name, out in failed.items())


def test_urdf_matches_the_simulated_robot():
    robot = ElementTree.parse(ROOT / 'urdf' / 'wmr.urdf').getroot()
    assert robot.tag == 'robot'
    links = {link.get('name'): link for link in robot.findall('link')}
    joints = {joint.get('name'): joint for joint in robot.findall('joint')}
    document = yaml.safe_load((ROOT / 'config' / 'paper_circle.yaml').read_text())
    plant = resolve(SIM_PLANT, node_parameters(document, 'sim_plant'), strict=False)
    base = _spec(SIM_PLANT, 'base_frame_id').default
    wheel_joints = [_spec(SIM_PLANT, 'left_wheel_joint').default,
                    _spec(SIM_PLANT, 'right_wheel_joint').default]
    continuous = [name for name, joint in joints.items() if joint.get('type') == 'continuous']
    assert sorted(continuous) == sorted(wheel_joints)
    # One tree rooted at the base frame.
    children = {joint.find('child').get('link') for joint in joints.values()}
    assert set(links) - children == {base}
    for joint in joints.values():
        assert joint.find('parent').get('link') in links
        assert joint.find('child').get('link') in links
    offsets = []
    for name in wheel_joints:
        joint = joints[name]
        assert joint.find('parent').get('link') == base
        assert [float(v) for v in joint.find('axis').get('xyz').split()] == [0.0, 1.0, 0.0]
        wheel = links[joint.find('child').get('link')]
        radius = float(wheel.find('visual/geometry/cylinder').get('radius'))
        assert radius == pytest.approx(plant['wheel_radius'])
        x, y, z = (float(v) for v in joint.find('origin').get('xyz').split())
        assert x == 0.0 and z == 0.0  # on the axle, at the base frame's height
        offsets.append(y)
    left, right = offsets
    assert left > 0 > right and left == pytest.approx(-right)
    assert left - right == pytest.approx(plant['wheel_separation'])
