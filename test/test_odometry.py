"""Tests of the ROS-free odometry: kinematics, counter wrap, MCU resets, integration, stamps."""

import math
import random

import numpy as np
import pytest

from wmr_backstepping.core.clock import StampMapper
from wmr_backstepping.core.odometry import CounterUnwrapper
from wmr_backstepping.core.odometry import DiffDriveKinematics
from wmr_backstepping.core.odometry import DiffDriveOdometry
from wmr_backstepping.core.odometry import EncoderTracker

RADIUS = 0.035
TRACK = 0.2


@pytest.fixture
def kinematics():
    """Return the robot geometry used throughout."""
    return DiffDriveKinematics(RADIUS, TRACK, ticks_per_turn=600, quadrature_factor=4)


@pytest.mark.parametrize('kwargs, field', [
    ({'wheel_radius': 0.0, 'track': TRACK}, 'wheel_radius'),
    ({'wheel_radius': -0.1, 'track': TRACK}, 'wheel_radius'),
    ({'wheel_radius': math.nan, 'track': TRACK}, 'wheel_radius'),
    ({'wheel_radius': RADIUS, 'track': 0.0}, 'track'),
    ({'wheel_radius': RADIUS, 'track': -1.0}, 'track'),
    ({'wheel_radius': RADIUS, 'track': TRACK, 'ticks_per_turn': 0}, 'ticks_per_turn'),
    ({'wheel_radius': RADIUS, 'track': TRACK, 'ticks_per_turn': -600}, 'ticks_per_turn'),
    ({'wheel_radius': RADIUS, 'track': TRACK, 'ticks_per_turn': 600.5}, 'ticks_per_turn'),
    ({'wheel_radius': RADIUS, 'track': TRACK, 'quadrature_factor': 3}, 'quadrature_factor'),
])
def test_bad_geometry_is_refused(kwargs, field):
    with pytest.raises(ValueError, match=field):
        DiffDriveKinematics(**kwargs)


def test_bad_odometry_parameters_are_refused(kinematics):
    with pytest.raises(ValueError, match='velocity_window'):
        DiffDriveOdometry(kinematics, velocity_window=0)
    with pytest.raises(ValueError, match='kinematics'):
        DiffDriveOdometry(None)
    with pytest.raises(ValueError, match='bits'):
        CounterUnwrapper(4)
    with pytest.raises(ValueError, match='clock_tick'):
        EncoderTracker(clock_tick=0.0)


def test_conversions(kinematics):
    assert kinematics.counts_per_turn == 2400
    assert kinematics.ticks_to_rad(2400) == pytest.approx(2 * math.pi)
    assert kinematics.rad_to_ticks(math.pi) == pytest.approx(1200)
    left, right = kinematics.body_to_wheels(0.3, 1.0)
    assert left == pytest.approx((0.3 - 0.1) / RADIUS)
    assert right == pytest.approx((0.3 + 0.1) / RADIUS)
    assert kinematics.wheels_to_body(left, right) == pytest.approx((0.3, 1.0))
    counts = kinematics.body_to_counts_per_s(0.3, 0.0)
    assert counts[0] == pytest.approx(0.3 / RADIUS * 2400 / (2 * math.pi))
    assert DiffDriveKinematics(RADIUS, TRACK, 1024, 1).counts_per_turn == 1024


def _wheel_angles(kinematics, linear, angular, t):
    left, right = kinematics.body_to_wheels(linear, angular)
    return left * t, right * t


def test_straight_line_matches_closed_form(kinematics):
    odometry = DiffDriveOdometry(kinematics)
    rng = random.Random(1)
    t = 0.0
    odometry.update(t, 0.0, 0.0)
    while t < 5.0:
        t += rng.uniform(0.005, 0.05)
        assert odometry.update(t, *_wheel_angles(kinematics, 0.4, 0.0, t))
    assert odometry.x == pytest.approx(0.4 * t, abs=1e-12)
    assert odometry.y == pytest.approx(0.0, abs=1e-12)
    assert odometry.yaw == pytest.approx(0.0, abs=1e-12)
    assert odometry.linear == pytest.approx(0.4)
    assert odometry.angular == pytest.approx(0.0, abs=1e-12)


