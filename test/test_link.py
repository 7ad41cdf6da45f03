"""The serial link against the emulated Arduino over a real pty and over TCP."""

import math
import os
import subprocess
import sys
import threading
import time

import pytest
import serial

from wmr_backstepping.core.odometry import DiffDriveKinematics
from wmr_backstepping.core.odometry import DiffDriveOdometry
from wmr_backstepping.hardware import protocol
from wmr_backstepping.hardware.emulated_robot import RobotParams
from wmr_backstepping.hardware.emulator import EmulatedArduino
from wmr_backstepping.hardware.link import LinkState
from wmr_backstepping.hardware.link import PidGains
from wmr_backstepping.hardware.link import SerialLink
from wmr_backstepping.hardware.link_wmr import ACK_TRIES

# Short timeouts so that faults and recoveries fit in a second or two.
FAST = {'reconnect_timeout': 0.5, 'backoff_initial': 0.05, 'backoff_max': 0.3,
        'handshake_timeout': 0.1, 'stop_timeout': 0.3}
SPEED = 2000  # wheel target [counts/s]: 5.2 rad/s, 0.18 m/s


class Recorder:
    """Collects samples and states delivered by the link's callbacks."""

    def __init__(self):
        self.lock = threading.Lock()
        self.samples = []
        self.states = []

    def on_sample(self, sample):
        with self.lock:
            self.samples.append(sample)

    def on_state(self, state):
        with self.lock:
            self.states.append(state)

    def snapshot(self):
        with self.lock:
            return list(self.samples)

    def wait_samples(self, count, timeout=3.0):
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if len(self.snapshot()) >= count:
                return True
            time.sleep(0.01)
        return False


def _emulator(tmp_path, transport, **kwargs):
    link_path = str(tmp_path / 'ttyEMU') if transport == 'pty' else None
    kwargs.setdefault('seed', 7)
    return EmulatedArduino(transport=transport, link_path=link_path, **kwargs)


def _until(condition, timeout: float) -> None:
    """Wait until ``condition()`` holds or ``timeout`` [s] passes (the asserts judge)."""
    deadline = time.monotonic() + timeout
    while not condition() and time.monotonic() < deadline:
        time.sleep(0.01)


def _link(emulator, recorder, **kwargs):
    options = dict(FAST)
    options.update(kwargs)
    return SerialLink(emulator.url, protocol_name=emulator.protocol_name,
                      on_sample=recorder.on_sample, on_state=recorder.on_state, **options)


def _drive(link, left, right, duration):
    """Send targets at 20 Hz, as a cmd_vel subscriber would."""
    deadline = time.monotonic() + duration
    while time.monotonic() < deadline:
        link.set_wheel_speeds(left, right)
        time.sleep(0.05)


def _odometry(emulator, samples):
    params = emulator.params
    odometry = DiffDriveOdometry(DiffDriveKinematics(
        params.wheel_radius, params.track, params.ticks_per_turn, params.quadrature_factor))
    speeds = []
    for sample in samples:
        if odometry.update_ticks(sample.time, sample.left, sample.right):
            speeds.append(odometry.linear)
    return odometry, speeds


def _max_true_speed(emulator, counts_per_s):
    return counts_per_s / emulator.params.counts_per_rad * emulator.params.wheel_radius


@pytest.fixture(params=['pty', 'tcp'])
def transport(request):
    """Run a test over both transports."""
    return request.param


def test_handshake_and_sample_rate(tmp_path, transport):
    recorder = Recorder()
    with _emulator(tmp_path, transport) as emulator, \
            _link(emulator, recorder, sample_rate=40.0) as link:
        assert link.wait_for_state(LinkState.OK, 2.0)
        start = len(recorder.snapshot())
        time.sleep(0.75)
        stats = link.stats()
        samples = recorder.snapshot()[start:]
    assert stats.firmware.endswith('(EMULATOR)')
    assert stats.boot_id is not None
    assert 36.0 <= stats.frame_rate <= 44.0, stats
    assert 25 <= len(samples) <= 35
    periods = [b.time - a.time for a, b in zip(samples, samples[1:])]
    assert all(p == pytest.approx(0.025, abs=1e-3) for p in periods), periods  # MCU clock
    assert all(s.gap == 0 for s in samples)
    assert stats.frames_bad == 0 and stats.frames_dropped == 0
    assert recorder.states[:2] == [LinkState.CONNECTING, LinkState.OK]
    assert recorder.states[-1] == LinkState.DISCONNECTED


