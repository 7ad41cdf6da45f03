"""
Test tiers: every test module belongs to exactly one, marked here rather than in the files.

- core: plain pytest, no rclpy context and no ROS process, time only from clocks the tests
  step: the model, the controllers, the pure simulator, the protocols, bags (`make
  test-core`, under a minute);
- package: the code style (ament_flake8, ament_pep257) and the packaging (package.xml, a
  colcon build);
- node: rclpy in-process, one node at a time in a private context;
- graph: several ROS processes talking over DDS, on simulated time (lock-step or sim time):
  whole scenarios, the same run under any load;
- firmware: the C and AVR toolchains (the protocol vectors in C, the builds);
- realtime: what needs the wall clock: the real transports, the bridge's real-time loop,
  the recorder's flush, the stops, the firmware in simavr, the browser, the ros2 CLI and
  launch, two hosts. Its bounds come from distributions measured beside two CPU hogs
  (benchmarks/bench_realtime.py, docs/performance.md).

Besides its tier a module may carry what it needs: `cli` (the real ros2 CLI and launch),
`network` (root, two network namespaces). `make test` runs every tier; `pytest -m <marker>`
runs one. A test module missing from TIERS fails collection, so that a new test file cannot
escape the tiers.

Under pytest-xdist (`make test` runs `-n`), a module's tests stay on one worker (its module
fixtures run once), but for the modules in SPLIT, whose tests share nothing and each take
long; groups are sent out longest first (COST) so that the workers end together. The
closed loops that run in real time (several processes at 50 Hz each, the firmware in simavr
alone about one core of this two-core machine) go to one lane (LANES): its tests run one
after the other on one worker, so that one loop at a time runs, and they run under
SCHED_RR at LOOP_PRIORITY (the worker thread and every process and thread it starts), as a
robot's control processes run: a busy machine, the other tiers or a CPU hog in another
session (whose share the kernel's autogroups would otherwise make equal to the whole
suite's) delays a loop by less than a period. The rest of the real-time tier runs at the
default priority and every other tier at nice NICE_SIM_TIME: a lock-step or sim-time test
is slowed by a busy machine, not changed. Where real-time scheduling is not permitted (no
root, no CAP_SYS_NICE) the lane runs at the default priority and its loops see the load.
Each worker leads a session of its own, as the processes the tests start do: under the
kernel's autogroups the CPU is shared first between sessions, and the workers' own
computations (the pure simulator, the identification, lint) would otherwise share one
session's part among the three of them and everything else they run in it.
"""

import json
import os
from pathlib import Path
import resource
import signal
import time

import pytest

TIERS = {
    'core': (
        'test_bag_reader', 'test_bag_writer', 'test_controllers', 'test_link',
        'test_model', 'test_odometry', 'test_paper_scenario', 'test_protocol',
        'test_plant', 'test_runtime', 'test_trajectory', 'test_parameters', 'test_reindex',
        'test_watchdog', 'test_schedule', 'test_web_protocol', 'test_engine_plant',
        'test_engine_bringup',
        'test_identification', 'test_realistic', 'test_sweep', 'test_batch', 'test_tune',
        'test_plan',
        'test_split',
        'test_clock', 'test_supervision'),
    # The package as delivered: ament_flake8 and ament_pep257 over the sources, package.xml
    # with catkin_pkg and a colcon build into a scratch workspace (only what the venv
    # installs, no rclpy context, no DDS).
    'package': ('test_flake8', 'test_pep257', 'test_package'),
    'node': ('test_sim_plant', 'test_trajectory_generator', 'test_excitation',
             'test_rcl_parameters'),
    'graph': ('test_analysis', 'test_lock_step', 'test_nodes', 'test_multi_robot',
              'test_identification_graph'),
    'firmware': ('test_firmware',),
    'realtime': ('test_arduino_bridge', 'test_bridge_faults', 'test_recorder', 'test_signals',
                 'test_web_planner', 'test_cli', 'test_firmware_sim', 'test_netlab',
                 'test_two_hosts', 'test_link_transports'),
}

