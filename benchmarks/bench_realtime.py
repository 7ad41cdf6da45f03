"""
Benchmark: the real-time tier's bounds against the distributions of what they bound.

``python benchmarks/bench_realtime.py [--runs N] [--hogs 0 2] [--jobs J] [--tier T] [-k EXPR]``
runs the suite as ``make test`` does (every tier on J pytest-xdist workers, the real-time
tests beside the others, which is the load their bounds must hold under; ``--tier realtime``
runs that tier alone, its heaviest tests side by side) N times with no busy process beside
it and N times beside two CPU hogs (``python3 -c 'while True: pass'``, each in a session of
its own, as a user's busy program would be), with
``WMR_BOUNDS_RECORD`` set, so that every ``within(name, value, bound)`` of the tests
(test/bounds.py) records its value. It prints, per bound: its value's p50, p99 and max in
each condition, three times the p99 beside the hogs, and whether the bound leaves that
margin (``ok``) or is tighter (``TIGHT``), then the tests that failed in any run. That table
is docs/performance.md's "The real-time tier". It measures; a failed test does not stop it.
Needs what the tier needs (``make venv cli-kit tf2-msgs``, root for the two hosts).
"""

import argparse
import collections
import json
import os
from pathlib import Path
import re
import subprocess
import sys
import tempfile
import time
from typing import Dict, List

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
BIN = Path(sys.executable).parent
#: The margin a bound must leave over the p99 of its value beside the hogs.
MARGIN = 3.0


def run_tier(record: Path, jobs: int, tier: str, select: str, log: Path) -> List[str]:
    """
    Run the suite, or one tier of it, once.

    :param record: the file the bounds are recorded in
    :param jobs: xdist workers
    :param tier: a tier's marker, or 'all'
    :param select: a pytest ``-k`` expression, or ''
    :param log: where pytest's output goes
    :returns: the node ids of the tests that failed
    """
    argv = [str(BIN / 'pytest'), '-q', '-p', 'no:cacheprovider', '-rf']
    if tier != 'all':
        argv += ['-m', tier]
    if jobs > 1:
        argv += ['-n', str(jobs), '--dist', 'loadgroup', '--no-loadscope-reorder']
    if select:
        argv += ['-k', select]
    env = dict(os.environ, WMR_BOUNDS_RECORD=str(record), AMENT_PREFIX_PATH=str(BIN.parent))
    with open(log, 'w') as output:
        subprocess.run(argv, cwd=str(ROOT), env=env, stdout=output, stderr=subprocess.STDOUT)
    return re.findall(r'^FAILED (\S+)', log.read_text(), flags=re.MULTILINE)


def start_hogs(count: int) -> List[subprocess.Popen]:
    """Start CPU hogs, each in its own session."""
    return [subprocess.Popen([sys.executable, '-c', 'while True: pass'],
                             start_new_session=True) for _ in range(count)]


def read_records(paths: List[Path]) -> Dict[str, dict]:
    """Return name -> {'bound': b, 'values': [...]} from recorded files."""
    result: Dict[str, dict] = {}
    for path in paths:
        if not path.exists():
            continue
        for line in path.read_text().splitlines():
            item = json.loads(line)
            entry = result.setdefault(item['name'], {'bound': item['bound'], 'values': []})
            entry['bound'] = item['bound']
            entry['values'].append(item['value'])
    return result


def summary(values: List[float]) -> str:
    """Return 'n, p50, p99, max' of values."""
    if not values:
        return '- | - | - | -'
    data = np.array(values)
    return '{} | {:.4g} | {:.4g} | {:.4g}'.format(
        len(data), np.percentile(data, 50), np.percentile(data, 99), data.max())


def main(argv=None) -> int:
    """Run the tier in each condition and print the table."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--runs', type=int, default=5, help='runs per condition')
    parser.add_argument('--hogs', type=int, nargs='+', default=[0, 2],
                        help='CPU hogs beside the tier, one condition each')
    parser.add_argument('--jobs', type=int, default=3, help='pytest-xdist workers')
    parser.add_argument('--tier', default='all',
                        help="the tier to run ('all': every tier, as make test)")
    parser.add_argument('-k', dest='select', default='', help='pytest -k expression')
    parser.add_argument('--out', type=Path, default=None,
                        help='folder for the records and logs (default: a temporary one)')
    options = parser.parse_args(argv)
    folder = options.out or Path(tempfile.mkdtemp(prefix='bench_realtime_'))
    folder.mkdir(parents=True, exist_ok=True)
    records: Dict[int, List[Path]] = collections.defaultdict(list)
    failures: Dict[str, List[str]] = collections.defaultdict(list)
    for hogs in options.hogs:
        for run in range(options.runs):
            record = folder / 'bounds_h{}_r{}.jsonl'.format(hogs, run)
            log = folder / 'pytest_h{}_r{}.log'.format(hogs, run)
            started = time.monotonic()
            busy = start_hogs(hogs)
            try:
                failed = run_tier(record, options.jobs, options.tier, options.select, log)
            finally:
                for hog in busy:
                    hog.kill()
                    hog.wait()
            records[hogs].append(record)
            for nodeid in failed:
                failures[nodeid].append('{} hogs, run {}'.format(hogs, run + 1))
            print('{} hogs, run {}/{}: {:.0f} s, {} failed'.format(
                hogs, run + 1, options.runs, time.monotonic() - started, len(failed)),
                flush=True)
    measured = {hogs: read_records(paths) for hogs, paths in records.items()}
    names = sorted({name for data in measured.values() for name in data})
    busiest = max(options.hogs)
    header = ' | '.join('{} hogs: n | p50 | p99 | max'.format(h) for h in options.hogs)
    print()
    print('| bound | limit | {} | {:g} x p99 | |'.format(header, MARGIN))
    print('|---|---|{}---|---|'.format('---|---|---|---|' * len(options.hogs)))
    tight = 0
    for name in names:
        limit = next(data[name]['bound'] for data in measured.values() if name in data)
        cells = ' | '.join(summary(measured[h].get(name, {}).get('values', []))
                           for h in options.hogs)
        values = measured[busiest].get(name, {}).get('values', [])
        needed = MARGIN * float(np.percentile(values, 99)) if values else float('nan')
        verdict = 'ok' if values and limit >= needed else 'TIGHT'
        tight += verdict == 'TIGHT'
        print('| {} | {:.4g} | {} | {:.4g} | {} |'.format(name, limit, cells, needed, verdict))
    print()
    print('bounds: {}, tighter than {:g} x p99 beside {} hogs: {}'.format(
        len(names), MARGIN, busiest, tight))
    for nodeid, where in sorted(failures.items()):
        print('FAILED {} ({})'.format(nodeid, '; '.join(where)))
    print('records and logs: {}'.format(folder))
    return 0


if __name__ == '__main__':
    sys.exit(main())
