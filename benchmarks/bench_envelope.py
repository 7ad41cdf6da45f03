"""
The loop's envelope over a link: bandwidth x loss x delay -> tracking, latency, stops.

``sudo .venv/bin/python benchmarks/bench_envelope.py [--duration S] [--rates R ...]
[--losses L ...] [--delays D ...]``: runs config/hardware.yaml's circle (with
config/wifi_qos.yaml, the profile for a lossy link) split across the two hosts of
:mod:`wmr_backstepping.testing.netlab`, the link shaped each way by a token bucket (``tbf``,
a 500 ms queue, as a Wi-Fi link's) at each rate, with each loss (iptables, each way) and each
added one-way delay (the userspace relay), and prints per case: the RMS of the distance error
over the last 15 s, the bridge's odom -> cmd_vel p99, its supervision stops and the time the
robot stood, what crossed the link each way, and the farthest the robot's tracked point went
from the path once within the 0.5 m corridor (it must never leave it). Results:
docs/performance.md, "The loop's envelope".
"""

import argparse
import os
from pathlib import Path
import sys
import tempfile

from wmr_backstepping.config.resources import find_config
from wmr_backstepping.testing.netlab import TwoHosts
from wmr_backstepping.tools.split_run import CONVERGED, split_run

#: The corridor around the path [m] (the issue's and the manual's figure).
CORRIDOR = 0.5


def _row(run) -> tuple:
    """Return a case's figures: RMS [mm], p99, stops, stood [s], kbit/s each way, corridor."""
    stops, stood = run.stops()
    rates = run.link_rates()
    try:
        p99 = '{:.0f}'.format(run.loop()['p99'])
    except ValueError:  # no odometry answered at all
        p99 = 'none'
    return (1e3 * run.late_rms(), p99, stops, stood, rates['robot_to_pc'], rates['pc_to_robot'],
            run.corridor(CORRIDOR, since=CONVERGED))


def main() -> int:
    """Run every case and print the table."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--duration', type=float, default=40.0, help='each run [s]')
    parser.add_argument('--rates', nargs='+', default=['256kbit', '1mbit', '10mbit'],
                        help="tc rates ('none': unshaped)")
    parser.add_argument('--losses', nargs='+', type=float, default=[0.0, 0.05, 0.2])
    parser.add_argument('--delays', nargs='+', type=float, default=[0.0, 0.05, 0.3],
                        help='added one-way delay [s]')
    options = parser.parse_args()
    env = dict(os.environ, ROS_DOMAIN_ID=str(1 + (os.getpid() * 7 + 53) % 100))
    profile = str(find_config('wifi_qos.yaml'))
    header = ('| rate | loss | delay | RMS last 15 s [mm] | p99 [ms] | stops | stood [s] '
              '| robot->pc [kbit/s] | pc->robot [kbit/s] | farthest from path [m] |')
    print(header)
    print('|---' * (header.count('|') - 1) + '|')
    left = 0
    for rate in options.rates:
        for loss in options.losses:
            for delay in options.delays:
                link = {'link': 'relay', 'delay': delay} if delay > 0.0 else {}
                with TwoHosts(**link) as lab, \
                        tempfile.TemporaryDirectory(prefix='bench_env_') as folder:
                    if rate != 'none':
                        lab.set_rate(rate)
                    lab.set_loss(loss)
                    run = split_run(lab, Path(folder), env, options.duration,
                                    extra_params=[profile])
                    try:
                        row = _row(run)
                    except (ValueError, KeyError, IndexError) as exc:  # nothing to measure
                        row = None
                        print('| {} | {:.0f} % | {:.0f} ms | run not measurable: {} |'.format(
                            rate, 100 * loss, 1e3 * delay, exc), flush=True)
                if row is None:
                    continue
                excursion = row[-1]
                if excursion is not None and excursion > CORRIDOR:
                    left += 1
                print('| {} | {:.0f} % | {:.0f} ms | {:.1f} | {} | {} | {:.1f} | {:.0f} | {:.0f} '
                      '| {} |'.format(
                          rate, 100 * loss, 1e3 * delay, *row[:-1],
                          'never on it' if excursion is None else '{:.2f}'.format(excursion)),
                      flush=True)
    print('cases that left the corridor once within it: {}'.format(left))
    return 0 if left == 0 else 1


if __name__ == '__main__':
    sys.exit(main())
