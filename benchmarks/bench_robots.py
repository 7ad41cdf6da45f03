"""
Benchmark: lock-step speed against the number of robots sharing one plant.

``python benchmarks/bench_robots.py [--duration S] [--robots 1 2 4 8]`` runs the lock-step
paper scenario (``config/paper_circle.yaml`` of this source tree) through
``wmr_launch sim --robots N`` (one ``sim_plant`` simulating N robots under one ``/clock``,
three controller processes per robot) and prints, from the plant's statistics file, the
real-time factor, the robot-steps per second (robots x control periods simulated per wall
second) and the ``odom -> cmd_vel`` latency (p50, p99) as a table. It measures; it asserts
nothing. Each run gets its own ROS_DOMAIN_ID and the launcher stops every process it
started.
"""

import argparse
import json
import os
from pathlib import Path
import subprocess
import sys
import tempfile
import time

#: The source tree whose nodes and configuration are measured.
ROOT = Path(__file__).resolve().parent.parent

#: Domain ids 224-231: above the test suite's (1-201), valid for Fast DDS ports (<= 232);
#: bench_graph.py's range too, so run one benchmark at a time.
FIRST_DOMAIN = 224


def run(robots: int, duration: float, domain: int) -> dict:
    """
    Run the scenario with ``robots`` robots and return the plant's statistics.

    :param robots: how many robots
    :param duration: simulated time [s]
    :param domain: ROS_DOMAIN_ID of the run
    :returns: the statistics (with the launcher's wall time ``launcher_wall_s``), or
        ``{'error': ...}`` when the run failed
    """
    env = dict(os.environ)
    env['ROS_DOMAIN_ID'] = str(domain)
    env['PYTHONPATH'] = os.pathsep.join([str(ROOT)] + [p for p in [env.get('PYTHONPATH')] if p])
    with tempfile.TemporaryDirectory(prefix='bench_robots_') as folder:
        stats_file = os.path.join(folder, 'stats.json')
        argv = [sys.executable, '-m', 'wmr_backstepping.tools.launcher', 'sim', '--robots',
                str(robots), '--duration', str(duration),
                '--params', str(ROOT / 'config' / 'paper_circle.yaml'),
                '--set', 'sim_plant:stats_file:={}'.format(stats_file)]
        start = time.monotonic()
        result = subprocess.run(argv, env=env, cwd=folder, stdout=subprocess.PIPE,
                                stderr=subprocess.STDOUT, text=True,
                                timeout=duration * 20 * robots + 120)
        wall = time.monotonic() - start
        if result.returncode != 0 or not os.path.exists(stats_file):
            return {'error': 'exit status {}: {}'.format(result.returncode,
                                                         result.stdout[-500:])}
        with open(stats_file, encoding='utf-8') as stream:
            stats = json.load(stream)
    stats['launcher_wall_s'] = wall
    return stats


def table(rows: list) -> str:
    """
    Format the results.

    :param rows: (robots, statistics) pairs
    :returns: the table, one line per run
    """
    lines = ['{:>6} {:>9} {:>8} {:>10} {:>16} {:>9} {:>9} {:>9}'.format(
        'robots', 'simulated', 'wall', 'real-time', 'robot-steps/s', 'p50', 'p99',
        'timeouts'),
        '{:>6} {:>9} {:>8} {:>10} {:>16} {:>9} {:>9} {:>9}'.format(
        '', '[s]', '[s]', 'factor', '', '[ms]', '[ms]', '')]
    for robots, stats in rows:
        if 'error' in stats:
            lines.append('{:>6} failed: {}'.format(robots, stats['error']))
            continue
        latency = stats['odom_to_cmd_vel']
        lines.append('{:>6} {:>9.1f} {:>8.1f} {:>10.2f} {:>16.0f} {:>9.2f} {:>9.2f} {:>9}'.format(
            robots, stats['simulated_s'], stats['wall_s'], stats['real_time_factor'],
            stats['robot_steps_per_s'], latency.get('p50_ms', 0.0), latency.get('p99_ms', 0.0),
            stats['lock_step_timeouts']))
    return '\n'.join(lines)


def main() -> None:
    """Run the benchmark and print the table."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--duration', type=float, default=10.0, help='simulated time [s]')
    parser.add_argument('--robots', type=int, nargs='+', default=[1, 2, 4, 8],
                        help='robot counts to measure')
    options = parser.parse_args()
    rows = []
    for index, robots in enumerate(options.robots):
        stats = run(robots, options.duration, FIRST_DOMAIN + index)
        rows.append((robots, stats))
        print('{} robot(s): done'.format(robots), file=sys.stderr, flush=True)
    print('lock-step paper scenario, {:g} s simulated, {} cores'.format(
        options.duration, os.cpu_count()))
    print(table(rows))


if __name__ == '__main__':
    main()
