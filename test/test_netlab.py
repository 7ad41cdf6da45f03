"""
The two-host lab itself: namespaces, link, impairments and cleanup, with plain UDP.

No ROS here: small Python scripts (the constants below) run inside the namespaces of
:class:`wmr_backstepping.testing.netlab.TwoHosts`, take their options as one JSON argument,
print JSON on stdout and exit by themselves after a timeout.
"""

import contextlib
import json
import signal
import statistics
import subprocess
import sys

from bounds import within
import pytest

from wmr_backstepping.testing import netlab
from wmr_backstepping.testing.netlab import ADDRESSES, LabError, PC, ROBOT, TwoHosts

PORT = 47000
GROUP = '239.255.0.1'

# Receive datagrams (seq, send time, padding) until `idle` s after the last or `total` s in
# all; print the count, bytes, first and last arrival and, unless `summary`, each
# [seq, sent, received]. With `group`, join it on the interface of `address`.
RECEIVE = """
import json, socket, struct, sys, time
o = json.loads(sys.argv[1])
s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
s.setsockopt(socket.SOL_SOCKET, 33, 1 << 23)  # SO_RCVBUFFORCE
s.bind((o.get('group') or o['address'], o['port']))
if o.get('group'):
    s.setsockopt(socket.IPPROTO_IP, socket.IP_ADD_MEMBERSHIP,
                 socket.inet_aton(o['group']) + socket.inet_aton(o['address']))
print('ready', flush=True)
got = {'count': 0, 'bytes': 0, 'first': None, 'last': None, 'records': []}
end = time.monotonic() + o['total']
while time.monotonic() < end:
    left = end - time.monotonic()
    s.settimeout(max(0.001, min(left, o['idle']) if got['count'] else left))
    try:
        data = s.recv(65536)
    except socket.timeout:
        if got['count']:
            break
        continue
    now = time.monotonic()
    got['count'] += 1
    got['bytes'] += len(data)
    got['first'] = got['first'] or now
    got['last'] = now
    if not o.get('summary'):
        got['records'].append(list(struct.unpack('!Id', data[:12])) + [now])
print(json.dumps(got))
"""

# Send `count` datagrams (seq, send time, padded to `size`), one each `interval` s (0: as
# fast as possible), for at most `duration` s; print how many were sent and how many the
# kernel refused.
SEND = """
import json, socket, struct, sys, time
o = json.loads(sys.argv[1])
s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
if o.get('interface'):
    s.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_IF, socket.inet_aton(o['interface']))
pad = bytes(max(0, o.get('size', 12) - 12))
start, seq, failed = time.monotonic(), 0, 0
while seq < o['count'] and time.monotonic() - start < o.get('duration', 30.0):
    wait = start + seq * o.get('interval', 0.0) - time.monotonic()
    if wait > 0:
        time.sleep(wait)
    try:
        s.sendto(struct.pack('!Id', seq, time.monotonic()) + pad, (o['to'], o['port']))
    except OSError:
        failed += 1
    seq += 1
print(json.dumps({'sent': seq, 'failed': failed}))
"""

# Send every datagram back to where it came from, until `idle` s after the last (or
# `total` s); print how many.
ECHO = """
import json, socket, sys, time
o = json.loads(sys.argv[1])
s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
s.setsockopt(socket.SOL_SOCKET, 33, 1 << 23)  # SO_RCVBUFFORCE
s.bind((o['address'], o['port']))
print('ready', flush=True)
echoed, end = 0, time.monotonic() + o['total']
while time.monotonic() < end:
    s.settimeout(max(0.001, min(end - time.monotonic(), o['idle'])))
    try:
        data, peer = s.recvfrom(65536)
    except socket.timeout:
        if echoed:
            break
        continue
    try:
        s.sendto(data, peer)
    except OSError:
        pass
    echoed += 1
print(json.dumps({'echoed': echoed}))
"""

