"""
The serial link against the emulated Arduino, both stepped in memory on one manual clock.

Every run is the same run: the link, the emulated firmware and its wheels advance turn by
turn (link_rig), so timeouts, back-off, rates and recoveries are checked against the
clock they are written for, with no thread and no wait. The real transports (a pty, TCP,
the emulator's command line) are exercised in real time by test_link_transports.
"""

import math

from link_rig import FAST, Rig, TURN
import pytest

from wmr_backstepping.core.clock import ManualClock
from wmr_backstepping.core.odometry import DiffDriveKinematics
from wmr_backstepping.core.odometry import DiffDriveOdometry
from wmr_backstepping.hardware import protocol
from wmr_backstepping.hardware.link import LinkState
from wmr_backstepping.hardware.link import PidGains
from wmr_backstepping.hardware.link import SerialLink
from wmr_backstepping.hardware.link_wmr import ACK_TRIES
from wmr_backstepping.testing.emulated_robot import RobotParams
from wmr_backstepping.testing.emulator import EmulatedArduino

SPEED = 2000  # wheel target [counts/s]: 5.2 rad/s, 0.18 m/s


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


def _periods(samples):
    return [b.time - a.time for a, b in zip(samples, samples[1:])]


def test_handshake_and_sample_rate():
    with Rig(sample_rate=40.0) as rig:
        assert rig.up()
        start = len(rig.samples)
        rig.run(0.75)
        stats = rig.link.stats()
        samples = rig.samples[start:]
        rig.close()
    assert stats.firmware.endswith('(EMULATOR)')
    assert stats.boot_id is not None
    assert stats.frame_rate == pytest.approx(40.0, abs=0.5), stats
    assert 29 <= len(samples) <= 31
    assert all(p == pytest.approx(0.025, abs=1e-9) for p in _periods(samples))  # MCU clock
    assert all(s.gap == 0 for s in samples)
    assert stats.frames_bad == 0 and stats.frames_dropped == 0
    assert rig.states == [LinkState.CONNECTING, LinkState.OK, LinkState.DISCONNECTED]


def test_driving_odometry_matches_ground_truth():
    with Rig() as rig:
        assert rig.up()
        rig.drive(SPEED, 0.6 * SPEED, 0.9)
        assert rig.emulator.targets() == (SPEED, int(0.6 * SPEED))
        rig.drive(0, 0, 0.5)  # let the wheels stop
        odometry, _ = _odometry(rig.emulator, rig.samples)
        x, y, yaw = rig.emulator.pose()
    assert math.hypot(x, y) > 0.1
    assert odometry.x == pytest.approx(x, abs=0.005)
    assert odometry.y == pytest.approx(y, abs=0.005)
    assert odometry.yaw == pytest.approx(yaw, abs=0.02)


@pytest.mark.parametrize('seed', range(5))
def test_no_sample_at_the_firmware_default_rate_is_handed_on_after_ok(seed):
    # OK comes with the HELLO reply, the sample rate with SET_CONFIG just after it: a report
    # at the firmware's own rate (here a fast 200 Hz) must not slip in between.
    with Rig(emulator_options={'sample_rate': 200.0, 'seed': seed}, sample_rate=40.0) as rig:
        assert rig.up()
        rig.run(0.3)
        samples = list(rig.samples)
    periods = _periods(samples)
    assert len(periods) >= 10, periods
    assert all(p == pytest.approx(0.025, abs=1e-9) for p in periods), periods


def test_a_firmware_that_refuses_set_config_still_delivers_at_its_own_rate():
    with Rig(sample_rate=40.0) as rig:
        rig.emulator.unsupported(protocol.MsgType.SET_CONFIG)  # an older firmware
        assert rig.up()
        assert rig.run_until(lambda: len(rig.samples) >= 10, 1.0)
        error = rig.link.stats().last_error
        samples = list(rig.samples)
    assert all(p == pytest.approx(0.02, abs=1e-9) for p in _periods(samples))  # its 50 Hz
    assert 'SET_CONFIG' in error and 'UNSUPPORTED' in error, error


