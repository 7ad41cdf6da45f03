"""
The compiled Uno firmware executed in simavr, against the host's link as it runs on a robot.

``make -C firmware uno sim`` builds the ELF and the harness (``firmware/sim``) under a
temporary BUILD_DIR; :class:`SimulatedMcu` runs them, the UART on a pty, the motor pins
driving a simulated wheel and quadrature edges fed back on the encoder pins.  Needs
libsimavr-dev besides the AVR toolchain; a missing package fails in one line naming it.
Paced at SCALE times real time where timing is not under test: as fast as a free run, yet
the same MCU time per host second on every host (a free run's speed is the host's).
"""

import math
import os
import signal
import subprocess
import time

from bounds import within
from graph_helpers import assert_gone, domain_id, started_pids
import numpy as np
import pytest
import serial
from test_arduino_bridge import run_hardware_graph
from test_firmware import _require, AVR, FIRMWARE, NATIVE

from wmr_backstepping.hardware import protocol
from wmr_backstepping.hardware.link import LinkState, SerialLink
from wmr_backstepping.hardware.protocol import StatusFlag
from wmr_backstepping.testing.simulated_mcu import SimulatedMcu

SIM = {'libsimavr-dev': '/usr/include/simavr/sim_avr.h'}
COUNTS_PER_RAD = 2400 / (2.0 * math.pi)
#: MCU seconds per host second of the tests that do not time the MCU.
SCALE = 3.0
#: The firmware's host-silence watchdog in those tests [MCU s]: at SCALE, the link's
#: re-sent targets (every 0.1 host s) stay well within it even when the host is busy.
SCALED_WATCHDOG = 2.0


