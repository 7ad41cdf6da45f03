"""Identification of th1..th6 (core, tool) and the excitation signal that feeds it."""

import dataclasses
import math
from pathlib import Path
from typing import Dict, Tuple

import numpy as np
import pytest
from rclpy.serialization import serialize_message

from wmr_backstepping.bag import BagWriter
from wmr_backstepping.config.scenario import (
    load_scenario, node_values, read_parameter_file, robot_parameters)
from wmr_backstepping.config.specs import DYNAMIC_CONTROLLER
from wmr_backstepping.core.excitation import check_limits, Excitation, ExcitationConfig
from wmr_backstepping.core.identification import (
    IdentificationError, IdentificationOptions, identify, least_squares, render_parameter_file,
    yaml_float)
from wmr_backstepping.core.model import DynamicParameters, PRESETS, RobotParameters, RobotState
from wmr_backstepping.messages.conversions import from_seconds, odometry_message, twist_stamped
from wmr_backstepping.runtime.plant import Plant, PlantConfig
from wmr_backstepping.runtime.simulator import simulate
from wmr_backstepping.tools import identify as identify_tool
import yaml

PERIOD = 0.005  # [s] control period of the simulation
LATENCY = 0.01  # [s] command latency of the plant: two periods
DURATION = 90.0  # [s] of excitation per preset
Record = Tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]


def record(dynamics: DynamicParameters, commands: Tuple[np.ndarray, np.ndarray],
           period: float = PERIOD, latency: float = LATENCY, encoder_ticks: int = 600,
           noise: Tuple[float, float] = (0.005, 0.01), max_linear: float = 0.0,
           seed: int = 3) -> Record:
    """
    Drive the simulated robot open-loop with the commands, one per period.

    :returns: (t, u_ref, w_ref, u, w): command k is sent at t[k], measured u, w at t[k]
    """
    plant = Plant(PlantConfig(robot=RobotParameters(dynamics), encoder_ticks=encoder_ticks,
                              velocity_noise=noise, command_latency=latency,
                              max_linear=max_linear, seed=seed))
    u_ref, w_ref = commands
    u, w = np.empty(len(u_ref)), np.empty(len(u_ref))
    measurement = plant.measure()
    for k in range(len(u_ref)):
        u[k], w[k] = measurement.state.u, measurement.state.w
        measurement = plant.step((float(u_ref[k]), float(w_ref[k])), period)
    return period * np.arange(len(u_ref)), u_ref, w_ref, u, w


def excitation_commands(duration: float = DURATION, period: float = PERIOD,
                        **config) -> Tuple[np.ndarray, np.ndarray]:
    """Return the excitation sampled at the control instants of a run."""
    excitation = Excitation(ExcitationConfig(duration=duration, **config))
    return excitation.commands(period * np.arange(int(round(duration / period)) + 1))


def run(data: Record, options: IdentificationOptions = None):
    """Identify a record whose commands and measurements share the time grid."""
    t, u_ref, w_ref, u, w = data
    return identify(t, u_ref, w_ref, t, u, w, options)


@pytest.fixture(scope='module')
def preset_runs() -> Dict[str, tuple]:
    """Record 90 s of the default excitation for each preset (600-pulse encoders, noise)."""
    commands = excitation_commands()
    runs = {}
    for name, dynamics in PRESETS.items():
        data = record(dynamics, commands)
        runs[name] = (data, run(data))
    return runs


# -- excitation ---------------------------------------------------------------------------

def test_default_multisine_has_the_configured_peak_and_rests_outside_the_run():
    config = ExcitationConfig()
    assert (config.offset, config.amplitude, config.band, config.duration) == (
        (0.3, 0.0), (0.2, 0.8), (0.05, 1.5), 120.0)
    excitation = Excitation(config)
    peak_u, peak_w = excitation.peak()
    # Normalized: the deviation's peak is the amplitude (the offset adds on u).
    assert peak_u == pytest.approx(0.5, abs=1e-3)
    assert peak_w == pytest.approx(0.8, abs=1e-3)
    t = np.arange(0.0, 120.0, 0.001)
    u, w = excitation.commands(t)
    assert np.max(np.abs(u)) <= peak_u + 1e-3 and np.max(np.abs(w)) <= peak_w + 1e-3
    assert np.max(np.abs(w)) > 0.79  # the peak is reached
    steady = (t > 10.0) & (t < 110.0)
    assert np.mean(u[steady]) == pytest.approx(0.3, abs=0.02)
    assert np.mean(w[steady]) == pytest.approx(0.0, abs=0.03)
    # Two frequency grids (odd / even multiples of f_min / 2): uncorrelated channels.
    assert abs(np.corrcoef(u[steady], w[steady])[0, 1]) < 0.1
    for time in (-1.0, -1e-9, 120.0 + 1e-9, 500.0):
        assert excitation.command(time) == (0.0, 0.0)
    assert excitation.command(0.0) == (0.0, 0.0)  # faded in from rest
    assert excitation.command(60.0) == pytest.approx(
        (float(u[60000]), float(w[60000])), abs=1e-12)
    # Fade in and out: small within the first and last 0.2 s of the 2 s ramps.
    assert np.max(np.abs(u[t < 0.2])) < 0.02 and np.max(np.abs(u[t > 119.8])) < 0.02


