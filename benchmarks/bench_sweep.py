"""
Benchmark: the robustness sweep in the scalar and the batch simulator, and its cost by draws.

``python benchmarks/bench_sweep.py [--scalar-runs N] [--batch-runs M] [--growth 1 10 ...]
[--duration S] [--jobs J]`` runs, in one go on ``config/paper_circle_realistic.yaml`` (this
source tree, every mode, J workers):

1. the sweep of N runs in the scalar simulator (a process task per draw and mode) and of M
   runs in the batch simulator (tasks of up to 100 draws, every mode), side by side, and
   prints each one's simulations per second, their ratio, and whether the runs they share
   (the first N) gave the same outcomes;
2. the memory a draw takes: the peak of Python's allocations (``tracemalloc``: numpy's
   arrays are counted, numba's few per-call buffers are not) while one process runs 100
   draws of every mode in the batch, per draw, beside one scalar simulation's;
3. numba's compile time (once per process: each worker pays it);
4. the batch sweep's wall time by number of draws (``--growth``, default 1 10 100 1000):
   what a sweep of each size costs, the workers' start and compile included.

With each measurement, the load average before it: other work on the machine takes the
second core. It measures; it asserts nothing.
"""

import argparse
import os
from pathlib import Path
import sys
import time
import tracemalloc
from typing import List, Optional

#: The source tree measured.
ROOT = Path(__file__).resolve().parent.parent


def sweep_run(sweep, document, runs: int, jobs: int, duration: Optional[float],
              simulator: str):
    """Run one sweep; return (result, wall [s], load average before)."""
    load = os.getloadavg()[0]
    started = time.perf_counter()
    result = sweep.run_sweep(document, runs=runs, seed=0, duration=duration, jobs=jobs,
                             simulator=simulator)
    return result, time.perf_counter() - started, load


def main(argv: Optional[List[str]] = None) -> int:
    """Run the benchmark and print its figures."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--scalar-runs', type=int, default=4, help='runs of the scalar sweep')
    parser.add_argument('--batch-runs', type=int, default=200, help='runs of the batch sweep')
    parser.add_argument('--growth', type=int, nargs='*', default=[1, 10, 100, 1000],
                        help='draws of the batch sweeps timed by size')
    parser.add_argument('--duration', type=float, help='override the run length [s]')
    parser.add_argument('--jobs', type=int, default=2, help='worker processes')
    options = parser.parse_args(argv)
    if str(ROOT) not in sys.path:
        sys.path.insert(0, str(ROOT))
    from wmr_backstepping.config.scenario import load_scenario, read_parameter_file
    from wmr_backstepping.core.dynamic import MODES
    from wmr_backstepping.runtime.batch import require_numba
    from wmr_backstepping.runtime.simulator import simulate
    from wmr_backstepping.tools import sweep

    require_numba()
    document = read_parameter_file(ROOT / 'config' / 'paper_circle_realistic.yaml')
    scenario = load_scenario(document)
    length = options.duration or scenario.duration
    print('config/paper_circle_realistic.yaml: {:g} s a run, {} modes, {} workers'.format(
        length, len(MODES), options.jobs))

    print('\n1. scalar against batch, side by side')
    scalar, scalar_wall, scalar_load = sweep_run(sweep, document, options.scalar_runs,
                                                 options.jobs, options.duration, 'scalar')
    batched, batch_wall, batch_load = sweep_run(sweep, document, options.batch_runs,
                                                options.jobs, options.duration, 'batch')
    rates = {}
    for name, result, wall, load in (('scalar', scalar, scalar_wall, scalar_load),
                                     ('batch', batched, batch_wall, batch_load)):
        count = result.runs * len(result.modes)
        rates[name] = count / wall
        print('  {}: {} simulations in {:.1f} s, {:.2f} simulations/s (load average before: '
              '{:.2f})'.format(name, count, wall, rates[name], load))
    same = all(batched.outcomes[mode][:options.scalar_runs] == scalar.outcomes[mode]
               for mode in scalar.outcomes)
    print('  batch / scalar: {:.0f}x; the {} shared runs the same outcomes: {}'.format(
        rates['batch'] / rates['scalar'], options.scalar_runs, 'yes' if same else 'NO'))

    print('\n2. memory a draw takes (Python allocations, peak)')
    true = scenario.plant.robot.dynamics.as_tuple()
    draws = [sweep.draw_conditions(true, 0, run, sweep.DEFAULT_MODEL_ERROR)
             for run in range(100)]
    sweep.simulate_batch_runs(document, draws[:1], tuple(MODES), options.duration)  # compiled
    tracemalloc.start()
    sweep.simulate_batch_runs(document, draws, tuple(MODES), options.duration)
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    print('  batch: {:.2f} MB a draw (100 draws, every mode, one process)'.format(
        peak / 100 / 1e6))
    one = load_scenario(document)
    if options.duration:
        one.duration = options.duration
    tracemalloc.start()
    simulate(one)
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    print('  scalar: {:.2f} MB a simulation (one mode)'.format(peak / 1e6))

    print('\n3. numba compile time, once per process')
    print('  {}'.format(compile_time(sys.executable)))

    print('\n4. the batch sweep by number of draws')
    print('| draws | simulations | wall [s] | simulations/s | load average before |')
    print('|---|---|---|---|---|')
    for runs in options.growth:
        result, wall, load = sweep_run(sweep, document, runs, options.jobs, options.duration,
                                       'batch')
        count = runs * len(result.modes)
        print('| {} | {} | {:.1f} | {:.1f} | {:.2f} |'.format(
            runs, count, wall, count / wall, load))
    return 0


def compile_time(python: str) -> str:
    """Time the stepper's compilation in a fresh process; return the line to print."""
    import subprocess
    code = '\n'.join([
        'import time',
        'from wmr_backstepping.config.scenario import load_scenario',
        'from wmr_backstepping.runtime import batch',
        'scenario = load_scenario({!r})'.format(
            str(ROOT / 'config' / 'paper_circle_realistic.yaml')),
        'scenario.duration = 0.1',
        'theta = [scenario.controller_robot.dynamics.as_tuple()]',
        'times = []',
        'for _ in range(2):',
        '    started = time.perf_counter()',
        '    batch.simulate_batch(scenario, theta, [0])',
        '    times.append(time.perf_counter() - started)',
        'print("{:.1f} s (the first call of a process {:.2f} s, the second {:.3f} s)".format('
        'times[0] - times[1], *times))'])
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    return subprocess.run([python, '-c', code], capture_output=True, text=True, env=env,
                          check=True).stdout.strip()


if __name__ == '__main__':
    sys.exit(main())
