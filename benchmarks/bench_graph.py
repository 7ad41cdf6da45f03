"""
Benchmark: the four nodes in separate processes against their floor, and the core step time.

``python benchmarks/bench_graph.py [--duration S] [--runs N] [--executor E]`` runs the
lock-step paper scenario (``config/paper_circle.yaml`` of this source tree) through the
four node processes and, alternately in the same invocation, the bare chain
(``bare_chain.py``: the same processes, topics, message types, QoS, rates, executor and
handshake with no computation, the floor of the topic contract on this machine). It prints
each run's real-time factor and ``odom -> cmd_vel`` latency (p50, p99, max, from the
plants' statistics), the medians of both side by side with the ratio graph / floor, and the
per-step compute time of each core controller. It measures; it asserts nothing (tests check
behaviour, not speed). Every process group gets its own ROS_DOMAIN_ID and is stopped
(process group) at the end.
"""

import argparse
import json
import os
from pathlib import Path
import re
import statistics
import subprocess
import sys
import tempfile
import timeit

import bare_chain

#: The source tree whose nodes and configuration are measured.
ROOT = Path(__file__).resolve().parent.parent

NODES = ('trajectory_generator', 'kinematic_controller', 'dynamic_controller', 'sim_plant')

#: Domain ids 202-232: above the test suite's (1-201), still valid for Fast DDS ports.
FIRST_DOMAIN = 202
DOMAINS = 31

#: The target of the graph's real-time factor, as a fraction of the floor's.
TARGET_RATIO = 0.85


def core_step_times(repeat: int = 20000) -> dict:
    """
    Time one step of each core controller and of the plant model.

    :param repeat: steps timed per controller
    :returns: name -> microseconds per step
    """
    from wmr_backstepping.core.dynamic import DynamicGains, make_controller, MODES
    from wmr_backstepping.core.kinematic import KinematicController, KinematicGains
    from wmr_backstepping.core.model import PRESETS, rk4_step, RobotParameters, RobotState

    results = {}
    dynamics = PRESETS['pioneer3dx_laser']
    for mode in MODES:
        controller = make_controller(mode, dynamics, DynamicGains())
        seconds = min(timeit.repeat(lambda: controller.step((0.3, 0.15), (0.29, 0.16), 0.005),
                                    number=repeat, repeat=3))
        results['velocity loop: ' + mode] = seconds / repeat * 1e6
    kinematic = KinematicController(KinematicGains())
    seconds = min(timeit.repeat(
        lambda: kinematic.compute(2.0, 0.1, 1.5, (2.0, 0.3), (-0.05, 0.3)),
        number=repeat, repeat=3))
    results['kinematic controller'] = seconds / repeat * 1e6
    robot = RobotParameters(dynamics)
    state = RobotState(1.0, 1.0, 0.3, 0.3, 0.1)
    seconds = min(timeit.repeat(lambda: rk4_step(robot, state, (0.3, 0.1), 0.001),
                                number=repeat, repeat=3))
    results['plant RK4 step (1 ms)'] = seconds / repeat * 1e6
    return results


def source_environment(domain: int) -> dict:
    """
    Return the environment of one process group: this source tree, its own domain.

    :param domain: ROS_DOMAIN_ID
    :returns: the environment
    """
    env = dict(os.environ)
    env['PYTHONPATH'] = os.pathsep.join(
        [str(ROOT)] + [p for p in env.get('PYTHONPATH', '').split(os.pathsep) if p])
    env['ROS_DOMAIN_ID'] = str(domain)
    return env


def graph_run(duration: float, executor: str, domain: int,
              params: str = 'paper_circle.yaml', settings: tuple = ()) -> dict:
    """
    Run a scenario (the paper's) through the four node processes in lock-step.

    :param duration: simulated time [s]
    :param executor: executor of every node (``single_threaded`` or ``events``)
    :param domain: ROS_DOMAIN_ID of the run
    :param params: the scenario file of this source tree's ``config/``
    :param settings: more ``wmr_launch`` arguments
    :returns: the plant's timing statistics
    :raises RuntimeError: the graph failed
    """
    from wmr_backstepping.tools.launcher import stop_all

    with tempfile.TemporaryDirectory() as folder:
        stats = os.path.join(folder, 'stats.json')
        settings = list(settings) + ['--set', 'sim_plant:stats_file:=' + stats]
        for node in NODES:
            settings += ['--set', '{}:executor:={}'.format(node, executor)]
        # The launcher in its own session: it stops its nodes on SIGINT (stop_all), and
        # stop_all stops it (and whatever it left) however this script ends.
        log_path = os.path.join(folder, 'launcher.log')
        with open(log_path, 'w', encoding='utf-8') as log:
            launcher = subprocess.Popen(
                [sys.executable, '-m', 'wmr_backstepping.tools.launcher', 'sim',
                 '--params', str(ROOT / 'config' / params),
                 '--duration', str(duration)] + settings,
                env=source_environment(domain), stdout=log, stderr=subprocess.STDOUT,
                start_new_session=True)
            try:
                status = launcher.wait(timeout=duration * 10 + 60)
            finally:
                stop_all({'launcher': launcher}, grace=20.0)
        with open(log_path, encoding='utf-8') as stream:
            output = stream.read()
        if status != 0:
            raise RuntimeError('the graph exited with status {}: {}'.format(
                status, ' / '.join(output.strip().splitlines()[-3:])))
        with open(stats, encoding='utf-8') as stream:
            result = json.load(stream)
        # The instants whose answer did not come (the plant's warnings), for the report.
        result['timeout_instants'] = [float(t) for t in re.findall(
            r'no cmd_vel stamped ([0-9.]+) s within', output)]
        return result