def test_driving_odometry_matches_ground_truth(tmp_path, transport):
    recorder = Recorder()
    with _emulator(tmp_path, transport) as emulator, _link(emulator, recorder) as link:
        assert link.wait_for_state(LinkState.OK, 2.0)
        _drive(link, SPEED, 0.6 * SPEED, 0.9)
        assert emulator.targets() == (SPEED, int(0.6 * SPEED))
        _drive(link, 0, 0, 0.5)  # let the wheels stop
        odometry, _ = _odometry(emulator, recorder.snapshot())
        x, y, yaw = emulator.pose()
    assert math.hypot(x, y) > 0.1
    assert odometry.x == pytest.approx(x, abs=0.005)
    assert odometry.y == pytest.approx(y, abs=0.005)
    assert odometry.yaw == pytest.approx(yaw, abs=0.02)


def test_no_sample_at_the_firmware_default_rate_is_handed_on_after_ok(tmp_path):
    # OK comes with the HELLO reply, the sample rate with SET_CONFIG just after it: a report
    # at the firmware's own rate could slip in between (a CI run saw one period off 0.025 s).
    # A fast default rate makes that likely; five connections.
    for attempt in range(5):
        recorder = Recorder()
        with _emulator(tmp_path, 'pty', sample_rate=200.0, seed=attempt) as emulator, \
                _link(emulator, recorder, sample_rate=40.0) as link:
            assert link.wait_for_state(LinkState.OK, 2.0)
            start = len(recorder.snapshot())
            time.sleep(0.3)
            samples = recorder.snapshot()
        periods = [b.time - a.time for a, b in zip(samples, samples[1:])]
        assert len(periods) >= 8, (attempt, periods)
        off = [p for p in periods if p != pytest.approx(0.025, abs=1e-3)]
        assert not off, (attempt, start, periods)


def test_a_firmware_that_refuses_set_config_still_delivers_at_its_own_rate(tmp_path):
    recorder = Recorder()
    with _emulator(tmp_path, 'pty') as emulator:
        emulator.unsupported(protocol.MsgType.SET_CONFIG)  # an older firmware
        with _link(emulator, recorder, sample_rate=40.0) as link:
            assert link.wait_for_state(LinkState.OK, 2.0)
            assert recorder.wait_samples(10)
            error = link.stats().last_error
            samples = recorder.snapshot()
    periods = [b.time - a.time for a, b in zip(samples, samples[1:])]
    assert all(p == pytest.approx(0.02, abs=1e-3) for p in periods), periods  # its 50 Hz
    assert 'SET_CONFIG' in error and 'UNSUPPORTED' in error, error


def test_an_unanswered_set_config_is_sent_three_times_then_the_firmware_rate_stands(
        tmp_path):
    recorder = Recorder()
    with _emulator(tmp_path, 'pty') as emulator:
        emulator.leave_unanswered(protocol.MsgType.SET_CONFIG)  # every one lost on the way
        with _link(emulator, recorder, sample_rate=40.0) as link:
            assert link.wait_for_state(LinkState.OK, 2.0)
            assert recorder.wait_samples(10)  # none until the link gave up on its ACK
            error = link.stats().last_error
            samples = recorder.snapshot()
            tries = emulator.dropped_commands(protocol.MsgType.SET_CONFIG)
    assert tries == ACK_TRIES
    assert error == 'no ACK for SET_CONFIG: samples at the firmware rate', error
    periods = [b.time - a.time for a, b in zip(samples, samples[1:])]
    assert all(p == pytest.approx(0.02, abs=1e-3) for p in periods), periods  # its 50 Hz


