"""
The robot and the PC as two hosts: the hardware graph split across a network.

Two network namespaces (:mod:`wmr_backstepping.testing.netlab`) joined by a veth pair, or by
a TUN relay for delay; in ``robot`` the emulated Arduino and the bridge, in ``pc`` the
trajectory generator, both controllers and the recorder (``wmr_launch hardware --host``).
What happened is read from the PC's bag, the bridge's own account of the loop and the
emulator's ground truth. Needs root, iproute2 and iptables; a machine where namespaces
cannot be made fails each test with one line saying why.
"""

import math
from pathlib import Path
import subprocess
import sys
import time

from bounds import within
from graph_helpers import domain_id, environment
import numpy as np
import pytest
from test_firmware import _require, AVR, FIRMWARE, NATIVE

from wmr_backstepping.analysis.metrics import compute_metrics, Settings
from wmr_backstepping.config.resources import find_config
from wmr_backstepping.core.metrics import gaps
from wmr_backstepping.testing.netlab import ADDRESSES, LabError, PC, ROBOT, TwoHosts
from wmr_backstepping.testing.simulated_mcu import SimulatedMcu
from wmr_backstepping.tools.split_run import CONVERGED, split_run

PROBE = str(Path(__file__).with_name('net_probe.py'))
#: The bridge's cmd_vel_timeout in hardware.yaml [s].
CMD_VEL_TIMEOUT = 0.5
#: The bridge's supervision_recover_time in hardware.yaml: timely commands for this long end
#: a supervision stop [s].
RECOVER_TIME = 1.0
#: Length of a tracking run [s], the robot's: the PC's bag starts once the two hosts have
#: discovered each other (up to about 3 s after the robot's start beside a busy process),
#: the robot converges over the bag's first 18 s at worst, then the 15 s the RMS is taken
#: over.
RUN = 36.0
#: What a tracking run judges after the robot's convergence: the last 15 s' RMS [s].
JUDGED = 15.0


def build_lab(**options) -> TwoHosts:
    """Build two hosts with the given options, or fail the test with one line saying why."""
    try:
        return TwoHosts(**options).up()
    except LabError as exc:
        pytest.fail('cannot build the two hosts: {}'.format(exc), pytrace=False)


@pytest.fixture
def lab_factory():
    """Build two hosts with the given options; remove every one at the end."""
    labs = []

    def build(**options) -> TwoHosts:
        labs.append(build_lab(**options))
        return labs[-1]

    yield build
    for lab in labs:
        lab.down()


# -- discovery ---------------------------------------------------------------------------

def _peers(host: str) -> dict:
    """Return ROS_STATIC_PEERS naming the other host."""
    return {'ROS_STATIC_PEERS': ADDRESSES[ROBOT if host == PC else PC]}