def floor_run(duration: float, executor: str, domain: int) -> dict:
    """
    Run the bare chain (``bare_chain.py``) of this source tree.

    :param duration: simulated time [s]
    :param executor: executor of every process
    :param domain: ROS_DOMAIN_ID of the run
    :returns: its plant's timing statistics
    """
    return bare_chain.run(duration, executor, env=source_environment(domain))


def steady_factor(stats: dict) -> float:
    """
    Return the real-time factor once the loop runs (from the first answered odom).

    :param stats: a plant's statistics
    :returns: the real-time factor without the start-up, where the graph still connects
    """
    return stats['steady_real_time_factor']


def describe(stats: dict) -> str:
    """
    Format one run's statistics on one line.

    :param stats: a plant's statistics
    :returns: the line
    """
    latency = stats['odom_to_cmd_vel']
    line = ('{:.1f} s simulated in {:5.2f} s: real-time factor {:.2f}; odom -> cmd_vel '
            'p50 {:.3f} ms, p99 {:.3f} ms, max {:.2f} ms ({} steps, {} timeouts').format(
                stats['simulated_s'], stats['wall_s'], stats['real_time_factor'],
                latency['p50_ms'], latency['p99_ms'], latency['max_ms'], latency['count'],
                stats['lock_step_timeouts'])
    return line + '; once running x{:.2f})'.format(steady_factor(stats))


def compare(duration: float, runs: int, executor: str, first_domain: int) -> None:
    """
    Run the graph and the bare chain alternately and print both side by side.

    :param duration: simulated time per run [s]
    :param runs: runs of each
    :param executor: executor of every process of both
    :param first_domain: offset of the runs' ROS_DOMAIN_IDs in 202-232
    """
    print('lock-step paper scenario, 4 processes, 200 Hz, executor {}, {:g} s simulated, '
          '{} runs of each, alternating:'.format(executor, duration, runs), flush=True)
    results = {'graph': [], 'floor': []}
    group = 0
    for index in range(runs):
        # Alternate which one goes first, so that a drift of the machine hits both alike.
        order = ('graph', 'floor') if index % 2 == 0 else ('floor', 'graph')
        for kind in order:
            domain = FIRST_DOMAIN + (first_domain + group) % DOMAINS
            group += 1
            if kind == 'graph':
                stats = graph_run(duration, executor, domain)
            else:
                stats = floor_run(duration, executor, domain)
            results[kind].append(stats)
            print('  run {} {}: {}'.format(index + 1, kind, describe(stats)), flush=True)

    def median(kind, pick):
        return statistics.median(pick(stats) for stats in results[kind])

    rows = (('real-time factor', lambda s: s['real_time_factor'], '{:8.2f}'),
            ('  once running', steady_factor, '{:8.2f}'),
            ('odom -> cmd_vel p50 [ms]', lambda s: s['odom_to_cmd_vel']['p50_ms'], '{:8.3f}'),
            ('odom -> cmd_vel p99 [ms]', lambda s: s['odom_to_cmd_vel']['p99_ms'], '{:8.3f}'))
    heading = 'median of {} runs'.format(runs)
    print('    {:<30}{:>8}{:>8}{:>13}'.format(heading, 'graph', 'floor', 'graph/floor'))
    for label, pick, form in rows:
        graph, floor = median('graph', pick), median('floor', pick)
        print('    {:<30}{}{}{:>13}'.format(label, form.format(graph), form.format(floor),
                                            '{:.2f}'.format(graph / floor)))
    for label, pick in (('', rows[0][1]), (', once running', steady_factor)):
        ratios = [pick(g) / pick(f) for g, f in zip(results['graph'], results['floor'])]
        ratio = median('graph', pick) / median('floor', pick)
        print('  real-time factor graph / floor{}: {:.2f} (medians; per run pair {}), target '
              '>= {:.2f}: {}'.format(label, ratio, ' '.join('{:.2f}'.format(r) for r in ratios),
                                     TARGET_RATIO, 'met' if ratio >= TARGET_RATIO else 'NOT met'),
              flush=True)


def main() -> None:
    """Print the figures."""
    parser = argparse.ArgumentParser(description=__doc__.strip().split('\n\n')[0])
    parser.add_argument('--duration', type=float, default=30.0,
                        help='simulated seconds of each run')
    parser.add_argument('--runs', type=int, default=3,
                        help='runs of the graph and of the bare chain each (this machine '
                        'varies by +-25 %%: they alternate)')
    parser.add_argument('--executor', choices=('events', 'single_threaded', 'both'),
                        default='events', help='executor of every process (default: the '
                        "scenario files' events)")
    parser.add_argument('--no-core', action='store_true', help='skip the core step times')
    options = parser.parse_args()
    if not options.no_core:
        print('core step times (us):')
        for name, micro in core_step_times().items():
            print('  {:<44} {:8.1f}'.format(name, micro))
    executors = ('events', 'single_threaded') if options.executor == 'both' \
        else (options.executor,)
    offset = os.getpid() % DOMAINS
    for number, executor in enumerate(executors):
        compare(options.duration, options.runs, executor, offset + number * 2 * options.runs)


if __name__ == '__main__':
    main()