def test_unanswered_pid_gains_are_sent_three_times_then_reported(tmp_path):
    recorder = Recorder()
    with _emulator(tmp_path, 'pty') as emulator:
        emulator.leave_unanswered(protocol.MsgType.SET_PID)
        link = _link(emulator, recorder)
        link.set_pid(PidGains(kp=0.02, ki=0.25, kd=0.001, kf=0.03))
        with link:
            assert link.wait_for_state(LinkState.OK, 2.0)
            _until(lambda: link.stats().pid_status == 'no ACK', 2.0)
            stats = link.stats()
            tries = emulator.dropped_commands(protocol.MsgType.SET_PID)
            gains = emulator.gains()
    assert stats.pid_status == 'no ACK', stats
    assert stats.last_error == 'PID gains no ACK', stats
    assert tries == ACK_TRIES
    assert gains.kp != pytest.approx(0.02)  # never applied


def test_garbage_and_dropped_frames_are_counted_not_sampled(tmp_path, transport):
    recorder = Recorder()
    with _emulator(tmp_path, transport) as emulator, _link(emulator, recorder) as link:
        assert link.wait_for_state(LinkState.OK, 2.0)
        _drive(link, SPEED, SPEED, 0.4)
        for _ in range(8):
            emulator.inject_garbage(50)
            emulator.drop_frames(2)
            _drive(link, SPEED, SPEED, 0.08)
        _drive(link, SPEED, SPEED, 0.2)
        stats = link.stats()
        samples = recorder.snapshot()
        dropped = emulator.dropped_reports
    assert dropped == 16
    assert stats.frames_dropped >= dropped
    assert stats.frames_bad > 0
    assert sum(s.gap for s in samples) >= dropped
    assert link.state == LinkState.DISCONNECTED  # closed
    _, speeds = _odometry(emulator, samples)
    assert max(abs(v) for v in speeds) < 1.3 * _max_true_speed(emulator, SPEED)
    assert min(speeds[len(speeds) // 2:]) > 0.7 * _max_true_speed(emulator, SPEED)
    assert all(b.time > a.time for a, b in zip(samples, samples[1:]))


def test_emulator_watchdog_stops_wheels_when_host_goes_silent(tmp_path):
    with _emulator(tmp_path, 'pty', watchdog=0.3) as emulator:
        port = serial.serial_for_url(emulator.url, timeout=0.05)
        try:
            port.reset_input_buffer()
            port.write(protocol.encode(protocol.Hello(), 0))
            port.write(protocol.encode(protocol.SetSpeed(SPEED, SPEED), 1))
            time.sleep(0.25)
            assert min(emulator.wheel_speeds()) > 3.0
            assert not emulator.watchdog_tripped()
            time.sleep(0.7)  # silence: the firmware must stop by itself
            assert emulator.watchdog_tripped()
            assert emulator.targets() == (0, 0)
            assert max(abs(s) for s in emulator.wheel_speeds()) < 0.5
            parser = protocol.FrameParser()
            reports = [p.message for p in parser.feed(port.read(4096))
                       if isinstance(p.message, protocol.EncoderReport)]
            assert reports and reports[-1].status & protocol.StatusFlag.WATCHDOG
        finally:
            port.close()


def test_link_keeps_the_watchdog_fed_and_expires_stale_targets(tmp_path):
    recorder = Recorder()
    with _emulator(tmp_path, 'pty') as emulator, \
            _link(emulator, recorder, command_timeout=0.2, watchdog_timeout=0.3) as link:
        assert link.wait_for_state(LinkState.OK, 2.0)
        _drive(link, SPEED, SPEED, 0.7)  # longer than the 0.3 s firmware watchdog
        assert not emulator.watchdog_tripped()
        assert emulator.targets() == (SPEED, SPEED)
        time.sleep(0.4)  # no new target: the link itself sends zero
        assert emulator.targets() == (0, 0)
        assert not emulator.watchdog_tripped()


def test_close_sends_stop_first(tmp_path, transport):
    recorder = Recorder()
    with _emulator(tmp_path, transport) as emulator:
        link = _link(emulator, recorder, command_timeout=5.0).start()
        try:
            assert link.wait_for_state(LinkState.OK, 2.0)
            link.set_wheel_speeds(SPEED, -SPEED)
            time.sleep(0.3)
            assert emulator.targets() == (SPEED, -SPEED)
        finally:
            link.close()
        assert emulator.targets() == (0, 0)
        assert not emulator.watchdog_tripped()  # stopped by the host, not by silence
        assert 'stop' not in link.stats().last_error


def test_reconnect_after_disconnect(tmp_path, transport):
    recorder = Recorder()
    with _emulator(tmp_path, transport) as emulator, _link(emulator, recorder) as link:
        assert link.wait_for_state(LinkState.OK, 2.0)
        _drive(link, SPEED, SPEED, 0.3)
        emulator.disconnect(downtime=0.5)
        assert link.wait_for_state(LinkState.DISCONNECTED, 1.0)
        disconnected_at = len(recorder.snapshot())
        time.sleep(0.25)
        assert len(recorder.snapshot()) == disconnected_at  # no invented data
        assert link.wait_for_state(LinkState.OK, 3.0)
        _drive(link, SPEED, SPEED, 0.4)
        _drive(link, 0, 0, 0.5)
        stats = link.stats()
        odometry, speeds = _odometry(emulator, recorder.snapshot())
        x, y, _ = emulator.pose()
    assert stats.reconnects >= 1
    assert stats.mcu_resets == 0
    assert LinkState.DISCONNECTED in recorder.states
    assert recorder.states.count(LinkState.OK) >= 2
    assert len(recorder.snapshot()) > disconnected_at + 15
    assert odometry.x == pytest.approx(x, abs=0.01)
    assert odometry.y == pytest.approx(y, abs=0.01)
    assert max(abs(v) for v in speeds) < 1.3 * _max_true_speed(emulator, SPEED)


def test_mcu_reset_keeps_odometry_continuous(tmp_path, transport):
    recorder = Recorder()
    with _emulator(tmp_path, transport) as emulator, _link(emulator, recorder) as link:
        assert link.wait_for_state(LinkState.OK, 2.0)
        _drive(link, SPEED, 0.7 * SPEED, 0.5)
        emulator.reset_mcu()
        _drive(link, SPEED, 0.7 * SPEED, 0.6)
        _drive(link, 0, 0, 0.5)
        stats = link.stats()
        samples = recorder.snapshot()
        odometry, speeds = _odometry(emulator, samples)
        x, y, yaw = emulator.pose()
    assert emulator.resets == 1
    assert stats.mcu_resets == 1
    assert samples[-1].epoch == 1
    assert samples[-1].status & protocol.StatusFlag.BOOT == 0  # greeted again
    assert odometry.x == pytest.approx(x, abs=0.01)
    assert odometry.y == pytest.approx(y, abs=0.01)
    assert odometry.yaw == pytest.approx(yaw, abs=0.05)
    assert max(abs(v) for v in speeds) < 1.3 * _max_true_speed(emulator, SPEED)
    assert all(b.time > a.time for a, b in zip(samples, samples[1:]))


def test_unplugged_board_reboots_and_reconnects(tmp_path):
    recorder = Recorder()
    with _emulator(tmp_path, 'pty') as emulator, _link(emulator, recorder) as link:
        assert link.wait_for_state(LinkState.OK, 2.0)
        _drive(link, SPEED, SPEED, 0.4)
        emulator.disconnect(downtime=0.3, reset=True)
        assert link.wait_for_state(LinkState.DISCONNECTED, 1.0)
        assert link.wait_for_state(LinkState.OK, 3.0)
        _drive(link, SPEED, SPEED, 0.4)
        _drive(link, 0, 0, 0.5)
        stats = link.stats()
        odometry, _ = _odometry(emulator, recorder.snapshot())
        x, _, _ = emulator.pose()
    assert stats.mcu_resets == 1 and stats.reconnects >= 1
    # The wheels coast down while the link is away; that motion is lost, the rest kept.
    assert odometry.x == pytest.approx(x, abs=0.05)
    assert odometry.x > 0.1


def test_counter_and_clock_wrap(tmp_path):
    recorder = Recorder()
    start = 2 ** 31 - 800  # the counters overflow after 800 counts
    with _emulator(tmp_path, 'pty', counter_start=start,
                   clock_start_us=2 ** 32 - 400_000) as emulator, \
            _link(emulator, recorder) as link:
        assert link.wait_for_state(LinkState.OK, 2.0)
        _drive(link, SPEED, SPEED, 0.9)
        _drive(link, 0, 0, 0.4)
        samples = recorder.snapshot()
        odometry, speeds = _odometry(emulator, samples)
        x, _, _ = emulator.pose()
    assert any(s.raw_left < 0 for s in samples) and any(s.raw_left > 0 for s in samples)
    assert any(s.raw_time_us < 1_000_000 for s in samples)
    assert samples[-1].left > 2 ** 31
    assert all(b.time > a.time for a, b in zip(samples, samples[1:]))
    assert odometry.x == pytest.approx(x, abs=0.005)
    assert max(abs(v) for v in speeds) < 1.3 * _max_true_speed(emulator, SPEED)


def test_pid_gains_are_sent(tmp_path):
    recorder = Recorder()
    with _emulator(tmp_path, 'tcp') as emulator, _link(emulator, recorder) as link:
        assert link.wait_for_state(LinkState.OK, 2.0)
        link.set_pid(PidGains(kp=0.02, ki=0.25, kd=0.0, kf=0.03))
        time.sleep(0.2)
        gains = emulator.gains()
    assert (gains.kp, gains.ki, gains.kf) == pytest.approx((0.02, 0.25, 0.03))


def test_rosarduino_mode_never_turns_a_missing_reply_into_zero_counts(tmp_path, transport):
    recorder = Recorder()
    with _emulator(tmp_path, transport, protocol_name='rosarduino') as emulator, \
            _link(emulator, recorder, sample_rate=30.0) as link:
        assert link.wait_for_state(LinkState.OK, 2.0)
        _drive(link, SPEED, SPEED, 0.5)
        for _ in range(4):
            emulator.drop_frames(1)      # a read timeout
            emulator.empty_replies(1)    # the empty line that crashes other hosts
            emulator.inject_garbage(20)
            _drive(link, SPEED, SPEED, 0.15)
        _drive(link, SPEED, SPEED, 0.2)
        stats = link.stats()
        samples = recorder.snapshot()
    assert stats.firmware == 'ROSArduinoBridge'
    assert stats.timeouts >= 4
    assert stats.frames_bad >= 4
    lefts = [s.left for s in samples]
    assert lefts[-1] > 1500
    moving = [s for s in samples if s.left > 200]
    # Driving forward: a zero reading would show up as a drop of the count.
    assert all(b.left >= a.left for a, b in zip(moving, moving[1:]))
    _, speeds = _odometry(emulator, samples)
    assert max(abs(v) for v in speeds) < 1.5 * _max_true_speed(emulator, SPEED)
    assert emulator.targets() == (0, 0)  # "m 0 0" sent on close


def test_bad_parameters_are_refused():
    with pytest.raises(ValueError, match='protocol'):
        SerialLink('loop://', protocol_name='modbus')
    with pytest.raises(ValueError, match='url'):
        SerialLink('')
    with pytest.raises(ValueError, match='sample_rate'):
        SerialLink('loop://', sample_rate=0.0)
    with pytest.raises(ValueError, match='baud'):
        SerialLink('loop://', baud=-9600)
    with pytest.raises(ValueError, match='tx_period'):
        SerialLink('loop://', tx_period=1.0, watchdog_timeout=0.5)
    link = SerialLink('loop://')
    with pytest.raises(ValueError, match='left'):
        link.set_wheel_speeds(math.nan, 0.0)
    with pytest.raises(ValueError, match='kp'):
        link.set_pid(PidGains(kp=-1.0, ki=0.0, kd=0.0))
    with pytest.raises(ValueError, match='protocol'):
        EmulatedArduino(protocol_name='modbus')
    with pytest.raises(ValueError, match='wheel_radius'):
        RobotParams(wheel_radius=0.0)


def test_loopback_never_reaches_ok():
    recorder = Recorder()
    link = SerialLink('loop://', on_sample=recorder.on_sample, on_state=recorder.on_state,
                      **FAST).start()
    try:
        time.sleep(0.4)
        stats = link.stats()
    finally:
        link.close()
    assert LinkState.OK not in recorder.states
    assert stats.frames_bad > 0  # its own HELLOs, echoed
    assert recorder.samples == []


def test_unreachable_device_backs_off_and_recovers(tmp_path):
    path = tmp_path / 'ttyLATE'
    recorder = Recorder()
    link = SerialLink(str(path), on_sample=recorder.on_sample, on_state=recorder.on_state,
                      **FAST).start()
    try:
        time.sleep(0.4)
        assert link.state == LinkState.DISCONNECTED
        assert 'could not open port' in link.stats().last_error
        with EmulatedArduino(transport='pty', link_path=str(path), seed=3):
            assert link.wait_for_state(LinkState.OK, 2.0)  # the device appeared
    finally:
        link.close()
    assert not path.exists()


def test_emulator_command_line(tmp_path):
    link_path = tmp_path / 'ttyCLI'
    process = subprocess.Popen(
        [sys.executable, '-m', 'wmr_backstepping.tools.emulated_arduino',
         '--link', str(link_path), '--seed', '5', '--sample-rate', '25'],
        stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True,
        env=dict(os.environ, PYTHONPATH=os.pathsep.join(sys.path)))
    try:
        line = process.stdout.readline()
        assert line.strip() == f'emulated_arduino: url {link_path}'
        recorder = Recorder()
        with SerialLink(str(link_path), on_sample=recorder.on_sample, sample_rate=25.0,
                        **FAST) as link:
            assert link.wait_for_state(LinkState.OK, 3.0)
            assert recorder.wait_samples(5)
        process.stdin.write('pose\nquit\n')
        process.stdin.flush()
        assert process.stdout.readline().startswith('pose ')
        assert process.wait(timeout=5) == 0
    finally:
        if process.poll() is None:
            process.kill()
            process.wait()
        process.stdin.close()
        process.stdout.close()
    assert not link_path.exists()


# -- the link under faults (issue 12) ---------------------------------------------------


@pytest.mark.parametrize('protocol_name', ['wmr', 'rosarduino'])
def test_board_restart_on_reconnect_keeps_odometry_continuous(tmp_path, protocol_name):
    # ROSArduinoBridge boards reset on port open and on USB re-plug: counters from zero.
    recorder = Recorder()
    with _emulator(tmp_path, 'pty', protocol_name=protocol_name) as emulator, \
            _link(emulator, recorder, sample_rate=30.0) as link:
        assert link.wait_for_state(LinkState.OK, 2.0)
        _drive(link, SPEED, SPEED, 0.6)
        emulator.disconnect(downtime=0.3, reset=True)
        assert link.wait_for_state(LinkState.DISCONNECTED, 1.0)
        assert link.wait_for_state(LinkState.OK, 3.0)
        _drive(link, SPEED, SPEED, 0.5)
        _drive(link, 0, 0, 0.4)
        samples = recorder.snapshot()
        odometry, speeds = _odometry(emulator, samples)
        x, _, _ = emulator.pose()
    assert emulator.resets == 1
    lefts = [s.left for s in samples]
    assert all(b >= a - 5 for a, b in zip(lefts, lefts[1:])), 'the counts jumped back'
    # The wheels coast down while the link is away; that motion is lost, the rest kept.
    assert odometry.x == pytest.approx(x, abs=0.06)
    assert odometry.x > 0.1
    assert max(abs(v) for v in speeds) < 1.3 * _max_true_speed(emulator, SPEED)


def test_rosarduino_polls_stay_half_a_period_apart_after_a_lost_reply(tmp_path):
    recorder = Recorder()
    rate = 50.0
    with _emulator(tmp_path, 'pty', protocol_name='rosarduino') as emulator, \
            _link(emulator, recorder, sample_rate=rate, reply_timeout=0.1) as link:
        assert link.wait_for_state(LinkState.OK, 2.0)
        for step in range(6):
            emulator.drop_frames(1, command='m')  # the reply to a target, lost
            _drive(link, SPEED + 100 * step, SPEED, 0.25)  # a new target: an 'm' at once
        samples = recorder.snapshot()
        stats = link.stats()
    assert stats.timeouts >= 5
    intervals = [b.time - a.time for a, b in zip(samples, samples[1:])]
    assert min(intervals) >= 0.4 / rate, sorted(intervals)[:5]


@pytest.mark.parametrize('reply_timeout,gap_ok', [(0.1, False), (0.005, True)])
def test_rosarduino_reply_timeout_bounds_the_gaps_of_corrupted_replies(
        tmp_path, reply_timeout, gap_ok):
    # The dynamic controller stops on odom older than its input_timeout: 0.1 s.
    recorder = Recorder()
    with _emulator(tmp_path, 'pty', protocol_name='rosarduino', corrupt_rate=0.1,
                   seed=11) as emulator, \
            _link(emulator, recorder, sample_rate=50.0, reply_timeout=reply_timeout) as link:
        assert link.wait_for_state(LinkState.OK, 2.0)
        _drive(link, SPEED, SPEED, 2.5)
        samples = recorder.snapshot()
        corrupted = emulator.mcu.corrupted_replies
    assert corrupted >= 10
    gap = max(b.host_time - a.host_time for a, b in zip(samples, samples[1:]))
    assert (gap < 0.1) == gap_ok, gap
    assert len(samples) >= (100 if gap_ok else 60)


def test_wmr_hands_on_no_sample_before_hello_is_answered(tmp_path):
    recorder = Recorder()
    with _emulator(tmp_path, 'pty') as emulator:
        emulator.answer_hello(False)
        time.sleep(0.05)
        with _link(emulator, recorder, reconnect_timeout=3.0) as link:
            time.sleep(0.6)  # reports flow from boot on, greeted or not
            state = link.state
            before = len(recorder.snapshot())
            emulator.answer_hello(True)
            assert link.wait_for_state(LinkState.OK, 2.0)
            assert recorder.wait_samples(5)
            samples = recorder.snapshot()
    assert emulator.sent_reports > 20
    assert state == LinkState.CONNECTING
    assert before == 0
    assert all(s.status & protocol.StatusFlag.BOOT == 0 for s in samples[1:])


@pytest.mark.parametrize('protocol_name', ['wmr', 'rosarduino'])
def test_reconnects_within_a_second_of_the_device_return(tmp_path, protocol_name):
    path = tmp_path / 'ttyEMU'
    recorder = Recorder()
    # The link's default back-off: only the emulator's absence is long.
    with _emulator(tmp_path, 'pty', protocol_name=protocol_name) as emulator, \
            SerialLink(emulator.url, protocol_name=protocol_name,
                       on_sample=recorder.on_sample) as link:
        assert link.wait_for_state(LinkState.OK, 3.0)
        emulator.disconnect(downtime=3.2)
        assert link.wait_for_state(LinkState.DISCONNECTED, 1.0)
        deadline = time.monotonic() + 5.0
        while path.exists() and time.monotonic() < deadline:
            time.sleep(0.002)
        while not path.exists() and time.monotonic() < deadline:
            time.sleep(0.002)
        back = time.monotonic()
        assert link.wait_for_state(LinkState.OK, 5.0)
        delay = time.monotonic() - back
    assert delay < 1.0, delay


def test_pid_gains_are_sent_on_every_connection_and_checked_by_their_ack(tmp_path):
    recorder = Recorder()
    gains = PidGains(kp=0.02, ki=0.25, kd=0.001, kf=0.03)
    with _emulator(tmp_path, 'pty') as emulator:
        link = _link(emulator, recorder)
        link.set_pid(gains)  # before start: sent once the handshake is done
        with link:
            assert link.wait_for_state(LinkState.OK, 2.0)
            _until(lambda: link.stats().pid_status == 'acknowledged', 2.0)
            first = (link.stats().pid_status, emulator.gains())
            emulator.disconnect(downtime=0.3, reset=True)  # the firmware's defaults again
            assert link.wait_for_state(LinkState.DISCONNECTED, 1.0)
            assert link.wait_for_state(LinkState.OK, 3.0)
            _until(lambda: link.stats().pid_status == 'acknowledged', 2.0)
            second = (link.stats().pid_status, emulator.gains())
            # The reset is detected (its own last_error) at the new connection's first report,
            # which may come after the ACK: let it come before the refusal.
            assert recorder.wait_samples(len(recorder.snapshot()) + 1)
            emulator.unsupported(protocol.MsgType.SET_PID)  # an older firmware
            link.set_pid(gains)
            _until(lambda: link.stats().pid_status not in ('acknowledged', 'sent'), 2.0)
            refused = link.stats()
    for status, on_mcu in (first, second):
        assert status == 'acknowledged'
        assert (on_mcu.kp, on_mcu.ki, on_mcu.kd, on_mcu.kf) == pytest.approx(
            (0.02, 0.25, 0.001, 0.03))
    assert refused.pid_status == 'refused: UNSUPPORTED'
    assert 'SET_PID' in refused.last_error or 'PID' in refused.last_error


def test_a_fault_injected_before_a_command_is_written_applies_to_that_command(tmp_path):
    # The emulator used to apply injections at its next tick: a command that arrived while it
    # waited in select() was answered as before (test_link's PID-gain test saw 'acknowledged').
    with _emulator(tmp_path, 'pty') as emulator, serial.Serial(emulator.url, timeout=0.5) as port:
        parser = protocol.FrameParser()
        port.write(protocol.encode(protocol.Hello(host_version=protocol.PROTOCOL_VERSION), 0))
        time.sleep(0.05)  # the emulator idles in select() again
        emulator.unsupported(protocol.MsgType.SET_PID)
        port.write(protocol.encode(protocol.SetPid(kp=0.02, ki=0.25, kd=0.0, kf=0.03), 1))
        acks = []
        deadline = time.monotonic() + 2.0
        while not acks and time.monotonic() < deadline:
            acks = [packet.message for packet in parser.feed(port.read(256))
                    if isinstance(packet.message, protocol.Ack) and packet.message.cmd_seq == 1]
        gains = emulator.gains()
    assert [ack.result for ack in acks] == [protocol.AckResult.UNSUPPORTED]
    assert (gains.kp, gains.ki, gains.kf) != pytest.approx((0.02, 0.25, 0.03))


def test_rosarduino_reset_while_connected_keeps_odometry_continuous(tmp_path):
    # That firmware cannot say it restarted: a bootloader's silence, then counts near zero.
    recorder = Recorder()
    with _emulator(tmp_path, 'pty', protocol_name='rosarduino') as emulator, \
            _link(emulator, recorder, sample_rate=30.0, reconnect_timeout=3.0) as link:
        assert link.wait_for_state(LinkState.OK, 2.0)
        _drive(link, SPEED, 0.7 * SPEED, 0.6)
        emulator.reset_mcu()
        _drive(link, SPEED, 0.7 * SPEED, 1.0)
        _drive(link, 0, 0, 0.4)
        stats = link.stats()
        samples = recorder.snapshot()
        odometry, speeds = _odometry(emulator, samples)
        x, y, _ = emulator.pose()
    assert emulator.resets == 1 and stats.mcu_resets == 1 and stats.reconnects == 0
    lefts = [s.left for s in samples]
    assert all(b >= a - 5 for a, b in zip(lefts, lefts[1:])), 'the counts jumped back'
    assert odometry.x == pytest.approx(x, abs=0.03)
    assert odometry.y == pytest.approx(y, abs=0.03)
    assert max(abs(v) for v in speeds) < 1.3 * _max_true_speed(emulator, SPEED)
