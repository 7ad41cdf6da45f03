"""
Two hosts on one machine: the robot and the PC as network namespaces joined by one link.

For the tests and the link benchmark of the split graph (docs/manual.md, "Robot and PC"). Needs
root, iproute2 and iptables (Linux only; nothing here imports ROS). :class:`TwoHosts`
builds the namespaces ``<tag>pc`` and ``<tag>rb`` (a tag unique to the process and the
instance), joins them by a veth pair or, for delay, jitter and reordering, by a pair of
TUN devices with :class:`Relay` forwarding between them, and removes all of it on
:meth:`down`, killing whatever still runs inside. Impairments: random loss per direction
(iptables' ``statistic`` match), a rate limit (``tbf``), delay and jitter that may change
while the link runs, reordering, a cut (every packet on the link dropped) and a link
without multicast (dropped on the link; each host keeps its route). :meth:`TwoHosts.traffic`
counts the bytes each way. Loss and cuts
drop packets as they arrive (INPUT), silently as a radio link loses them: a DROP in OUTPUT
would fail the sender's ``sendto`` with EPERM instead.

The namespaces share ``/dev/shm``, but Fast DDS does not take its shared-memory transport
to a participant of another namespace (their addresses differ): during a cut nothing
crosses, which the tests check.

``python -m wmr_backstepping.testing.netlab relay --tun-a A --tun-b B --delay S --jitter S
[--reorder]`` runs the relay alone (``delay D jitter J`` lines on its input change them);
``python -m wmr_backstepping.testing.netlab sweep`` removes namespaces left by a killed
process.
"""

import argparse
import fcntl
import heapq
import itertools
import json
import math
import os
import random
import select
import signal
import struct
import subprocess
import sys
import time
from typing import Dict, List, Optional, Sequence

#: Prefix of every namespace this module creates: ``sweep`` removes stale ones by it.
PREFIX = 'wmrlab'
PC, ROBOT = 'pc', 'robot'
ADDRESSES = {PC: '10.213.0.1', ROBOT: '10.213.0.2'}
MULTICAST = '224.0.0.0/4'
TUNSETIFF = 0x400454ca
IFF_TUN, IFF_NO_PI = 0x0001, 0x1000


class LabError(RuntimeError):
    """The namespaces or the link could not be set up (the message says why)."""


def _run(argv: Sequence[str], check: bool = True) -> subprocess.CompletedProcess:
    try:
        result = subprocess.run(list(argv), capture_output=True, text=True, timeout=30)
    except FileNotFoundError as exc:
        raise LabError('{} not found: install iproute2 and iptables'.format(exc.filename))
    if check and result.returncode != 0:
        raise LabError('{} failed: {}'.format(' '.join(argv), result.stderr.strip()
                                              or result.stdout.strip()))
    return result


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def namespaces() -> List[str]:
    """Return the names of the network namespaces that exist."""
    result = _run(['ip', 'netns', 'list'], check=False)
    return [line.split()[0] for line in result.stdout.splitlines() if line.strip()]


def kill_inside(namespace: str) -> None:
    """Kill every process still running inside a namespace (SIGKILL)."""
    result = _run(['ip', 'netns', 'pids', namespace], check=False)
    for pid in result.stdout.split():
        try:
            os.kill(int(pid), signal.SIGKILL)
        except (ProcessLookupError, ValueError):
            pass


def sweep() -> List[str]:
    """Remove the namespaces of lab instances whose process is gone; return their names."""
    removed = []
    for name in namespaces():
        if not name.startswith(PREFIX):
            continue
        owner = name[len(PREFIX):].split('x', 1)[0]
        if owner.isdigit() and not _alive(int(owner)):
            kill_inside(name)
            _run(['ip', 'netns', 'del', name], check=False)
            removed.append(name)
    return removed


