"""
Rehearse the robot and the PC as two hosts: the hardware graph split over an impaired link.

``python -m wmr_backstepping.tools.split_run [--loss F] [--rate R] [--delay S] [--jitter S]
[--reorder] [--duration S] [--params FILE] [--cut START LENGTH] [--keep DIR]`` (root;
iproute2, iptables) builds the two hosts of :mod:`wmr_backstepping.testing.netlab`, runs in
``robot`` the emulated Arduino and ``wmr_launch hardware --host robot`` (the bridge), in
``pc`` ``wmr_launch hardware --host pc --record BAG`` (trajectory generator, both
controllers and the recorder in one process), exactly as on two machines, and prints what
the bridge measured of the loop (odom -> cmd_vel latency, odometry answered), the distance
error RMS of the last 15 s, the link's traffic each way and the gaps in the PC's
odometry. The tests and ``benchmarks/bench_link.py`` use
:func:`split_run`.
"""

import argparse
from dataclasses import dataclass, field
import os
from pathlib import Path
import re
import signal
import subprocess
import sys
import tempfile
import threading
import time
from typing import Any, Callable, Dict, List, Optional, Sequence, Tuple

import numpy as np

from wmr_backstepping.analysis.metrics import distance_error
from wmr_backstepping.analysis.series import read_run, RunData
from wmr_backstepping.core.metrics import corridor_excursion, gaps, path_distance
from wmr_backstepping.runtime.supervision import stop_intervals
from wmr_backstepping.testing.netlab import LabError, TwoHosts
from wmr_backstepping.tools.launcher import stop_all

LAUNCHER = 'wmr_backstepping.tools.launcher'
EMULATOR = 'wmr_backstepping.tools.emulated_arduino'
#: The bridge's closing line: what it measured of the loop.
SUMMARY = re.compile(r'latency p50 ([\d.]+) ms, p99 ([\d.]+) ms, max ([\d.]+) ms; '
                     r'(\d+) of (\d+) odom answered')
#: Where hardware.yaml starts the robot (odometry starts at its initial pose) [m].
START = (2.0, 3.0)
#: hardware.yaml's circle from START has converged by this long into the run [s]: the
#: corridor is held from here on.
CONVERGED = 12.0
#: The tracked point this close to its reference tracks it [m]: the corridor holds from then
#: on.
ON_PATH = 0.1


class Output:
    """The lines a process writes, collected by a thread, with their arrival times."""

    def __init__(self, process: subprocess.Popen) -> None:
        self.lines: List[tuple] = []
        self._thread = threading.Thread(target=self._read, args=(process.stdout,), daemon=True)
        self._thread.start()

    def _read(self, stream) -> None:
        for line in iter(stream.readline, ''):
            self.lines.append((time.monotonic(), line))

    def text(self) -> str:
        """Return everything written so far (all of it once the process has ended)."""
        self._thread.join(timeout=2.0)
        return ''.join(line for _, line in list(self.lines))

    def first(self, needle: str, after: float = 0.0) -> Optional[float]:
        """Return when the first line containing ``needle`` arrived after ``after``."""
        return next((at for at, line in list(self.lines) if needle in line and at >= after),
                    None)


@dataclass
class RunControl:
    """
    What an impairment script gets: the hosts, the start, a notebook and the emulator.

    :param lab: the two hosts
    :param started: when the robot's launcher started [monotonic s]
    :param emulator: the emulated Arduino's process (its command line on stdin), None
        when the run drives another robot (``port``)
    :param events: name -> when it happened: ``<name>`` monotonic, ``<name>_wall`` wall
        clock [s] (the bag's stamps)
    """

    lab: TwoHosts
    started: float
    emulator: Optional[subprocess.Popen]
    events: Dict[str, Any] = field(default_factory=dict)

    def note(self, name: str) -> None:
        """Write down that ``name`` happens now."""
        self.events[name] = time.monotonic()
        self.events[name + '_wall'] = time.time()

    def ask(self, command: str) -> str:
        """Send the emulator a command (``pose``, ``targets``) and return its answer."""
        if self.emulator is None:
            raise RuntimeError('this run drives a robot of its own, not the emulator')
        self.emulator.stdin.write(command + '\n')
        self.emulator.stdin.flush()
        return self.emulator.stdout.readline().strip()

    def wait_until(self, seconds: float) -> None:
        """Sleep until ``seconds`` after the start."""
        time.sleep(max(0.0, self.started + seconds - time.monotonic()))


