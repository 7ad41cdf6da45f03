"""
Robustness sweep (issue #13): ``compare --sweep N`` in the pure simulator.

The realistic scenario is built here from ``config/paper_circle.yaml`` (encoder
quantization, command latency, velocity noise and gains that tolerate the latency), so the
tests do not depend on a shipped file; its push comes at 25 s instead of 50 s (the robot is on
the circle by 15 s). The shared sweep runs 6 runs of 32 s per mode on two workers through the
command line; the other tests reuse its outputs.
"""

import contextlib
import copy
import io
import json
import math
from pathlib import Path
import struct

from matplotlib import image
import numpy as np
import pytest
from short_paper import paper_document, PUSH_AT, SHORT_RUN

from wmr_backstepping.config.parameters import ConfigError
from wmr_backstepping.config.scenario import load_scenario
from wmr_backstepping.core.dynamic import MODES
from wmr_backstepping.core.model import DynamicParameters, PRESETS
from wmr_backstepping.core.stability import SPECTRAL_LIMIT, worst_spectral_radius
from wmr_backstepping.tools import compare, sweep
import yaml

RUNS = 6
DURATION = SHORT_RUN  # [s] 7 s of error after the push at PUSH_AT
MODEL_ERROR = 0.2
TRUE_THETA = PRESETS['pioneer3dx_laser'].as_tuple()


def realistic_document():
    """Return the paper's scenario, pushed at PUSH_AT, with realistic sensors and gains."""
    document = paper_document()
    document['/**/sim_plant']['ros__parameters'].update(
        encoder_ticks=600, command_latency=0.01, velocity_noise=[0.005, 0.01])
    document['/**/dynamic_controller']['ros__parameters'].update(
        k1=[20.0, 10.0], k2=[10.0, 5.0], gamma=[1.0, 1.0])
    return document


def write_document(path: Path, document) -> Path:
    """Write a parameter file."""
    path.write_text(yaml.safe_dump(document), encoding='utf-8')
    return path


def assert_real_png(path: Path) -> None:
    """Check a PNG of the standard size (8 x 5 in at 120 dpi) that is not blank."""
    data = path.read_bytes()
    assert data[:8] == b'\x89PNG\r\n\x1a\n', path
    assert struct.unpack('>II', data[16:24]) == (960, 600), path
    assert len(data) > 15000, path
    pixels = image.imread(str(path))[:, :, :3]
    assert np.mean(pixels < 0.5) > 0.005, path


@pytest.fixture(scope='module')
def realistic_file(tmp_path_factory):
    """Return the realistic scenario file."""
    return write_document(tmp_path_factory.mktemp('params') / 'realistic.yaml',
                          realistic_document())


@pytest.fixture(scope='module')
def cli_sweep(realistic_file, tmp_path_factory):
    """Run ``compare --sweep 6`` on two workers; return (status, out, stdout, sweep.json)."""
    out = tmp_path_factory.mktemp('sweep')
    printed = io.StringIO()
    with contextlib.redirect_stdout(printed):
        status = compare.main(['--sweep', str(RUNS), '--params', str(realistic_file),
                               '--duration', str(DURATION), '--jobs', '2', '--out', str(out)])
    report = json.loads((out / 'sweep.json').read_text(encoding='utf-8'))
    return status, out, printed.getvalue(), report


def test_proposed_p90_is_below_every_baseline_median(cli_sweep):
    status, _, _, report = cli_sweep
    stats = report['statistics']
    assert set(stats) == set(MODES)
    for mode, s in stats.items():
        assert (s['runs'], s['diverged'], s['refused']) == (RUNS, 0, 0), mode
        assert 0.0 < s['median'] <= s['p90'] <= s['worst'], mode
    ours = stats['backstepping']['p90']
    medians = {mode: s['median'] for mode, s in stats.items() if mode != 'backstepping'}
    assert all(ours < median for median in medians.values()), (ours, medians)
    assert report['claim']['holds'] is True
    assert status == 0
    # The statistics are those of the per-run errors.
    errors = [o['rms_after'] for o in report['outcomes']['backstepping']]
    assert stats['backstepping']['median'] == pytest.approx(np.median(errors), rel=1e-12)
    assert stats['backstepping']['p90'] == pytest.approx(np.percentile(errors, 90), rel=1e-12)
    assert stats['backstepping']['worst'] == max(errors)