class Relay:
    """
    Forward IP packets between two TUN devices, each way after a delay with jitter.

    By default release times never go backwards (a packet waits for the one before it), so
    the link delays without reordering, as a Wi-Fi link's queue does; with ``reorder`` each
    packet keeps its own delay, and a packet whose jitter is smaller overtakes the one
    before it. The delay and jitter can change while it runs (:meth:`set_delay`; a line
    ``delay D jitter J`` on the control input of :meth:`serve`).

    :param tun_a: name of the first TUN device (created by the relay)
    :param tun_b: name of the second
    :param delay: one-way delay added to every packet [s]
    :param jitter: a uniform extra delay in [0, jitter] per packet [s]
    :param seed: random seed of the jitter
    :param reorder: let jitter reorder the packets
    """

    def __init__(self, tun_a: str, tun_b: str, delay: float = 0.0, jitter: float = 0.0,
                 seed: int = 0, reorder: bool = False) -> None:
        self.delay, self.jitter, self.reorder = delay, jitter, reorder
        self._random = random.Random(seed)
        self.fds = [self._open(tun_a), self._open(tun_b)]
        self.forwarded = [0, 0]

    @staticmethod
    def _open(name: str) -> int:
        fd = os.open('/dev/net/tun', os.O_RDWR)
        fcntl.ioctl(fd, TUNSETIFF, struct.pack('16sH', name.encode(), IFF_TUN | IFF_NO_PI))
        os.set_blocking(fd, False)
        return fd

    def set_delay(self, delay: float, jitter: float) -> None:
        """
        Change the delay and jitter of the packets read from now on.

        :param delay: one-way delay [s], >= 0
        :param jitter: uniform extra delay [s], >= 0
        :raises ValueError: a negative or non-finite value
        """
        if not all(math.isfinite(v) and v >= 0.0 for v in (delay, jitter)):
            raise ValueError('delay and jitter must be finite and >= 0 s')
        self.delay, self.jitter = delay, jitter

    def _command(self, line: str) -> None:
        """Apply one control line, ``delay D jitter J``; answer ``ok`` or why not."""
        words = line.split()
        try:
            if len(words) != 4 or words[0] != 'delay' or words[2] != 'jitter':
                raise ValueError('expected: delay D jitter J')
            self.set_delay(float(words[1]), float(words[3]))
            print('ok', flush=True)
        except ValueError as exc:
            print('error: {}'.format(exc), flush=True)

    def serve(self, stop, control: Optional[int] = None) -> None:
        """
        Forward until ``stop()`` is true (checked at least every 0.1 s).

        :param stop: callable returning True to end
        :param control: a readable fd of control lines (:meth:`_command`), or None
        """
        queue: List[tuple] = []  # (release time, sequence, output fd, packet)
        last_release = [0.0, 0.0]
        sequence = itertools.count()
        inputs = self.fds + ([control] if control is not None else [])
        pending = b''
        while not stop():
            now = time.monotonic()
            while queue and queue[0][0] <= now:
                _, _, out, packet = heapq.heappop(queue)
                try:
                    os.write(out, packet)
                except OSError:  # the device is down: the packet is lost, as on a link
                    pass
            timeout = 0.1 if not queue else max(0.0, queue[0][0] - time.monotonic())
            readable, _, _ = select.select(inputs, [], [], min(timeout, 0.1))
            if control is not None and control in readable:
                data = os.read(control, 4096)
                if not data:  # the controller went away: keep forwarding as set
                    inputs.remove(control)
                    control = None
                pending += data
                while b'\n' in pending:
                    line, pending = pending.split(b'\n', 1)
                    self._command(line.decode(errors='replace'))
            for fd in readable:
                if fd not in self.fds:
                    continue
                direction = self.fds.index(fd)
                while True:
                    try:
                        packet = os.read(fd, 65536)
                    except (BlockingIOError, OSError):
                        break
                    release = time.monotonic() + self.delay + \
                        self._random.uniform(0.0, self.jitter)
                    if not self.reorder:
                        release = max(release, last_release[direction])
                    last_release[direction] = release
                    self.forwarded[direction] += 1
                    heapq.heappush(queue, (release, next(sequence), self.fds[1 - direction],
                                           packet))

    def close(self) -> None:
        """Close both devices (they disappear)."""
        for fd in self.fds:
            os.close(fd)