@dataclass
class SplitRun:
    """What a split run left: exit statuses, logs, the PC's bag, the emulator's pose."""

    robot_status: int
    pc_status: int
    robot_log: Output
    pc_log: Output
    bag: Path
    pose: tuple
    started: float
    events: Dict[str, Any] = field(default_factory=dict)
    _data: Optional[RunData] = field(default=None, repr=False)

    def data(self) -> RunData:
        """Return the PC's bag as time series (read once: the bag is closed)."""
        if self._data is None:
            self._data = read_run(self.bag)
        return self._data

    def errors(self, a: float = 0.2):
        """Return (run data, t, distance error) from the bag's odom and reference [s, m]."""
        data = self.data()
        t, error, _ = distance_error(data.series['odom'], data.series['reference'], a)
        return data, t, error

    def late_rms(self, window: float = 15.0) -> float:
        """Return the distance error RMS over the bag's last ``window`` seconds [m]."""
        _, t, error = self.errors()
        late = t >= t.max() - window
        return float(np.sqrt(np.mean(error[late] ** 2)))

    def corridor(self, width: float = 0.5, since: float = 0.0,
                 a: float = 0.2) -> Optional[float]:
        """
        Return how far the robot strayed from the reference's path once it tracked it.

        The robot is held to the corridor once it is on its reference: from its first
        sample after ``since`` whose tracking error is within :data:`ON_PATH`. Crossing the
        path is not enough: the paper's start, 1.6 m off the circle, crosses it and
        overshoots while it converges, longer when the link stops it meanwhile.

        :param width: the corridor's half-width [m]
        :param since: from this time of the bag on [s]
        :param a: the distance of the tracked point ahead of the axle [m] (as :meth:`errors`)
        :returns: the largest distance of the tracked point (odometry) to the path from then
            on [m], None when it never tracked its reference that closely
        """
        data, t, error = self.errors(a)
        on = np.nonzero((t >= since) & (error <= min(width, ON_PATH)))[0]
        if len(on) == 0:
            return None
        odom, reference = data.series['odom'], data.series['reference']
        kept = odom['t'] >= t[on[0]]
        tracked = np.column_stack([odom['x'][kept] + a * np.cos(odom['yaw'][kept]),
                                   odom['y'][kept] + a * np.sin(odom['yaw'][kept])])
        distance = path_distance(tracked, np.column_stack([reference['x'], reference['y']]))
        return corridor_excursion(distance, width)  # its first sample is within ON_PATH

    def stops(self) -> Tuple[int, float]:
        """
        Return the bridge's supervision stops: how many, and how long the robot stood [s].

        Read from the robot's log: a stop lasts from its ``loop out of its checked
        envelope`` line to the next ``loop back within`` line, or to the run's end.
        """
        lines = list(self.robot_log.lines)
        end = self.robot_log.first('scenario complete')
        end = end if end is not None else (lines[-1][0] if lines else 0.0)
        intervals = stop_intervals(lines, end)
        return len(intervals), sum(to - since for since, to in intervals)

    def loop(self) -> Dict[str, float]:
        """Return the bridge's loop figures: p50, p99, max [ms], answered, sent."""
        match = SUMMARY.search(self.robot_log.text())
        if match is None:
            raise ValueError('the bridge printed no latency summary')
        p50, p99, largest, answered, sent = match.groups()
        return {'p50': float(p50), 'p99': float(p99), 'max': float(largest),
                'answered': int(answered), 'sent': int(sent)}

    def link_rates(self) -> Dict[str, float]:
        """
        Return what crossed the link each way while the loop ran, per second.

        :returns: ``robot_to_pc`` and ``pc_to_robot`` [kbit/s] (IP packets, headers
            included, as sent) between the run's ``traffic_start`` and ``traffic_end``
        :raises ValueError: the run took no such counts (a run shorter than its window)
        """
        if 'traffic_end' not in self.events:
            raise ValueError('this run counted no traffic (shorter than its window)')
        (t0, first), (t1, last) = self.events['traffic_start'], self.events['traffic_end']
        return {'robot_to_pc': (last['robot']['sent'] - first['robot']['sent']) * 8e-3
                / (t1 - t0),
                'pc_to_robot': (last['pc']['sent'] - first['pc']['sent']) * 8e-3 / (t1 - t0)}

    def odometry_at(self, wall_time: float) -> tuple:
        """
        Return the bag's odometry position at a wall-clock instant, in the robot's frame.

        :param wall_time: the instant (``time.time()``) [s]
        :returns: (x, y) [m], interpolated between the odometry around it, less the start
        """
        data = self.data()
        odom = data.series['odom']
        t = wall_time - data.origin
        return (float(np.interp(t, odom['t'], odom['x'])) - START[0],
                float(np.interp(t, odom['t'], odom['y'])) - START[1])