def test_outputs_exist_and_the_table_has_every_mode(cli_sweep):
    _, out, printed, report = cli_sweep
    text = (out / 'sweep.md').read_text(encoding='utf-8')
    rows = [line for line in text.splitlines() if line.startswith('| ')]
    for mode in MODES:
        name = compare.MODE_NAMES[mode]
        assert sum(line.startswith('| {} | {} | 0 | 0 |'.format(name, RUNS))
                   for line in rows) == 1, mode
        assert name in printed
    assert 'the claim **holds**' in text
    assert 'median [m]' in text and '90th percentile [m]' in text and 'worst [m]' in text
    for name in sweep.THETA_NAMES:  # the drawn model errors summary
        assert any(line.startswith('| {} |'.format(name)) for line in rows), name
    assert_real_png(out / 'sweep.png')
    assert '{} simulations'.format(RUNS * len(MODES)) in printed
    assert report['runs'] == RUNS and report['duration'] == DURATION
    assert report['disturbance_onset'] == PUSH_AT and report['jobs'] == 2
    assert all(len(report['outcomes'][mode]) == RUNS for mode in MODES)


def test_runs_draw_different_models_within_the_bound_shared_by_every_mode(cli_sweep):
    report = cli_sweep[3]
    assert report['true_theta'] == list(TRUE_THETA)
    factors = np.array([draw['factors'] for draw in report['draws']])
    assert factors.shape == (RUNS, 6)
    assert np.all(np.abs(factors - 1.0) <= MODEL_ERROR)
    assert np.max(np.abs(factors - 1.0)) > 0.5 * MODEL_ERROR  # not all near nominal
    assert len({tuple(row) for row in factors}) == RUNS  # every run its own model
    assert len({draw['plant_seed'] for draw in report['draws']}) == RUNS  # and its own noise
    for draw in report['draws']:
        assert draw['believed'] == pytest.approx(
            [t * f for t, f in zip(TRUE_THETA, draw['factors'])], rel=1e-12)
        for mode in MODES:  # what each mode's controller was actually built with
            outcome = report['outcomes'][mode][draw['run']]
            assert outcome['run'] == draw['run']
            assert outcome['believed'] == draw['believed'], mode
            assert outcome['plant_seed'] == draw['plant_seed'], mode
    # Modes that use the model see its error: the per-run errors differ between runs.
    assert len({o['rms_after'] for o in report['outcomes']['inverse_dynamics']}) == RUNS
    # No model error: the nominal model, whatever the seed.
    nominal = sweep.draw_conditions(TRUE_THETA, 3, 1, 0.0)
    assert nominal.believed == TRUE_THETA and nominal.rng_seed == 4


def test_the_same_seed_gives_the_same_numbers_in_one_process(cli_sweep, realistic_file):
    report = cli_sweep[3]
    modes = ('backstepping', 'inverse_dynamics')
    # Run 1 of seed 0 is run 0 of seed 1: the generator of run i is default_rng(seed + i).
    again = sweep.run_sweep(realistic_file, runs=1, seed=1, modes=modes, duration=DURATION,
                            jobs=1)
    assert again.draws[0].factors == tuple(report['draws'][1]['factors'])
    assert again.draws[0].plant_seed == report['draws'][1]['plant_seed']
    for mode in modes:
        (outcome,) = again.outcomes[mode]
        assert outcome.status == sweep.OK
        expected = report['outcomes'][mode][1]
        assert (outcome.rms_after, outcome.max_after, outcome.final_error) == (
            expected['rms_after'], expected['max_after'], expected['final_error'])
        assert outcome.rms_after != report['outcomes'][mode][0]['rms_after']


def test_a_diverging_run_is_counted_not_a_crash(tmp_path):
    # An absurd model error (+-90 %) with the paper's gains, which the start-up check passes
    # for the believed model (it cannot know the model is wrong): where the believed th1 is
    # far above the true one, the backstepping loop's gain is too and, without actuator
    # limits, the plant leaves the finite numbers within a second.
    document = paper_document()
    plant = document['/**/sim_plant']['ros__parameters']
    plant.update(velocity_noise=[0.005, 0.01], disturbance_start=1.0, duration=3.0)
    plant['linear']['x']['max_velocity'] = 0.0
    plant['angular']['z']['max_velocity'] = 0.0
    params = write_document(tmp_path / 'diverging.yaml', document)
    out = tmp_path / 'out'
    assert compare.main(['--sweep', '8', '--model-error', '0.9', '--params', str(params),
                         '--jobs', '1', '--out', str(out)]) == 1  # the claim fails
    report = json.loads((out / 'sweep.json').read_text(encoding='utf-8'))
    ours = report['statistics']['backstepping']
    diverged = [o for o in report['outcomes']['backstepping'] if o['status'] == 'diverged']
    assert ours['runs'] == 8 and ours['refused'] == 0
    assert 1 <= ours['diverged'] == len(diverged) < 8
    for outcome in diverged:
        assert outcome['message'].startswith('PlantDiverged: the model diverged at t = ')
        assert outcome['rms_after'] is None  # infinite
        factor = report['draws'][outcome['run']]['factors'][0]
        assert factor > 1.3  # a controller believing far more inertia than there is
    assert ours['p90'] is None and ours['worst'] is None  # a failure in 8 runs: infinite
    assert ours['median'] is not None
    assert report['claim']['holds'] is False
    text = (out / 'sweep.md').read_text(encoding='utf-8')
    assert '| {} | 8 | {} | 0 | {} | inf | inf |'.format(
        compare.MODE_NAMES['backstepping'], len(diverged),
        sweep.format_value(ours['median'])) in text
    assert 'the claim **fails**' in text
    assert_real_png(out / 'sweep.png')