class TwoHosts:
    """
    The PC and the robot as two network namespaces joined by one link.

    :param link: 'veth' (a veth pair) or 'relay' (TUN devices and a :class:`Relay` process,
        for ``delay`` and ``jitter``)
    :param delay: one-way delay of the relay [s]
    :param jitter: the relay's uniform extra delay [s]
    :param multicast: route 224.0.0.0/4 over the link on both sides (Fast DDS' default
        discovery needs it; without, multicast is also dropped)
    :param reorder: the relay lets jitter reorder packets
    """

    _instances = itertools.count()

    def __init__(self, link: str = 'veth', delay: float = 0.0, jitter: float = 0.0,
                 multicast: bool = True, reorder: bool = False) -> None:
        if link not in ('veth', 'relay'):
            raise ValueError("link must be 'veth' or 'relay'")
        tag = '{}x{}'.format(os.getpid(), next(self._instances))
        self.link, self.delay, self.jitter, self.multicast = link, delay, jitter, multicast
        self.reorder = reorder
        self.names = {PC: PREFIX + tag + 'pc', ROBOT: PREFIX + tag + 'rb'}
        short = tag[-9:]
        self.devices = {PC: 'wl' + short + 'p', ROBOT: 'wl' + short + 'r'}
        self._relay: Optional[subprocess.Popen] = None
        self._cut_rules: List[tuple] = []
        self._loss_rules: List[tuple] = []
        self._up = False

    # set-up and teardown ------------------------------------------------------------------

    def __enter__(self) -> 'TwoHosts':
        return self.up()

    def __exit__(self, *exc) -> None:
        self.down()

    def up(self) -> 'TwoHosts':
        """
        Create the namespaces and the link.

        :raises LabError: what failed (not root, no iproute2, ...), everything undone
        """
        if os.geteuid() != 0:
            raise LabError('network namespaces need root (running as uid {})'.format(
                os.geteuid()))
        sweep()
        self._up = True
        try:
            for host in (PC, ROBOT):
                _run(['ip', 'netns', 'add', self.names[host]])
                self.ip(host, 'link', 'set', 'lo', 'up')
            if self.link == 'veth':
                _run(['ip', 'link', 'add', self.devices[PC], 'netns', self.names[PC], 'type',
                      'veth', 'peer', 'name', self.devices[ROBOT], 'netns',
                      self.names[ROBOT]])
                for host in (PC, ROBOT):
                    self.ip(host, 'addr', 'add', ADDRESSES[host] + '/24', 'dev',
                            self.devices[host])
            else:
                self._start_relay()
                for host, other in ((PC, ROBOT), (ROBOT, PC)):
                    self.ip(host, 'link', 'set', self.devices[host], 'multicast', 'on')
                    self.ip(host, 'addr', 'add', ADDRESSES[host], 'peer', ADDRESSES[other],
                            'dev', self.devices[host])
            for host in (PC, ROBOT):
                self.ip(host, 'link', 'set', self.devices[host], 'up')
                # A host sends multicast by a route (a real one has its default route);
                # a link without multicast (an access point that drops it) loses it on the
                # way, while each host's own multicast loopback still works.
                self.ip(host, 'route', 'add', MULTICAST, 'dev', self.devices[host])
                if not self.multicast:
                    self.iptables(host, '-A', 'INPUT', '-i', self.devices[host], '-d',
                                  MULTICAST, '-j', 'DROP')
        except BaseException:
            self.down()
            raise
        return self

    def _start_relay(self) -> None:
        argv = [sys.executable, '-m', 'wmr_backstepping.testing.netlab', 'relay',
                '--tun-a', self.devices[PC], '--tun-b', self.devices[ROBOT],
                '--delay', repr(self.delay), '--jitter', repr(self.jitter)] + \
            (['--reorder'] if self.reorder else [])
        self._relay = subprocess.Popen(argv, stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                       text=True, start_new_session=True)
        line = self._relay.stdout.readline()
        if not line.startswith('ready'):
            raise LabError('the relay did not start: {!r}'.format(line))
        for host in (PC, ROBOT):  # the fds stay attached when the devices move
            _run(['ip', 'link', 'set', self.devices[host], 'netns', self.names[host]])

    def down(self) -> None:
        """Kill what runs inside, stop the relay and remove the namespaces (idempotent)."""
        if not self._up:
            return
        self._up = False
        for host in (PC, ROBOT):
            if self.names[host] in namespaces():
                kill_inside(self.names[host])
                _run(['ip', 'netns', 'del', self.names[host]], check=False)
        if self._relay is not None:
            if self._relay.poll() is None:
                self._relay.terminate()
            try:
                self._relay.wait(timeout=5.0)
            except subprocess.TimeoutExpired:
                self._relay.kill()
                self._relay.wait()
            self._relay.stdout.close()
            self._relay.stdin.close()

    # commands inside ----------------------------------------------------------------------

    def prefix(self, host: str) -> List[str]:
        """Return the argv prefix that runs a command on a host."""
        return ['ip', 'netns', 'exec', self.names[host]]

    def ip(self, host: str, *args: str) -> None:
        """Run ``ip`` on a host."""
        _run(['ip', '-n', self.names[host], *args])

    def iptables(self, host: str, *args: str) -> None:
        """Run ``iptables`` on a host."""
        _run(self.prefix(host) + ['iptables', '-w', *args])

    def popen(self, host: str, argv: Sequence[str], env: Optional[Dict[str, str]] = None,
              **options) -> subprocess.Popen:
        """
        Start a process on a host, in its own session (stop it with its group).

        :param host: 'pc' or 'robot'
        :param argv: the command
        :param env: its environment (this process's by default)
        :param options: further ``subprocess.Popen`` options
        """
        return subprocess.Popen(self.prefix(host) + list(argv), env=env,
                                start_new_session=True, **options)

    # impairments --------------------------------------------------------------------------

    def set_loss(self, fraction: float) -> None:
        """
        Drop each packet arriving at either host over the link with this probability.

        :param fraction: 0 removes the loss; 0.05 is 5 % each way
        """
        for host, rule in self._loss_rules:
            self.iptables(host, '-D', *rule)
        self._loss_rules = []
        if fraction <= 0.0:
            return
        for host in (PC, ROBOT):
            rule = ('INPUT', '-i', self.devices[host], '-m', 'statistic', '--mode', 'random',
                    '--probability', '{:.6f}'.format(fraction), '-j', 'DROP')
            self.iptables(host, '-A', *rule)
            self._loss_rules.append((host, rule))

    def dropped(self) -> int:
        """Return the packets the loss rules have dropped so far, both sides."""
        total = 0
        for host in (PC, ROBOT):
            result = _run(self.prefix(host) + ['iptables', '-w', '-L', 'INPUT', '-v', '-n',
                                               '-x'])
            for line in result.stdout.splitlines():
                if 'statistic' in line and 'DROP' in line:
                    total += int(line.split()[0])
        return total

    def set_rate(self, rate: str, burst: str = '32kbit', latency: str = '500ms') -> None:
        """
        Limit the link's rate each way with a token bucket (``tbf``).

        :param rate: tc's rate, e.g. '1mbit'
        :param burst: bucket size
        :param latency: longest a packet may wait in the bucket before it is dropped: a
            Wi-Fi link's queue holds about that much; a 50 ms queue at 1 Mbit/s drops most
            of a DDS participant's discovery burst (tens of kB at once), and the PC's nodes
            in one participant, whose burst is the largest, then never discover the robot
        """
        for host in (PC, ROBOT):
            self.ip(host, 'link', 'show', self.devices[host])  # fails clearly if gone
            _run(self.prefix(host) + ['tc', 'qdisc', 'replace', 'dev', self.devices[host],
                                      'root', 'tbf', 'rate', rate, 'burst', burst, 'latency',
                                      latency])

    def clear_rate(self) -> None:
        """End a :meth:`set_rate`: the link at its own speed again."""
        for host in (PC, ROBOT):
            _run(self.prefix(host) + ['tc', 'qdisc', 'del', 'dev', self.devices[host], 'root'],
                 check=False)

    def set_delay(self, delay: float, jitter: float = 0.0) -> None:
        """
        Change the relay's one-way delay and jitter while the link runs.

        :param delay: [s]
        :param jitter: uniform extra delay [s]
        :raises LabError: the link is no relay, or the relay refused the values
        """
        if self._relay is None:
            raise LabError("delay needs link='relay'")
        self._relay.stdin.write('delay {!r} jitter {!r}\n'.format(float(delay), float(jitter)))
        self._relay.stdin.flush()
        answer = self._relay.stdout.readline().strip()
        if answer != 'ok':
            raise LabError('the relay refused delay {} jitter {}: {}'.format(
                delay, jitter, answer or 'no answer'))
        self.delay, self.jitter = delay, jitter

    def traffic(self) -> Dict[str, Dict[str, int]]:
        """
        Return the bytes each host has sent and received over the link so far.

        :returns: host -> {'sent': bytes, 'received': bytes} (the link device's counters,
            IP packets with their headers, before the loss rules drop any)
        """
        counts = {}
        for host in (PC, ROBOT):
            result = _run(['ip', '-j', '-s', '-n', self.names[host], 'link', 'show', 'dev',
                           self.devices[host]])
            stats = json.loads(result.stdout)[0]['stats64']
            counts[host] = {'sent': int(stats['tx']['bytes']),
                            'received': int(stats['rx']['bytes'])}
        return counts

    def cut(self) -> None:
        """Drop every packet on the link both ways (the robot out of range)."""
        if self._cut_rules:
            return
        for host in (PC, ROBOT):
            rule = ('INPUT', '-i', self.devices[host], '-j', 'DROP')
            self.iptables(host, '-I', rule[0], '1', *rule[1:])
            self._cut_rules.append((host, rule))

    def restore(self) -> None:
        """End a cut."""
        for host, rule in self._cut_rules:
            self.iptables(host, '-D', *rule)
        self._cut_rules = []


