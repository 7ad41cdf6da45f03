"""
The realistic scenario: latency and encoders in the gain/rate check, divergence, comparison.

Issue #13: measured through the graph with 2400-pulse encoders, velocity noise and a 10 ms
command latency, the paper's gains and k1 [40, 10], k2 [20, 3], gamma [2, 2] diverged
although the start-up check (which knew neither the latency nor the encoders) had accepted
them, and the diverging plant ended in a traceback. Everything here runs in the pure
simulator, which uses the Plant that sim_plant runs.
"""

import copy
from dataclasses import replace
import json
import re

import numpy as np
import pytest

from wmr_backstepping.config.parameters import ConfigError, resolve
from wmr_backstepping.config.scenario import load_scenario, read_parameter_file
from wmr_backstepping.config.specs import DYNAMIC_CONTROLLER
from wmr_backstepping.core.dynamic import DynamicGains, MODES
from wmr_backstepping.core.metrics import rms, window
from wmr_backstepping.core.model import DynamicParameters, PRESETS, RobotState
from wmr_backstepping.core.stability import (
    check_gain_rate, loop_matrix, spectral_radius, worst_spectral_radius)
from wmr_backstepping.nodes.dynamic_controller import check_stability as node_check
from wmr_backstepping.runtime.plant import PlantDiverged
from wmr_backstepping.runtime.simulator import check_scenario, simulate
from wmr_backstepping.tools import compare
from wmr_backstepping.tools import simulate as simulate_tool
import yaml

REALISTIC = 'paper_circle_realistic.yaml'
PIONEER = PRESETS['pioneer3dx_laser']

#: The three gain sets of the issue: (k1, k2, gamma).
PAPER = ([120.0, 14.0], [75.0, 2.0], [5.0, 5.0])
MIDDLE = ([40.0, 10.0], [20.0, 3.0], [2.0, 2.0])
MODERATE = ([20.0, 10.0], [10.0, 5.0], [1.0, 1.0])


def gains(k1, k2, gamma) -> DynamicGains:
    return DynamicGains(k1=tuple(k1), k2=tuple(k2), gamma=tuple(gamma))


def observed(k1, k2, gamma, limits: bool = True, **plant):
    """Return the issue's document: paper_circle.yaml, 2400 pulses, noise, 10 ms latency."""
    document = copy.deepcopy(read_parameter_file('paper_circle.yaml'))
    values = document['/**/sim_plant']['ros__parameters']
    values.update(encoder_ticks=2400, velocity_noise=[0.005, 0.01], command_latency=0.01)
    values.update(plant)
    if not limits:
        del values['linear'], values['angular']
    document['/**/dynamic_controller']['ros__parameters'].update(k1=k1, k2=k2, gamma=gamma)
    return document


def error_after(run, start: float = 50.0) -> float:
    return rms(run.distance_error[window(run['t'], start, run['t'][-1])])


# -- the check with latency and measurement path ---------------------------------------------

def test_default_path_is_todays_check():
    paper = gains(*PAPER)
    for point in ((0.0, 0.0), (0.75, 1.745)):
        assert spectral_radius('backstepping', PIONEER, paper, 0.005, point) == \
            spectral_radius('backstepping', PIONEER, paper, 0.005, point, 0.0, 'exact')
    # No latency, exact measurement: the map's state is (v, tau, d_hat) as before.
    assert loop_matrix('backstepping', PIONEER, paper, 0.005, (0.0, 0.0)).shape == (6, 6)
    assert loop_matrix('inverse_dynamics', PIONEER, paper, 0.005, (0.0, 0.0)).shape == (4, 4)


def test_a_delay_adds_the_held_commands_and_the_encoder_mean_a_state():
    paper = gains(*PAPER)
    # Two whole periods: tau_(k-1) and tau_(k-2) held; 2.5 periods: tau_(k-3) as well.
    assert loop_matrix('backstepping', PIONEER, paper, 0.005, (0.0, 0.0), 0.01).shape == \
        (8, 8)
    assert loop_matrix('backstepping', PIONEER, paper, 0.005, (0.0, 0.0), 0.0125).shape == \
        (10, 10)
    assert loop_matrix('backstepping', PIONEER, paper, 0.005, (0.0, 0.0), 0.0,
                       'encoder').shape == (8, 8)
    # The fraction of a period moves the radius continuously to the next whole period.
    moderate = gains(*MODERATE)
    whole = spectral_radius('backstepping', PIONEER, paper, 0.005, (0.0, 0.0), 0.01)
    almost = spectral_radius('backstepping', PIONEER, paper, 0.005, (0.0, 0.0), 0.00999)
    assert almost == pytest.approx(whole, abs=5e-3)
    radii = [spectral_radius('backstepping', PIONEER, moderate, 0.005, (0.0, 0.0), latency)
             for latency in (0.0, 0.0025, 0.005, 0.0075, 0.01)]
    assert all(0.9 < radius < 1.0 for radius in radii)
    with pytest.raises(ValueError, match='measurement must be one of exact, encoder'):
        spectral_radius('backstepping', PIONEER, paper, 0.005, (0.0, 0.0), 0.0, 'odom')
    with pytest.raises(ValueError, match='command latency must be a finite number >= 0'):
        check_gain_rate('backstepping', PIONEER, paper, 0.005, latency=-0.01)
    with pytest.raises(ValueError, match='at most 200'):
        spectral_radius('backstepping', PIONEER, paper, 0.001, (0.0, 0.0), 0.5)