@pytest.fixture(scope='module')
def build_dir(tmp_path_factory):
    """Build the Uno firmware and the harness once for the module."""
    _require({**NATIVE, **AVR, **SIM})
    build = tmp_path_factory.mktemp('firmware_build')
    result = subprocess.run(['make', '-C', str(FIRMWARE), f'BUILD_DIR={build}', 'uno', 'uno-test',
                             'uno-hang', 'uno-late', 'sim'],
                            capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    return build


@pytest.fixture
def mcu(build_dir):
    """Start a simulated Uno paced at SCALE; killed after the test."""
    with SimulatedMcu(build_dir=build_dir, time_scale=SCALE) as simulated:
        yield simulated


def _scaled_link(mcu) -> SerialLink:
    """Start a link to a simulated Uno paced at SCALE."""
    return SerialLink(mcu.url, queue_size=100000, watchdog_timeout=SCALED_WATCHDOG).start()


def _hold(link, left, right, duration):
    """Keep sending the targets for ``duration`` wall seconds."""
    end = time.monotonic() + duration
    while time.monotonic() < end:
        link.set_wheel_speeds(left, right)
        time.sleep(0.02)


def _drain(link):
    samples = []
    while True:
        sample = link.get_sample(timeout=0.0)
        if sample is None:
            return samples
        samples.append(sample)


def _frames(port, duration):
    """Read the MCU's frames for ``duration`` wall seconds."""
    parser = protocol.FrameParser()
    packets = []
    end = time.monotonic() + duration
    while time.monotonic() < end:
        packets += parser.feed(port.read(4096))
        time.sleep(0.005)
    return packets


def test_handshake_version_and_report_rate_in_real_time(build_dir):
    with SimulatedMcu(build_dir=build_dir) as mcu:
        link = SerialLink(mcu.url, queue_size=100000).start()
        try:
            started = time.monotonic()
            assert link.wait_for_state(LinkState.OK, 2.0), link.stats()
            assert within('firmware.link_up_s', time.monotonic() - started, 0.5)
            stats = link.stats()
            assert stats.firmware == '1.0 (UNO)'
            assert stats.boot_id == 1
            time.sleep(2.5)
            samples = _drain(link)
            stats = link.stats()
            assert within('firmware.frame_rate_error_hz', abs(stats.frame_rate - 50.0), 3.0), \
                stats
            assert stats.frames_bad == 0 and stats.frames_dropped == 0, stats
            # MCU stamps: one report every 20 ms of the MCU's clock.
            steps = sorted(b.time - a.time for a, b in zip(samples[5:], samples[6:]))
            assert abs(steps[len(steps) // 2] - 0.020) < 2e-4, steps
            assert not samples[-1].status & StatusFlag.BOOT
        finally:
            link.close()


def test_the_mcu_clock_catches_up_with_real_time_after_the_harness_is_held_up(build_dir):
    # The host busy: the harness gets no CPU for 0.6 s. A real MCU's clock runs on; the
    # harness catches up instead of carrying the lag (it once carried up to 2 s behind the
    # wall clock, and the bridge's odometry stamps with it, so the controllers saw stale odom).
    with SimulatedMcu(build_dir=build_dir) as mcu:
        time.sleep(1.0)
        before, wall_before = mcu.truth(), time.monotonic()
        os.kill(mcu.pid, signal.SIGSTOP)
        time.sleep(0.6)
        os.kill(mcu.pid, signal.SIGCONT)
        time.sleep(1.0)
        after, wall_after = mcu.truth(), time.monotonic()
    elapsed = after['t'] - before['t']
    assert within('firmware.catch_up_error_s', abs(elapsed - (wall_after - wall_before)), 0.05), \
        (elapsed, after)
    assert after['lag_max'] >= 0.5 and after['lag_lost'] == 0.0, after
    assert within('firmware.lag_after_catch_up_s', abs(after['lag']), 0.05), after


@pytest.mark.parametrize('left, right', [(1500, -1500), (4000, 2500), (-6000, 7000)])
def test_wheels_follow_the_targets(mcu, left, right):
    link = _scaled_link(mcu)
    try:
        assert link.wait_for_state(LinkState.OK, 2.0)
        _hold(link, left, right, 1.0)  # settle (3 s of MCU time)
        before = mcu.truth()
        _drain(link)
        _hold(link, left, right, 0.8)
        after = mcu.truth()
        samples = _drain(link)
        elapsed = after['t'] - before['t']
        for name, target in (('left', left), ('right', right)):
            speed = (after[name] - before[name]) / elapsed * COUNTS_PER_RAD
            assert speed == pytest.approx(target, rel=0.02), (name, speed, after)
        # The host's counts are those on the pins (no edge lost by the ISR): its last sample
        # against the pins' counts at the sample's MCU time (the wheels turn at a held speed
        # between the two truths; when the host read them does not matter). Within 2.5
        # counts in six wheels measured; 10 allowed.
        host_rate = (samples[-1].left - samples[0].left) / (samples[-1].time - samples[0].time)
        assert host_rate == pytest.approx(left, rel=0.02)
        last = samples[-1]
        for name, target, counts in (('left', left, last.left), ('right', right, last.right)):
            rate = (after[name + '_counts'] - before[name + '_counts']) / elapsed
            on_pins = after[name + '_counts'] + rate * (last.time - after['t'])
            assert abs(counts - on_pins) < 10.0, (name, counts, on_pins)
    finally:
        link.close()


def test_mcu_reset_is_seen_and_odometry_stays_continuous(mcu):
    link = _scaled_link(mcu)
    try:
        assert link.wait_for_state(LinkState.OK, 2.0)
        _hold(link, 3000, 3000, 1.0)
        _drain(link)
        _hold(link, 3000, 3000, 0.3)
        mcu.reset()
        _hold(link, 3000, 3000, 1.5)
        samples = _drain(link)
        truth = mcu.truth()
        stats = link.stats()
        assert stats.mcu_resets == 1, stats
        assert stats.boot_id == 2
        assert truth['resets'] == 1
        assert link.state == LinkState.OK
        assert samples[-1].epoch == 1
        # Continuous: forward all the way, no step above the speed over the interval.
        for a, b in zip(samples, samples[1:]):
            assert b.time > a.time
            assert -5 <= b.left - a.left <= 3000 * (b.time - a.time) * 1.3 + 10, (a, b)
        # Driving again after the reboot, at the target.
        tail = samples[-20:]
        rate = (tail[-1].left - tail[0].left) / (tail[-1].time - tail[0].time)
        assert rate == pytest.approx(3000, rel=0.03)
        # Only the motion during the reboot (motors off, wheel coasting) is unseen: compared
        # with the wheels at rest, so that the pins' count is read at the samples' instant
        # (while they turn, the count runs on between the last sample and the read).
        _hold(link, 0, 0, 1.0)
        rest = _drain(link)
        truth = mcu.truth()
        assert rest[-1].left == rest[-10].left, rest[-10:]  # at rest
        assert 0 <= truth['left_counts'] - rest[-1].left < 600, (truth, rest[-1])
    finally:
        link.close()


def test_reconnect_without_reset_continues(mcu):
    link = _scaled_link(mcu)
    assert link.wait_for_state(LinkState.OK, 2.0)
    _hold(link, 2000, 2000, 0.5)
    link.close()
    first = _drain(link)[-1]
    link = _scaled_link(mcu)
    try:
        assert link.wait_for_state(LinkState.OK, 2.0)
        assert link.stats().boot_id == 1
        sample = link.get_sample(timeout=1.0)
        assert not sample.status & StatusFlag.BOOT
        assert sample.raw_left >= first.raw_left  # same counters, not restarted
    finally:
        link.close()


def test_host_silence_stops_the_motors_after_the_watchdog_period(build_dir):
    with SimulatedMcu(build_dir=build_dir) as mcu, \
            serial.serial_for_url(mcu.url, baudrate=115200, timeout=0) as port:
        port.write(protocol.encode(protocol.Hello(), 0))
        for seq in range(1, 16):
            time.sleep(0.1)
            port.write(protocol.encode(protocol.SetSpeed(left=3000, right=3000), seq))
        port.flush()
        last_sent = mcu.truth()
        assert last_sent['left_duty'] > 0.1, last_sent
        # Measured on the MCU's clock from the last frame's arrival (rx_at), whatever the
        # host's timing: the harness hands bytes to the UART when it reads them.
        stopped = None
        while stopped is None and mcu.truth()['t'] < last_sent['t'] + 1.5:
            truth = mcu.truth()
            if truth['left_duty'] == 0.0 and truth['right_duty'] == 0.0:
                stopped = truth['t']
                arrived = truth['rx_at']
            time.sleep(0.005)
        assert stopped is not None
        # Not before the watchdog period; after it, within the reading's own lateness.
        assert stopped - arrived > 0.45, (stopped, truth)
        assert within('firmware.watchdog_stop_excess_s', stopped - arrived - 0.5, 0.1), \
            (stopped, truth)
        reports = [p.message for p in _frames(port, 0.2)
                   if isinstance(p.message, protocol.EncoderReport)]
        assert reports and reports[-1].status & StatusFlag.WATCHDOG


def test_bad_frames_are_counted_and_never_move_the_wheels(mcu):
    with serial.serial_for_url(mcu.url, baudrate=115200, timeout=0) as port:
        port.write(protocol.encode(protocol.Hello(), 0))
        time.sleep(0.2)
        good = protocol.encode(protocol.SetSpeed(left=5000, right=5000), 1)
        corrupted = bytearray(good)
        corrupted[5] ^= 0x01                                       # CRC mismatch
        bad = [bytes(corrupted),
               b'\x00' + bytes(range(1, 60)) + b'\x00',            # over-long block
               protocol.encode_frame(0x42, 2, b'\x01\x02'),        # unknown type
               protocol.encode_frame(0x02, 3, b'\x01\x02\x03'),    # wrong payload size
               protocol.encode(protocol.Ack(cmd_type=1, cmd_seq=0, result=0), 4)]  # wrong way
        before = [p.message for p in _frames(port, 0.2)
                  if isinstance(p.message, protocol.EncoderReport)][-1]
        for frame in bad:
            port.write(frame)
            time.sleep(0.02)
        reports = [p.message for p in _frames(port, 0.5)
                   if isinstance(p.message, protocol.EncoderReport)]
        truth = mcu.truth()
        assert (reports[-1].rx_errors - before.rx_errors) & 0xFF == len(bad), reports[-1]
        assert truth['left_counts'] == 0 and truth['right_counts'] == 0, truth
        assert truth['left_duty'] == 0.0 and truth['right_duty'] == 0.0


#: The uno-test build's encoder counters at its start (wmr_firmware.ino, WMR_TEST_WRAP).
WRAP_START_COUNTS = 2 ** 31 - 1 - 3000


def test_counter_and_clock_wrap_around_keep_odometry_continuous(build_dir):
    # The uno-test build starts its counters 3000 counts below 2^31 and its clock 3 s
    # below 2^32 us: both wrap within seconds of driving forward.
    elf = build_dir / 'uno-test' / 'wmr_firmware.elf'
    with SimulatedMcu(build_dir=build_dir, elf=elf, time_scale=SCALE) as mcu:
        link = _scaled_link(mcu)
        try:
            assert link.wait_for_state(LinkState.OK, 2.0)
            _hold(link, 3000, 3000, 2.0)  # 6 s of MCU time
            samples = _drain(link)
            # Then at rest, so that the pins' counts no longer change between the host's
            # last sample and the read of the truth, however long the host takes.
            _hold(link, 0, 0, 1.0)
            resting = _drain(link)
            truth = mcu.truth()
        finally:
            link.close()
    raw_left = [s.raw_left for s in samples]
    raw_time = [s.raw_time_us for s in samples]
    assert max(raw_left) > 2 ** 31 - 100 and min(raw_left) < -(2 ** 31) + 100  # wrapped
    assert any(b < a for a, b in zip(raw_time, raw_time[1:]))  # the clock wrapped
    for a, b in zip(samples, samples[1:]):
        assert 0.0 < b.time - a.time < 0.1, (a, b)
        assert 0 <= b.left - a.left <= 3000 * (b.time - a.time) * 1.3 + 10, (a, b)
        assert 0 <= b.right - a.right <= 3000 * (b.time - a.time) * 1.3 + 10, (a, b)
    tail = samples[-50:]
    rate = (tail[-1].left - tail[0].left) / (tail[-1].time - tail[0].time)
    assert rate == pytest.approx(3000, rel=0.02)  # the PID sees no jump either
    # At rest at the last reports: the host's total since the build's start value is the
    # pins' total since the reset, within the edges of a wheel that settles between two
    # (3 counts at most measured; 10 allowed, as for the wheels at speed).
    assert resting[-1].left - resting[-10].left == 0 and truth['left_speed'] == 0.0, truth
    assert abs(resting[-1].left - WRAP_START_COUNTS - truth['left_counts']) <= 10, truth


def test_a_hung_loop_is_reset_by_the_hardware_watchdog_and_the_motors_stop(build_dir):
    # The uno-hang build hangs its loop 3 s after start while driving. The host falls
    # silent just before, so only the AVR watchdog (250 ms) can stop the motors: while
    # the loop hangs, the PWM timers keep them driving; the reset brings the pins up low.
    elf = build_dir / 'uno-hang' / 'wmr_firmware.elf'
    with SimulatedMcu(build_dir=build_dir, elf=elf) as mcu, \
            serial.serial_for_url(mcu.url, baudrate=115200, timeout=0) as port:
        port.write(protocol.encode(protocol.Hello(), 0))
        seq = 1
        driving = None
        while mcu.truth()['t'] < 2.9:
            port.write(protocol.encode(protocol.SetSpeed(left=3000, right=3000), seq))
            seq += 1
            truth = mcu.truth()
            if driving is None and truth['left_duty'] > 0.1:
                driving = truth['t']
            time.sleep(0.05)
        assert driving is not None and driving < 2.9  # it drove before it hung
        hung = []
        truth = mcu.truth()
        while truth['resets'] == 0 and truth['t'] < 6.0:
            if truth['t'] > 3.05:
                hung.append(min(truth['left_duty'], truth['right_duty']))
            time.sleep(0.02)
            truth = mcu.truth()
        assert truth['resets'] == 1, truth  # the watchdog reset it once
        assert 3.0 < truth['t'] < 3.0 + 0.25 + 0.1, truth['t']  # within its period
        assert hung and min(hung) > 0.1, hung  # hung, still driving until the reset
        after = []
        while mcu.truth()['t'] < truth['t'] + 0.3:
            after.append(mcu.truth())
            time.sleep(0.02)
    assert len(after) >= 5
    for sample in after:
        assert sample['resets'] == 1
        assert sample['left_duty'] == 0.0 and sample['right_duty'] == 0.0, sample


def test_late_pid_ticks_still_hold_the_wheel_speed(build_dir):
    # The uno-late build delays every 8th PID tick by 15 ms: a PID that divides the counts
    # by the nominal 10 ms reads 2.5 times the speed on those ticks and settles about 16 %
    # slow; with the measured interval the wheels hold their targets.
    elf = build_dir / 'uno-late' / 'wmr_firmware.elf'
    with SimulatedMcu(build_dir=build_dir, elf=elf, time_scale=SCALE) as mcu:
        link = _scaled_link(mcu)
        try:
            assert link.wait_for_state(LinkState.OK, 2.0)
            _hold(link, 3000, -2000, 1.0)  # settle
            before = mcu.truth()
            _hold(link, 3000, -2000, 0.8)
            after = mcu.truth()
        finally:
            link.close()
    elapsed = after['t'] - before['t']
    for name, target in (('left', 3000), ('right', -2000)):
        speed = (after[name] - before[name]) / elapsed * COUNTS_PER_RAD
        assert speed == pytest.approx(target, rel=0.03), (name, speed)


def test_the_swap_on_the_real_firmware_tracks_the_paper_circle_and_recovers_from_a_load(
        build_dir, tmp_path):
    # trajectory_generator, both controllers and arduino_bridge against the simulated Uno,
    # config/hardware.yaml unchanged but for the port; in real time. At MCU t = 20 s a load
    # torque on both wheels (20 % of stall: the robot pushing against something) acts through
    # the wheel model, not in software: the estimate settles and the error stays small.
    with SimulatedMcu(build_dir=build_dir) as mcu:
        mcu.set_load(0.1, 0.1, at=20.0)
        process, output, recording = run_hardware_graph(mcu.url, domain_id(45), tmp_path,
                                                        timeout=150.0)
        truth = mcu.truth()
    assert process.returncode == 0, output[-3000:]
    assert 'scenario complete' in output, output[-3000:]
    assert_gone(started_pids(output))
    # The MCU's clock kept real time (it catches up when the host holds it up briefly).
    assert truth['lag_lost'] == 0.0, truth
    times, errors = recording.distance_error()
    assert times.max() - times.min() >= 35.0, (truth, output[-3000:])
    late = times >= times.max() - 15.0
    assert within('firmware.swap_late_rms_m', float(np.sqrt(np.mean(errors[late] ** 2))),
                  0.07), output[-3000:]
    last = times >= times.max() - 5.0
    assert within('firmware.swap_last_5_s_max_m', errors[last].max(), 0.15), (
        'largest error {:.3f} m at t = {:.2f} s'.format(
            errors[last].max(), times[last][np.argmax(errors[last])]), output[-3000:])
    # The robot went round the circle (the firmware drove the wheel model, not a stub):
    # any point of the circle is >= 1.6 m from the start (2, 3) (odometry's frame).
    assert math.hypot(truth['x'], truth['y']) > 1.0
    # The firmware's wheel-speed PID takes most of the load itself (as on a real base with
    # an inner speed loop), so the force the estimator sees is small; it settles. What is
    # left is the estimator's answer to 50 Hz velocities quantized to 2.3 mm/s and 23 mrad/s
    # and to the wheel loops' small limit cycle under load. The bound lies between that
    # settled spread and the spread of a window holding the load's transient (both in
    # docs/performance.md).
    force = np.array(sorted(recording.force))
    settled = force[force[:, 0] > force[-1, 0] - 5.0, 1]
    assert len(settled) > 100 and np.all(np.isfinite(settled))
    assert within('firmware.settled_force_spread_n', float(np.std(settled)), 0.15)
    assert within('firmware.settled_force_mean_n', abs(float(np.mean(settled))), 0.05)  # drift