def test_multisine_band_and_seed():
    t = np.arange(0.0, 40.0, 0.005)  # one period of the 0.025 Hz grid
    u, w = Excitation(ExcitationConfig(duration=40.0, ramp_time=0.0)).commands(t)
    for signal, parity in ((u - 0.3, 1), (w, 0)):
        spectrum = np.abs(np.fft.rfft(signal)) / len(t)
        frequencies = np.fft.rfftfreq(len(t), 0.005)
        lines = frequencies[spectrum > 0.2 * spectrum.max()]
        assert lines.min() >= 0.05 - 1e-9 and lines.max() <= 1.5 + 1e-9
        harmonics = np.round(lines / 0.025).astype(int)
        assert np.all(harmonics % 2 == parity)
    again = Excitation(ExcitationConfig(duration=40.0, ramp_time=0.0)).commands(t)
    other = Excitation(ExcitationConfig(duration=40.0, ramp_time=0.0, seed=1)).commands(t)
    assert np.array_equal(again[0], u)
    assert not np.allclose(other[0], u)


def test_prbs_switches_between_two_levels_per_channel():
    config = ExcitationConfig(signal='prbs', offset=(0.2, 0.1), amplitude=(0.1, 0.5),
                              ramp_time=0.0, duration=60.0)
    excitation = Excitation(config)
    u, w = excitation.commands(np.arange(0.0, 60.0, 0.01))
    assert set(np.round(u, 9)) == {0.1, 0.3}
    assert set(np.round(w, 9)) == {-0.4, 0.6}
    assert excitation.peak() == pytest.approx((0.3, 0.6))
    assert abs(np.corrcoef(u, w)[0, 1]) < 0.1


def test_check_limits_names_the_peak_the_limit_and_what_to_lower():
    config = ExcitationConfig()
    check_limits(config, 0.0, 0.0)  # 0 = no limit
    check_limits(config, 0.75, 1.745)  # Martins' Pioneer limits
    with pytest.raises(ValueError, match=r'excitation peak \|u_ref\| 0\.5 m/s exceeds '
                                         r'max_linear 0\.4 m/s: lower .*0\.3 \+ 0\.2.* 0\.1'):
        check_limits(config, 0.4, 0.0)
    with pytest.raises(ValueError, match=r'\|w_ref\| 0\.8 rad/s exceeds max_angular 0\.5'):
        check_limits(config, 0.0, 0.5)
    with pytest.raises(ValueError, match='max_linear must be >= 0'):
        check_limits(config, -1.0, 0.0)


@pytest.mark.parametrize('fields, message', [
    ({'signal': 'chirp'}, 'signal must be one of'),
    ({'band': (1.0, 0.5)}, 'f_max > f_min'),
    ({'band': (0.0, 1.0)}, 'f_min'),
    ({'amplitude': (-0.1, 0.5)}, 'amplitude must be >= 0'),
    ({'duration': 0.0}, 'duration must be > 0'),
    ({'ramp_time': 70.0}, 'ramp_time must be'),
    ({'offset': (0.1,)}, 'offset must have 2 elements'),
])
def test_excitation_config_refuses_bad_values(fields, message):
    with pytest.raises(ValueError, match=message):
        ExcitationConfig(**fields)


# -- identification -----------------------------------------------------------------------