#: What a module needs besides its tier.
NEEDS = {
    # the real ros2 CLI and ros2 launch (a ROS install's or the ros2-cli-kit's).
    'cli': ('test_cli',),
    # two network namespaces (the robot and the PC) joined by a link: root, iproute2,
    # iptables.
    'network': ('test_netlab', 'test_two_hosts'),
}

#: Modules whose tests go to the xdist workers one by one, a class's together (they share
#: no module fixture that is worth running once).
SPLIT = ('test_cli', 'test_identification_graph', 'test_signals')

#: The real-time closed loops (several processes at 50 Hz each) and the link harness's
#: timing, by lane: module -> lane.
LANES = {
    'test_two_hosts': 'lane_loops', 'test_firmware_sim': 'lane_loops',
    'test_arduino_bridge': 'lane_loops', 'test_web_planner': 'lane_loops',
    'test_bridge_faults': 'lane_loops',
    # the link harness's userspace relay, which the two-host runs' delay goes through
    'test_netlab': 'lane_loops',
    # the serial link's and the emulated Arduino's threads over a pty and TCP: a thread
    # held up half a second beside the suite's other tiers skipped a report
    'test_link_transports': 'lane_loops',
    # the recorder's flush period, which a SIGKILL's loss is held to: a recorder starved
    # beside a busy process and the other tiers flushes late
    'test_recorder': 'lane_loops',
}

#: The SCHED_RR priority of the lane's tests and of what they start (1-99; low: above
#: every normal process, below the kernel's own real-time threads).
LOOP_PRIORITY = 10

#: The nice value of the tiers on simulated time (and of the processes they start).
NICE_SIM_TIME = 5

#: Rough seconds of one test (SPLIT) or of the whole module (a lane: the sum of its
#: modules), measured on two cores (2026-12-24; test_lock_step's engine runs 2026-12-25): the
#: order in which groups are handed out.
#: Modules not listed come after, in file order.
COST = {
    'test_two_hosts': 225, 'test_arduino_bridge': 110, 'test_firmware_sim': 80,
    'test_web_planner': 65, 'test_bridge_faults': 15, 'test_link_transports': 15,
    'test_netlab': 26, 'test_multi_robot': 70, 'test_nodes': 110, 'test_lock_step': 45,
    'test_sweep': 45, 'test_analysis': 50, 'test_identification_graph': 30,
    'test_realistic': 40, 'test_paper_scenario': 30, 'test_cli': 10, 'test_recorder': 13,
    'test_identification': 9, 'test_signals': 5,
}

MODULE_TIER = {module: tier for tier, modules in TIERS.items() for module in modules}

#: The Fast DDS profile of every participant of the suite (its comment says why).
FASTDDS_PROFILE = os.path.join(os.path.dirname(os.path.abspath(__file__)), 'fastdds_profile.xml')


def _use_the_test_profile() -> None:
    """
    Give the test process and every ROS process it starts the suite's Fast DDS profile.

    Set when this file is imported, before any participant exists (Fast DDS reads the
    profile once, when its first participant is made), in the environment that the started
    processes inherit. A profile the user has set already is kept.
    """
    for name in ('FASTRTPS_DEFAULT_PROFILES_FILE', 'FASTDDS_DEFAULT_PROFILES_FILE'):
        os.environ.setdefault(name, FASTDDS_PROFILE)


_use_the_test_profile()


def pytest_configure(config):
    """
    Give SIGINT a handler when the run inherited it ignored; make a worker a session leader.

    A shell's ``&`` without job control starts the run with SIGINT ignored, and an ignored
    signal is passed on to every process the tests start: ``ros2 launch`` then never hears
    the Ctrl-C the tests send it. A handler, unlike an ignore, is reset to the default in
    each started program.

    :param config: the pytest configuration (a worker's has ``workerinput``)
    """
    if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
        signal.signal(signal.SIGINT, signal.default_int_handler)
    if hasattr(config, 'workerinput'):  # a pytest-xdist worker: a session of its own
        try:
            os.setsid()
        except OSError:
            pass  # a process group leader already: its session stays
    elif getattr(config.option, 'numprocesses', None):
        _forward_interrupts()


