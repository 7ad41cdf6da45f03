"""
Benchmark: the four nodes in separate processes, and the core controllers' step time.

``python benchmarks/bench_graph.py [--duration S] [--runs N] [--executor E]`` prints the
lock-step real-time factor of the paper scenario, the latency from ``sim_plant`` publishing
``odom`` to receiving the answering ``cmd_vel`` (p50, p99, max), per executor of the nodes,
and the per-step compute time of each core controller. It measures; it asserts nothing
(tests check behaviour, not speed).
"""

import argparse
import json
import os
import subprocess
import sys
import tempfile
import timeit

from wmr_backstepping.core.dynamic import DynamicGains, make_controller, MODES
from wmr_backstepping.core.kinematic import KinematicController, KinematicGains
from wmr_backstepping.core.model import PRESETS, rk4_step, RobotParameters, RobotState


def core_step_times(repeat: int = 20000) -> dict:
    """
    Time one step of each core controller and of the plant model.

    :param repeat: steps timed per controller
    :returns: name -> microseconds per step
    """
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


NODES = ('trajectory_generator', 'kinematic_controller', 'dynamic_controller', 'sim_plant')


def graph_run(duration: float, executor: str) -> dict:
    """
    Run the paper scenario through the four node processes in lock-step.

    :param duration: simulated time [s]
    :param executor: executor of every node (``single_threaded`` or ``events``)
    :returns: the plant's timing statistics
    """
    with tempfile.TemporaryDirectory() as folder:
        stats = os.path.join(folder, 'stats.json')
        env = dict(os.environ)
        env.setdefault('ROS_DOMAIN_ID', str(1 + os.getpid() % 100))
        settings = ['--set', 'sim_plant:stats_file:=' + stats]
        for node in NODES:
            settings += ['--set', '{}:executor:={}'.format(node, executor)]
        subprocess.run([sys.executable, '-m', 'wmr_backstepping.tools.launcher', 'sim',
                        '--duration', str(duration)] + settings,
                       env=env, check=True, stdout=subprocess.DEVNULL, timeout=duration * 10)
        with open(stats, encoding='utf-8') as stream:
            return json.load(stream)


def main() -> None:
    """Print the figures."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--duration', type=float, default=30.0,
                        help='simulated seconds of the paper scenario')
    parser.add_argument('--runs', type=int, default=3,
                        help='graph runs per executor (this machine varies by +-25 %%)')
    parser.add_argument('--executor', choices=('events', 'single_threaded', 'both'),
                        default='both', help='executor of the four nodes')
    options = parser.parse_args()
    print('core step times (us):')
    for name, micro in core_step_times().items():
        print('  {:<44} {:8.1f}'.format(name, micro))
    executors = ('events', 'single_threaded') if options.executor == 'both' \
        else (options.executor,)
    for executor in executors:
        print('lock-step paper scenario, 4 processes, 200 Hz, executor {}:'.format(executor))
        factors = []
        for _ in range(options.runs):
            stats = graph_run(options.duration, executor)
            latency = stats['odom_to_cmd_vel']
            factors.append(stats['real_time_factor'])
            print('  {:.1f} s simulated in {:.1f} s: real-time factor {:.2f}; odom -> cmd_vel '
                  'p50 {:.2f} ms, p99 {:.2f} ms, max {:.2f} ms ({} steps, {} timeouts)'.format(
                      stats['simulated_s'], stats['wall_s'], stats['real_time_factor'],
                      latency['p50_ms'], latency['p99_ms'], latency['max_ms'],
                      latency['count'], stats['lock_step_timeouts']))
        print('  median real-time factor {:.2f}'.format(sorted(factors)[len(factors) // 2]))


if __name__ == '__main__':
    main()