@pytest.mark.parametrize('name', sorted(PRESETS))
def test_each_preset_is_identified_from_noisy_quantized_velocities(preset_runs, name):
    _, result = preset_runs[name]
    true = PRESETS[name].as_tuple()
    for index in (0, 1, 3, 5):  # th1, th2, th4, th6
        assert result.theta[index] == pytest.approx(true[index], rel=0.10), index
    assert min(result.fit) >= 90.0, result.fit
    # The plant's 10 ms latency plus half a period: encoder velocities are the mean
    # velocity over the period before the measurement.
    assert result.dead_time == pytest.approx(LATENCY + 0.5 * PERIOD, abs=0.002)
    assert result.sample_period == pytest.approx(PERIOD)
    # The default excitation keeps the regressors far from collinear.
    assert max(result.condition) < 50.0
    assert all(error > 0.0 and math.isfinite(error) for error in result.std_errors)
    # The filtered residuals are correlated: Newey-West errors are several times the
    # classic ones, and the actual errors of th2, th4, th6 lie within a few of them.
    for index in range(6):
        assert result.robust_errors[index] > 2.0 * result.std_errors[index], index
    for index in (1, 3, 5):
        assert abs(result.theta[index] - true[index]) < 4.0 * result.robust_errors[index]
    assert result.notes == []
    assert result.samples[1] == pytest.approx(0.3 * DURATION / PERIOD, rel=0.01)
    validation = result.validation
    assert len(validation.t) == len(validation.u_sim) == result.samples[1]
    assert validation.t[0] == pytest.approx(0.7 * DURATION, abs=0.01)
    assert validation.cutoff == 5.0


def test_closed_form_noise_free_data_is_identified_exactly():
    # th3 = th5 = 0: each channel is first order, whose response to held commands is
    # known in closed form: u[k+1] = a u[k] + (1 - a) u_ref[k - d] / th4.
    theta = (0.2604, 0.2509, 0.0, 0.9965, 0.0, 1.0768)
    delay = 2
    u_ref, w_ref = excitation_commands(60.0)
    u, w = np.zeros(len(u_ref)), np.zeros(len(u_ref))
    a_u = math.exp(-theta[3] * PERIOD / theta[0])
    a_w = math.exp(-theta[5] * PERIOD / theta[1])
    for k in range(len(u_ref) - 1):
        j = k - delay
        held = (u_ref[j], w_ref[j]) if j >= 0 else (0.0, 0.0)
        u[k + 1] = a_u * u[k] + (1.0 - a_u) * held[0] / theta[3]
        w[k + 1] = a_w * w[k] + (1.0 - a_w) * held[1] / theta[5]
    t = PERIOD * np.arange(len(u_ref))
    result = identify(t, u_ref, w_ref, t, u, w)
    for index in (0, 1, 3, 5):
        assert result.theta[index] == pytest.approx(theta[index], rel=1e-3), index
    assert abs(result.theta[2]) < 1e-4 and abs(result.theta[4]) < 1e-4
    assert result.dead_time == pytest.approx(delay * PERIOD, abs=1e-5)
    assert min(result.fit) > 99.5
    assert max(result.residual) < 1e-5


def test_noise_free_plant_gives_its_latency_and_parameters():
    data = record(PRESETS['pioneer3dx'], excitation_commands(60.0), encoder_ticks=0,
                  noise=(0.0, 0.0))
    result = run(data)
    true = PRESETS['pioneer3dx'].as_tuple()
    for index in (0, 1, 3, 5):
        assert result.theta[index] == pytest.approx(true[index], rel=2e-3), index
    assert result.theta[2] == pytest.approx(true[2], abs=1e-3)
    assert result.theta[4] == pytest.approx(true[4], abs=1e-3)
    assert result.dead_time == pytest.approx(LATENCY, abs=2e-4)
    assert min(result.fit) > 99.0


def test_the_robust_errors_are_white_at_no_lag_and_widen_for_correlated_residuals():
    rng = np.random.default_rng(5)
    x = rng.normal(size=(4000, 3))
    white = rng.normal(size=4000)
    fit = least_squares(x, x @ [1.0, 2.0, 3.0] + white, lags=0)
    # No lag: White's heteroscedasticity-consistent errors, (X'X)^-1 X' diag(e^2) X (X'X)^-1.
    e = x @ [1.0, 2.0, 3.0] + white - x @ fit.theta
    inverse = np.linalg.inv(x.T @ x)
    hc0 = np.sqrt(np.diag(inverse @ (x.T * e * e) @ x @ inverse))
    assert fit.robust_errors == pytest.approx(hc0, rel=1e-9)
    # Residuals and regressors both smooth over 20 samples: the lagged terms widen them.
    smooth = np.ones(20) / 20.0
    xs = np.column_stack([np.convolve(x[:, i], smooth, 'same') for i in range(3)])
    es = np.convolve(white, smooth, 'same')
    plain = least_squares(xs, xs @ [1.0, 2.0, 3.0] + es, lags=0)
    lagged = least_squares(xs, xs @ [1.0, 2.0, 3.0] + es, lags=40)
    assert np.all(lagged.robust_errors > 2.0 * plain.robust_errors)
    assert lagged.std_errors == pytest.approx(plain.std_errors)