@pytest.mark.parametrize('angular', [0.5, -1.2, 3e-7])
def test_constant_radius_arc_matches_closed_form(kinematics, angular):
    linear = 0.3
    odometry = DiffDriveOdometry(kinematics)
    rng = random.Random(2)
    t = 0.0
    odometry.update(t, 0.0, 0.0)
    while t < 8.0:
        t += rng.uniform(0.01, 0.2)  # large, irregular steps: exact arcs do not care
        odometry.update(t, *_wheel_angles(kinematics, linear, angular, t))
    radius = linear / angular
    yaw = angular * t
    assert odometry.x == pytest.approx(radius * math.sin(yaw), abs=1e-9)
    assert odometry.y == pytest.approx(radius * (1 - math.cos(yaw)), abs=1e-9)
    assert odometry.yaw == pytest.approx(math.atan2(math.sin(yaw), math.cos(yaw)), abs=1e-9)
    assert (odometry.linear, odometry.angular) == pytest.approx((linear, angular))


def test_velocity_uses_sample_time_and_ignores_non_advancing_samples(kinematics):
    odometry = DiffDriveOdometry(kinematics)
    odometry.update(0.0, 0.0, 0.0)
    odometry.update(0.02, 0.2, 0.2)
    assert odometry.left_speed == pytest.approx(10.0)
    # A duplicate (same MCU time) must not become an infinite or zero-dt speed.
    assert not odometry.update(0.02, 0.2, 0.2)
    assert not odometry.update(0.01, 0.3, 0.3)
    assert odometry.left_speed == pytest.approx(10.0)
    # A lost report just makes a longer interval: same speed, no spike.
    odometry.update(0.06, 0.6, 0.6)
    assert odometry.left_speed == pytest.approx(10.0)
    assert odometry.linear == pytest.approx(10.0 * RADIUS)


def test_velocity_window_is_time_weighted(kinematics):
    odometry = DiffDriveOdometry(kinematics, velocity_window=2)
    odometry.update(0.0, 0.0, 0.0)
    odometry.update(0.01, 0.1, 0.1)
    odometry.update(0.04, 0.1, 0.1)
    assert odometry.left_speed == pytest.approx(0.1 / 0.04)


def test_reset_pose_and_rebase(kinematics):
    odometry = DiffDriveOdometry(kinematics)
    odometry.update(0.0, 0.0, 0.0)
    odometry.update(1.0, 10.0, 10.0)
    odometry.reset_pose(1.0, 2.0, 0.5)
    odometry.rebase(5.0, 100.0, 100.0)  # a jump in wheel angle that is not motion
    assert (odometry.x, odometry.y, odometry.yaw) == (1.0, 2.0, 0.5)
    odometry.update(6.0, 101.0, 101.0)
    assert odometry.x == pytest.approx(1.0 + RADIUS * math.cos(0.5))
    assert odometry.y == pytest.approx(2.0 + RADIUS * math.sin(0.5))


@pytest.mark.parametrize('bits', [16, 32])
def test_counter_wrap_forward_and_backward(bits):
    modulus = 1 << bits
    unwrapper = CounterUnwrapper(bits)
    value = (1 << (bits - 1)) - 500  # just below the signed maximum
    assert unwrapper.update(value) == value
    expected = value
    for step in [300, 300, 300, -1000, -200, 700]:
        expected += step
        raw = ((expected + (1 << (bits - 1))) % modulus) - (1 << (bits - 1))  # signed form
        assert unwrapper.update(raw) == expected
    # The same counter read as unsigned gives the same continuous value.
    unsigned = CounterUnwrapper(bits)
    unsigned.update(modulus - 10)
    assert unsigned.update(5) == -10 + 15


def test_tracker_clock_and_counter_wrap():
    tracker = EncoderTracker(counter_bits=16)
    clock = (1 << 32) - 30000  # 30 ms before the 32-bit microsecond clock wraps
    count = 32767 - 100
    times = []
    counts = []
    for _ in range(10):
        time_s, left, right = tracker.update(clock % (1 << 32),
                                             ((count + 32768) % 65536) - 32768, 0)
        times.append(time_s)
        counts.append(left)
        clock += 20000
        count += 50
    assert all(b - a == pytest.approx(0.02) for a, b in zip(times, times[1:]))
    assert counts == [32767 - 100 + 50 * i for i in range(10)]
    assert tracker.restarts == 0