def test_the_issues_gain_sets_accepted_today_refused_with_latency_and_encoders():
    radii = {}
    for name, values in (('paper', PAPER), ('middle', MIDDLE), ('moderate', MODERATE)):
        today = worst_spectral_radius('backstepping', PIONEER, gains(*values), 0.005)
        real = worst_spectral_radius('backstepping', PIONEER, gains(*values), 0.005,
                                     latency=0.01, measurement='encoder')
        radii[name] = (today, real)
        # What the check said at the time: accepted.
        assert check_gain_rate('backstepping', PIONEER, gains(*values), 0.005) < 1.0
    assert radii['paper'][1] > 1.4 and radii['middle'][1] > 1.01
    assert radii['moderate'][1] < 0.99
    for values in (PAPER, MIDDLE):
        with pytest.raises(ValueError) as info:
            check_gain_rate('backstepping', PIONEER, gains(*values), 0.005, latency=0.01,
                            measurement='encoder')
        message = str(info.value)
        assert 'diverge at control_period 0.005 s with command latency 0.01 s and ' \
            'encoder-mean velocity' in message
        assert 'lower gamma to <=' in message and 'lower the gains to k1 <=' in message
    assert check_gain_rate('backstepping', PIONEER, gains(*MODERATE), 0.005, latency=0.01,
                           measurement='encoder') < 1.0


def test_scenario_passes_the_plants_path_to_the_check():
    for values in (PAPER, MIDDLE):
        scenario = load_scenario(observed(*values))
        with pytest.raises(ValueError, match='with command latency 0.01 s and encoder-mean'):
            check_scenario(scenario)
        with pytest.raises(ValueError, match='command latency 0.01 s'):
            simulate(scenario)
    assert check_scenario(load_scenario(observed(*MODERATE))) < 1.0
    # The same gains on ideal sensors and actuators are accepted.
    assert check_scenario(load_scenario(observed(*PAPER, encoder_ticks=0,
                                                 command_latency=0.0))) < 1.0


def test_the_node_check_takes_its_latency_and_measurement_parameters():
    values = resolve(DYNAMIC_CONTROLLER, {'k1': PAPER[0], 'k2': PAPER[1], 'gamma': PAPER[2]})
    assert (values['stability_command_latency'], values['stability_measurement']) == \
        (0.0, 'exact')
    assert node_check(values) < 1.0
    values.update(stability_command_latency=0.01, stability_measurement='encoder')
    with pytest.raises(ValueError, match='with command latency 0.01 s and encoder-mean'):
        node_check(values)
    spec = {spec.name: spec for spec in DYNAMIC_CONTROLLER}
    assert spec['stability_command_latency'].read_only
    assert spec['stability_measurement'].choices == ('exact', 'encoder')
    assert spec['stability_measurement'].validate('odom') is not None


def test_loader_refuses_a_controller_told_another_path_than_its_plant():
    document = observed(*MODERATE)
    section = document['/**/dynamic_controller']['ros__parameters']
    section['stability_command_latency'] = 0.005
    with pytest.raises(ConfigError, match='stability_command_latency 0.005 s but sim_plant '
                       'has command_latency 0.01 s: set stability_command_latency: 0.01'):
        load_scenario(document)
    section['stability_command_latency'] = 0.01
    section['stability_measurement'] = 'exact'
    with pytest.raises(ConfigError, match='set stability_measurement: encoder'):
        load_scenario(document)
    section['stability_measurement'] = 'encoder'
    assert load_scenario(document).plant.command_latency == 0.01


# -- the issue's gain sets in the simulator --------------------------------------------------

@pytest.mark.parametrize('values', [PAPER, MIDDLE], ids=['paper', 'middle'])
def test_refused_sets_do_diverge(values):
    # Without actuator limits the plant diverges, as sim_plant did through the graph.
    with pytest.raises(PlantDiverged, match='diverged at t = [0-9.]+ s'):
        simulate(load_scenario(observed(*values, limits=False, duration=5.0)),
                 check_stability=False)


