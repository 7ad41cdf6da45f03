"""
Benchmark: lock-step speed against the number of robots sharing one plant, beside its floor.

``python benchmarks/bench_robots.py [--duration S] [--runs R] [--robots 1,2,4,8]`` runs, for
each robot count N, the lock-step paper scenario (``config/paper_circle.yaml`` of this
source tree) through ``wmr_launch sim --robots N`` (one ``sim_plant`` simulating N robots
under one ``/clock``, three controller processes per robot in ``/robotK``) and, alternately
in the same invocation, its floor: ``bare_chain.py --robots N`` (the same 3 N + 1
processes, topics, message types, QoS, rates, events executor and handshake with no
computation). Which of the two goes first alternates from pair to pair. It prints each
run's real-time factor, robot-steps per second (robots x control periods simulated per
wall second) and ``odom -> cmd_vel`` latency from the plants' statistics, then a table of
the medians per N: graph and floor side by side with the ratio of their real-time factors.
It measures; it asserts nothing. Every process group gets its own ROS_DOMAIN_ID (202-232)
and is stopped (process group) at the end.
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
from typing import Dict, List

import bare_chain
from bench_graph import source_environment

#: The source tree whose nodes and configuration are measured.
ROOT = Path(__file__).resolve().parent.parent

#: Domain ids 202-232: above the test suite's (1-201), still valid for Fast DDS ports;
#: bench_graph.py's range too, so run one benchmark at a time.
FIRST_DOMAIN = 202
DOMAINS = 31

KINDS = ('graph', 'floor')


def graph_run(robots: int, duration: float, domain: int) -> dict:
    """
    Run the scenario with ``robots`` robots through the node processes in lock-step.

    :param robots: how many robots
    :param duration: simulated time [s]
    :param domain: ROS_DOMAIN_ID of the run
    :returns: the plant's statistics
    :raises RuntimeError: the graph failed or took too long
    """
    from wmr_backstepping.tools.launcher import stop_all

    with tempfile.TemporaryDirectory(prefix='bench_robots_') as folder:
        stats_file = os.path.join(folder, 'stats.json')
        argv = [sys.executable, '-m', 'wmr_backstepping.tools.launcher', 'sim', '--robots',
                str(robots), '--duration', str(duration),
                '--params', str(ROOT / 'config' / 'paper_circle.yaml'),
                '--set', 'sim_plant:stats_file:={}'.format(stats_file)]
        log_path = os.path.join(folder, 'launcher.log')
        status = None
        # The launcher in its own session: it stops its nodes on SIGINT (stop_all), and
        # stop_all stops it (and whatever it left) however this script ends.
        with open(log_path, 'w', encoding='utf-8') as log:
            launcher = subprocess.Popen(argv, env=source_environment(domain), cwd=folder,
                                        stdout=log, stderr=subprocess.STDOUT,
                                        start_new_session=True)
            try:
                status = launcher.wait(timeout=duration * 20 * robots + 120)
            except subprocess.TimeoutExpired:
                pass
            finally:
                stop_all({'launcher': launcher}, grace=20.0)
        with open(log_path, encoding='utf-8') as stream:
            output = stream.read()
        if status != 0 or not os.path.exists(stats_file):
            raise RuntimeError('the graph {}: {}'.format(
                'timed out' if status is None else 'exited with status {}'.format(status),
                ' / '.join(output.strip().splitlines()[-3:])))
        with open(stats_file, encoding='utf-8') as stream:
            stats = json.load(stream)
    # The instants whose answer did not come (the plant's warnings), for the report.
    stats['timeout_instants'] = [float(t) for t in re.findall(
        r'no cmd_vel stamped ([0-9.]+) s within', output)]
    return stats


def floor_run(robots: int, duration: float, domain: int) -> dict:
    """
    Run the bare chain (``bare_chain.py``) of this source tree with ``robots`` robots.

    :param robots: how many robots
    :param duration: simulated time [s]
    :param domain: ROS_DOMAIN_ID of the run
    :returns: its plant's statistics
    """
    return bare_chain.run(duration, 'events', env=source_environment(domain), robots=robots)


def describe(stats: dict) -> str:
    """
    Format one run's statistics on one line.

    :param stats: a plant's statistics (or ``{'error': ...}``)
    :returns: the line
    """
    if 'error' in stats:
        return 'failed: ' + stats['error']
    latency = stats['odom_to_cmd_vel']
    return ('{:.1f} s simulated in {:5.2f} s: real-time factor {:.2f}, {:.0f} robot-steps/s; '
            'odom -> cmd_vel p50 {:.3f} ms, p99 {:.3f} ms, max {:.2f} ms ({} answers, {} '
            'timeouts)').format(
                stats['simulated_s'], stats['wall_s'], stats['real_time_factor'],
                stats['robot_steps_per_s'], latency.get('p50_ms', 0.0),
                latency.get('p99_ms', 0.0), latency.get('max_ms', 0.0),
                latency.get('count', 0), stats['lock_step_timeouts'])


def table(results: Dict[int, Dict[str, List[dict]]]) -> str:
    """
    Format the medians per robot count, graph beside floor.

    :param results: robots -> kind (``graph``, ``floor``) -> the runs' statistics
    :returns: the table (Markdown), one line per robot count
    """
    lines = ['| robots | graph RTF | floor RTF | graph / floor | graph robot-steps/s '
             '| floor robot-steps/s | graph p99 [ms] | floor p99 [ms] | timeouts graph, floor |',
             '|---|---|---|---|---|---|---|---|---|']
    for robots, kinds in results.items():
        good = {kind: [s for s in kinds[kind] if 'error' not in s] for kind in KINDS}

        def median(kind, pick, form):
            if not good[kind]:
                return 'failed'
            return form.format(statistics.median(pick(s) for s in good[kind]))

        rtf = {kind: median(kind, lambda s: s['real_time_factor'], '{:.2f}') for kind in KINDS}
        ratio = '-' if 'failed' in rtf.values() else '{:.2f}'.format(
            float(rtf['graph']) / float(rtf['floor']))
        steps = {kind: median(kind, lambda s: s['robot_steps_per_s'], '{:.0f}')
                 for kind in KINDS}
        p99 = {kind: median(kind, lambda s: s['odom_to_cmd_vel'].get('p99_ms', 0.0),
                            '{:.2f}') for kind in KINDS}
        timeouts = ', '.join(
            '+'.join(str(s['lock_step_timeouts']) for s in good[kind]) or '-' for kind in KINDS)
        lines.append('| {} | {} | {} | {} | {} | {} | {} | {} | {} |'.format(
            robots, rtf['graph'], rtf['floor'], ratio, steps['graph'], steps['floor'],
            p99['graph'], p99['floor'], timeouts))
    return '\n'.join(lines)


def robot_counts(text: str) -> List[int]:
    """
    Parse ``--robots``: robot counts separated by commas.

    :param text: e.g. ``1,2,4,8``
    :returns: the counts
    :raises argparse.ArgumentTypeError: not positive integers
    """
    try:
        counts = [int(part) for part in text.split(',') if part.strip()]
    except ValueError:
        counts = []
    if not counts or min(counts) < 1:
        raise argparse.ArgumentTypeError('expected positive integers separated by commas, '
                                         'got {!r}'.format(text))
    return counts


def main() -> None:
    """Run the benchmark and print the table."""
    parser = argparse.ArgumentParser(description=__doc__.strip().split('\n\n')[0])
    parser.add_argument('--duration', type=float, default=10.0,
                        help='simulated seconds of each run')
    parser.add_argument('--runs', type=int, default=1,
                        help='runs of the graph and of the floor each, per robot count')
    parser.add_argument('--robots', type=robot_counts, default=[1, 2, 4, 8],
                        help='robot counts to measure, separated by commas (default 1,2,4,8)')
    options = parser.parse_args()
    print('lock-step paper scenario, 200 Hz, executor events, {:g} s simulated, {} run(s) of '
          'graph and floor per robot count, alternating; {} cores, load average {:.2f}'.format(
              options.duration, options.runs, os.cpu_count(), os.getloadavg()[0]), flush=True)
    offset = os.getpid() % DOMAINS
    group = 0
    pair = 0
    results: Dict[int, Dict[str, List[dict]]] = {}
    for robots in options.robots:
        results[robots] = {kind: [] for kind in KINDS}
        for index in range(options.runs):
            # Alternate which one goes first, so that a drift of the machine hits both alike.
            order = KINDS if pair % 2 == 0 else KINDS[::-1]
            pair += 1
            for kind in order:
                domain = FIRST_DOMAIN + (offset + group) % DOMAINS
                group += 1
                try:
                    if kind == 'graph':
                        stats = graph_run(robots, options.duration, domain)
                    else:
                        stats = floor_run(robots, options.duration, domain)
                except RuntimeError as exc:
                    stats = {'error': str(exc)[-500:]}
                results[robots][kind].append(stats)
                line = '  {} robot(s), run {} {}: {}'.format(robots, index + 1, kind,
                                                             describe(stats))
                print(line, flush=True)
    print('median of {} run(s) each; load average {:.2f} at the end:'.format(
        options.runs, os.getloadavg()[0]))
    print(table(results))


if __name__ == '__main__':
    main()