def _forward_interrupts() -> None:
    """
    Pass a Ctrl-C of the run on to its workers, which are out of the terminal's group.

    The run's own handler runs after (pytest's KeyboardInterrupt).
    """
    previous = signal.getsignal(signal.SIGINT)

    def forward(signum, frame) -> None:
        for entry in Path('/proc').iterdir():
            try:
                fields = (entry / 'stat').read_text().rsplit(')', 1)[1].split()
            except (OSError, IndexError):
                continue
            if int(fields[1]) == os.getpid():  # the parent: this run; a worker leads its group
                try:
                    os.killpg(int(entry.name), signal.SIGINT)
                except OSError:
                    pass
        if callable(previous):
            previous(signum, frame)
        else:
            raise KeyboardInterrupt

    signal.signal(signal.SIGINT, forward)


def _set_priority(nice: int, loop: bool = False) -> None:
    """
    Set this thread's scheduling, where permitted (lowering a nice value needs root).

    :param nice: the nice value wanted (under SCHED_OTHER)
    :param loop: SCHED_RR at LOOP_PRIORITY instead
    """
    try:
        if loop:
            os.sched_setscheduler(0, os.SCHED_RR, os.sched_param(LOOP_PRIORITY))
            return
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    except OSError:
        pass
    try:
        os.setpriority(os.PRIO_PROCESS, 0, nice)
    except OSError:
        pass


@pytest.hookimpl(tryfirst=True)
def pytest_runtest_setup(item):
    """
    Run a lane's test under SCHED_RR and any other at its tier's priority.

    The rest of the real-time tier runs at the default priority, the other tiers at
    NICE_SIM_TIME. Set before the test's fixtures start their processes and threads,
    which inherit it.

    :param item: the test about to run
    """
    realtime = MODULE_TIER.get(item.path.stem) == 'realtime'
    _set_priority(0 if realtime else NICE_SIM_TIME, loop=item.path.stem in LANES)


def _group(item) -> str:
    """Return a test's xdist group: its lane, its module, or in a SPLIT module its class."""
    if item.path.stem in LANES:
        return LANES[item.path.stem]
    if item.path.stem not in SPLIT:
        return item.path.stem
    return item.nodeid if item.cls is None else item.nodeid.rsplit('::', 1)[0]


def pytest_ignore_collect(collection_path, config):
    """
    Leave the other tiers' modules uncollected when only the core tier runs (``-m core``).

    Their imports need what the core tier does not install (tf2_msgs is built by
    ``make test``'s tf2-msgs step, with a C toolchain).

    :param collection_path: a path pytest would collect
    :param config: the pytest configuration (its ``-m``)
    :returns: True to skip collecting it, None to let pytest decide
    """
    stem = collection_path.stem
    if config.getoption('markexpr') == 'core' and collection_path.suffix == '.py' and \
            stem.startswith('test_') and MODULE_TIER.get(stem, 'core') != 'core':
        return True
    return None


@pytest.hookimpl(tryfirst=True)
def pytest_collection_modifyitems(config, items):
    """
    Mark every collected test with its module's tier and needs, before `-m` deselects.

    Also give each its xdist group and sort the groups longest first (stable otherwise).

    :param config: the pytest configuration (unused)
    :param items: the collected tests, marked and ordered in place
    :raises pytest.UsageError: when a test module has no tier in TIERS
    """
    unmapped = set()
    present = {item.path.stem for item in items}
    for item in items:
        module = item.path.stem
        tier = MODULE_TIER.get(module)
        if tier is None:
            unmapped.add(module)
            continue
        item.add_marker(getattr(pytest.mark, tier))
        for need, modules in NEEDS.items():
            if module in modules:
                item.add_marker(getattr(pytest.mark, need))
        item.add_marker(pytest.mark.xdist_group(_group(item)))
    if unmapped:
        raise pytest.UsageError(
            'test module(s) without a tier: {}; add each to TIERS in test/conftest.py'.format(
                ', '.join(sorted(unmapped))))
    cost, first = {}, {}
    for index, item in enumerate(items):
        group = _group(item)
        if group not in first:  # a lane costs the sum of its modules
            first[group] = index
            members = [module for module, lane in LANES.items()
                       if lane == group and module in present] or [item.path.stem]
            cost[group] = sum(COST.get(module, 0) for module in members)
    items.sort(key=lambda item: (-cost[_group(item)], first[_group(item)]))