def test_a_non_finite_error_is_a_divergence(monkeypatch):
    draw = sweep.draw_conditions(TRUE_THETA, 0, 0, 0.2)
    document = realistic_document()

    class Diverging:
        disturbance_onset = 50.0
        distance_error = np.array([0.1, 0.2, math.nan, math.inf])

        def __getitem__(self, name):
            return np.array([0.0, 0.005, 0.01, 0.015])

    monkeypatch.setattr(sweep, 'simulate', lambda scenario, check_stability: Diverging())
    outcome = sweep.simulate_run(document, draw, 'inverse_dynamics', None)
    assert outcome.status == sweep.DIVERGED and math.isinf(outcome.rms_after)
    assert outcome.message == 'the distance error is not finite from t = 0.010 s'

    def overflow(scenario, check_stability):
        raise OverflowError('math range error')

    monkeypatch.setattr(sweep, 'simulate', overflow)
    outcome = sweep.simulate_run(document, draw, 'backstepping', None)
    assert (outcome.status, outcome.message) == (sweep.DIVERGED,
                                                 'OverflowError: math range error')


def test_a_drawn_model_the_check_refuses_is_counted_as_refused(tmp_path):
    # The paper's gains just inside the nominal model's stability limit (5.83 ms): the
    # check, made with the believed model, refuses some drawn models and not others.
    document = paper_document()
    document['/**']['ros__parameters']['control_period'] = 0.0058
    plant = document['/**/sim_plant']['ros__parameters']
    plant.update(velocity_noise=[0.005, 0.01], disturbance_start=1.0, duration=2.0)
    result = sweep.run_sweep(document, runs=8, seed=0, modes=('backstepping',), jobs=1)
    outcomes = result.outcomes['backstepping']
    gains = load_scenario(document).dynamic
    assert (gains.k1, gains.k2, gains.gamma) == ((120.0, 14.0), (75.0, 2.0), (5.0, 5.0))
    expected = [draw.run for draw in result.draws if worst_spectral_radius(
        'backstepping', DynamicParameters(*draw.believed), gains, 0.0058) >= SPECTRAL_LIMIT]
    refused = [o.run for o in outcomes if o.status == sweep.REFUSED]
    assert refused == expected
    assert 0 < len(refused) < len(outcomes)
    assert all(o.status == sweep.OK for o in outcomes if o.run not in refused)
    assert all('diverge at control_period' in o.message and math.isinf(o.rms_after)
               for o in outcomes if o.run in refused)
    stats = result.statistics()['backstepping']
    assert (stats.refused, stats.diverged) == (len(refused), 0)
    assert math.isinf(stats.worst)


def test_a_nominal_refusal_is_one_error_line_for_the_whole_sweep(tmp_path, capsys):
    document = realistic_document()
    document['/**']['ros__parameters']['control_period'] = 0.0058
    document['/**/dynamic_controller']['ros__parameters'].update(
        k1=[120.0, 14.0], k2=[75.0, 2.0], gamma=[50.0, 50.0])
    params = write_document(tmp_path / 'refused.yaml', document)
    assert compare.main(['--sweep', '3', '--params', str(params), '--jobs', '1',
                         '--out', str(tmp_path / 'out')]) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1
    assert lines[0].startswith('compare: error: nominal model refused: backstepping ')
    assert 'spectral radius' in lines[0]  # the start-up check's own message
    assert not (tmp_path / 'out').exists()


