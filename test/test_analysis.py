"""Analysis of recorded runs, the controller comparison and the end-to-end demo."""

import json
import math
from pathlib import Path
import struct
import subprocess

from geometry_msgs.msg import Twist
from graph_helpers import assert_gone, domain_id, environment, python_module, started_pids
from matplotlib import image
import numpy as np
import pytest
from rclpy.serialization import serialize_message
from short_paper import paper_document, PUSH_AT, short_paper_simulation, SHORT_RUN

from wmr_backstepping.analysis.metrics import distance_error
from wmr_backstepping.analysis.series import read_run
from wmr_backstepping.bag import BagWriter
from wmr_backstepping.core.metrics import run_summary
from wmr_backstepping.core.model import RobotState
from wmr_backstepping.core.trajectory import make_trajectory
from wmr_backstepping.messages.conversions import from_seconds, odometry_message, reference_message
from wmr_backstepping.tools import analyze, compare
import yaml

SAMPLES = Path(__file__).parent / 'data' / 'rosbag2_samples'
DURATION = 60.0  # [s] of the comparison: 10 s past the disturbance at 50 s
ALL_FIGURES = ('trajectory.png', 'distance_error.png', 'velocities.png', 'commands.png',
               'force_estimate.png')


def assert_real_png(path: Path) -> None:
    """Check a PNG of the documented size (8 x 5 in at 120 dpi) that is not blank."""
    data = path.read_bytes()
    assert data[:8] == b'\x89PNG\r\n\x1a\n', path
    width, height = struct.unpack('>II', data[16:24])
    assert (width, height) == (960, 600), path
    assert len(data) > 15000, path  # axes, labels and curves, not an empty canvas
    pixels = image.imread(str(path))[:, :, :3]
    assert np.mean(pixels < 0.5) > 0.005, path  # dark ink: text and curves


@pytest.fixture(scope='module')
def demo_run(tmp_path_factory):
    """Run the demo (graph + recorder + analysis) once, the paper scenario's push earlier."""
    folder = tmp_path_factory.mktemp('demo')
    out = folder / 'results'
    params = folder / 'paper_circle_short.yaml'
    params.write_text(yaml.safe_dump(paper_document()))
    argv = python_module('wmr_backstepping.tools.demo', '--params', str(params),
                         '--duration', str(SHORT_RUN), '--out', str(out))
    process = subprocess.Popen(argv, env=environment(domain_id(30)), cwd=str(folder),
                               stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                               start_new_session=True)
    try:
        output, _ = process.communicate(timeout=SHORT_RUN * 6 + 120)
    finally:
        if process.poll() is None:
            process.kill()
            process.wait()
    assert process.returncode == 0, output[-3000:]
    assert_gone(started_pids(output))
    return out, output


def test_demo_metrics_agree_with_the_pure_simulator(demo_run):
    out, output = demo_run
    assert 'progress:  10.0 / 32 s simulated' in output
    assert 'results in {}'.format(out.resolve()) in output
    assert (out / 'bag' / 'metadata.yaml').is_file()
    metrics = json.loads((out / 'metrics.json').read_text())
    result = short_paper_simulation()
    sent = result['t'] < SHORT_RUN - 1e-9  # the plant publishes no odom at the end instant
    expected = run_summary(result['t'][sent], result.distance_error[sent],
                           result.disturbance_onset,
                           *(result[name][sent] for name in (
                               'force_hat', 'torque_hat', 'force', 'torque', 'u_ref',
                               'w_ref')))
    # Lock-step makes the graph the pure simulator from t = 0 (the plant starts once the
    # recorder takes odom), so the metrics of the bag are the simulator's.
    assert metrics['disturbance_onset'] == pytest.approx(PUSH_AT, abs=1e-6)
    assert metrics['onset_source'] == 'first nonzero disturbance message'
    assert metrics['duration'] == pytest.approx(SHORT_RUN, abs=0.05)
    for key in ('rms_before', 'max_before', 'rms_after', 'max_after'):
        assert metrics[key] == pytest.approx(expected[key], rel=1e-6, abs=1e-9), key
    assert metrics['final_error'] == pytest.approx(expected['final_error'], abs=1e-9)
    assert metrics['recovery_time'] == pytest.approx(expected['recovery_time'], abs=1e-6)
    for key in ('force_convergence_time', 'torque_convergence_time'):
        assert metrics[key] == pytest.approx(expected[key], abs=1e-6), key
    assert metrics['force_final_error'] == pytest.approx(expected['force_final_error'],
                                                         abs=1e-9)
    assert metrics['torque_final_error'] == pytest.approx(expected['torque_final_error'],
                                                          abs=1e-9)
    for key in ('u_ref_rms', 'w_ref_rms', 'u_ref_max', 'w_ref_max', 'u_ref_rate_rms'):
        assert math.isfinite(metrics[key]), key
    # Every recorded command, stamped with the odom it answers, is the simulator's of that
    # instant (the recorder may join the dynamic controller's publisher a few ms late).
    commands = read_run(out / 'bag').series['cmd_vel']
    assert np.all(np.diff(commands['t']) > 0.004)  # one command per 5 ms odom
    assert len(commands['t']) >= 0.99 * np.count_nonzero(sent)
    index = np.round(commands['t'] / 0.005).astype(int)
    np.testing.assert_allclose(commands['t'], result['t'][index], rtol=0, atol=1e-9)
    assert np.abs(commands['u_ref'] - result['u_ref'][index]).max() < 1e-9
    assert np.abs(commands['w_ref'] - result['w_ref'][index]).max() < 1e-9
    assert metrics['problems'] == []