def test_tracker_restart_keeps_counts_and_time_continuous():
    tracker = EncoderTracker()
    tracker.update(5_000_000, 1000, 2000)
    tracker.update(5_020_000, 1010, 2020)
    # The MCU reboots: clock and counters start again from zero.
    time_s, left, right = tracker.update(20_000, 10, 20, restart=True)
    assert (time_s, left, right) == (pytest.approx(5.04), 1020, 2040)
    time_s, left, right = tracker.update(40_000, 20, 40)
    assert (time_s, left, right) == (pytest.approx(5.06), 1030, 2060)
    assert tracker.restarts == 1


def test_tracker_detects_a_clock_going_backwards_as_restart():
    tracker = EncoderTracker()
    tracker.update(9_000_000, 500, 500)
    time_s, left, _ = tracker.update(20_000, 5, 5)
    assert tracker.restarts == 1
    assert (time_s, left) == (pytest.approx(9.02), 505)


def test_tracker_counters_zeroed_after_a_reading():
    tracker = EncoderTracker()
    tracker.update(0, 100, 100)
    assert tracker.update(20_000, 150, 150, zeroed_after=True)[1] == 150
    assert tracker.update(40_000, 30, 30)[1] == 180


def test_odometry_is_continuous_across_an_mcu_reset(kinematics):
    """An arc driven while the MCU reboots once, counters and clock restarting at zero."""
    linear, angular = 0.25, 0.6
    tracker = EncoderTracker()
    odometry = DiffDriveOdometry(kinematics)

    def true_counts(t):
        left, right = _wheel_angles(kinematics, linear, angular, t)
        return (math.floor(kinematics.rad_to_ticks(left)),
                math.floor(kinematics.rad_to_ticks(right)))

    period = 0.02
    boot_time = 0.0
    offset = (0, 0)
    for step in range(201):
        t = step * period
        restart = step == 75
        if restart:
            # Rebooted right after the previous report: clock and counters from zero.
            boot_time = t - period
            offset = true_counts(boot_time)
        counts = true_counts(t)
        raw_time = int(round((t - boot_time) * 1e6))
        time_s, left, right = tracker.update(raw_time, counts[0] - offset[0],
                                             counts[1] - offset[1], restart=restart)
        assert time_s == pytest.approx(t)
        assert (left, right) == counts
        odometry.update_ticks(time_s, left, right)
    yaw = angular * 4.0
    radius = linear / angular
    # Only encoder quantisation remains: 1 count is 0.09 mm of wheel travel.
    assert odometry.x == pytest.approx(radius * math.sin(yaw), abs=1e-3)
    assert odometry.y == pytest.approx(radius * (1 - math.cos(yaw)), abs=1e-3)
    assert odometry.linear == pytest.approx(linear, rel=0.05)
    assert tracker.restarts == 1


def test_stamps_follow_the_mcu_clock_without_the_delivery_jitter():
    # 50 Hz samples, delivered 2-12 ms late, MCU crystal 500 ppm slow.
    mapper = StampMapper()
    rng = random.Random(3)
    stamps = []
    for k in range(3000):
        mcu = 0.02 * k
        host = 1000.0 + mcu * (1.0 + 5e-4) + 0.002 + 0.01 * rng.random()
        stamps.append((mapper.stamp(mcu, host), host))
    # The sample instants on the host's clock (the fastest delivery, 2 ms), to within 1 ms of
    # the 10 ms jitter: the offset follows the slow crystal.
    errors = [stamp - (1000.002 + 0.02 * k * (1.0 + 5e-4)) for k, (stamp, _) in enumerate(stamps)]
    assert max(abs(error) for error in errors[50:]) < 1e-3
    assert all(stamp <= host for stamp, host in stamps)  # never later than the arrival
    assert np.all(np.diff([stamp for stamp, _ in stamps[50:]]) > 0.019)


def test_stamps_stay_distinct_when_buffered_samples_arrive_in_one_read():
    # The first sample waited 0.3 s in a buffer and the next 14 arrive with it in one read
    # (on a port opened late, or the simulated MCU catching up with real time): the offset
    # falls 0.3 s. Stamps never repeat or go back, and rejoin the arrivals afterwards.
    mapper = StampMapper()
    stamps = [mapper.stamp(0.02 * k, 100.3) for k in range(15)]
    stamps += [mapper.stamp(0.02 * k, 100.0 + 0.02 * k + 0.001) for k in range(15, 200)]
    steps = np.diff(stamps)
    assert np.all(steps >= 0.5 * 0.02 - 1e-9), steps.min()
    assert stamps[-1] == pytest.approx(100.0 + 0.02 * 199 + 0.001, abs=1e-9)