def test_constant_command_is_refused():
    u_ref, w_ref = excitation_commands(40.0)
    data = record(PRESETS['pioneer3dx_laser'], (np.full_like(u_ref, 0.3), w_ref))
    with pytest.raises(IdentificationError, match='no excitation on u_ref.*constant'):
        run(data)
    data = record(PRESETS['pioneer3dx_laser'], (u_ref, np.zeros_like(w_ref)))
    with pytest.raises(IdentificationError, match='no excitation on w_ref'):
        run(data)


def test_short_record_is_refused():
    data = record(PRESETS['pioneer3dx_laser'], excitation_commands(10.0))
    with pytest.raises(IdentificationError, match=r'too short: the record covers 10 s.*'
                                                  r'at least 20 s'):
        run(data)
    with pytest.raises(IdentificationError, match='too short'):
        identify([0.0, 0.1], [0.1, 0.2], [0.0, 0.1], [0.0, 0.1], [0.0, 0.1], [0.0, 0.1])


def test_saturated_records_are_refused():
    u_ref, w_ref = excitation_commands(40.0)
    # The robot clips at 0.25 m/s what asks up to 0.5 m/s: its velocity sits at the limit.
    data = record(PRESETS['pioneer3dx_laser'], (u_ref, w_ref), max_linear=0.25)
    with pytest.raises(IdentificationError, match=r'saturated: measured u is flat at its '
                                                  r'maximum 0\.25\d* m/s \(the top 20 % .*'
                                                  r'while u_ref keeps varying'):
        run(data)
    # Up to 0.45 m/s it follows most of the time: accepted.
    run(record(PRESETS['pioneer3dx_laser'], (u_ref, w_ref), max_linear=0.45))
    # Commands clipped by whoever sent them.
    clipped = (np.minimum(u_ref, 0.32), w_ref)
    data = record(PRESETS['pioneer3dx_laser'], clipped)
    with pytest.raises(IdentificationError, match=r'saturated: u_ref sits at its maximum '
                                                  r'0\.32 m/s for \d+ %'):
        run(data)


def test_prbs_is_not_mistaken_for_saturation():
    data = record(PRESETS['khepera3'], excitation_commands(60.0, signal='prbs'))
    result = run(data)
    true = PRESETS['khepera3'].as_tuple()
    for index in (0, 1, 3, 5):
        assert result.theta[index] == pytest.approx(true[index], rel=0.10), index


def test_collinear_regressors_are_refused():
    # u barely moves around 0.3 m/s: u w is then 0.3 w, collinear with w.
    t = PERIOD * np.arange(int(40.0 / PERIOD))
    _, w_ref = excitation_commands(40.0)
    u_ref = 0.3 + 0.003 * np.sin(2.0 * math.pi * 0.3 * t)
    data = record(PRESETS['pioneer3dx_laser'], (u_ref, w_ref[:len(t)]))
    with pytest.raises(IdentificationError, match=r'ill-conditioned: .* w equation .*'
                                                  r'condition number .* > 200'):
        run(data)


def test_impossible_model_and_bad_input_are_refused():
    u_ref, w_ref = excitation_commands(40.0)
    t, _, _, u, w = record(PRESETS['pioneer3dx_laser'], (u_ref, w_ref))
    with pytest.raises(IdentificationError, match=r'th1 = .* is not > 0|th4 = .* is not > 0'):
        identify(t, -u_ref, w_ref, t, u, w)  # commands of another robot (sign flipped)
    u[5] = math.nan
    with pytest.raises(IdentificationError, match='u has non-finite values'):
        identify(t, u_ref, w_ref, t, u, w)
    with pytest.raises(ValueError, match='validation_fraction'):
        IdentificationOptions(validation_fraction=0.0)


