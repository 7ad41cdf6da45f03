"""
Compare the controller modes on one scenario: ``compare [--params FILE] [--out DIR]``.

Runs the scenario once per velocity-loop mode (backstepping with force estimator and
the baselines: inverse dynamics, adaptive inverse dynamics, kinematic loop only) in the
core's pure simulator, not through the ROS graph: the simulator is the same control law
and plant, runs the 100 s paper scenario in under 2 s where the lock-step graph takes
about 40 s here, and the graph follows it to 1e-6 m once started (``test/test_nodes.py``). Writes
``comparison.md`` (a table of the metrics per mode), ``comparison.json`` and
``distance_error_comparison.png`` (the distance errors overlaid, log scale).

``compare --sweep N [--seed S] [--model-error E] [--jobs J | --scheduler ADDRESS]
[--simulator S]`` runs the robustness sweep instead (:mod:`wmr_backstepping.tools.sweep`):
N seeded runs per mode with drawn model errors and sensor noise, on
``paper_circle_realistic.yaml`` unless ``--params`` says otherwise, in the batch simulator
(:mod:`wmr_backstepping.runtime.batch`) where it steps the scenario, on J local processes
or a Dask cluster; it writes ``sweep.md``, ``sweep.json`` and ``sweep.png`` (default folder
``results/sweep``).
"""

import argparse
import json
import math
from pathlib import Path
import sys
from typing import Any, Dict, List, Optional, Sequence

import numpy as np

from wmr_backstepping.analysis.figures import ERROR_FLOOR, new_figure, save_figure
from wmr_backstepping.analysis.report import format_value, json_ready
from wmr_backstepping.config.parameters import ConfigError
from wmr_backstepping.config.scenario import load_scenario
from wmr_backstepping.core.dynamic import MODE_NAMES, MODES
from wmr_backstepping.core.metrics import run_summary
from wmr_backstepping.runtime.plant import PlantDiverged
from wmr_backstepping.runtime.simulator import simulate

#: Table columns: metric key, header.
COLUMNS = (
    ('rms_before', 'RMS before [m]'), ('rms_after', 'RMS after [m]'),
    ('max_after', 'max after [m]'), ('recovery_time', 'recovery [s]'),
    ('final_error', 'final [m]'), ('force_convergence_time', 'force conv. [s]'),
    ('u_ref_rms', 'u_ref RMS [m/s]'), ('w_ref_rms', 'w_ref RMS [rad/s]'),
)


def run_modes(params: str, modes: Sequence[str] = MODES,
              duration: Optional[float] = None) -> Dict[str, Dict[str, Any]]:
    """
    Simulate the scenario once per mode.

    :param params: parameter file (path or name in ``config/``)
    :param modes: controller modes to run
    :param duration: override of the scenario length [s]
    :returns: mode -> ``metrics`` and the ``t``/``error`` arrays
    :raises ConfigError: a refused parameter file
    :raises ValueError: a gain/period pair that the stability check refuses
    :raises PlantDiverged: a mode's closed loop diverged (the message names the mode)
    """
    results = {}
    for mode in modes:
        scenario = load_scenario(params)
        scenario.mode = mode
        if duration is not None:
            scenario.duration = duration
        try:
            result = simulate(scenario)
        except PlantDiverged as exc:
            raise PlantDiverged('{}: {}'.format(mode, exc)) from None
        metrics = run_summary(
            result['t'], result.distance_error, result.disturbance_onset, result['force_hat'],
            result['torque_hat'], result['force'], result['torque'], result['u_ref'],
            result['w_ref'])
        results[mode] = {'metrics': metrics, 't': result['t'], 'error': result.distance_error}
    return results


def table(results: Dict[str, Dict[str, Any]]) -> str:
    """
    Format the metrics per mode as a Markdown table.

    :param results: from :func:`run_modes`
    :returns: the table
    """
    lines = ['| controller | ' + ' | '.join(header for _, header in COLUMNS) + ' |',
             '|---|' + '---|' * len(COLUMNS)]
    for mode, result in results.items():
        cells = [format_value(result['metrics'].get(key)) for key, _ in COLUMNS]
        lines.append('| {} | {} |'.format(MODE_NAMES.get(mode, mode), ' | '.join(cells)))
    return '\n'.join(lines)


def best_after(results: Dict[str, Dict[str, Any]]) -> str:
    """
    Return the mode with the lowest distance-error RMS after the disturbance.

    :param results: from :func:`run_modes`
    :returns: the mode
    """
    def key(mode: str) -> float:
        value = results[mode]['metrics']['rms_after']
        return value if value is not None and math.isfinite(value) else math.inf
    return min(results, key=key)


def plot(results: Dict[str, Dict[str, Any]], path: Path) -> None:
    """
    Overlay the distance errors of every mode (log scale).

    :param results: from :func:`run_modes`
    :param path: PNG to write
    """
    pyplot, figure, (axis,) = new_figure()
    styles = {'backstepping': ('tab:blue', 2.0), 'inverse_dynamics': ('tab:orange', 1.2),
              'adaptive_inverse_dynamics': ('tab:green', 1.2), 'kinematic': ('tab:red', 1.2)}
    onset = None
    for mode, result in results.items():
        color, width = styles.get(mode, (None, 1.0))
        axis.semilogy(result['t'], np.maximum(result['error'], ERROR_FLOOR), color=color,
                      linewidth=width, label=MODE_NAMES.get(mode, mode))
        onset = result['metrics'].get('disturbance_onset')
    if onset is not None:
        axis.axvline(onset, color='black', linestyle='--', linewidth=1.0,
                     label='disturbance at {:g} s'.format(onset))
    axis.axhline(0.005, color='tab:gray', linestyle=':', label='5 mm')
    axis.set_xlabel('time [s]')
    axis.set_ylabel('distance error [m] (log scale, floor 10 nm)')
    axis.set_title('Distance error per controller')
    axis.grid(True, which='both', alpha=0.3)
    # Below the axes: inside, it hid the curves after the disturbance (top right).
    axis.legend(loc='upper center', bbox_to_anchor=(0.5, -0.12), ncol=3, fontsize=8)
    save_figure(pyplot, figure, path)