# Send `count` numbered datagrams to the echo, one each `interval` s, taking the replies
# as they come, then wait `idle` s for the last; print [seq, round trip] of each reply.
PING = """
import json, select, socket, struct, sys, time
o = json.loads(sys.argv[1])
s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
s.setsockopt(socket.SOL_SOCKET, 33, 1 << 23)  # SO_RCVBUFFORCE
replies = []
def take(timeout):
    if not select.select([s], [], [], max(0.0, timeout))[0]:
        return False
    data, now = s.recv(64), time.monotonic()
    seq, sent = struct.unpack('!Id', data[:12])
    replies.append([seq, now - sent])
    return True
start, failed = time.monotonic(), 0
for seq in range(o['count']):
    while take(start + seq * o['interval'] - time.monotonic()):
        pass
    try:
        s.sendto(struct.pack('!Id', seq, time.monotonic()), (o['to'], o['port']))
    except OSError:
        failed += 1
while take(o['idle']):
    pass
print(json.dumps({'sent': o['count'], 'failed': failed, 'replies': replies}))
"""


def fail_to_build(exc: LabError) -> None:
    """Fail the test with one line: the lab could not be built."""
    pytest.fail('cannot build the two hosts: {}'.format(exc), pytrace=False)


@contextlib.contextmanager
def two_hosts(**options):
    """Yield a :class:`TwoHosts` that is up; take it down on leaving."""
    lab = TwoHosts(**options)
    try:
        lab.up()
    except LabError as exc:
        fail_to_build(exc)
    try:
        yield lab
    finally:
        lab.down()


def start(lab: TwoHosts, host: str, script: str, **options) -> subprocess.Popen:
    """Start a script on a host with its options (as JSON); return it once it is ready."""
    process = lab.popen(host, [sys.executable, '-c', script, json.dumps(options)],
                        stdout=subprocess.PIPE, text=True)
    if script in (RECEIVE, ECHO):
        line = process.stdout.readline()  # they exit by themselves: never blocks for long
        assert line == 'ready\n', 'the script did not start: {!r}'.format(line)
    return process


def result(process: subprocess.Popen, timeout: float = 30.0) -> dict:
    """Wait for a script to end; return what it printed."""
    try:
        out, _ = process.communicate(timeout=timeout)
    finally:
        if process.poll() is None:
            process.kill()
            process.communicate()
    assert process.returncode == 0, out
    return json.loads(out)


def one_way(lab: TwoHosts, source: str, target: str, count: int, interval: float = 0.0005,
            total: float = 20.0, idle: float = 0.5, group: str = '', **send) -> tuple:
    """Send datagrams from source to target (or to a multicast group); return both reports."""
    receiver = start(lab, target, RECEIVE, address=ADDRESSES[target], port=PORT, total=total,
                     idle=idle, group=group, summary=send.pop('summary', False))
    try:
        sender = start(lab, source, SEND, to=group or ADDRESSES[target], port=PORT,
                       count=count, interval=interval, interface=ADDRESSES[source], **send)
        sent = result(sender)
        return sent, result(receiver, timeout=total + 10.0)
    finally:
        if receiver.poll() is None:
            receiver.kill()
            receiver.communicate()


def round_trip(lab: TwoHosts, count: int, interval: float, idle: float = 0.5) -> dict:
    """Ping the robot's echo from the PC; return the PC's report."""
    echo = start(lab, ROBOT, ECHO, address=ADDRESSES[ROBOT], port=PORT, total=20.0,
                 idle=idle + 0.5)
    try:
        return result(start(lab, PC, PING, to=ADDRESSES[ROBOT], port=PORT, count=count,
                            interval=interval, idle=idle))
    finally:
        if echo.poll() is None:
            echo.kill()
            echo.communicate()


def ip_link_exists(device: str) -> bool:
    """Tell whether a network device of that name exists in this (the root) namespace."""
    return subprocess.run(['ip', 'link', 'show', 'dev', device], capture_output=True,
                          timeout=10).returncode == 0


# topology and cleanup ---------------------------------------------------------------------