# -- parameter file -----------------------------------------------------------------------

def test_parameter_file_loads_as_the_dynamic_controllers_theta(preset_runs):
    _, result = preset_runs['pioneer3dx_laser']
    text = render_parameter_file(result, '/data/excitation_bag')
    assert text.startswith('# Identified dynamic model')
    assert '# source: /data/excitation_bag' in text
    assert 'fit u ' in text and 'standard errors Newey-West: th1 ' in text
    document = yaml.safe_load(text)
    values = node_values(document, 'dynamic_controller', DYNAMIC_CONTROLLER)
    assert values['robot'] == 'custom'
    loaded = robot_parameters(values).dynamics.as_tuple()
    assert loaded == pytest.approx(result.theta, rel=1e-8)
    # Any magnitude is written as a YAML float (PyYAML reads '1e-05' as a string).
    for value in (1e-5, -4.99e-4, 2.0, 0.2604, 1234567.0, -3.0e-12):
        assert yaml.safe_load(yaml_float(value)) == pytest.approx(value, rel=1e-8)
        assert isinstance(yaml.safe_load(yaml_float(value)), float)


# -- closed loop --------------------------------------------------------------------------

def test_identified_theta_tracks_the_paper_circle_like_the_true_one(preset_runs):
    _, result = preset_runs['pioneer3dx_laser']
    errors = []
    for dynamics in (PRESETS['pioneer3dx_laser'], result.parameters()):
        scenario = load_scenario('paper_circle.yaml')  # the plant is the true Pioneer
        scenario.duration = 70.0  # disturbance at 50 s
        scenario.controller_robot = dataclasses.replace(scenario.controller_robot,
                                                        dynamics=dynamics)
        outcome = simulate(scenario)
        after = outcome['t'] > 50.0
        errors.append(float(np.sqrt(np.mean(outcome.distance_error[after] ** 2))))
    true_rms, identified_rms = errors
    assert true_rms > 0.0
    assert identified_rms == pytest.approx(true_rms, rel=0.20)


# -- the identify tool --------------------------------------------------------------------

def write_bag(path: Path, data: Record, topics=('cmd_vel', 'odom')) -> None:
    """Write a record as cmd_vel (TwistStamped) and odom (Odometry) messages."""
    t, u_ref, w_ref, u, w = data
    with BagWriter(path) as bag:
        if 'odom' in topics:
            bag.add_topic('/odom', 'nav_msgs/msg/Odometry')
        if 'cmd_vel' in topics:
            bag.add_topic('/cmd_vel', 'geometry_msgs/msg/TwistStamped')
        for k in range(len(t)):
            stamp_ns = int(round(t[k] * 1e9))
            if 'odom' in topics:
                bag.write('/odom', serialize_message(odometry_message(
                    from_seconds(t[k]), RobotState(0.0, 0.0, 0.0, u[k], w[k]), 'odom',
                    'base_link')), stamp_ns)
            if 'cmd_vel' in topics:
                bag.write('/cmd_vel', serialize_message(twist_stamped(
                    from_seconds(t[k]), 'base_link', u_ref[k], w_ref[k])), stamp_ns + 1000)


def test_tool_identifies_a_bridge_rate_bag_end_to_end(tmp_path, capsys):
    # The Arduino bridge's 20 ms period with a 30 ms latency (1.5 periods).
    period = 0.02
    data = record(PRESETS['pioneer3dx'], excitation_commands(90.0, period), period=period,
                  latency=0.03)
    bag = tmp_path / 'excitation'
    write_bag(bag, data)
    out, figure = tmp_path / 'theta.yaml', tmp_path / 'validation.png'
    status = identify_tool.main([str(bag), '--out', str(out), '--figure', str(figure)])
    captured = capsys.readouterr()
    assert status == 0, captured.err
    assert 'th1 = ' in captured.out and 'Newey-West +- ' in captured.out
    assert 'condition numbers' in captured.out
    assert 'dead time: ' in captured.out and 'validation fit' in captured.out
    assert 'wrote {} and {}'.format(out, figure) in captured.out
    values = node_values(yaml.safe_load(out.read_text()), 'dynamic_controller',
                         DYNAMIC_CONTROLLER)
    theta = robot_parameters(values).dynamics.as_tuple()
    true = PRESETS['pioneer3dx'].as_tuple()
    for index in (0, 1, 3, 5):
        assert theta[index] == pytest.approx(true[index], rel=0.10), index
    assert '# source: {}'.format(bag) in out.read_text()
    png = figure.read_bytes()
    assert png[:8] == b'\x89PNG\r\n\x1a\n' and len(png) > 20000
    # Defaults: next to the bag.
    assert identify_tool.main([str(bag)]) == 0
    assert (tmp_path / 'identified_theta.yaml').read_text().splitlines()[-1] == \
        out.read_text().splitlines()[-1]
    assert (tmp_path / 'identified_theta.png').is_file()