def test_a_file_without_sensor_noise_or_disturbance_is_refused(tmp_path, capsys):
    assert compare.main(['--sweep', '2', '--params', 'paper_circle.yaml',
                         '--out', str(tmp_path / 'a')]) == 2
    (line,) = capsys.readouterr().err.strip().splitlines()
    assert 'the sweep needs sensor noise on' in line and 'velocity_noise' in line
    document = realistic_document()
    with pytest.raises(ConfigError, match='the run ends at 20 s and the disturbance starts'):
        sweep.run_sweep(document, runs=1, duration=20.0)
    with pytest.raises(ConfigError, match='model error must be in'):
        sweep.run_sweep(document, runs=1, model_error=1.0)
    with pytest.raises(ConfigError, match='at least 1 run'):
        sweep.run_sweep(document, runs=0)


def test_the_command_line_defaults_and_options(monkeypatch, capsys):
    seen = {}

    def fake_run_sweep(params, **options):
        seen.update(options, params=params)
        raise ConfigError('stop here')

    monkeypatch.setattr(sweep, 'run_sweep', fake_run_sweep)
    assert compare.main(['--sweep', '5']) == 2
    assert seen['params'] == 'paper_circle_realistic.yaml' == sweep.DEFAULT_PARAMS
    assert (seen['runs'], seen['seed'], seen['model_error']) == (5, 0, 0.2)
    assert seen['jobs'] == sweep.default_jobs() and 1 <= seen['jobs'] <= 2
    assert seen['duration'] is None
    assert compare.main(['--sweep', '3', '--seed', '7', '--model-error', '0.1', '--jobs', '1',
                         '--params', 'x.yaml', '--duration', '60']) == 2
    assert (seen['params'], seen['runs'], seen['seed'], seen['model_error'], seen['jobs'],
            seen['duration']) == ('x.yaml', 3, 7, 0.1, 1, 60.0)
    assert capsys.readouterr().err.splitlines() == ['compare: error: stop here'] * 2
    with pytest.raises(SystemExit) as exit_info:  # sweep options without --sweep
        compare.main(['--seed', '3'])
    assert exit_info.value.code == 2
    assert '--seed only apply with --sweep N' in capsys.readouterr().err


def test_percentiles_count_failures_as_infinite():
    values = [0.3, 0.1, 0.2, 0.4, 0.5]
    for q in (0.0, 50.0, 90.0, 100.0):
        assert sweep.percentile(values, q) == pytest.approx(np.percentile(values, q))
    failed = [0.1, 0.2, 0.3, math.inf, math.inf]
    assert sweep.percentile(failed, 50.0) == 0.3
    assert sweep.percentile(failed, 60.0) == math.inf  # between 0.3 and a failure
    assert sweep.percentile(failed, 90.0) == math.inf  # numpy would give nan here
    assert math.isnan(sweep.percentile([], 50.0))


def test_the_figure_marks_medians_and_percentiles_on_a_log_axis(tmp_path, keep_figure):
    drawn = keep_figure(sweep)
    draws = [sweep.draw_conditions(TRUE_THETA, 0, run, 0.2) for run in range(4)]
    levels = {'backstepping': 1e-3, 'inverse_dynamics': 3e-2, 'kinematic': 9e-2}
    outcomes = {}
    for mode, level in levels.items():
        outcomes[mode] = [sweep.RunOutcome(d.run, mode, sweep.OK, level * (1 + 0.1 * d.run),
                                           0.0, 0.0, d.believed, d.plant_seed) for d in draws]
    bad = outcomes['kinematic'][3]
    outcomes['kinematic'][3] = sweep.RunOutcome(3, 'kinematic', sweep.DIVERGED, math.inf,
                                                math.inf, math.inf, bad.believed, 0, 'x')
    result = sweep.SweepResult('test', 4, 0, 0.2, 70.0, 50.0, TRUE_THETA, draws,
                               copy.deepcopy(outcomes))
    sweep.plot(result, tmp_path / 'sweep.png')
    axis = drawn['figure'].axes[0]
    assert axis.get_yscale() == 'log'
    legend = [text.get_text() for text in axis.get_legend().get_texts()]
    assert legend == ['runs', 'median', '90th percentile', 'proposed 90th percentile']
    ticks = [label.get_text().replace('\n', ' ') for label in axis.get_xticklabels()]
    assert ticks == [compare.MODE_NAMES[mode] for mode in levels]
    notes = [child.get_text() for child in axis.texts]
    assert notes == ['1 diverged, p90 = inf']
    low, high = axis.get_ylim()
    assert low < 1e-3 and high > 9e-2 * 1.3  # every run inside the axes
    assert_real_png(tmp_path / 'sweep.png')
