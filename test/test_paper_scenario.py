"""The paper's experiment in the pure simulator, and the scenario files."""

import numpy as np
import pytest

from wmr_backstepping.config.parameters import ConfigError
from wmr_backstepping.config.scenario import load_scenario, read_parameter_file
from wmr_backstepping.core.metrics import convergence_time, rms, window
from wmr_backstepping.runtime.simulator import simulate
from wmr_backstepping.tools import compare
from wmr_backstepping.tools import simulate as simulate_tool


@pytest.fixture(scope='module')
def paper_runs():
    runs = {}
    for mode in ('backstepping', 'kinematic', 'inverse_dynamics', 'adaptive_inverse_dynamics'):
        scenario = load_scenario('paper_circle.yaml')
        scenario.mode = mode
        runs[mode] = simulate(scenario)
    return runs


def test_paper_scenario_file_matches_the_paper():
    scenario = load_scenario('paper_circle.yaml')
    plant = scenario.plant
    assert plant.robot.dynamics.theta1 == 0.2604
    assert scenario.controller_robot == plant.robot  # the controller knows the plant exactly
    assert (plant.robot.mass, plant.robot.inertia) == (1.5, 0.03)
    assert scenario.kinematic.a == 0.2
    assert (plant.initial_state.x, plant.initial_state.y) == (2.0, 3.0)
    assert plant.initial_state.yaw == 0.0
    assert scenario.dynamic.k1 == (120.0, 14.0) and scenario.dynamic.k2 == (75.0, 2.0)
    assert scenario.trajectory.sample(0.0).position == pytest.approx((2.0, 0.0))
    assert scenario.trajectory.sample(10.0).position == pytest.approx((0.0, 2.0))
    assert plant.disturbance(49.99, plant.initial_state) == (0.0, 0.0)
    assert plant.disturbance(50.0, plant.initial_state) == (-0.5, 0.02)
    # Ideal sensors and actuators, a 50 Hz clock whose instants the preview covers.
    assert (plant.encoder_ticks, plant.velocity_noise, plant.command_latency) == (0, (0, 0), 0)
    assert (scenario.clock_period, scenario.preview_steps) == (0.02, 4)
    assert scenario.duration == 100.0


def test_estimate_converges_to_the_applied_force(paper_runs):
    run = paper_runs['backstepping']
    t = run['t']
    for estimate, truth in (('force_hat', -0.5), ('torque_hat', 0.02)):
        settle = convergence_time(t, run[estimate], np.full_like(t, truth), 50.0, 0.05)
        assert settle is not None and 50.0 + settle <= 55.0, estimate
        later = t >= 55.0
        assert np.all(np.abs(run[estimate][later] - truth) <= 0.05 * abs(truth)), estimate
    quiet = window(t, 20.0, 49.9)  # after the start-up transient, before the step
    assert np.abs(run['force_hat'][quiet]).max() < 1e-3


def test_distance_error_small_after_the_step(paper_runs):
    run = paper_runs['backstepping']
    t, error = run['t'], run.distance_error
    assert error[0] > 2.5  # it really starts 3 m away
    assert rms(error[window(t, 60.0, 100.0)]) < 0.002
    assert error[t >= 50.0].max() < 0.02


def test_kinematic_only_baseline_keeps_an_error(paper_runs):
    run = paper_runs['kinematic']
    t, error = run['t'], run.distance_error
    assert error[window(t, 55.0, 100.0)].min() > 0.05


def test_proposed_controller_beats_every_baseline(paper_runs):
    after = {mode: rms(run.distance_error[window(run['t'], 60.0, 100.0)])
             for mode, run in paper_runs.items()}
    assert after['inverse_dynamics'] > 0.01  # no estimator: a steady offset remains
    for mode in ('kinematic', 'inverse_dynamics', 'adaptive_inverse_dynamics'):
        assert after['backstepping'] < after[mode], mode


def test_figure8_scenario_tracks():
    scenario = load_scenario('figure8.yaml')
    assert scenario.duration == 200.0
    scenario.duration = 60.0
    run = simulate(scenario)
    assert run.distance_error[run['t'] > 30.0].max() < 0.01