def test_demo_writes_every_figure_and_the_summary(demo_run):
    out, _ = demo_run
    for name in ALL_FIGURES:
        assert_real_png(out / 'figures' / name)
    summary = (out / 'summary.md').read_text()
    assert '| distance error RMS after |' in summary
    assert '![trajectory](figures/trajectory.png)' in summary
    assert 'What is missing' not in summary


def test_demo_moves_an_earlier_run_aside(tmp_path):
    out = tmp_path / 'results'
    out.mkdir()
    (out / 'old.txt').write_text('earlier run')
    from wmr_backstepping.tools.demo import prepare_output
    moved = prepare_output(out)
    assert moved is not None and (moved / 'old.txt').read_text() == 'earlier run'
    assert out.is_dir() and not any(out.iterdir())
    assert prepare_output(out) is None  # an empty folder is used as it is


def _partial_bag(path: Path, a: float = 0.2, offset: float = 0.01, period: float = 40.0,
                 steps: int = 3000, reference_every: int = 1, repeated=()) -> None:
    """
    Write odom + reference only: h is ``offset`` [m] beside h_d along x, at 100 Hz.

    A reference message every ``reference_every`` odoms, with that many preview points.
    The odoms of the steps in ``repeated`` are written twice, as a lock-step plant sends
    an odom again when its answer does not come.
    """
    circle = make_trajectory('circle', center=(0.0, 0.0), radius=2.0, period=period,
                             counter_clockwise=True, start_angle=0.0)
    with BagWriter(path) as bag:
        bag.add_topic('/odom', 'nav_msgs/msg/Odometry')
        bag.add_topic('/reference', 'trajectory_msgs/msg/MultiDOFJointTrajectory')
        for k in range(steps):
            t = k * 0.01
            sample = circle.sample(t)
            yaw = math.atan2(sample.velocity[1], sample.velocity[0])
            state = RobotState(sample.position[0] + offset - a * math.cos(yaw),
                               sample.position[1] - a * math.sin(yaw), yaw, 0.31, 0.16)
            stamp = from_seconds(t)
            ns = int(round(t * 1e9))
            for again in range(2 if k in repeated else 1):
                bag.write('/odom', serialize_message(
                    odometry_message(stamp, state, 'odom', 'base_link')), ns + again, ns)
            if k % reference_every == 0:
                count = reference_every if reference_every > 1 else 0
                bag.write('/reference', serialize_message(reference_message('odom', [
                    (t + 0.01 * i, circle.sample(t + 0.01 * i)) for i in range(count + 1)])),
                    ns, ns)


def test_reference_preview_points_give_the_error_between_messages(tmp_path):
    # A sim clock coarser than the loop: one reference message every 4th odom, its preview
    # points covering the instants in between. The error at each odom uses the point of
    # its own instant: exact, where carrying the message's first point forward 10-30 ms
    # on this fast circle (2 s period) would be off by about 1e-4 m.
    a = 0.2
    path = tmp_path / 'bag'
    _partial_bag(path, a=a, offset=0.0, period=2.0, steps=400, reference_every=4)
    data = read_run(path)
    assert len(data.series['reference']['t']) == 500  # 100 messages x 5 points
    times, errors, _ = distance_error(data.series['odom'], data.series['reference'], a)
    assert len(times) == 400
    assert errors.max() < 1e-9
    first_points = {key: values[::5] for key, values in data.series['reference'].items()}
    _, carried, _ = distance_error(data.series['odom'], first_points, a)
    assert carried.max() > 1e-5  # what the first points alone would give


def test_an_odom_sent_again_counts_once(tmp_path):
    # A lock-step expiry re-sends the same odom: the bag holds it twice, the series once,
    # so the metrics equal those of the run without the repeat.
    once, twice = tmp_path / 'once', tmp_path / 'twice'
    _partial_bag(once, steps=500)
    _partial_bag(twice, steps=500, repeated=(0, 7, 250, 499))
    expected, data = read_run(once), read_run(twice)
    assert len(data.series['odom']['t']) == 500
    for key, values in expected.series['odom'].items():
        np.testing.assert_array_equal(data.series['odom'][key], values, key)