def test_an_unanswered_set_config_is_sent_three_times_then_the_firmware_rate_stands():
    with Rig(sample_rate=40.0) as rig:
        rig.emulator.leave_unanswered(protocol.MsgType.SET_CONFIG)  # every one lost
        assert rig.up()
        # None until the link gives up on its ACK: three tries, handshake_timeout apart.
        assert not rig.run_until(lambda: rig.samples, ACK_TRIES * FAST['handshake_timeout']
                                 - 2 * TURN)
        assert rig.run_until(lambda: len(rig.samples) >= 10, 1.0)
        error = rig.link.stats().last_error
        samples = list(rig.samples)
        tries = rig.emulator.dropped_commands(protocol.MsgType.SET_CONFIG)
    assert tries == ACK_TRIES
    assert error == 'no ACK for SET_CONFIG: samples at the firmware rate', error
    assert all(p == pytest.approx(0.02, abs=1e-9) for p in _periods(samples))  # its 50 Hz


def test_unanswered_pid_gains_are_sent_three_times_then_reported():
    with Rig() as rig:
        rig.emulator.leave_unanswered(protocol.MsgType.SET_PID)
        rig.link.set_pid(PidGains(kp=0.02, ki=0.25, kd=0.001, kf=0.03))
        assert rig.up()
        assert rig.run_until(lambda: rig.link.stats().pid_status == 'no ACK', 1.0)
        stats = rig.link.stats()
        tries = rig.emulator.dropped_commands(protocol.MsgType.SET_PID)
        gains = rig.emulator.gains()
    assert stats.last_error == 'PID gains no ACK', stats
    assert tries == ACK_TRIES
    assert gains.kp != pytest.approx(0.02)  # never applied