def test_refused_sets_run_into_the_actuator_limits_and_the_moderate_one_tracks():
    runs = {name: simulate(load_scenario(observed(*values)), check_stability=False)
            for name, values in (('paper', PAPER), ('middle', MIDDLE),
                                 ('moderate', MODERATE))}
    # The accepted set tracks: sub-mm after the step, commands inside the limits.
    assert error_after(runs['moderate']) < 0.002
    assert np.abs(runs['moderate']['u_ref']).max() < 1.2
    for name in ('paper', 'middle'):
        # The velocity loop's own command leaves the actuator range (held only by the
        # saturation of the plant), and the error after the step is several times larger.
        assert np.abs(runs[name]['u_ref']).max() > 2.0, name
        assert error_after(runs[name]) > 5.0 * error_after(runs['moderate']), name


def test_the_checks_gamma_boundary_is_the_simulators():
    # The paper's k1, k2 under the issue's path: the check says which gamma would do; just
    # below it the loop tracks, above it the plant diverges.
    with pytest.raises(ValueError) as info:
        check_scenario(load_scenario(observed(*PAPER)))
    limit = float(re.search(r'lower gamma to <= \[([0-9.]+)', str(info.value)).group(1))
    assert 0.2 < limit < 0.5
    below = [0.8 * limit] * 2
    run = simulate(load_scenario(observed(PAPER[0], PAPER[1], below, limits=False,
                                          duration=30.0)))
    assert rms(run.distance_error[window(run['t'], 20.0, 30.0)]) < 0.005
    with pytest.raises(PlantDiverged):
        simulate(load_scenario(observed(PAPER[0], PAPER[1], [1.3 * limit] * 2,
                                        limits=False, duration=30.0)), check_stability=False)


# -- a diverging plant ends with one line ----------------------------------------------------

def test_measurement_overflow_is_a_divergence():
    # Wheel angles beyond the floats while the model's state is still finite: the encoder
    # path overflowed (OverflowError) before; it is a PlantDiverged now.
    scenario = load_scenario('paper_circle.yaml')
    scenario.mode = 'kinematic'
    robot = replace(scenario.plant.robot, dynamics=DynamicParameters.from_sequence(
        [0.2604, 0.2509, 0.0, 0.9965, 0.0, 1.0768]))
    scenario.plant = replace(scenario.plant, robot=robot, encoder_ticks=10 ** 6,
                             initial_state=RobotState(0.0, 0.0, 0.0, 2e306, 0.0))
    with pytest.raises(PlantDiverged, match='the measurement diverged at t = 0.005 s'):
        simulate(scenario, check_stability=False)


def wrong_model_file(folder):
    """
    Write paper_circle.yaml without actuator limits, the controller believing th1, th2 x3.

    The check accepts its gains on the believed model, but not the plant's: the loop diverges.
    """
    document = copy.deepcopy(read_parameter_file('paper_circle.yaml'))
    plant = document['/**/sim_plant']['ros__parameters']
    del plant['linear'], plant['angular']
    document['/**/dynamic_controller']['ros__parameters'].update(
        robot='custom', theta=[0.7812, 0.7527, -0.000499, 0.9965, 0.00263, 1.0768])
    path = folder / 'wrong_model.yaml'
    path.write_text(yaml.safe_dump(document), encoding='utf-8')
    return path


def test_simulate_tool_prints_one_line_for_a_diverging_loop(tmp_path, capsys):
    # Gains the check accepts on the model the controller believes (th1, th2 three times
    # the plant's): the check cannot see it, the loop diverges, the tool says so in a line.
    path = wrong_model_file(tmp_path)
    assert simulate_tool.main([str(path), '--duration', '2']) == 1
    captured = capsys.readouterr()
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1, captured.err
    assert re.match(r'simulate: error: the model diverged at t = 0\.\d+ s.*: the closed loop '
                    r'diverged$', lines[0])
    assert 'Traceback' not in captured.err + captured.out


def test_compare_tool_prints_one_line_for_a_diverging_mode(tmp_path, capsys):
    # The same wrong model: compare names the mode whose loop diverged, in one line.
    path = wrong_model_file(tmp_path)
    assert compare.main(['--params', str(path), '--duration', '2',
                         '--out', str(tmp_path / 'out')]) == 1
    captured = capsys.readouterr()
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1, captured.err
    assert lines[0].startswith('compare: error: backstepping: the model diverged at t = ')
    assert 'Traceback' not in captured.err + captured.out


# -- the realistic scenario file -------------------------------------------------------------