@pytest.mark.parametrize('source_times', [True, False])
def test_unstamped_commands_are_paired_by_source_time_when_known(tmp_path, source_times):
    # The recorder's receive time lags (30 ms here); the source times tell which odom a
    # Twist answers. Without them (a recorder that writes publish_time = log_time) the
    # receive time stays and the analysis says why.
    bag_path = tmp_path / 'bag'
    with BagWriter(bag_path) as bag:
        bag.add_topic('/odom', 'nav_msgs/msg/Odometry')
        bag.add_topic('/cmd_vel', 'geometry_msgs/msg/Twist')
        for k in range(100):
            t = k * 0.01
            sent = 1_000_000_000 + k * 2_000_000  # sender wall clock [ns]
            odom_ns, cmd_ns = int(round(t * 1e9)), int(round((t + 0.03) * 1e9))
            bag.write('/odom', serialize_message(odometry_message(
                from_seconds(t), RobotState(0.0, 0.0, 0.0, 0.3, 0.1), 'odom', 'base_link')),
                odom_ns, sent if source_times else odom_ns)
            command = Twist()
            command.linear.x = float(k)
            bag.write('/cmd_vel', serialize_message(command), cmd_ns,
                      sent + 500_000 if source_times else cmd_ns)
    data = read_run(bag_path)
    commands = data.series['cmd_vel']
    notes = [p for p in data.problems if 'no source times' in p]
    if source_times:
        assert commands['t'] == pytest.approx(0.01 * commands['u_ref'], abs=1e-9)
        assert not notes
    else:
        assert commands['t'] == pytest.approx(0.01 * commands['u_ref'] + 0.03, abs=1e-9)
        assert len(notes) == 1


def test_bag_missing_topics_is_explained_and_drawn_as_far_as_possible(tmp_path, capsys):
    bag = tmp_path / 'partial'
    _partial_bag(bag)
    out = tmp_path / 'analysis'
    status = analyze.main([str(bag), '--out', str(out), '--onset', '25'])
    captured = capsys.readouterr()
    assert status == 0
    summary = (out / 'summary.md').read_text()
    for topic in ('velocity_reference', 'cmd_vel', 'force_estimate', 'disturbance'):
        line = next(line for line in captured.err.splitlines()
                    if 'missing topic {} '.format(topic) in line)
        assert line.split('analyze: ', 1)[1] in summary
    assert 'missing topic odom' not in captured.err
    assert 'missing topic reference ' not in captured.err
    assert 'commands.png not drawn: it needs cmd_vel' in captured.err
    for name in ('trajectory.png', 'distance_error.png', 'velocities.png'):
        assert_real_png(out / name)
    assert not (out / 'commands.png').exists()
    metrics = json.loads((out / 'metrics.json').read_text())
    assert metrics['disturbance_onset'] == 25.0
    assert metrics['onset_source'] == 'parameter (no disturbance topic)'
    assert metrics['max_after'] == pytest.approx(0.01, abs=1e-9)  # the built-in offset
    assert metrics['rms_before'] == pytest.approx(0.01, abs=1e-9)
    assert metrics['recovery_time'] is None  # never under 5 mm
    assert 'force_convergence_time' not in metrics and 'u_ref_rms' not in metrics


@pytest.mark.parametrize('name', ['cdr_test', 'multiple_files',
                                  'bag_with_topics_and_service_events'])
def test_rosbag2_bags_without_our_topics_are_explained(tmp_path, capsys, name):
    out = tmp_path / 'analysis'
    status = analyze.main([str(SAMPLES / name), '--out', str(out)])
    captured = capsys.readouterr()
    assert status == 1
    for topic in ('odom', 'reference', 'cmd_vel', 'force_estimate', 'disturbance'):
        assert 'missing topic {} '.format(topic) in captured.err
    assert 'nothing to draw' in captured.err
    assert 'Traceback' not in captured.err
    assert 'missing topic odom' in (out / 'summary.md').read_text()
    assert not list(out.glob('*.png'))


def test_unreadable_bag_gives_one_error_line(tmp_path, capsys):
    assert analyze.main([str(tmp_path / 'nothing_here'), '--out', str(tmp_path / 'x')]) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith('analyze: error: no bag at')


def test_comparison_puts_backstepping_ahead_after_the_disturbance(tmp_path, capsys):
    out = tmp_path / 'comparison'
    assert compare.main(['--out', str(out), '--duration', str(DURATION)]) == 0
    results = json.loads((out / 'comparison.json').read_text())
    assert set(results) == {'backstepping', 'inverse_dynamics', 'adaptive_inverse_dynamics',
                            'kinematic'}
    ours = results['backstepping']['rms_after']
    others = [value['rms_after'] for mode, value in results.items() if mode != 'backstepping']
    assert ours < 0.1 * min(others)
    table = (out / 'comparison.md').read_text()
    assert table.count('\n| ') == 5  # header and one row per mode
    assert '**backstepping + force estimator (proposed)**' in table
    assert_real_png(out / 'distance_error_comparison.png')
    assert 'best after the disturbance: backstepping' in capsys.readouterr().out