@pytest.mark.parametrize('link', ['veth', 'relay'])
def test_the_hosts_exist_talk_and_are_gone_with_their_processes_after_the_block(link):
    try:
        with TwoHosts(link=link) as lab:
            names = dict(lab.names)
            assert {names[PC], names[ROBOT]} <= set(netlab.namespaces())
            assert names[PC].startswith(netlab.PREFIX) and names[PC] != names[ROBOT]
            sleepers = [lab.popen(host, ['sleep', '60']) for host in (PC, ROBOT)]
            sent, got = one_way(lab, PC, ROBOT, count=1)
            assert sent == {'sent': 1, 'failed': 0} and got['count'] == 1
            sent, got = one_way(lab, ROBOT, PC, count=1)
            assert sent == {'sent': 1, 'failed': 0} and got['count'] == 1
            assert all(sleeper.poll() is None for sleeper in sleepers)
    except LabError as exc:
        fail_to_build(exc)
    assert not {names[PC], names[ROBOT]} & set(netlab.namespaces())
    for sleeper in sleepers:
        assert sleeper.wait(timeout=5.0) == -signal.SIGKILL
    # The devices went with the namespaces (the relay's TUN devices are not left behind in
    # the root namespace either).
    assert not any(ip_link_exists(device) for device in lab.devices.values())
    lab.down()  # idempotent


def test_an_exception_inside_the_block_still_removes_the_hosts():
    names = {}
    with pytest.raises(ZeroDivisionError):
        with two_hosts(link='relay') as lab:
            names = dict(lab.names)
            sleeper = lab.popen(ROBOT, ['sleep', '60'])
            assert set(names.values()) <= set(netlab.namespaces())
            1 / 0
    assert names and not set(names.values()) & set(netlab.namespaces())
    assert sleeper.wait(timeout=5.0) == -signal.SIGKILL


def test_sweep_removes_the_namespaces_of_dead_owners_only():
    finished = subprocess.Popen(['true'])
    finished.wait()
    stale = [netlab.PREFIX + '{}x0{}'.format(finished.pid, side) for side in ('pc', 'rb')]
    other = 'wmrtest{}x0pc'.format(finished.pid)  # not the lab's prefix: not ours
    sleeper = None
    with two_hosts() as lab:  # a live owner: this process
        try:
            for name in stale + [other]:
                subprocess.run(['ip', 'netns', 'add', name], check=True, timeout=10)
            # It says when it is inside (sweeping before would find nobody to kill there).
            sleeper = subprocess.Popen(['ip', 'netns', 'exec', stale[0], 'sh', '-c',
                                        'echo inside; exec sleep 60'],
                                       stdout=subprocess.PIPE, text=True)
            assert sleeper.stdout.readline() == 'inside\n'
            removed = netlab.sweep()
            assert set(stale) <= set(removed)
            assert not set(removed) & {other, *lab.names.values()}
            left = set(netlab.namespaces())
            assert not set(stale) & left
            assert {other, *lab.names.values()} <= left
            assert sleeper.wait(timeout=5.0) == -signal.SIGKILL  # killed inside
            assert one_way(lab, PC, ROBOT, count=1)[1]['count'] == 1  # still works
        finally:
            if sleeper is not None:
                if sleeper.poll() is None:
                    sleeper.kill()
                sleeper.wait()
                sleeper.stdout.close()
            for name in stale + [other]:
                subprocess.run(['ip', 'netns', 'del', name], capture_output=True, timeout=10)


# impairments ------------------------------------------------------------------------------

