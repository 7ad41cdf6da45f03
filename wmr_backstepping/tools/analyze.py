"""
Analyse a recorded run: ``analyze BAG [--out DIR] [--params FILE] [--onset S]``.

Reads a rosbag2 MCAP bag (ours or one written by ``ros2 bag record``), rebuilds the time
series of the topic contract and writes the paper's figures as PNG (trajectory, distance
error, velocities, commands, force estimate), ``metrics.json`` and ``summary.md``, with
the metrics of :mod:`wmr_backstepping.core.metrics`. No rclpy needed. How the series,
the distance error and the onset are obtained: :mod:`wmr_backstepping.analysis.series`
and :mod:`wmr_backstepping.analysis.metrics`. A missing topic is named (stderr and
summary) and whatever does not need it is still drawn.
"""

import argparse
from pathlib import Path
import sys
from typing import List, Optional

from wmr_backstepping.analysis.metrics import settings_from_parameters
from wmr_backstepping.analysis.report import analyze
from wmr_backstepping.bag.schema import BagError
from wmr_backstepping.config.parameters import ConfigError


def main(args: Optional[List[str]] = None) -> int:
    """
    Run the command line.

    :param args: arguments (``sys.argv[1:]`` when None)
    :returns: 0 when something was drawn, 1 when the bag holds none of the contract's
        topics (explained), 2 for an unreadable bag or parameter file
    """
    parser = argparse.ArgumentParser(prog='analyze', description=__doc__.split('\n\n')[0])
    parser.add_argument('bag', help='bag folder or .mcap file')
    parser.add_argument('--out', help='output folder (default: <bag>_analysis)')
    parser.add_argument('--params', default='paper_circle.yaml',
                        help='parameter file giving a and the fallback disturbance onset '
                        '(default: paper_circle.yaml)')
    parser.add_argument('--onset', type=float,
                        help='disturbance instant [s] when the bag has no disturbance topic')
    options = parser.parse_args(args)
    out = Path(options.out) if options.out else Path(str(Path(options.bag)) + '_analysis')
    try:
        settings = settings_from_parameters(options.params, options.onset)
        result = analyze(options.bag, out, settings)
    except (BagError, ConfigError, OSError) as exc:
        print('analyze: error: {}'.format(exc), file=sys.stderr)
        return 2
    for line in result['problems']:
        print('analyze: {}'.format(line), file=sys.stderr)
    for path in result['figures']:
        print('wrote {}'.format(path))
    print('wrote {} and {}'.format(out / 'metrics.json', out / 'summary.md'))
    if not result['figures']:
        print('analyze: nothing to draw: the bag holds none of the topics odom, reference, '
              'velocity_reference, cmd_vel, force_estimate, disturbance', file=sys.stderr)
        return 1
    return 0


if __name__ == '__main__':
    sys.exit(main())
