"""
Benchmark: the four nodes in separate processes, and the core controllers' step time.

``python benchmarks/bench_graph.py [--duration S]`` prints the lock-step real-time factor
of the paper scenario, the latency from ``sim_plant`` publishing ``odom`` to receiving the
answering ``cmd_vel`` (p50, p99, max) and the per-step compute time of each core
controller. It measures; it asserts nothing (tests check behaviour, not speed).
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


def graph_run(duration: float) -> dict:
    """
    Run the paper scenario through the four node processes in lock-step.

    :param duration: simulated time [s]
    :returns: the plant's timing statistics
    """
    with tempfile.TemporaryDirectory() as folder:
        stats = os.path.join(folder, 'stats.json')
        env = dict(os.environ)
        env.setdefault('ROS_DOMAIN_ID', str(1 + os.getpid() % 100))
        subprocess.run([sys.executable, '-m', 'wmr_backstepping.tools.launcher', 'sim',
                        '--duration', str(duration), '--set',
                        'sim_plant:stats_file:=' + stats],
                       env=env, check=True, stdout=subprocess.DEVNULL, timeout=duration * 10)
        with open(stats, encoding='utf-8') as stream:
            return json.load(stream)


def main() -> None:
    """Print the figures."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--duration', type=float, default=30.0,
                        help='simulated seconds of the paper scenario')
    options = parser.parse_args()
    print('core step times (us):')
    for name, micro in core_step_times().items():
        print('  {:<44} {:8.1f}'.format(name, micro))
    stats = graph_run(options.duration)
    latency = stats['odom_to_cmd_vel']
    print('lock-step paper scenario, 4 processes, 200 Hz:')
    print('  simulated {:.1f} s in {:.1f} s wall: real-time factor {:.2f}'.format(
        stats['simulated_s'], stats['wall_s'], stats['real_time_factor']))
    print('  odom -> cmd_vel latency: p50 {:.2f} ms, p99 {:.2f} ms, max {:.2f} ms '
          '({} steps, {} timeouts)'.format(
              latency['p50_ms'], latency['p99_ms'], latency['max_ms'], latency['count'],
              stats['lock_step_timeouts']))


if __name__ == '__main__':
    main()
