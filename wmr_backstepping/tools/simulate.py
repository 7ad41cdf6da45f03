"""
Run a scenario in the pure-Python closed-loop simulator and print its metrics.

``simulate [paper_circle.yaml] [--mode MODE] [--json FILE]``: the file is a ROS 2
parameter file (a path, or a name in the package's ``config/``). A refused scenario (a bad
value, or gains the start-up check refuses) ends with one line and status 2, a closed loop
that diverges anyway with one line and status 1.
"""

import argparse
import json
import sys
import time
from typing import List, Optional

from wmr_backstepping.config.parameters import ConfigError
from wmr_backstepping.config.scenario import load_scenario
from wmr_backstepping.core.dynamic import MODES
from wmr_backstepping.core.metrics import run_summary, summary_lines
from wmr_backstepping.runtime.plant import PlantDiverged
from wmr_backstepping.runtime.simulator import simulate


def main(args: Optional[List[str]] = None) -> int:
    """
    Run the command line.

    :param args: arguments (``sys.argv[1:]`` when None)
    :returns: exit status: 0, 1 when the closed loop diverged, 2 for a refused scenario
    """
    parser = argparse.ArgumentParser(prog='simulate', description=__doc__.split('\n\n')[0])
    parser.add_argument('scenario', nargs='?', default='paper_circle.yaml',
                        help='ROS 2 parameter file (default: paper_circle.yaml)')
    parser.add_argument('--mode', choices=MODES, help='override the controller mode')
    parser.add_argument('--duration', type=float, help='override the duration [s]')
    parser.add_argument('--json', metavar='FILE', help='also write the metrics as JSON')
    options = parser.parse_args(args)
    try:
        scenario = load_scenario(options.scenario)
        if options.mode:
            scenario.mode = options.mode
        if options.duration:
            scenario.duration = options.duration
        started = time.perf_counter()
        result = simulate(scenario)
    except (ConfigError, ValueError) as exc:
        print('simulate: error: {}'.format(exc), file=sys.stderr)
        return 2
    except PlantDiverged as exc:
        print('simulate: error: {} ({} mode): the closed loop diverged'.format(
            exc, scenario.mode), file=sys.stderr)
        return 1
    elapsed = time.perf_counter() - started
    summary = run_summary(
        result['t'], result.distance_error, result.disturbance_onset, result['force_hat'],
        result['torque_hat'], result['force'], result['torque'], result['u_ref'],
        result['w_ref'])
    summary['mode'] = scenario.mode
    print('{} ({} mode, {:g} s simulated in {:.1f} s):'.format(
        options.scenario, scenario.mode, scenario.duration, elapsed))
    print('\n'.join(summary_lines(summary)))
    if options.json:
        with open(options.json, 'w', encoding='utf-8') as stream:
            json.dump(summary, stream, indent=2)
    return 0


if __name__ == '__main__':
    sys.exit(main())