def split_run(lab: TwoHosts, folder: Path, env: Dict[str, str], duration: float = 40.0,
              during: Optional[Callable[[RunControl], None]] = None,
              pc_env: Optional[Dict[str, str]] = None,
              robot_env: Optional[Dict[str, str]] = None,
              pc_sets: Sequence[str] = (), robot_sets: Sequence[str] = (),
              pc_options: Sequence[str] = (),
              params: Optional[Path] = None, extra_params: Sequence[str] = (),
              port: Optional[str] = None, timeout: float = 150.0,
              traffic_window: Optional[Tuple[float, float]] = None) -> SplitRun:
    """
    Run the hardware graph split across the two hosts for ``duration`` seconds.

    :param lab: the two hosts, up
    :param folder: working folder (the pty link, the bag ``bag``)
    :param env: environment of every process (``ROS_DOMAIN_ID`` ...)
    :param duration: the bridge's run length [s] (it ends the run)
    :param during: called once the robot's launcher has started, with the run's
        :class:`RunControl`: an impairment script, which notes what it did
    :param pc_env: extra environment of the PC's processes
    :param robot_env: extra environment of the robot's processes
    :param pc_sets: ``--set`` arguments of the PC's launcher
    :param robot_sets: ``--set`` arguments of the robot's launcher
    :param pc_options: further arguments of the PC's launcher (``--separate-processes``)
    :param params: parameter file of both (default: the shipped hardware.yaml)
    :param extra_params: parameter files both apply after it (``wifi_qos.yaml``)
    :param port: the bridge's port of a robot of the caller's (the firmware in simavr: a
        serial device has no network, so where it runs does not matter); None starts the
        emulated Arduino on the robot host
    :param timeout: wall-time limit of the robot's run [s]
    :param traffic_window: when to count the link's bytes, (start, end) [s after the robot's
        start]; by default from 10 s (discovery is over) to 3 s before the end, in runs of
        more than 15 s (:meth:`SplitRun.link_rates`)
    :returns: the run (``pose`` empty with ``port``); every process it started has ended
    """
    if traffic_window is None and duration > 15.0:
        traffic_window = (10.0, duration - 3.0)
    bag = Path(folder) / 'bag'
    file_args = ['--params', str(params)] if params else []
    for path in extra_params:
        file_args += ['--extra-params', str(path)]
    processes: Dict[str, subprocess.Popen] = {}
    try:
        emulator = None
        if port is None:
            emulator = lab.popen('robot', [sys.executable, '-m', EMULATOR, '--link',
                                           str(Path(folder) / 'ttyEMU'), '--seed', '2'],
                                 env=env, stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                 text=True)
            processes['emulator'] = emulator
            line = emulator.stdout.readline()
            if not line.startswith('emulated_arduino: url '):
                raise RuntimeError('the emulated Arduino did not start: {!r}'.format(line))
            port = line.split()[-1]
        pc_argv = [sys.executable, '-m', LAUNCHER, 'hardware', '--host', 'pc', '--record',
                   str(bag), *file_args]
        for item in pc_sets:
            pc_argv += ['--set', item]
        pc_argv += list(pc_options)
        pc = lab.popen('pc', pc_argv, env=dict(env, **(pc_env or {})), stdout=subprocess.PIPE,
                       stderr=subprocess.STDOUT, text=True)
        processes['pc'] = pc
        pc_log = Output(pc)
        robot_argv = [sys.executable, '-m', LAUNCHER, 'hardware', '--host', 'robot',
                      '--duration', str(duration), '--set', 'arduino_bridge:port:=' + port,
                      *file_args]
        for item in robot_sets:
            robot_argv += ['--set', item]
        robot = lab.popen('robot', robot_argv, env=dict(env, **(robot_env or {})),
                          stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        processes['robot'] = robot
        robot_log = Output(robot)
        control = RunControl(lab, time.monotonic(), emulator)
        counter = None
        if traffic_window is not None:
            counter = threading.Thread(target=_count_traffic, args=(control, traffic_window),
                                       daemon=True)
            counter.start()
        if during is not None:
            during(control)
        robot.wait(timeout=timeout)
        if counter is not None:
            counter.join(timeout=5.0)
        pose = tuple(float(value) for value in control.ask('pose').split()[1:]) \
            if emulator is not None else ()
        os.killpg(pc.pid, signal.SIGINT)  # the user's Ctrl-C on the PC: the bag closes
        pc.wait(timeout=30.0)
        return SplitRun(robot.returncode, pc.returncode, robot_log, pc_log, bag, pose,
                        control.started, control.events)
    finally:
        stop_all(processes)
        for process in processes.values():
            for stream in (process.stdin, process.stdout):
                if stream is not None:
                    stream.close()


def _count_traffic(control: RunControl, window: Tuple[float, float]) -> None:
    """Note the link's byte counts at the window's start and end (a thread of the run)."""
    for name, at in zip(('traffic_start', 'traffic_end'), window):
        control.wait_until(at)
        try:
            control.events[name] = (time.monotonic(), control.lab.traffic())
        except LabError:  # the hosts went down: the run ended first
            return


def link_cut(start: float, length: float) -> Callable[[RunControl], None]:
    """
    Return the impairment script that cuts the link for a while.

    :param start: when, after the robot's start [s]
    :param length: for how long [s]
    :returns: the script (it notes ``cut`` and ``restore``)
    """
    def during(control: RunControl) -> None:
        control.wait_until(start)
        control.note('cut')  # before: the link goes during the call
        control.lab.cut()
        control.wait_until(start + length)
        control.note('restore')  # before: the link is back during the call, which
        control.lab.restore()    # answers later (a resumption was seen before the note)
    return during


def main(args: Optional[List[str]] = None) -> int:
    """
    Run the command line.

    :param args: arguments (``sys.argv[1:]`` when None)
    :returns: exit status
    """
    parser = argparse.ArgumentParser(prog='split_run', description=__doc__.split('\n\n')[0])
    parser.add_argument('--loss', type=float, default=0.0, help='loss each way (0.05 = 5 %%)')
    parser.add_argument('--delay', type=float, default=0.0, help='one-way delay [s] (relay)')
    parser.add_argument('--jitter', type=float, default=0.0, help='extra uniform delay [s]')
    parser.add_argument('--reorder', action='store_true',
                        help='let the jitter reorder packets (relay)')
    parser.add_argument('--rate', help="tbf rate limit each way, e.g. '1mbit'")
    parser.add_argument('--cut', type=float, nargs=2, metavar=('START', 'LENGTH'),
                        help='cut the link START s after the robot starts, for LENGTH s')
    parser.add_argument('--duration', type=float, default=40.0, help='run length [s]')
    parser.add_argument('--params', type=Path, help='parameter file of both hosts '
                        '(default: hardware.yaml)')
    parser.add_argument('--extra-params', action='append', default=[], metavar='FILE',
                        help='parameter file both hosts apply after it (wifi_qos.yaml)')
    parser.add_argument('--keep', type=Path, help='keep the bag and the logs in this folder')
    options = parser.parse_args(args)
    if options.reorder and not options.jitter:
        parser.error('--reorder needs --jitter (the relay reorders by its jitter)')
    link = 'relay' if options.delay or options.jitter else 'veth'
    folder = options.keep or Path(tempfile.mkdtemp(prefix='split_run_'))
    folder.mkdir(parents=True, exist_ok=True)
    env = dict(os.environ)
    env.setdefault('ROS_DOMAIN_ID', str(1 + os.getpid() % 100))
    try:
        with TwoHosts(link=link, delay=options.delay, jitter=options.jitter,
                      reorder=options.reorder) as lab:
            lab.set_loss(options.loss)
            if options.rate:
                lab.set_rate(options.rate)
            run = split_run(lab, folder, env, options.duration, params=options.params,
                            extra_params=options.extra_params,
                            during=link_cut(*options.cut) if options.cut else None)
    except LabError as exc:
        print('split_run: error: {}'.format(exc), file=sys.stderr)
        return 2
    (folder / 'robot.log').write_text(run.robot_log.text(), encoding='utf-8')
    (folder / 'pc.log').write_text(run.pc_log.text(), encoding='utf-8')
    if run.robot_status != 0:
        print('split_run: the robot side exited with {} (log: {})'.format(
            run.robot_status, folder / 'robot.log'), file=sys.stderr)
        return 1
    loop = run.loop()
    print('odom -> cmd_vel latency p50 {p50:.1f} ms, p99 {p99:.1f} ms, max {max:.1f} ms; '
          '{answered} of {sent} odom answered'.format(**loop))
    print('distance error RMS, last 15 s: {:.4f} m'.format(run.late_rms()))
    try:
        rates = run.link_rates()
        print('link: robot -> pc {:.0f} kbit/s, pc -> robot {:.0f} kbit/s'.format(
            rates['robot_to_pc'], rates['pc_to_robot']))
    except ValueError:
        pass
    stops, stood = run.stops()
    excursion = run.corridor(since=CONVERGED)
    farthest = 'never on it' if excursion is None else '{:.3f} m'.format(excursion)
    print('supervision stops: {} ({:.1f} s stood); farthest from the path once on it after '
          '{:g} s: {}'.format(stops, stood, CONVERGED, farthest))
    for start, end in gaps(run.data().series['odom']['t']):
        print('odom gap: {:.2f} s from t = {:.2f} s'.format(end - start, start))
    print('bag and logs: {}'.format(folder))
    return 0


if __name__ == '__main__':
    sys.exit(main())
