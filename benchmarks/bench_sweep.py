"""
Benchmark: the robustness sweep's speed on one worker process against two.

``python benchmarks/bench_sweep.py [--runs N] [--duration S] [--repeats R]`` runs the sweep
(:func:`wmr_backstepping.tools.sweep.run_sweep`, every mode, this source tree) with
``jobs=1`` and ``jobs=2`` alternately, R times each (which goes first alternates), on
``config/paper_circle_realistic.yaml`` when it exists, else on ``config/paper_circle.yaml``
with the realistic settings added (600-tick encoders, 10 ms command latency, velocity noise
[0.005, 0.01], gains k1 [20, 10], k2 [10, 5], gamma [1, 1]). It prints the sweep runs per
second (one run = every mode on one drawn model) and simulations per second for each,
their ratio, and whether both gave the same numbers; with each measurement, its CPU time
(this process and its workers) and the load average before it, since other work on the
machine takes the second core. It measures; it asserts nothing.
"""

import argparse
import os
from pathlib import Path
import statistics
import sys
from typing import Any, Dict, List

#: The source tree measured.
ROOT = Path(__file__).resolve().parent.parent


def scenario_document() -> Dict[str, Any]:
    """Return the realistic scenario: the shipped file, or the paper's with its settings."""
    import yaml

    shipped = ROOT / 'config' / 'paper_circle_realistic.yaml'
    if shipped.exists():
        with open(shipped, encoding='utf-8') as stream:
            return yaml.safe_load(stream)
    with open(ROOT / 'config' / 'paper_circle.yaml', encoding='utf-8') as stream:
        document = yaml.safe_load(stream)
    document['/**/sim_plant']['ros__parameters'].update(
        encoder_ticks=600, command_latency=0.01, velocity_noise=[0.005, 0.01])
    document['/**/dynamic_controller']['ros__parameters'].update(
        k1=[20.0, 10.0], k2=[10.0, 5.0], gamma=[1.0, 1.0])
    return document


def main() -> None:
    """Run the benchmark and print its table."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--runs', type=int, default=4, help='sweep runs per measurement')
    parser.add_argument('--duration', type=float, default=100.0, help='run length [s]')
    parser.add_argument('--repeats', type=int, default=1, help='measurements per job count')
    options = parser.parse_args()
    if str(ROOT) not in sys.path:
        sys.path.insert(0, str(ROOT))
    from wmr_backstepping.tools import sweep

    document = scenario_document()
    source = ('config/paper_circle_realistic.yaml'
              if (ROOT / 'config' / 'paper_circle_realistic.yaml').exists()
              else 'config/paper_circle.yaml + realistic settings')
    print('sweep of {} runs x 4 modes, {:g} s each, on {}'.format(
        options.runs, options.duration, source))
    elapsed: Dict[int, List[float]] = {1: [], 2: []}
    numbers: Dict[int, Any] = {}
    for repeat in range(options.repeats):
        for jobs in ((1, 2) if repeat % 2 == 0 else (2, 1)):
            load = os.getloadavg()[0]
            before = os.times()
            result = sweep.run_sweep(document, runs=options.runs, seed=0,
                                     duration=options.duration, jobs=jobs)
            after = os.times()
            # This process and its reaped workers: what the sweep cost in CPU.
            cpu = sum(getattr(after, name) - getattr(before, name) for name in
                      ('user', 'system', 'children_user', 'children_system'))
            elapsed[jobs].append(result.elapsed)
            numbers[jobs] = {mode: [o.rms_after for o in runs]
                             for mode, runs in result.outcomes.items()}
            simulations = options.runs * len(result.outcomes)
            print('  jobs {}: {:.1f} s wall, {:.1f} s CPU, {:.3f} runs/s, {:.3f} simulations/s '
                  '(load average before: {:.2f})'.format(
                      jobs, result.elapsed, cpu, options.runs / result.elapsed,
                      simulations / result.elapsed, load))
    simulations = 4 * options.runs
    print()
    print('| jobs | median wall [s] | runs/s | simulations/s |')
    print('|---|---|---|---|')
    rates = {}
    for jobs, times in elapsed.items():
        wall = statistics.median(times)
        rates[jobs] = options.runs / wall
        print('| {} | {:.1f} | {:.3f} | {:.3f} |'.format(
            jobs, wall, rates[jobs], simulations / wall))
    print()
    print('jobs 2 / jobs 1 runs per second: {:.2f}x; same numbers: {}'.format(
        rates[2] / rates[1], 'yes' if numbers[1] == numbers[2] else 'NO'))


if __name__ == '__main__':
    main()