def _relay_main(options) -> int:
    relay = Relay(options.tun_a, options.tun_b, options.delay, options.jitter, options.seed,
                  options.reorder)
    stopping = []
    signal.signal(signal.SIGTERM, lambda *_: stopping.append(True))
    signal.signal(signal.SIGINT, lambda *_: stopping.append(True))
    print('ready', flush=True)
    try:
        relay.serve(lambda: bool(stopping), control=sys.stdin.fileno())
    finally:
        relay.close()
    return 0


def main(args: Optional[List[str]] = None) -> int:
    """
    Run the command line (``relay`` or ``sweep``).

    :param args: arguments (``sys.argv[1:]`` when None)
    :returns: exit status
    """
    parser = argparse.ArgumentParser(prog='netlab', description=__doc__.split('\n\n')[0])
    commands = parser.add_subparsers(dest='command', required=True)
    relay = commands.add_parser('relay', help='forward between two new TUN devices')
    relay.add_argument('--tun-a', required=True)
    relay.add_argument('--tun-b', required=True)
    relay.add_argument('--delay', type=float, default=0.0, help='one-way [s]')
    relay.add_argument('--jitter', type=float, default=0.0, help='uniform extra [s]')
    relay.add_argument('--seed', type=int, default=0)
    relay.add_argument('--reorder', action='store_true',
                       help='let the jitter reorder packets (default: in order)')
    commands.add_parser('sweep', help='remove namespaces left by a killed process')
    options = parser.parse_args(args)
    if options.command == 'relay':
        return _relay_main(options)
    for name in sweep():
        print('removed', name)
    return 0


if __name__ == '__main__':
    sys.exit(main())