def test_bad_scenario_files_refused(tmp_path):
    bad_value = tmp_path / 'bad_value.yaml'
    bad_value.write_text('kinematic_controller:\n  ros__parameters:\n    a: -1.0\n')
    with pytest.raises(ConfigError, match=r"kinematic_controller: parameter 'a' must be >= "):
        load_scenario(bad_value)
    unknown = tmp_path / 'unknown.yaml'
    unknown.write_text('sim_plant:\n  ros__parameters:\n    duration: 10.0\n    colour: 1\n')
    with pytest.raises(ConfigError, match=r'sim_plant: unknown parameter\(s\): colour'):
        load_scenario(unknown)
    typo = tmp_path / 'typo.yaml'
    typo.write_text('dynamic_controller:\n  ros__parameters:\n    gama: [1.0, 1.0]\n')
    with pytest.raises(ConfigError, match=r'gama \(did you mean gamma\?\)'):
        load_scenario(typo)
    renamed = tmp_path / 'renamed.yaml'
    renamed.write_text('/**:\n  ros__parameters:\n    track: 0.3\n')
    with pytest.raises(ConfigError, match=r"'track' was renamed: use wheel_separation"):
        load_scenario(renamed)
    coarse = tmp_path / 'coarse.yaml'
    coarse.write_text('trajectory_generator:\n  ros__parameters:\n    preview_steps: 1\n')
    with pytest.raises(ConfigError, match=r'use preview_steps >= 3'):
        load_scenario(_with(coarse, 'paper_circle.yaml'))
    broken = tmp_path / 'broken.yaml'
    broken.write_text('/**/sim_plant:\n  ros__parameters:\n    radius: [1.0\n    x: 1\n')
    with pytest.raises(ConfigError, match=r'is not valid YAML \(line 4, column 6\): '):
        read_parameter_file(broken)
    tabs = tmp_path / 'tabs.yaml'
    tabs.write_text('/**/sim_plant:\n\tros__parameters: 1\n')
    with pytest.raises(ConfigError, match=r'is not valid YAML \(line 2, column 1\): '):
        read_parameter_file(tabs)
    with pytest.raises(ConfigError, match=r"config file 'missing.yaml' not found"):
        read_parameter_file('missing.yaml')
    unstable = tmp_path / 'unstable.yaml'
    unstable.write_text(
        '/**:\n  ros__parameters:\n    control_period: 0.01\n'
        'sim_plant:\n  ros__parameters:\n    duration: 10.0\n')
    with pytest.raises(ValueError, match=r'diverge at control_period 0.01 s.*use control_period'):
        simulate(load_scenario(unstable))


def _with(extra, name):
    """Return a scenario document: a shipped file with the sections of ``extra`` merged."""
    document = read_parameter_file(name)
    for node, section in read_parameter_file(extra).items():
        document.setdefault(node, {'ros__parameters': {}})['ros__parameters'].update(
            section['ros__parameters'])
    return document


def test_simulate_command_prints_metrics(capsys, tmp_path):
    out = tmp_path / 'metrics.json'
    assert simulate_tool.main(['paper_circle.yaml', '--duration', '60', '--json',
                               str(out)]) == 0
    printed = capsys.readouterr().out.splitlines()
    assert any(line.split()[:4] == ['distance', 'error', 'RMS', 'after'] and
               line.endswith(' m') for line in printed), printed
    assert any(line.startswith('  torque estimate final error') and line.endswith(' N m')
               for line in printed), printed
    assert '"torque_convergence_time"' in out.read_text()
    assert simulate_tool.main(['nowhere.yaml']) == 2
    assert 'not found' in capsys.readouterr().err


def test_simulate_without_a_disturbance_prints_only_what_applies(capsys, tmp_path):
    calm = tmp_path / 'calm.yaml'
    calm.write_text('/**/sim_plant:\n  ros__parameters:\n    disturbance: none\n'
                    '    duration: 5\n')  # an integer for a double, as the nodes take it
    assert simulate_tool.main([str(calm)]) == 0
    printed = capsys.readouterr().out
    assert 'None' not in printed and 'nan' not in printed and 'n/a' not in printed
    assert 'no disturbance in this scenario' in printed
    assert 'final distance error' in printed and 'linear command RMS' in printed


def test_the_comparison_legend_leaves_every_curve_visible(tmp_path, keep_figure):
    drawn = keep_figure(compare)
    t = np.linspace(0.0, 100.0, 1001)
    results = {mode: {'t': t, 'error': np.full_like(t, level),
                      'metrics': {'disturbance_onset': 50.0}}
               for mode, level in (('backstepping', 1e-4), ('kinematic', 0.1),
                                   ('inverse_dynamics', 0.01))}
    compare.plot(results, tmp_path / 'errors.png')
    figure = drawn['figure']
    axis = figure.axes[0]
    legend = axis.get_legend()
    assert len(legend.get_texts()) == 5  # three modes, the onset, the 5 mm line
    box, area = legend.get_window_extent(), axis.get_window_extent()
    assert box.y1 <= area.y0  # under the plotting area, hiding none of it
    assert box.y0 >= 0.0  # and still on the figure