def _node_builder(node_class, domain_offset: int):
    """
    Build nodes of one class on a private context (no spinning: methods are called).

    :param node_class: the node class (takes ``context`` and ``parameter_overrides``)
    :param domain_offset: graph_helpers.domain_id offset of the private domain
    :returns: a generator: yields a builder taking parameter overrides as keywords, then
        destroys every node built and shuts the context down
    """
    import rclpy  # here, not at the top: the core tier needs no rclpy
    from rclpy.context import Context
    from rclpy.parameter import Parameter

    from graph_helpers import domain_id

    context = Context()
    rclpy.init(context=context, domain_id=domain_id(domain_offset))
    nodes = []

    def build(**parameters):
        overrides = [Parameter(name, value=value) for name, value in parameters.items()]
        node = node_class(context=context, parameter_overrides=overrides)
        nodes.append(node)
        return node

    yield build
    for node in nodes:
        node.destroy_node()
    rclpy.try_shutdown(context=context)


@pytest.fixture
def make_plant(request):
    """
    Build SimPlant nodes on a private context (no spinning: methods are called).

    The module's ``PLANT_DOMAIN_OFFSET`` picks the private domain (graph_helpers.domain_id).

    :param request: pytest's request (the module asking)
    :returns: a builder taking parameter overrides as keywords
    """
    from wmr_backstepping.nodes.sim_plant import SimPlant
    yield from _node_builder(SimPlant, request.module.PLANT_DOMAIN_OFFSET)


@pytest.fixture
def make_recorder():
    """Build recorder nodes on a private context (no spinning: methods are called)."""
    from wmr_backstepping.nodes.recorder import Recorder
    yield from _node_builder(Recorder, 108)


@pytest.fixture
def make_excitation():
    """
    Build excitation nodes on a private context; what each publishes is kept in ``sent``.

    :returns: a builder taking parameter overrides as keywords; each node's ``sent`` holds
        (stamp [s], u_ref [m/s], w_ref [rad/s]) per cmd_vel
    """
    from wmr_backstepping.messages.conversions import to_seconds
    from wmr_backstepping.nodes.excitation import ExcitationNode

    builder = _node_builder(ExcitationNode, 70)
    build_node = next(builder)

    def build(**parameters):
        node = build_node(**parameters)
        node.sent = []
        node.publisher.publish = lambda msg: node.sent.append(
            (to_seconds(msg.header.stamp), msg.twist.linear.x, msg.twist.angular.z))
        return node

    yield build
    next(builder, None)


@pytest.fixture
def keep_figure(monkeypatch):
    """
    Keep the figure a module saves, drawn, for the test to inspect.

    :param monkeypatch: pytest's monkeypatch
    :returns: a function taking the module whose ``save_figure`` to replace, returning a
        dict whose ``figure`` is set once the module saves one
    """
    def capture(module) -> dict:
        drawn = {}

        def keep(pyplot, figure, path):
            figure.tight_layout()
            figure.canvas.draw()
            drawn['figure'] = figure
            figure.savefig(str(path), dpi=120)

        monkeypatch.setattr(module, 'save_figure', keep)
        return drawn

    return capture


def _cpu_seconds() -> float:
    """Return the CPU seconds of this process and of the processes it has waited for."""
    used = 0.0
    for who in (resource.RUSAGE_SELF, resource.RUSAGE_CHILDREN):
        usage = resource.getrusage(who)
        used += usage.ru_utime + usage.ru_stime
    return used


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_protocol(item, nextitem):
    """
    Record each test's CPU and wall seconds when WMR_CPU_RECORD names a file (its costs).

    A test's figure includes its fixtures' setup and teardown run with it and the processes
    it started and waited for (their children too, when they waited for them).

    :param item: the test run
    :param nextitem: the test after it (unused)
    """
    record = os.environ.get('WMR_CPU_RECORD')
    before = _cpu_seconds() if record else 0.0
    started = time.monotonic()
    yield
    if record:
        with open(record, 'a', encoding='utf-8') as out:
            out.write(json.dumps({'test': item.nodeid,
                                  'cpu_s': round(_cpu_seconds() - before, 2),
                                  'wall_s': round(time.monotonic() - started, 2)}) + '\n')