def sweep_main(options: argparse.Namespace) -> int:
    """
    Run the robustness sweep of the command line.

    :param options: the parsed arguments (``sweep`` set)
    :returns: 0 when the proposed controller's 90th percentile is below every baseline's
        median, 1 when not, 2 for a refused parameter file or sweep
    """
    from wmr_backstepping.tools import sweep

    try:
        result = sweep.run_sweep(
            options.params or sweep.DEFAULT_PARAMS, runs=options.sweep,
            seed=0 if options.seed is None else options.seed,
            model_error=(sweep.DEFAULT_MODEL_ERROR if options.model_error is None
                         else options.model_error),
            duration=options.duration,
            jobs=sweep.default_jobs() if options.jobs is None else options.jobs,
            simulator=options.simulator or 'auto', scheduler=options.scheduler)
    except (ConfigError, ValueError) as exc:
        print('compare: error: {}'.format(exc), file=sys.stderr)
        return 2
    out = Path(options.out or 'results/sweep')
    sweep.write_outputs(result, out)
    print(sweep.table(result))
    print(sweep.claim_text(result).replace('**', ''))
    if result.batch_refusal:
        print('ran one draw at a time: {}'.format(result.batch_refusal))
    count = result.runs * len(result.modes)
    print('{} simulations in {:.1f} s ({:.1f} per second) on {}, {} simulator; '
          'wrote {}'.format(count, result.elapsed, count / max(result.elapsed, 1e-9),
                            result.workers, result.simulator, out))
    claim = result.claim()
    return 0 if claim is not None and claim['holds'] else 1


def main(args: Optional[List[str]] = None) -> int:
    """
    Run the command line.

    :param args: arguments (``sys.argv[1:]`` when None)
    :returns: 0 when the proposed controller is ahead after the disturbance (with
        ``--sweep``: its 90th percentile below every baseline's median), 1 when not, 2 for a
        refused parameter file
    """
    parser = argparse.ArgumentParser(prog='compare', description=__doc__.split('\n\n')[0])
    parser.add_argument('--params', help='parameter file (default: paper_circle.yaml, with '
                        '--sweep paper_circle_realistic.yaml)')
    parser.add_argument('--out', help='output folder (default: results/comparison, with '
                        '--sweep results/sweep)')
    parser.add_argument('--duration', type=float, help='override the scenario length [s]')
    parser.add_argument('--sweep', type=int, metavar='N',
                        help='robustness sweep: N seeded runs per mode with drawn model '
                        'errors and sensor noise')
    parser.add_argument('--seed', type=int, metavar='S',
                        help='with --sweep: run i draws from seed S + i (default 0)')
    parser.add_argument('--model-error', type=float, metavar='E',
                        help='with --sweep: largest relative error per model parameter '
                        '(default 0.2)')
    parser.add_argument('--jobs', type=int, metavar='J',
                        help='with --sweep: worker processes (default: the cores, at most 2)')
    parser.add_argument('--simulator', choices=('auto', 'batch', 'scalar'),
                        help='with --sweep: the batch simulator (numba: many draws at once), '
                        'the scalar one (one draw per task), or auto: the batch where it can '
                        '(default)')
    parser.add_argument('--scheduler', metavar='ADDRESS',
                        help='with --sweep: run the draws on this Dask scheduler '
                        '(tcp://host:8786)')
    options = parser.parse_args(args)
    if options.sweep is not None:
        return sweep_main(options)
    extra = [flag for flag, value in (('--seed', options.seed),
                                      ('--model-error', options.model_error),
                                      ('--jobs', options.jobs),
                                      ('--simulator', options.simulator),
                                      ('--scheduler', options.scheduler)) if value is not None]
    if extra:
        parser.error('{} only apply with --sweep N'.format(', '.join(extra)))
    params = options.params or 'paper_circle.yaml'
    try:
        results = run_modes(params, duration=options.duration)
    except PlantDiverged as exc:  # a mode the check accepts diverges all the same
        print('compare: error: {}'.format(exc), file=sys.stderr)
        return 1
    except (ConfigError, ValueError) as exc:
        print('compare: error: {}'.format(exc), file=sys.stderr)
        return 2
    out = Path(options.out or 'results/comparison')
    out.mkdir(parents=True, exist_ok=True)
    plot(results, out / 'distance_error_comparison.png')
    text = table(results)
    winner = best_after(results)
    note = ('Pure simulator (core), scenario `{}`; "after" = from the disturbance onset to '
            'the end, "before" = 20 s to the onset. Lowest RMS after the disturbance: '
            '**{}**.'.format(params, MODE_NAMES.get(winner, winner)))
    (out / 'comparison.md').write_text(
        '# Controller comparison\n\n{}\n\n{}\n\n![distance error]'
        '(distance_error_comparison.png)\n'.format(note, text), encoding='utf-8')
    with open(out / 'comparison.json', 'w', encoding='utf-8') as stream:
        json.dump({mode: {key: json_ready(value) for key, value in result['metrics'].items()}
                   for mode, result in results.items()}, stream, indent=2)
    print(text)
    print('best after the disturbance: {}; wrote {}'.format(winner, out))
    return 0 if winner == 'backstepping' else 1


if __name__ == '__main__':
    sys.exit(main())