def test_garbage_and_dropped_frames_are_counted_not_sampled():
    with Rig() as rig:
        assert rig.up()
        rig.drive(SPEED, SPEED, 0.4)
        for _ in range(8):
            rig.emulator.inject_garbage(50)
            rig.emulator.drop_frames(2)
            rig.drive(SPEED, SPEED, 0.08)
        rig.drive(SPEED, SPEED, 0.2)
        stats = rig.link.stats()
        samples = list(rig.samples)
        dropped = rig.emulator.dropped_reports
        rig.close()
    assert dropped == 16
    assert stats.frames_dropped >= dropped
    assert stats.frames_bad > 0
    assert sum(s.gap for s in samples) >= dropped
    assert rig.link.state == LinkState.DISCONNECTED  # closed
    _, speeds = _odometry(rig.emulator, samples)
    assert max(abs(v) for v in speeds) < 1.3 * _max_true_speed(rig.emulator, SPEED)
    assert min(speeds[len(speeds) // 2:]) > 0.7 * _max_true_speed(rig.emulator, SPEED)
    assert all(b.time > a.time for a, b in zip(samples, samples[1:]))


def _raw_port(clock, **options):
    """Open an emulator in memory and the host's raw end of it (the test writes frames)."""
    emulator = EmulatedArduino(transport='memory', clock=clock, seed=7, **options).begin()
    return emulator, emulator.open_port()


def _run_emulator(emulator, clock, seconds):
    for _ in range(int(round(seconds / TURN))):
        clock.advance(TURN)
        emulator.step()


def test_emulator_watchdog_stops_wheels_when_host_goes_silent():
    clock = ManualClock()
    emulator, port = _raw_port(clock, watchdog=0.3)
    try:
        port.write(protocol.encode(protocol.Hello(), 0))
        port.write(protocol.encode(protocol.SetSpeed(SPEED, SPEED), 1))
        _run_emulator(emulator, clock, 0.25)
        assert min(emulator.wheel_speeds()) > 3.0
        assert not emulator.watchdog_tripped()
        _run_emulator(emulator, clock, 0.1)  # 0.35 s of silence
        assert emulator.watchdog_tripped()
        _run_emulator(emulator, clock, 0.6)  # the firmware stopped by itself
        assert emulator.targets() == (0, 0)
        assert max(abs(s) for s in emulator.wheel_speeds()) < 0.5
        parser = protocol.FrameParser()
        reports = [p.message for p in parser.feed(port.read(1 << 20))
                   if isinstance(p.message, protocol.EncoderReport)]
        assert reports and reports[-1].status & protocol.StatusFlag.WATCHDOG
    finally:
        emulator.stop()


def test_link_keeps_the_watchdog_fed_and_expires_stale_targets():
    with Rig(command_timeout=0.2, watchdog_timeout=0.3) as rig:
        assert rig.up()
        rig.drive(SPEED, SPEED, 0.7)  # longer than the 0.3 s firmware watchdog
        assert not rig.emulator.watchdog_tripped()
        assert rig.emulator.targets() == (SPEED, SPEED)
        rig.run(0.4)  # no new target: the link itself sends zero
        assert rig.emulator.targets() == (0, 0)
        assert not rig.emulator.watchdog_tripped()


@pytest.mark.parametrize('protocol_name', ['wmr', 'rosarduino'])
def test_close_sends_stop_first(protocol_name):
    with Rig(protocol_name, command_timeout=5.0) as rig:
        assert rig.up()
        rig.link.set_wheel_speeds(SPEED, -SPEED)
        rig.run(0.3)
        assert rig.emulator.targets() != (0, 0)
        rig.close()
        assert rig.emulator.targets() == (0, 0)
        assert not rig.emulator.watchdog_tripped()  # stopped by the host, not by silence
        assert 'stop' not in rig.link.stats().last_error


def test_reconnect_after_disconnect():
    with Rig() as rig:
        assert rig.up()
        rig.drive(SPEED, SPEED, 0.3)
        rig.emulator.disconnect(downtime=0.5)
        assert rig.run_until(lambda: rig.link.state == LinkState.DISCONNECTED, 0.01)
        disconnected_at = len(rig.samples)
        rig.run(0.25)
        assert len(rig.samples) == disconnected_at  # no invented data
        assert rig.up(0.5)
        rig.drive(SPEED, SPEED, 0.4)
        rig.drive(0, 0, 0.5)
        stats = rig.link.stats()
        odometry, speeds = _odometry(rig.emulator, rig.samples)
        x, y, _ = rig.emulator.pose()
    assert stats.reconnects >= 1
    assert stats.mcu_resets == 0
    assert LinkState.DISCONNECTED in rig.states
    assert rig.states.count(LinkState.OK) >= 2
    assert len(rig.samples) > disconnected_at + 15
    assert odometry.x == pytest.approx(x, abs=0.01)
    assert odometry.y == pytest.approx(y, abs=0.01)
    assert max(abs(v) for v in speeds) < 1.3 * _max_true_speed(rig.emulator, SPEED)


def _through_a_reset(rig, before: float, after: float, rest: float):
    """
    Drive on a curve, reset the MCU while driving, drive on, stop; then close the rig.

    :returns: (the link's stats, its samples, the odometry of them, their speeds, the true
        pose)
    """
    with rig:
        assert rig.up()
        rig.drive(SPEED, 0.7 * SPEED, before)
        rig.emulator.reset_mcu()
        rig.drive(SPEED, 0.7 * SPEED, after)
        rig.drive(0, 0, rest)
        stats = rig.link.stats()
        samples = list(rig.samples)
        odometry, speeds = _odometry(rig.emulator, samples)
        return stats, samples, odometry, speeds, rig.emulator.pose()


def test_mcu_reset_keeps_odometry_continuous():
    rig = Rig()
    stats, samples, odometry, speeds, (x, y, yaw) = _through_a_reset(rig, 0.5, 0.6, 0.5)
    assert rig.emulator.resets == 1
    assert stats.mcu_resets == 1
    assert samples[-1].epoch == 1
    assert samples[-1].status & protocol.StatusFlag.BOOT == 0  # greeted again
    assert odometry.x == pytest.approx(x, abs=0.01)
    assert odometry.y == pytest.approx(y, abs=0.01)
    assert odometry.yaw == pytest.approx(yaw, abs=0.05)
    assert max(abs(v) for v in speeds) < 1.3 * _max_true_speed(rig.emulator, SPEED)
    assert all(b.time > a.time for a, b in zip(samples, samples[1:]))


def _through_a_replug(rig, before: float, noticed: float, back: float, after: float,
                      rest: float):
    """
    Drive, unplug the board for 0.3 s (it reboots), drive on when it is back, stop.

    :param noticed: the longest the link may take to notice [s]
    :param back: the longest it may take to be OK again [s]
    :returns: (the link's stats, its samples, their odometry, their speeds, the true pose)
    """
    with rig:
        assert rig.up()
        rig.drive(SPEED, SPEED, before)
        rig.emulator.disconnect(downtime=0.3, reset=True)
        assert rig.run_until(lambda: rig.link.state == LinkState.DISCONNECTED, noticed)
        assert rig.up(back)
        rig.drive(SPEED, SPEED, after)
        rig.drive(0, 0, rest)
        samples = list(rig.samples)
        odometry, speeds = _odometry(rig.emulator, samples)
        return rig.link.stats(), samples, odometry, speeds, rig.emulator.pose()


def test_unplugged_board_reboots_and_reconnects():
    stats, _, odometry, _, (x, _, _) = _through_a_replug(Rig(), 0.4, 0.01, 1.0, 0.4, 0.5)
    assert stats.mcu_resets == 1 and stats.reconnects >= 1
    # The wheels coast down while the link is away; that motion is lost, the rest kept.
    assert odometry.x == pytest.approx(x, abs=0.05)
    assert odometry.x > 0.1


def test_counter_and_clock_wrap():
    start = 2 ** 31 - 800  # the counters overflow after 800 counts
    with Rig(emulator_options={'counter_start': start,
                               'clock_start_us': 2 ** 32 - 400_000}) as rig:
        assert rig.up()
        rig.drive(SPEED, SPEED, 0.9)
        rig.drive(0, 0, 0.4)
        samples = list(rig.samples)
        odometry, speeds = _odometry(rig.emulator, samples)
        x, _, _ = rig.emulator.pose()
    assert any(s.raw_left < 0 for s in samples) and any(s.raw_left > 0 for s in samples)
    assert any(s.raw_time_us < 1_000_000 for s in samples)
    assert samples[-1].left > 2 ** 31
    assert all(b.time > a.time for a, b in zip(samples, samples[1:]))
    assert odometry.x == pytest.approx(x, abs=0.005)
    assert max(abs(v) for v in speeds) < 1.3 * _max_true_speed(rig.emulator, SPEED)


def test_pid_gains_are_sent():
    with Rig() as rig:
        assert rig.up()
        rig.link.set_pid(PidGains(kp=0.02, ki=0.25, kd=0.0, kf=0.03))
        rig.run(0.05)
        gains = rig.emulator.gains()
        status = rig.link.stats().pid_status
    assert (gains.kp, gains.ki, gains.kf) == pytest.approx((0.02, 0.25, 0.03))
    assert status == 'acknowledged'


def test_rosarduino_mode_never_turns_a_missing_reply_into_zero_counts():
    with Rig('rosarduino', sample_rate=30.0) as rig:
        assert rig.up()
        rig.drive(SPEED, SPEED, 0.5)
        for _ in range(4):
            rig.emulator.drop_frames(1)      # a read timeout
            rig.emulator.empty_replies(1)    # the empty line that crashes other hosts
            rig.emulator.inject_garbage(20)
            rig.drive(SPEED, SPEED, 0.15)
        rig.drive(SPEED, SPEED, 0.2)
        stats = rig.link.stats()
        samples = list(rig.samples)
        rig.close()
        targets = rig.emulator.targets()
    assert stats.firmware == 'ROSArduinoBridge'
    assert stats.timeouts >= 4
    assert stats.frames_bad >= 4
    lefts = [s.left for s in samples]
    assert lefts[-1] > 1500
    moving = [s for s in samples if s.left > 200]
    # Driving forward: a zero reading would show up as a drop of the count.
    assert all(b.left >= a.left for a, b in zip(moving, moving[1:]))
    _, speeds = _odometry(rig.emulator, samples)
    assert max(abs(v) for v in speeds) < 1.5 * _max_true_speed(rig.emulator, SPEED)
    assert targets == (0, 0)  # "m 0 0" sent on close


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
    with pytest.raises(ValueError, match='transport'):
        EmulatedArduino(transport='usb')
    with pytest.raises(ValueError, match='stepped'):
        EmulatedArduino(transport='memory').start()
    with pytest.raises(ValueError, match='wheel_radius'):
        RobotParams(wheel_radius=0.0)


def test_loopback_never_reaches_ok():
    # pyserial's loop:// echoes every byte: the link hears its own HELLOs.
    clock = ManualClock()
    states = []
    samples = []
    link = SerialLink('loop://', on_sample=samples.append, on_state=states.append,
                      clock=clock, **FAST)
    for _ in range(400):
        clock.advance(TURN)
        link.step()
    stats = link.stats()
    link.close()
    while not link.finished:
        clock.advance(TURN)
        link.step()
    assert LinkState.OK not in states
    assert stats.frames_bad >= 3  # its own HELLOs, echoed, one per handshake_timeout
    assert samples == []


def test_unreachable_device_backs_off_and_recovers():
    with Rig() as rig:
        rig.emulator_running = False
        rig.emulator.stop()  # unplugged
        rig.run(0.4)
        assert rig.link.state == LinkState.DISCONNECTED
        error = rig.link.stats().last_error
        assert 'could not open port' in error, error
        rig.plug_in()  # plugged in: found within the longest back-off
        assert rig.up(FAST['backoff_max'] + 0.01)


@pytest.mark.parametrize('protocol_name', ['wmr', 'rosarduino'])
def test_board_restart_on_reconnect_keeps_odometry_continuous(protocol_name):
    # ROSArduinoBridge boards reset on port open and on USB re-plug: counters from zero.
    rig = Rig(protocol_name, sample_rate=30.0)
    _, samples, odometry, speeds, (x, _, _) = _through_a_replug(rig, 0.6, 0.1, 1.5, 0.5, 0.4)
    assert rig.emulator.resets == 1
    lefts = [s.left for s in samples]
    assert all(b >= a - 5 for a, b in zip(lefts, lefts[1:])), 'the counts jumped back'
    # The wheels coast down while the link is away; that motion is lost, the rest kept.
    assert odometry.x == pytest.approx(x, abs=0.06)
    assert odometry.x > 0.1
    assert max(abs(v) for v in speeds) < 1.3 * _max_true_speed(rig.emulator, SPEED)


def test_rosarduino_polls_stay_half_a_period_apart_after_a_lost_reply():
    rate = 50.0
    with Rig('rosarduino', sample_rate=rate, reply_timeout=0.1) as rig:
        assert rig.up()
        for step in range(6):
            rig.emulator.drop_frames(1, command='m')  # the reply to a target, lost
            rig.drive(SPEED + 100 * step, SPEED, 0.25)  # a new target: an 'm' at once
        samples = list(rig.samples)
        stats = rig.link.stats()
    assert stats.timeouts >= 5
    intervals = _periods(samples)
    assert min(intervals) >= 0.5 / rate - TURN, sorted(intervals)[:5]


@pytest.mark.parametrize('reply_timeout,gap_ok', [(0.1, False), (0.005, True)])
def test_rosarduino_reply_timeout_bounds_the_gaps_of_corrupted_replies(reply_timeout, gap_ok):
    # The dynamic controller stops on odom older than its input_timeout: 0.1 s.
    with Rig('rosarduino', emulator_options={'corrupt_rate': 0.1, 'seed': 11},
             sample_rate=50.0, reply_timeout=reply_timeout) as rig:
        assert rig.up()
        rig.drive(SPEED, SPEED, 2.5)
        samples = list(rig.samples)
        corrupted = rig.emulator.mcu.corrupted_replies
    assert corrupted >= 10
    gap = max(b.host_time - a.host_time for a, b in zip(samples, samples[1:]))
    assert (gap < 0.1) == gap_ok, gap
    assert len(samples) >= (100 if gap_ok else 60)


def test_wmr_hands_on_no_sample_before_hello_is_answered():
    with Rig(reconnect_timeout=3.0) as rig:
        rig.emulator.answer_hello(False)
        rig.run(0.6)  # reports flow from boot on, greeted or not
        state = rig.link.state
        before = len(rig.samples)
        rig.emulator.answer_hello(True)
        assert rig.up()
        assert rig.run_until(lambda: len(rig.samples) >= 5, 1.0)
        samples = list(rig.samples)
    assert rig.emulator.sent_reports > 20
    assert state == LinkState.CONNECTING
    assert before == 0
    assert all(s.status & protocol.StatusFlag.BOOT == 0 for s in samples[1:])


@pytest.mark.parametrize('protocol_name', ['wmr', 'rosarduino'])
def test_reconnects_within_a_second_of_the_device_return(protocol_name):
    # The link's default back-off: only the emulator's absence is long.
    with Rig(protocol_name, fast=False) as rig:
        assert rig.up(3.0)
        rig.emulator.disconnect(downtime=3.2)
        assert rig.run_until(lambda: rig.link.state == LinkState.DISCONNECTED, 1.0)
        assert rig.run_until(lambda: rig.emulator.connected, 4.0)
        back = rig.clock.now()
        assert rig.up(5.0)
        delay = rig.clock.now() - back
    assert delay < 1.0, delay


def test_pid_gains_are_sent_on_every_connection_and_checked_by_their_ack():
    gains = PidGains(kp=0.02, ki=0.25, kd=0.001, kf=0.03)
    with Rig() as rig:
        rig.link.set_pid(gains)  # before the first step: sent once the handshake is done
        assert rig.up()
        assert rig.run_until(lambda: rig.link.stats().pid_status == 'acknowledged', 1.0)
        first = (rig.link.stats().pid_status, rig.emulator.gains())
        assert rig.run_until(lambda: rig.samples, 1.0)  # odometry to continue after the reset
        rig.emulator.disconnect(downtime=0.3, reset=True)  # the firmware's defaults again
        assert rig.run_until(lambda: rig.link.state == LinkState.DISCONNECTED, 0.1)
        assert rig.up(1.0)
        assert rig.run_until(lambda: rig.link.stats().pid_status == 'acknowledged', 1.0)
        second = (rig.link.stats().pid_status, rig.emulator.gains())
        # The reset is noticed (its own last_error) at the new connection's first report.
        assert rig.run_until(lambda: rig.link.stats().mcu_resets == 1, 1.0)
        rig.emulator.unsupported(protocol.MsgType.SET_PID)  # an older firmware
        rig.link.set_pid(gains)
        assert rig.run_until(
            lambda: rig.link.stats().pid_status not in ('acknowledged', 'sent'), 1.0)
        refused = rig.link.stats()
    for status, on_mcu in (first, second):
        assert status == 'acknowledged'
        assert (on_mcu.kp, on_mcu.ki, on_mcu.kd, on_mcu.kf) == pytest.approx(
            (0.02, 0.25, 0.001, 0.03))
    assert refused.pid_status == 'refused: UNSUPPORTED'
    assert refused.last_error == 'MCU refused SET_PID: UNSUPPORTED', refused


def test_a_fault_injected_before_a_command_is_written_applies_to_that_command():
    clock = ManualClock()
    emulator, port = _raw_port(clock)
    try:
        parser = protocol.FrameParser()
        port.write(protocol.encode(protocol.Hello(host_version=protocol.PROTOCOL_VERSION), 0))
        _run_emulator(emulator, clock, 0.05)
        emulator.unsupported(protocol.MsgType.SET_PID)
        port.write(protocol.encode(protocol.SetPid(kp=0.02, ki=0.25, kd=0.0, kf=0.03), 1))
        _run_emulator(emulator, clock, TURN)
        acks = [packet.message for packet in parser.feed(port.read(1 << 20))
                if isinstance(packet.message, protocol.Ack) and packet.message.cmd_seq == 1]
        gains = emulator.gains()
    finally:
        emulator.stop()
    assert [ack.result for ack in acks] == [protocol.AckResult.UNSUPPORTED]
    assert (gains.kp, gains.ki, gains.kf) != pytest.approx((0.02, 0.25, 0.03))


def test_rosarduino_reset_while_connected_keeps_odometry_continuous():
    # That firmware cannot say it restarted: a bootloader's silence, then counts near zero.
    rig = Rig('rosarduino', sample_rate=30.0, reconnect_timeout=3.0)
    stats, samples, odometry, speeds, (x, y, _) = _through_a_reset(rig, 0.6, 1.0, 0.4)
    assert rig.emulator.resets == 1 and stats.mcu_resets == 1 and stats.reconnects == 0
    lefts = [s.left for s in samples]
    assert all(b >= a - 5 for a, b in zip(lefts, lefts[1:])), 'the counts jumped back'
    assert odometry.x == pytest.approx(x, abs=0.03)
    assert odometry.y == pytest.approx(y, abs=0.03)
    assert max(abs(v) for v in speeds) < 1.3 * _max_true_speed(rig.emulator, SPEED)


def test_the_same_run_twice_gives_the_same_samples():
    # Nothing but the clock moves the rig: a second run is the first again, sample for sample.
    def run():
        with Rig(emulator_options={'garbage_rate': 5.0, 'drop_rate': 0.05}) as rig:
            assert rig.up()
            rig.drive(SPEED, 0.5 * SPEED, 1.0)
            return [(s.host_time, s.time, s.left, s.right, s.gap) for s in rig.samples]

    first = run()
    assert len(first) > 40
    assert run() == first