def test_tool_refuses_a_bag_without_commands(tmp_path, capsys):
    data = record(PRESETS['pioneer3dx'], excitation_commands(5.0))
    bag = tmp_path / 'odom_only'
    write_bag(bag, data, topics=('odom',))
    status = identify_tool.main([str(bag), '--out', str(tmp_path / 'x.yaml')])
    err = capsys.readouterr().err
    assert status == 2
    assert err.startswith('identify: error: the bag has no cmd_vel messages')
    assert len(err.strip().splitlines()) == 1
    assert not (tmp_path / 'x.yaml').exists()


def test_tool_refuses_unreadable_bags_and_poor_records(tmp_path, capsys):
    assert identify_tool.main([str(tmp_path / 'nothing_here')]) == 2
    assert capsys.readouterr().err.startswith('identify: error: ')
    data = record(PRESETS['pioneer3dx'], excitation_commands(10.0))
    bag = tmp_path / 'short'
    write_bag(bag, data)
    assert identify_tool.main([str(bag)]) == 2
    err = capsys.readouterr().err
    assert err.startswith('identify: error: too short') and len(err.strip().splitlines()) == 1
    assert identify_tool.main([str(bag), '--validation-fraction', '2']) == 2
    assert 'validation_fraction' in capsys.readouterr().err


def test_a_lag_shorter_than_the_record_resolves_is_held_at_its_floor():
    # Wheel speed loops far faster than 50 Hz reports (the emulated Arduino's): the lag is
    # indistinguishable from dead time; th1, th2 are held at half a period x th4, th6 with
    # a note, not left near 0 (a singular model) or refused.
    period = 0.02
    fast = DynamicParameters(0.002, 0.002, 0.0, 1.0, 0.0, 1.0)
    data = record(fast, excitation_commands(90.0, period, band=(0.05, 2.0)), period=period,
                  latency=0.04, encoder_ticks=2400)
    result = run(data)
    assert result.theta[0] == pytest.approx(0.5 * period * result.theta[3], rel=1e-3)
    assert result.theta[1] == pytest.approx(0.5 * period * result.theta[5], rel=1e-3)
    assert result.theta[3] == pytest.approx(1.0, rel=0.05)
    assert result.theta[5] == pytest.approx(1.0, rel=0.05)
    assert 0.03 <= result.dead_time <= 0.06, result.dead_time
    assert min(result.fit) >= 90.0, result.fit
    assert sum('held at its floor' in note for note in result.notes) == 2, result.notes


def test_tool_writes_a_whole_scenario_from_a_base_file(tmp_path, capsys):
    period = 0.02
    data = record(PRESETS['pioneer3dx'], excitation_commands(60.0, period), period=period,
                  latency=0.03)
    bag = tmp_path / 'excitation'
    write_bag(bag, data)
    out = tmp_path / 'my_robot.yaml'
    assert identify_tool.main([str(bag), '--out', str(out), '--base', 'hardware.yaml']) == 0
    document = yaml.safe_load(out.read_text())
    base = read_parameter_file('hardware.yaml')
    values = node_values(document, 'dynamic_controller', DYNAMIC_CONTROLLER)
    assert values['robot'] == 'custom'
    assert values['theta'][0] == pytest.approx(PRESETS['pioneer3dx'].theta1, rel=0.1)
    assert values['k1'] == [20.0, 10.0]  # the rest of the base file is kept
    assert document['/**/arduino_bridge'] == base['/**/arduino_bridge']
    assert document['/**/arduino_bridge']['ros__parameters']['ticks_per_turn'] == 600
    assert out.read_text().startswith('# Identified dynamic model')
    capsys.readouterr()
    assert identify_tool.main([str(bag), '--base', str(tmp_path / 'missing.yaml')]) == 2
    assert capsys.readouterr().err.startswith('identify: error: --base: ')