def test_loss_drops_the_set_fraction_and_zero_removes_it():
    with two_hosts() as lab:
        lab.set_loss(0.05)
        sent, got = one_way(lab, PC, ROBOT, count=4000, interval=0.0003)
        lost = 1.0 - got['count'] / sent['sent']
        # Binomial, n = 4000, p = 0.05: sd 0.34 %, the band is +-4.4 sd. The drops are the
        # robot's INPUT rule: silent, as on a radio link (every send succeeds).
        assert 0.035 <= lost <= 0.065, lost
        assert sent['failed'] == 0
        assert lab.dropped() == sent['sent'] - got['count']
        seqs = [record[0] for record in got['records']]
        assert seqs == sorted(seqs) and max(seqs) >= 3990
        # Both ways: a round trip survives with 0.95 ** 2, 9.75 % lost (sd 0.66 % here).
        echo = round_trip(lab, count=2000, interval=0.0005)
        lost_both = 1.0 - len(echo['replies']) / echo['sent']
        assert 0.07 <= lost_both <= 0.125, lost_both
        lab.set_loss(0.0)
        sent, got = one_way(lab, PC, ROBOT, count=1000, interval=0.0003)
        assert (sent['failed'], got['count']) == (0, 1000)
        echo = round_trip(lab, count=500, interval=0.0005)
        assert len(echo['replies']) == 500
    print('one way lost {:.2%}, round trip lost {:.2%}'.format(lost, lost_both))


def test_a_cut_stops_everything_both_ways_until_restored():
    with two_hosts() as lab:
        lab.cut()
        lab.cut()  # twice is once
        for source, target in ((PC, ROBOT), (ROBOT, PC)):
            sent, got = one_way(lab, source, target, count=50, interval=0.01, total=1.5)
            assert sent['sent'] == 50 and got['count'] == 0, (source, got)
        lab.restore()
        for source, target in ((PC, ROBOT), (ROBOT, PC)):
            sent, got = one_way(lab, source, target, count=50, interval=0.002)
            assert sent == {'sent': 50, 'failed': 0} and got['count'] == 50, (source, got)


# the relay: delay and jitter --------------------------------------------------------------

def test_the_relay_delays_each_way_and_the_veth_does_not():
    with two_hosts(link='relay', delay=0.02, jitter=0.0) as lab:
        echo = round_trip(lab, count=40, interval=0.02)
    assert len(echo['replies']) == 40
    relayed = statistics.median(rtt for _, rtt in echo['replies'])
    assert relayed >= 0.040, relayed
    assert within('netlab.relay_rtt_excess_s', relayed - 0.040, 0.020), relayed
    with two_hosts(link='veth') as lab:
        echo = round_trip(lab, count=40, interval=0.005)
    assert len(echo['replies']) == 40
    direct = statistics.median(rtt for _, rtt in echo['replies'])
    assert within('netlab.veth_rtt_s', direct, 0.005), direct
    print('median round trip: relay (20 ms each way) {:.1f} ms, veth {:.2f} ms'.format(
        relayed * 1e3, direct * 1e3))


@pytest.mark.parametrize('reorder', [False, True])
def test_the_relay_jitter_stays_in_its_band_and_reorders_only_when_asked(reorder):
    delay, jitter = 0.02, 0.01
    with two_hosts(link='relay', delay=delay, jitter=jitter, reorder=reorder) as lab:
        sent, got = one_way(lab, PC, ROBOT, count=300, interval=0.002)
    assert sent['sent'] == 300 and got['count'] == 300
    seqs = [seq for seq, _, _ in got['records']]
    assert sorted(seqs) == list(range(300))  # all of them
    # In order; reordered by their jitter (10 ms over 2 ms spacing) when asked.
    assert (seqs != list(range(300))) == reorder
    delays = [received - sent for _, sent, received in got['records']]
    # The relay holds a packet at least `delay` after it read it, which is after the send.
    assert min(delays) >= delay, min(delays)
    assert within('netlab.relay_late_s', max(delays) - delay - jitter, 0.015), max(delays)
    assert max(delays) - min(delays) >= 0.3 * jitter  # the jitter is there
    print('one-way delay {:.1f} to {:.1f} ms, median {:.1f} ms'.format(
        min(delays) * 1e3, max(delays) * 1e3, statistics.median(delays) * 1e3))


