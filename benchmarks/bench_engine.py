"""
Benchmark: the physics-engine plant's speed beside the model plant's, free and in the graph.

``python benchmarks/bench_engine.py [--seconds S] [--repeats R] [--graph-runs N]`` steps
:class:`~wmr_backstepping.runtime.engine.EnginePlant` (MuJoCo, 1 ms engine steps, the
firmware's wheel loop at 100 Hz) and :class:`~wmr_backstepping.runtime.plant.Plant` (the
De La Cruz model, 1 ms RK4 steps) through the same 50 Hz command and measurement loop on a
circle, alternately R times each, and prints each one's real-time factor and their ratio.
Then it runs ``config/mujoco_circle.yaml`` through the four node processes in lock-step
(``bench_graph.graph_run``), alternately N times with ``sim_plant`` simulating the engine's
robot and the model, and prints the graphs' real-time factors side by side and their ratio.
It measures; it asserts nothing.
"""

import argparse
import statistics
import sys
import time
from typing import List, Optional

import bench_graph

from wmr_backstepping.core.model import preset, RobotParameters
from wmr_backstepping.runtime.engine import EngineConfig, EnginePlant
from wmr_backstepping.runtime.plant import Plant, PlantConfig

PERIOD = 0.02  # [s]


def real_time_factor(plant, seconds: float) -> float:
    """Drive a plant on a circle for ``seconds`` simulated; return simulated / wall time."""
    started = time.perf_counter()
    for _ in range(int(round(seconds / PERIOD))):
        plant.command((0.3, 0.3))
        plant.advance(PERIOD)
        plant.measure()
    return seconds / (time.perf_counter() - started)


def main(argv: Optional[List[str]] = None) -> int:
    """Run the benchmark and print the figures."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--seconds', type=float, default=30.0, help='simulated per run [s]')
    parser.add_argument('--repeats', type=int, default=3)
    parser.add_argument('--graph-runs', type=int, default=3,
                        help='lock-step graph runs of each plant (0: none)')
    options = parser.parse_args(argv)
    factors = {'engine': [], 'model': []}
    for repeat in range(options.repeats):
        order = ('engine', 'model') if repeat % 2 == 0 else ('model', 'engine')
        for kind in order:
            plant = EnginePlant(EngineConfig()) if kind == 'engine' else Plant(PlantConfig(
                robot=RobotParameters(preset('pioneer3dx_laser'), 1.5, 0.03),
                encoder_ticks=600))
            factors[kind].append(real_time_factor(plant, options.seconds))
            print('  run {} {:6}: real-time factor {:8.1f}'.format(
                repeat + 1, kind, factors[kind][-1]), flush=True)
    engine, model = (statistics.median(factors[kind]) for kind in ('engine', 'model'))
    print('median real-time factor: engine {:.1f}, model {:.1f}; engine / model {:.3f}'.format(
        engine, model, engine / model))
    graphs = {'mujoco': [], 'model': []}
    for run in range(options.graph_runs):
        order = ('mujoco', 'model') if run % 2 == 0 else ('model', 'mujoco')
        for engine_name in order:
            stats = bench_graph.graph_run(
                100.0, 'events', bench_graph.FIRST_DOMAIN + 2 * run + (engine_name == 'model'),
                'mujoco_circle.yaml', ('--engine', engine_name))
            graphs[engine_name].append(bench_graph.steady_factor(stats))
            line = bench_graph.describe(stats)
            print('  graph {} {:6}: {}'.format(run + 1, engine_name, line), flush=True)
    if options.graph_runs:
        engine, model = (statistics.median(graphs[kind]) for kind in ('mujoco', 'model'))
        print('lock-step graph of mujoco_circle.yaml, median real-time factor once running: '
              'engine {:.2f}, model {:.2f}; engine / model {:.3f}'.format(
                  engine, model, engine / model))
    return 0


if __name__ == '__main__':
    sys.exit(main())
