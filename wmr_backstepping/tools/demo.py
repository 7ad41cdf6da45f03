"""
Run the paper's experiment end to end: ``demo [--params FILE] [--out DIR] [--duration S]``.

Starts the four nodes and the ``recorder`` as separate processes (lock-step, simulated
time), records every contract topic into ``<out>/bag``, then analyses the bag into
``<out>/figures/``, ``<out>/metrics.json`` and ``<out>/summary.md``. The plant logs a
progress line every 10 s of simulated time. The lock-step graph runs at about 2.5x real
time on a 2-core machine, so the 100 s scenario takes about 40 s plus start-up and
analysis.

The recorder never overwrites a bag, so an existing ``<out>`` folder holding a bag (an
earlier run) is moved aside to ``<out>.previous-<time>`` first: nothing is deleted.
"""

import argparse
import os
from pathlib import Path
import sys
import tempfile
import time
from typing import List, Optional

from wmr_backstepping.analysis.metrics import settings_from_parameters
from wmr_backstepping.analysis.report import analyze, format_value
from wmr_backstepping.bag.schema import BagError
from wmr_backstepping.config.graphs import GRAPHS
from wmr_backstepping.config.parameters import ConfigError
from wmr_backstepping.config.resources import find_config
from wmr_backstepping.config.scenario import node_values, read_parameter_file
from wmr_backstepping.config.specs import SIM_PLANT
from wmr_backstepping.tools.launcher import (
    RECORDED_FROM_START, recorder_command, RECORDER_TAP, run_processes,
    write_overrides)

#: Simulated time between progress lines [s].
PROGRESS_PERIOD = 10.0


def prepare_output(out: Path) -> Optional[Path]:
    """
    Make ``out`` ready for a new run: move an earlier run aside, never delete it.

    :param out: results folder
    :returns: where an earlier run was moved, or None
    """
    moved = None
    if out.exists() and any(out.iterdir()):
        stamp = time.strftime('%Y%m%d-%H%M%S')
        moved = out.with_name('{}.previous-{}'.format(out.name, stamp))
        suffix = 1
        while moved.exists():
            suffix += 1
            moved = out.with_name('{}.previous-{}-{}'.format(out.name, stamp, suffix))
        os.rename(out, moved)
    out.mkdir(parents=True, exist_ok=True)
    return moved


def main(args: Optional[List[str]] = None) -> int:
    """
    Run the command line.

    :param args: arguments (``sys.argv[1:]`` when None)
    :returns: 0 on success, the launcher's status if the run failed, 2 for bad input
    """
    parser = argparse.ArgumentParser(prog='demo', description=__doc__.split('\n\n')[0])
    parser.add_argument('--params', default='paper_circle.yaml',
                        help='scenario parameter file (default: paper_circle.yaml)')
    parser.add_argument('--out', default=os.path.join('results', 'paper_circle'),
                        help='results folder (default: results/paper_circle)')
    parser.add_argument('--duration', type=float, help='override the scenario length [s]')
    options = parser.parse_args(args)
    if options.duration is not None and options.duration <= 0.0:
        parser.error('--duration must be > 0 s (got {:g})'.format(options.duration))
    try:
        params_file = str(Path(options.params).resolve()) if Path(options.params).exists() \
            else str(find_config(options.params))
        document = read_parameter_file(params_file)
        duration = options.duration or node_values(document, 'sim_plant', SIM_PLANT)['duration']
        settings = settings_from_parameters(params_file)
    except (ConfigError, FileNotFoundError) as exc:
        print('demo: error: {}'.format(exc), file=sys.stderr)
        return 2
    if duration <= 0.0:
        print('demo: error: the scenario has no end (sim_plant duration 0): pass --duration',
              file=sys.stderr)
        return 2
    out = Path(options.out)
    moved = prepare_output(out)
    if moved is not None:
        print('[demo] moved the earlier results aside to {}'.format(moved), flush=True)
    bag = out / 'bag'
    print('[demo] running {} ({:g} s simulated) through the ROS graph; recording to {}'.format(
        Path(params_file).name, duration, bag), flush=True)
    started = time.monotonic()
    with tempfile.TemporaryDirectory(prefix='wmr_demo_') as folder:
        # The plant reports progress itself: a /clock subscriber here would take every
        # message of the 200 Hz clock, as much work as a node of the graph.
        files = [params_file] + write_overrides(
            {'sim_plant': {'duration': float(duration), 'progress_period': PROGRESS_PERIOD,
                           # Time starts once the recorder takes odom: the bag has t = 0.
                           'wait_for_nodes': [RECORDER_TAP]}}, folder)
        status = run_processes(GRAPHS['sim'].nodes, files, [recorder_command(
            files, bag, RECORDED_FROM_START['sim'])])
    if status != 0:
        print('demo: error: the run ended with status {}'.format(status), file=sys.stderr)
        return status
    print('[demo] run finished in {:.0f} s; analysing the bag'.format(
        time.monotonic() - started), flush=True)
    try:
        result = analyze(bag, out, settings, figures_dir=out / 'figures')
    except BagError as exc:
        print('demo: error: {}'.format(exc), file=sys.stderr)
        return 1
    for line in result['problems']:
        print('[demo] note: {}'.format(line), file=sys.stderr)
    metrics = result['metrics']
    print('[demo] distance error RMS after the disturbance {} m, force estimate converged in '
          '{} s'.format(format_value(metrics.get('rms_after')),
                        format_value(metrics.get('force_convergence_time'))))
    print('[demo] results in {}: bag/, figures/ ({} PNG), metrics.json, summary.md '
          '({:.0f} s in all)'.format(out.resolve(), len(result['figures']),
                                     time.monotonic() - started), flush=True)
    return 0


if __name__ == '__main__':
    sys.exit(main())