def test_the_relay_delay_changes_while_it_runs():
    with two_hosts(link='relay', delay=0.0) as lab:
        before = round_trip(lab, count=20, interval=0.01)
        lab.set_delay(0.1)
        slowed = round_trip(lab, count=20, interval=0.01)
        lab.set_delay(0.0)
        after = round_trip(lab, count=20, interval=0.01)
        with pytest.raises(LabError, match='refused'):
            lab.set_delay(-1.0)
    medians = [statistics.median(rtt for _, rtt in echo['replies'])
               for echo in (before, slowed, after)]
    assert all(len(echo['replies']) == 20 for echo in (before, slowed, after))
    assert medians[1] >= 0.2, medians  # 100 ms each way
    assert within('netlab.relay_changed_rtt_excess_s', medians[1] - 0.2, 0.02), medians
    assert within('netlab.relay_restored_rtt_s', max(medians[0], medians[2]), 0.02), medians


def test_the_traffic_counts_what_crossed_each_way():
    with two_hosts() as lab:
        first = lab.traffic()
        sent, got = one_way(lab, PC, ROBOT, count=500, interval=0.0005, size=1000)
        last = lab.traffic()
    assert sent['sent'] == got['count'] == 500
    # 1000 bytes of UDP payload each, and 28 of UDP and IP headers.
    pc_sent = last[PC]['sent'] - first[PC]['sent']
    robot_received = last[ROBOT]['received'] - first[ROBOT]['received']
    for counted in (pc_sent, robot_received):  # the same bytes, seen from each end
        assert 500 * 1028 <= counted <= 500 * 1028 + 20000, (pc_sent, robot_received)
    assert last[ROBOT]['sent'] - first[ROBOT]['sent'] < 20000  # nothing came back but chatter


def test_a_rate_limit_caps_the_throughput():
    def throughput(got):
        span = got['last'] - got['first']
        return 8.0 * (got['bytes'] - 1000) / span if span > 0 else 0.0

    with two_hosts() as lab:
        # As fast as the sender can: 0.5 s unlimited, then 2 s through 1 Mbit/s.
        _, free = one_way(lab, PC, ROBOT, count=10 ** 9, interval=0.0, size=1000,
                          duration=0.5, summary=True)
        lab.set_rate('1mbit')
        sent, limited = one_way(lab, PC, ROBOT, count=10 ** 9, interval=0.0, size=1000,
                                duration=2.0, summary=True)
        lab.clear_rate()  # and back to the link's own speed
        _, freed = one_way(lab, PC, ROBOT, count=10 ** 9, interval=0.0, size=1000,
                           duration=0.5, summary=True)
    unlimited, capped = throughput(free), throughput(limited)
    assert unlimited > 50e6, unlimited
    assert throughput(freed) > 50e6, throughput(freed)
    # tbf counts the headers too: 1042 bytes on the wire per 1000 of payload.
    assert capped <= 1.2e6, capped
    assert within('netlab.rate_shortfall', 1.0 - capped / 1e6, 0.5), capped
    assert sent['sent'] * 1000 > 2e6  # the sender offered far more than went through
    print('throughput: unlimited {:.0f} Mbit/s, limited {:.3f} Mbit/s ({} of {} datagrams)'
          .format(unlimited / 1e6, capped / 1e6, limited['count'], sent['sent']))


@pytest.mark.parametrize('link', ['veth', 'relay'])
@pytest.mark.parametrize('multicast', [True, False])
def test_multicast_crosses_only_when_allowed(link, multicast):
    with two_hosts(link=link, multicast=multicast) as lab:
        sent, got = one_way(lab, PC, ROBOT, count=20, interval=0.01, total=1.5,
                            group=GROUP)
        assert sent['sent'] == 20
        if multicast:
            assert got['count'] == 20 and sent['failed'] == 0
        else:
            assert got['count'] == 0
            # Only multicast: unicast still crosses.
            assert one_way(lab, PC, ROBOT, count=20, interval=0.002)[1]['count'] == 20
