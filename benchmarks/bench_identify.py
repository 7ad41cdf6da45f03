"""
Benchmark: identification time for a 120 s recording at 200 Hz.

``python benchmarks/bench_identify.py [--runs N] [--robot NAME]`` records the default
excitation (:class:`~wmr_backstepping.core.excitation.ExcitationConfig`, 120 s) on the
simulated robot at the 5 ms control period (600-pulse encoders, velocity noise, 10 ms
latency), then times :func:`~wmr_backstepping.core.identification.identify` on it (24001
command and velocity samples) and prints the median and range of ``N`` runs with the
result's errors against the true parameters. It measures; it asserts nothing.
"""

import argparse
import statistics
import time
from typing import List, Optional

import numpy as np

from wmr_backstepping.core.excitation import Excitation, ExcitationConfig
from wmr_backstepping.core.identification import identify, NAMES
from wmr_backstepping.core.model import PRESETS, RobotParameters
from wmr_backstepping.runtime.plant import Plant, PlantConfig

#: Control period of the recording [s] (200 Hz).
PERIOD = 0.005
#: Length of the recording [s].
DURATION = 120.0


def main(argv: Optional[List[str]] = None) -> int:
    """
    Record once, identify several times, print the timings.

    :param argv: arguments (``sys.argv[1:]`` when None)
    :returns: 0
    """
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--runs', type=int, default=5, help='timed runs (default: 5)')
    parser.add_argument('--robot', default='pioneer3dx_laser', choices=sorted(PRESETS),
                        help='true robot (default: pioneer3dx_laser)')
    options = parser.parse_args(argv)
    dynamics = PRESETS[options.robot]
    plant = Plant(PlantConfig(robot=RobotParameters(dynamics), encoder_ticks=600,
                              velocity_noise=(0.005, 0.01), command_latency=0.01))
    t = PERIOD * np.arange(int(round(DURATION / PERIOD)) + 1)
    u_ref, w_ref = Excitation(ExcitationConfig(duration=DURATION)).commands(t)
    u, w = np.empty(len(t)), np.empty(len(t))
    started = time.perf_counter()
    measurement = plant.measure()
    for k in range(len(t)):
        u[k], w[k] = measurement.state.u, measurement.state.w
        measurement = plant.step((float(u_ref[k]), float(w_ref[k])), PERIOD)
    print('recorded {:g} s at {:g} Hz ({} samples) in {:.2f} s'.format(
        DURATION, 1.0 / PERIOD, len(t), time.perf_counter() - started))
    timings = []
    for _ in range(max(1, options.runs)):
        started = time.perf_counter()
        result = identify(t, u_ref, w_ref, t, u, w)
        timings.append(time.perf_counter() - started)
    print('identify: median {:.3f} s over {} runs (min {:.3f} s, max {:.3f} s)'.format(
        statistics.median(timings), len(timings), min(timings), max(timings)))
    true = dynamics.as_tuple()
    print('errors: ' + ', '.join('{} {:+.2f} %'.format(name, 100.0 * (value - ref) / abs(ref))
                                 for name, value, ref in zip(NAMES, result.theta, true)))
    print('dead time {:.2f} ms, fit u {:.1f} % w {:.1f} %, condition numbers {:.3g} {:.3g}'
          .format(1000.0 * result.dead_time, result.fit[0], result.fit[1], *result.condition))
    return 0


if __name__ == '__main__':
    main()