def test_realistic_file_is_the_papers_experiment_on_a_realistic_robot():
    scenario = load_scenario(REALISTIC)
    plant = scenario.plant
    assert plant.robot.dynamics == PIONEER
    believed = scenario.controller_robot.dynamics.as_tuple()
    # Identified from a recording (not the exact model): the dominant terms within 1 %.
    assert believed != PIONEER.as_tuple()
    for index in (0, 1, 3, 5):
        assert believed[index] == pytest.approx(PIONEER.as_tuple()[index], rel=0.01)
    assert plant.encoder_ticks == 600 and plant.velocity_noise == (0.005, 0.01)
    assert 0.005 <= plant.command_latency <= 0.01 and scenario.control_period == 0.005
    assert (plant.max_linear, plant.max_angular) == (1.2, 5.24)
    assert plant.disturbance(50.0, plant.initial_state) == (-0.5, 0.02)
    assert scenario.duration == 100.0
    document = read_parameter_file(REALISTIC)
    told = document['/**/dynamic_controller']['ros__parameters']
    assert told['stability_command_latency'] == plant.command_latency
    assert told['stability_measurement'] == 'encoder'


def test_check_accepts_the_realistic_gains_and_refuses_the_papers_there():
    scenario = load_scenario(REALISTIC)
    assert check_scenario(scenario) < 0.99
    # Also on the true model (the controller's is 5-20 % off).
    assert worst_spectral_radius('backstepping', scenario.plant.robot.dynamics,
                                 scenario.dynamic, 0.005, latency=0.01,
                                 measurement='encoder') < 0.99
    for mode in MODES:
        scenario.mode = mode
        check_scenario(scenario)  # the baselines' gains too: compare runs them checked
    scenario.mode = 'backstepping'
    scenario.dynamic = gains(*PAPER)
    with pytest.raises(ValueError, match='command latency 0.01 s and encoder-mean velocity'):
        check_scenario(scenario)


@pytest.fixture(scope='module')
def comparison(tmp_path_factory):
    out = tmp_path_factory.mktemp('comparison')
    status = compare.main(['--params', REALISTIC, '--out', str(out)])
    return status, out


def test_compare_writes_every_mode_in_one_table_and_one_figure(comparison):
    status, out = comparison
    text = (out / 'comparison.md').read_text(encoding='utf-8')
    for mode in MODES:
        assert text.count('| {} |'.format(compare.MODE_NAMES[mode])) == 1, mode
    figure = out / 'distance_error_comparison.png'
    assert figure.read_bytes()[:8] == b'\x89PNG\r\n\x1a\n' and figure.stat().st_size > 10000
    assert sorted(json.loads((out / 'comparison.json').read_text())) == sorted(MODES)
    assert status == 0  # the tool's own verdict: the proposed controller is ahead


def test_backstepping_has_the_lowest_error_after_the_disturbance(comparison):
    _, out = comparison
    metrics = json.loads((out / 'comparison.json').read_text())
    after = {mode: metrics[mode]['rms_after'] for mode in MODES}
    assert min(after, key=after.get) == 'backstepping', after
    assert after['backstepping'] < 0.002  # the 600-pulse quantization is what is left
    for mode in ('inverse_dynamics', 'adaptive_inverse_dynamics', 'kinematic'):
        assert after[mode] > 2.0 * after['backstepping'], (mode, after)


def test_force_estimate_tracks_the_applied_load():
    # The controller believes the identified model: the estimate's mean over 60-100 s is
    # the applied force and torque within 10 %.
    run = simulate(load_scenario(REALISTIC))
    late = window(run['t'], 60.0, 100.0)
    for estimate, truth in (('force_hat', -0.5), ('torque_hat', 0.02)):
        assert np.all(run[estimate.replace('_hat', '')][late] == truth)
        assert run[estimate][late].mean() == pytest.approx(truth, rel=0.10), estimate
    assert error_after(run) < 0.002


def test_with_a_model_20_percent_off_the_estimate_takes_the_model_error_too():
    # th1, th2 5 % off and th3..th6 20 % off: d_hat estimates the load plus the model
    # error, a constant on the steady circle that is there before the load too (-0.34 N,
    # +0.004 N m here); the estimate's step at the disturbance is the applied load.
    wrong = DynamicParameters.from_sequence(
        [0.2734, 0.2383, -0.000599, 0.7972, 0.003156, 1.2922])
    scenario = load_scenario(REALISTIC)
    scenario.controller_robot = replace(scenario.controller_robot, dynamics=wrong)
    run = simulate(scenario)
    t = run['t']
    late, quiet = window(t, 60.0, 100.0), window(t, 30.0, 49.9)
    for estimate, truth in (('force_hat', -0.5), ('torque_hat', 0.02)):
        step = run[estimate][late].mean() - run[estimate][quiet].mean()
        assert step == pytest.approx(truth, rel=0.10), estimate
    assert abs(run['force_hat'][late].mean() - (-0.5)) > 0.1  # the level is off
    assert error_after(run) < 0.002