DISCOVERY = [
    # (link carries multicast, extra environment of each side (or a callable of the side),
    #  discovered)
    pytest.param(True, {}, True, id='multicast-default'),
    pytest.param(True, {'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST'}, False,
                 id='multicast-localhost-only'),
    pytest.param(False, {}, False, id='no-multicast-default'),
    pytest.param(False, lambda host: dict(_peers(host), ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST'),
                 True, id='no-multicast-localhost-static-peers'),
    pytest.param(False, _peers, True, id='no-multicast-subnet-static-peers'),
]


@pytest.mark.parametrize('multicast,extra,discovered', DISCOVERY)
def test_discovery_across_the_link(lab_factory, multicast, extra, discovered):
    """The two hosts find each other as a user would set them up, and only then."""
    lab = lab_factory(multicast=multicast)
    env = environment(domain_id(77))

    def side(host: str) -> dict:
        return dict(env, **(extra(host) if callable(extra) else extra))

    talker = lab.popen(ROBOT, [sys.executable, PROBE, 'talk'], env=side(ROBOT))
    try:
        time.sleep(2.0)  # the talker's own announcements are over before the listener starts
        listener = lab.popen(PC, [sys.executable, PROBE, 'listen', '--timeout',
                                  '15' if discovered else '6'],
                             env=side(PC), stdout=subprocess.PIPE, text=True)
        output, _ = listener.communicate(timeout=40)
    finally:
        talker.terminate()
        talker.wait(timeout=10)
    assert (listener.returncode == 0) == discovered, output


def test_the_graph_runs_on_static_peers_where_the_link_has_no_multicast(
        tmp_path, lab_factory):
    """The README's recipe for a network without multicast, with the whole split graph."""
    lab = lab_factory(multicast=False)
    run = split_run(lab, tmp_path, environment(domain_id(82)), duration=20.0,
                    pc_env=_peers(PC), robot_env=_peers(ROBOT), during=truth_at(15.0))
    _check_run(run)
    loop = run.loop()
    assert within('two_hosts.static_peers.unanswered', 1.0 - loop['answered'] / loop['sent'],
                  0.16), loop


# -- the paper's circle across two hosts -------------------------------------------------

def _check_run(run) -> None:
    """Check what every run must show: both sides clean, odometry true, the bag closed."""
    robot, pc = run.robot_log.text(), run.pc_log.text()
    assert run.robot_status == 0, robot[-3000:]
    assert 'scenario complete' in robot, robot[-3000:]
    assert run.pc_status in (0, 130), pc[-3000:]  # 130: the Ctrl-C that ends the PC's part
    assert 'Traceback' not in robot + pc
    assert 'closed ' in pc  # the recorder closed its bag
    # The PC's odometry is the robot's true pose, at an instant of the run (at the end the
    # last odometry in flight may be lost, and the robot rolls on after its stop).
    wall, x, y = run.events['truth']
    odom_x, odom_y = run.odometry_at(wall)
    assert within('two_hosts.odometry_vs_truth_m', math.hypot(odom_x - x, odom_y - y), 0.05), \
        ((odom_x, odom_y), (x, y))


def sample_truth(control, at: float, read=None) -> None:
    """
    Note the robot's true position at ``at`` s into the run, with the wall time.

    :param control: the run's RunControl
    :param at: when [s after the robot's start]
    :param read: returns (x, y) [m]; the emulated Arduino's ``pose`` by default
    """
    control.wait_until(at)
    wall = time.time()
    if read is None:
        x, y = (float(value) for value in control.ask('pose').split()[1:3])
    else:
        x, y = read()
    control.events['truth'] = (wall, x, y)


def truth_at(at: float, read=None):
    """Return the impairment script that only samples the truth at ``at`` s."""
    return lambda control: sample_truth(control, at, read)


LINKS = [
    pytest.param('1mbit', 0.0, RUN, id='1-mbit'),
    # Stopped now and then from the start, the robot converges later: 40 s leave it 15 s
    # on its path.
    pytest.param(None, 0.2, 40.0, id='loss-20-percent'),
]


@pytest.mark.parametrize('rate,loss,duration', LINKS)
def test_the_circle_tracks_across_two_hosts(request, tmp_path, lab_factory, rate, loss,
                                            duration):
    """
    config/hardware.yaml's circle in real time, over 1 Mbit/s or with 20 % loss each way.

    At 1 Mbit/s it tracks (RMS of the last 15 s below 2 cm) on a lean link; at 20 % loss the
    supervision stops the robot whenever the commands stop coming in time (5 periods in a
    row lost), and it never leaves a 0.5 m corridor around the path (5 % loss tracks:
    test_wifi_profile_keeps_the_loop_short_under_loss).
    """
    case = 'two_hosts.' + request.node.callspec.id
    lab = lab_factory()
    if rate:
        lab.set_rate(rate)
    lab.set_loss(loss)
    run = split_run(lab, tmp_path, environment(domain_id(78)), duration=duration,
                    during=truth_at(duration - 8.0))
    _check_run(run)
    _, t, _ = run.errors()
    # The bag starts once the PC has found the robot (later under loss: discovery's packets
    # are lost too); the robot moves from then on, so the bag needs only cover its
    # convergence and the 15 s judged after it.
    assert within(case + '.bag_shortfall_s', duration - (t.max() - t.min()),
                  duration - (CONVERGED + JUDGED)), (t.min(), t.max())
    excursion = run.corridor(0.5, since=CONVERGED)
    assert excursion is not None and within(case + '.corridor_m', excursion, 0.5), excursion
    loop = run.loop()
    if loss:
        assert lab.dropped() > 50  # the loss happened: packets dropped on both sides
        assert within(case + '.unanswered', 1.0 - loop['answered'] / loop['sent'], 0.6), loop
        # No command waits behind a lost sample for its repair (at depth 10 the p99 is
        # ~200-240 ms: a tenth of the circle late, and an RMS near the bound).
        assert within(case + '.loop_p99_ms', loop['p99'], 100.0), loop
        stops, _ = run.stops()
        assert stops > 0, run.robot_log.text()[-3000:]  # said each time: the stops are read
    else:
        rms = run.late_rms(JUDGED)
        assert within(case + '.late_rms_m', rms, 0.02), rms
        assert within(case + '.loop_p50_ms', loop['p50'], 35.0), loop
        assert within(case + '.unanswered', 1.0 - loop['answered'] / loop['sent'], 0.08), loop
        # A lean link, which 1 Mbit/s carries: the PC's nodes in one process take one copy
        # of each odometry, nothing acknowledges each sample (best effort), /tf,
        # joint_states and cmd_vel_applied go at 10 Hz (hardware.yaml).
        rates = run.link_rates()
        assert within(case + '.robot_to_pc_kbit_s', rates['robot_to_pc'], 450.0), rates
        assert within(case + '.pc_to_robot_kbit_s', rates['pc_to_robot'], 150.0), rates


@pytest.fixture(scope='module')
def firmware_build(tmp_path_factory):
    """Build the Uno firmware and its simavr harness once (as test_firmware_sim does)."""
    _require({**NATIVE, **AVR, 'libsimavr-dev': '/usr/include/simavr/sim_avr.h'})
    build = tmp_path_factory.mktemp('firmware_build')
    result = subprocess.run(['make', '-C', str(FIRMWARE), 'BUILD_DIR={}'.format(build), 'uno',
                             'sim'], capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    return build


def test_the_real_firmware_tracks_across_two_hosts_under_loss(
        tmp_path, lab_factory, firmware_build):
    """The compiled firmware in simavr behind the robot's bridge, 5 % loss, hardware.yaml."""
    lab = lab_factory()
    lab.set_loss(0.05)
    # hardware.yaml's QoS (reliable, depth 1): with the nodes' default depth 10 a lost sample
    # held the later ones back until its repair, and this loop then tracked to 7-14 mm on a
    # quiet machine, 29 mm in a CI run and 51-620 mm beside two CPU hogs (docs/performance.md).
    # The simulated Uno's UART is a pty: a serial device, no network; the bridge on the
    # robot host opens it.
    with SimulatedMcu(build_dir=firmware_build) as mcu:
        def position() -> tuple:
            truth = mcu.truth()
            return truth['x'], truth['y']

        run = split_run(lab, tmp_path, environment(domain_id(81)), duration=RUN,
                        port=mcu.url, during=truth_at(RUN - 8.0, position))
        kept = mcu.truth()
    # The MCU's clock kept real time (it catches up when the host holds it up briefly).
    assert kept['lag_lost'] == 0.0, kept
    _check_run(run)
    assert within('two_hosts.firmware.late_rms_m', run.late_rms(), 0.1)
    assert lab.dropped() > 50
    # Nothing waited for a repair.
    assert within('two_hosts.firmware.loop_p99_ms', run.loop()['p99'], 120.0), run.loop()


def test_wifi_profile_keeps_the_loop_short_under_loss(tmp_path, lab_factory):
    """config/wifi_qos.yaml under 5 % loss each way: no late repairs, the loss shows as gaps."""
    lab = lab_factory()
    lab.set_loss(0.05)
    profile = str(find_config('wifi_qos.yaml'))
    run = split_run(lab, tmp_path, environment(domain_id(79)), duration=RUN,
                    extra_params=[profile], during=truth_at(RUN - 8.0))
    _check_run(run)
    assert within('two_hosts.wifi.late_rms_m', run.late_rms(), 0.02)
    loop = run.loop()
    # Depth 1: nothing waits behind a lost sample for its repair; a lost odometry (best
    # effort) is never answered, a lost command is sent again only while it is the newest.
    assert within('two_hosts.wifi.loop_p99_ms', loop['p99'], 105.0), loop
    assert within('two_hosts.wifi.unanswered', 1.0 - loop['answered'] / loop['sent'], 0.45)
    assert loop['answered'] / loop['sent'] < 0.97, loop  # the loss shows


def _targets(control) -> tuple:
    """Return the wheel targets the emulated firmware holds."""
    left, right = control.ask('targets').split()[1:]
    return int(left), int(right)


#: When the shared impaired run changes its link [s after the robot's start]: converged
#: first, each impairment then given the seconds the supervision takes to come back within
#: before the next, and the last followed by the robot's catching up with its reference.
DELAY_FROM, DELAY_TO = 15.0, 20.0
SLOW_FROM, SLOW_TO = 25.0, 31.0
CUT_FROM, CUT_TO = 37.0, 40.0
IMPAIRED_RUN = 54.0


@pytest.fixture(scope='module')
def impaired_run(tmp_path_factory):
    """
    One run through the relay: 300 ms more each way, then 256 kbit/s, then a 3 s cut.

    The tests below judge one impairment each, from the events noted around it: each
    starts from a loop within its envelope, so the three share the run and its start-up.
    """
    lab = build_lab(link='relay')
    checks = {}

    def during(control) -> None:
        control.wait_until(DELAY_FROM)
        control.note('delay')
        control.lab.set_delay(0.3)
        control.wait_until(DELAY_FROM + 1.0)
        checks['targets_in_delay'] = _targets(control)
        control.wait_until(DELAY_TO)
        control.note('undelay')
        control.lab.set_delay(0.0)
        control.wait_until(SLOW_FROM)
        control.note('slow')
        control.lab.set_rate('256kbit')
        control.wait_until(SLOW_TO)
        control.note('fast')
        control.lab.clear_rate()
        control.wait_until(CUT_FROM)
        control.note('cut')  # before: the link goes during the call
        control.lab.cut()
        control.wait_until(CUT_FROM + CMD_VEL_TIMEOUT + 0.3)
        checks['targets_in_cut'] = _targets(control)
        control.wait_until(CUT_TO)
        control.note('restore')  # before: the link is back during the call, which
        control.lab.restore()    # answers later (a resumption was seen before the note)
        control.wait_until(CUT_TO + 1.0 + RECOVER_TIME)
        checks['targets_after'] = _targets(control)
        sample_truth(control, IMPAIRED_RUN - 6.0)

    try:
        run = split_run(lab, tmp_path_factory.mktemp('impaired'), environment(domain_id(80)),
                        duration=IMPAIRED_RUN, during=during)
    finally:
        lab.down()
    return run, checks


def test_the_impaired_run_stays_in_the_corridor_and_tracks_again(impaired_run):
    """Neither impairment takes the robot out of a 0.5 m corridor; tracking by the end."""
    run, _ = impaired_run
    _check_run(run)
    excursion = run.corridor(0.5, since=CONVERGED)
    assert excursion is not None and within('two_hosts.delay.corridor_m', excursion, 0.5)
    assert within('two_hosts.delay.late_rms_m', run.late_rms(window=5.0), 0.02)


def test_a_delay_stops_the_robot_in_time_and_it_drives_on_after(impaired_run):
    """300 ms more each way for 5 s: a controlled stop within 0.5 s, said, then driving."""
    run, checks = impaired_run
    events, robot = run.events, run.robot_log
    # The bridge stopped the robot on its own clock: the command acting grew older than
    # the checked latency and a period once the delayed ones stopped coming in time.
    stopped = robot.first('loop out of its checked envelope', after=events['delay'])
    assert stopped is not None, robot.text()[-3000:]
    assert within('two_hosts.delay.stopped_after_s', stopped - events['delay'], 0.5)
    line = next(text for text in robot.text().splitlines()
                if 'loop out of its checked envelope' in text)
    assert 'command latency of 80 ms at a 20 ms period' in line, line  # the checked figures
    assert checks['targets_in_delay'] == (0, 0)
    # The PC's dynamic controller says why, and steps no more while the robot applies
    # nothing.
    pc = run.pc_log
    for needle in ('dynamic_controller]: robot: loop out of its checked envelope',
                   'dynamic_controller]: sending zero'):
        assert pc.first(needle, after=events['delay']) is not None, pc.text()[-3000:]
    # Back to driving a recovery time after the last late command came in.
    back = robot.first('loop back within its checked envelope', after=events['undelay'])
    assert back is not None, robot.text()[-3000:]
    assert within('two_hosts.delay.back_after_s', back - events['undelay'],
                  2 * 0.3 + RECOVER_TIME + 1.0), robot.text()[-3000:]


def test_a_slow_link_stops_the_robot_and_it_drives_on_after(impaired_run):
    """
    256 kbit/s for 6 s: the loop does not fit, the robot stops, said, and drives on after.

    Its odometry alone takes about 350 kbit/s: the link's queue fills and every command
    comes late.
    """
    run, _ = impaired_run
    events, robot = run.events, run.robot_log
    slow = robot.first('loop out of its checked envelope', after=events['slow'])
    assert slow is not None and slow < events['fast'], robot.text()[-3000:]
    back = robot.first('loop back within its checked envelope', after=events['fast'])
    assert back is not None and back < events['cut'], robot.text()[-3000:]


def test_a_link_cut_stops_the_robot_and_tracking_resumes(impaired_run):
    """Cut 3 s: wheels to zero in cmd_vel_timeout, stale reported, back within 1 s."""
    run, checks = impaired_run
    events = run.events
    robot, pc = run.robot_log, run.pc_log
    # The bridge stopped the robot on its own: its supervision once the acting command
    # was older than the checked latency and a period, its cmd_vel_timeout after that.
    stopped = robot.first('loop out of its checked envelope', after=events['cut'])
    assert stopped is not None, robot.text()[-3000:]
    assert within('two_hosts.cut.stopped_after_s', stopped - events['cut'], 0.5)
    zeroed = robot.first('no cmd_vel for', after=events['cut'])
    assert zeroed is not None, robot.text()[-3000:]
    assert within('two_hosts.cut.zeroed_after_timeout_s',
                  zeroed - events['cut'] - CMD_VEL_TIMEOUT, 0.2), robot.text()[-3000:]
    assert checks['targets_in_cut'] == (0, 0)
    # The controllers said their inputs went stale and that they send zero.
    for needle in ('kinematic_controller]: stopping: odom stale',
                   'dynamic_controller]: sending zero'):
        assert pc.first(needle, after=events['cut']) is not None, pc.text()[-3000:]
    # Tracking resumes within 1 s of the link's return and the supervision's recovery
    # time: commands reach the wheels again.
    resumed = robot.first('cmd_vel received: driving', after=events['restore'])
    assert resumed is not None, robot.text()[-3000:]
    assert within('two_hosts.cut.resumed_s', resumed - events['restore'],
                  1.0 + RECOVER_TIME), robot.text()[-3000:]
    assert checks['targets_after'] != (0, 0)
    data, t, _ = run.errors()
    odom = data.series['odom']
    back = events['restore_wall'] - data.origin  # the bag's time of the return
    back_again = odom['t'][odom['t'] > back]
    # Odometry flows again within the second: its 21st, 0.4 s of 50 Hz reports after the
    # first, is there before the second ends.
    assert len(back_again) > 20
    assert within('two_hosts.cut.odom_21st_after_return_excess_s',
                  back_again[20] - back - 0.4, 0.6)
    after = (odom['t'] > back) & (odom['t'] < back + 1.0 + RECOVER_TIME)
    assert np.max(np.abs(odom['u'][after])) > 0.1  # and the robot moves once recovered
    # The PC's recorder kept recording; its bag shows one gap from the cut on, where the
    # link was cut (the slow link before may have left gaps of its own).
    cut_at = events['cut_wall'] - data.origin
    holes = [hole for hole in gaps(odom['t']) if hole[1] > cut_at]
    assert len(holes) == 1, holes
    start, end = holes[0]
    assert within('two_hosts.cut.gap_start_s', abs(start - cut_at), 0.3)
    assert within('two_hosts.cut.gap_end_s', abs(end - back), 0.5)
    # The cut's 3 s, give or take the odometry period and the stamps' delivery.
    assert within('two_hosts.cut.gap_shorter_s', 3.0 - (end - start), 0.4)
    assert within('two_hosts.cut.gap_longer_s', (end - start) - 3.0, 0.6)
    metrics, _ = compute_metrics(data, Settings(a=0.2, onset=float('inf')))
    assert [start, end] in metrics['odom_gaps']
