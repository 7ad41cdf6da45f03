"""
Stress the stop: start the simulated graph and stop it, N times, and count what went wrong.

``python benchmarks/stress_stop.py [--runs N] [--jobs J] [--launchers L ...] [--keep DIR]``
starts the paper's graph with its recorder (``wmr_launch sim --record`` and
``ros2 launch wmr_backstepping sim.launch.py record:=true``), under each executor
(``single_threaded``, ``events``), lets it run for a random 1.5-6 s (so that some stops
come while the nodes still start, most while they talk), and stops it as a user or a
supervisor does: ``sigint`` (a terminal's Ctrl-C: SIGINT to the whole process group, so
under ``ros2 launch`` every node hears it directly and once more forwarded),
``sigint_twice`` (Ctrl-C pressed twice, 50 ms apart) or ``sigterm`` (systemd's stop:
SIGTERM to the group). The cases take turns. A run is

- *hung* when the launcher has not exited within :data:`STOP_LIMIT` of the signal, or a
  node printed the stack dump it prints when still stopping 4 s after its signal (then
  every node still alive :data:`NATIVE_STACKS_AFTER` after the signal has its Python and
  native stacks read (``py-spy dump --native`` and ``gdb``, the launcher held with SIGSTOP
  meanwhile) into the run's output);
- *left a process* when a node it started is still alive :data:`STOP_LIMIT` after the
  signal, the launcher gone (``ros2 launch`` exits at SIGTERM without waiting for its
  nodes, ros2/launch#666: each node has the signal too and must end by itself);
- *a traceback* when its output holds one;

and, counted apart, *cut short* when a node's DDS participant deletion deadlocked in Fast DDS
and its deadline ended the process (status 0, its stacks printed: ``DestructionDeadline`` in
``nodes/process.py``).

It prints each bad run with the file that holds its output, a table per case, the stop
time (the signal to the end of the launcher and of every node) p50/p99/max, and the three
totals, which must be 0.
The launchers come from this venv (``make venv cli-kit``); each job has its own
``ROS_DOMAIN_ID``. Run it beside two busy processes to load the machine:
``python3 -c 'while True: pass' &`` twice.
"""

import argparse
import collections
from datetime import timedelta
import itertools
import os
from pathlib import Path
import random
import re
import shutil
import signal
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from typing import Dict, List, Optional

from wmr_backstepping.nodes.process import DESTROY_STACK_DUMP, STOP_STACK_DUMP

#: The source tree, its venv and the launchers in it.
ROOT = Path(__file__).resolve().parent.parent
BIN = Path(sys.executable).parent

#: Domain ids 202-232: the benchmarks' (the test suite uses 1-201).
FIRST_DOMAIN = 202
DOMAINS = 31

LAUNCHERS = ('wmr_launch', 'ros2_launch')
EXECUTORS = ('single_threaded', 'events')
#: Each stop: the signals sent to the launcher's process group, with the pause before each.
STOPS = {
    'sigint': [(0.0, signal.SIGINT)],
    'sigint_twice': [(0.0, signal.SIGINT), (0.05, signal.SIGINT)],
    'sigterm': [(0.0, signal.SIGTERM)],
}
#: From the signal, the launcher must have exited within this [s] (its own escalation to
#: SIGTERM and SIGKILL starts 5 s after the signal: a node that needs it hangs).
STOP_LIMIT = 12.0
#: A node still alive this long after the signal has its stacks read, before the launchers
#: escalate to SIGTERM at 5 s [s].
NATIVE_STACKS_AFTER = 4.2
#: What a node prints (faulthandler) when it is still stopping STOP_STACK_DUMP after its
#: signal.
STACK_DUMP = 'Timeout ({})!'.format(timedelta(seconds=STOP_STACK_DUMP))
#: What a node prints when its destruction has not returned DESTROY_STACK_DUMP after it
#: began; its DestructionDeadline ends it at DESTROY_LIMIT (nodes/process.py).
DESTRUCTION_DUMP = 'Timeout ({})!'.format(timedelta(seconds=DESTROY_STACK_DUMP))
#: The pids the launchers report.
STARTED = (re.compile(r'started \S+ \(pid (\d+)\)'),            # wmr_launch
           re.compile(r'process started with pid \[(\d+)\]'))  # ros2 launch


def command(launcher: str, executor_file: Path, bag: Path) -> List[str]:
    """
    Return the command line of one run.

    :param launcher: 'wmr_launch' or 'ros2_launch'
    :param executor_file: the parameter file that picks the executor
    :param bag: the recorder's bag folder (must not exist)
    :returns: the argv
    """
    if launcher == 'wmr_launch':
        return [str(BIN / 'wmr_launch'), 'sim', '--duration', '600', '--record', str(bag),
                '--extra-params', str(executor_file)]
    return [str(BIN / 'ros2'), 'launch', 'wmr_backstepping', 'sim.launch.py', 'record:=true',
            'bag:={}'.format(bag), 'extra_params_file:={}'.format(executor_file),
            'robot_description:=false']


def alive(pid: int) -> bool:
    """Tell whether a process exists and is not a zombie."""
    try:
        with open('/proc/{}/stat'.format(pid)) as stat:
            return stat.read().split(') ', 1)[1][:1] != 'Z'
    except (OSError, IndexError):
        return False


def started_pids(log: Path) -> List[int]:
    """Return the pids of the nodes a launcher's log says it started."""
    text = log.read_text(errors='replace')
    return [int(pid) for pattern in STARTED for pid in pattern.findall(text)]


def native_stacks(pid: int) -> str:
    """
    Return every thread's stack of a process, Python and native frames together, or why not.

    py-spy (``pip install py-spy``) reads them in a fraction of a second; gdb then adds the
    native frames py-spy cannot unwind (it may take seconds).
    """
    spy = shutil.which('py-spy') or str(BIN / 'py-spy')
    commands = []
    if os.path.exists(spy):
        commands.append([spy, 'dump', '--native', '--pid', str(pid)])
    if shutil.which('gdb') is not None:  # the native frames py-spy cannot unwind
        commands.append(['gdb', '-p', str(pid), '-batch', '-ex', 'thread apply all bt'])
    if not commands:
        return 'neither py-spy nor gdb installed'
    text = ''
    for command in commands:
        result = subprocess.run(command, capture_output=True, text=True, timeout=60)
        text += result.stdout + result.stderr[-2000:]
    return text


class Run:
    """One start and stop of the graph, and what it left."""

    def __init__(self, index: int, launcher: str, executor: str, stop: str, domain: int,
                 folder: Path) -> None:
        self.index, self.launcher, self.executor, self.stop = index, launcher, executor, stop
        self.domain = domain
        self.folder = folder
        self.log = folder / 'run{:04d}_{}_{}_{}.log'.format(index, launcher, executor, stop)
        self.hung = False
        self.cut_short = False
        self.left: List[int] = []
        self.traceback = False
        self.stop_time: Optional[float] = None
        self.status: Optional[int] = None

    @property
    def case(self) -> str:
        """Return the case's name."""
        return '{} {} {}'.format(self.launcher, self.executor, self.stop)

    def execute(self, executor_files: Dict[str, Path], rng: random.Random) -> None:
        """Start, wait, stop, judge; kill whatever is left."""
        bag = self.folder / 'bag{:04d}'.format(self.index)
        env = dict(os.environ, ROS_DOMAIN_ID=str(self.domain), PYTHONUNBUFFERED='1',
                   AMENT_PREFIX_PATH=str(BIN.parent), RCUTILS_COLORIZED_OUTPUT='0')
        pids: List[int] = []
        with open(self.log, 'wb') as log:
            process = subprocess.Popen(command(self.launcher, executor_files[self.executor],
                                               bag), stdout=log, stderr=subprocess.STDOUT,
                                       env=env, cwd=str(self.folder), start_new_session=True)
            try:
                time.sleep(rng.uniform(1.5, 6.0))
                signalled = time.monotonic()
                for pause, signum in STOPS[self.stop]:
                    time.sleep(pause)
                    try:
                        os.killpg(process.pid, signum)
                    except ProcessLookupError:
                        pass
                deadline = signalled + STOP_LIMIT
                stacks, dumped = {}, False
                # ros2 launch exits at SIGTERM without waiting for its nodes (ros2/launch#666):
                # each has the signal too, and is given the same time to end by itself. The
                # nodes are read from the log on each look: a launcher still starting when the
                # signal came may print a start after it.
                while True:
                    pids = started_pids(self.log)
                    if not (process.poll() is None or any(alive(pid) for pid in pids)) or \
                            time.monotonic() >= deadline:
                        break
                    if not dumped and time.monotonic() - signalled > NATIVE_STACKS_AFTER:
                        # Still stopping: where? The launcher is held (SIGSTOP) meanwhile, so
                        # that its escalation does not end the node while it is read; once.
                        dumped = True
                        os.kill(process.pid, signal.SIGSTOP)
                        try:
                            stacks = {pid: native_stacks(pid) for pid in pids if alive(pid)}
                        finally:
                            os.kill(process.pid, signal.SIGCONT)
                        deadline += STOP_LIMIT  # the time the launcher was held
                    time.sleep(0.01)
                self.status = process.poll()
                self.hung = self.status is None
                if not self.hung and not any(alive(pid) for pid in pids):
                    self.stop_time = time.monotonic() - signalled
                text = self.log.read_text(errors='replace')
                if self.hung or STACK_DUMP in text or dumped:
                    self.hung = True
                    with open(self.log, 'a') as log_end:
                        for pid, stack in stacks.items():
                            log_end.write('\n=== native stacks of pid {}, {:.1f} s after the '
                                          'signal\n{}\n'.format(pid, NATIVE_STACKS_AFTER, stack))
                self.left = [pid for pid in pids if alive(pid)] if not self.hung else []
            finally:
                for pid in [process.pid] + pids:
                    try:
                        os.killpg(pid, signal.SIGKILL)
                    except (ProcessLookupError, PermissionError):
                        pass
                process.wait()
        text = self.log.read_text(errors='replace')
        self.traceback = 'Traceback' in text
        self.cut_short = DESTRUCTION_DUMP in text and not self.hung
        shutil.rmtree(bag, ignore_errors=True)

    @property
    def bad(self) -> bool:
        """Tell whether anything went wrong."""
        return self.hung or bool(self.left) or self.traceback


def main(argv: Optional[List[str]] = None) -> int:
    """Run the stress and print the counts; exit 1 when any run went wrong."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--runs', type=int, default=200)
    parser.add_argument('--jobs', type=int, default=1, help='runs at the same time')
    parser.add_argument('--launchers', nargs='+', choices=LAUNCHERS, default=list(LAUNCHERS))
    parser.add_argument('--seed', type=int, default=1)
    parser.add_argument('--keep', type=Path, default=None,
                        help='folder for the output of the runs (default: a temporary one, '
                        'kept when a run went wrong)')
    options = parser.parse_args(argv)
    # A shell's & without job control starts this with SIGINT ignored, and the launchers
    # would inherit that until they install their own handlers: a stop during a launcher's
    # start-up would be lost, as a terminal's Ctrl-C never is. A handler is reset to the
    # default in each program started.
    if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
        signal.signal(signal.SIGINT, signal.default_int_handler)
    missing = [name for name in ('wmr_launch', 'ros2') if not (BIN / name).exists()]
    if missing:
        print('stress_stop: {} not in {}: run make venv cli-kit'.format(
            ', '.join(missing), BIN), file=sys.stderr)
        return 2
    folder = options.keep or Path(tempfile.mkdtemp(prefix='stress_stop_'))
    folder.mkdir(parents=True, exist_ok=True)
    executor_files = {}
    for executor in EXECUTORS:
        path = folder / 'executor_{}.yaml'.format(executor)
        path.write_text('/**:\n  ros__parameters:\n    executor: {}\n'.format(executor))
        executor_files[executor] = path
    cases = list(itertools.product(options.launchers, EXECUTORS, STOPS))
    runs = [Run(index, *cases[index % len(cases)], domain=0, folder=folder)
            for index in range(options.runs)]
    pending = collections.deque(runs)
    lock = threading.Lock()
    done = []

    def worker(job: int) -> None:
        # Each job its own domains, a new one for each run in turn (the last run's
        # participants may still be known for a while).
        rng = random.Random(options.seed * 1000 + job)
        domains = itertools.cycle(range(FIRST_DOMAIN + job, FIRST_DOMAIN + DOMAINS, options.jobs))
        while True:
            with lock:
                if not pending:
                    return
                run = pending.popleft()
            run.domain = next(domains)
            run.execute(executor_files, rng)
            with lock:
                done.append(run)
                mark = 'BAD ' if run.bad else ''
                print('{}run {:4d}/{} {:<38} stop {:>6} s  status {}{}{}{}{}'.format(
                    mark, len(done), len(runs), run.case,
                    '-' if run.stop_time is None else '{:.2f}'.format(run.stop_time),
                    run.status, '  HUNG' if run.hung else '',
                    '  LEFT {}'.format(run.left) if run.left else '',
                    '  TRACEBACK' if run.traceback else '',
                    '  CUT SHORT' if run.cut_short else '') +
                    ('  -> {}'.format(run.log) if run.bad or run.cut_short else ''), flush=True)

    threads = [threading.Thread(target=worker, args=(job,)) for job in range(options.jobs)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()

    print()
    print('| case | runs | hung | left a process | traceback | deletion cut short | '
          'stop p50 [s] | stop max [s] |')
    print('|---|---|---|---|---|---|---|---|')
    for case in sorted({run.case for run in done}):
        group = [run for run in done if run.case == case]
        times = [run.stop_time for run in group if run.stop_time is not None]
        print('| {} | {} | {} | {} | {} | {} | {} | {} |'.format(
            case, len(group), sum(r.hung for r in group), sum(bool(r.left) for r in group),
            sum(r.traceback for r in group), sum(r.cut_short for r in group),
            '{:.2f}'.format(statistics.median(times)) if times else '-',
            '{:.2f}'.format(max(times)) if times else '-'))
    times = sorted(run.stop_time for run in done if run.stop_time is not None)
    if times:
        p99 = times[min(len(times) - 1, int(0.99 * len(times)))]
        print('\nstop time over {} runs: p50 {:.2f} s, p99 {:.2f} s, max {:.2f} s'.format(
            len(times), statistics.median(times), p99, times[-1]))
    hung = sum(run.hung for run in done)
    left = sum(bool(run.left) for run in done)
    tracebacks = sum(run.traceback for run in done)
    print('runs {}: hung {}, left a process {}, printed a traceback {}'.format(
        len(done), hung, left, tracebacks))
    print('DDS participant deletions that deadlocked in Fast DDS and were ended by their '
          'deadline (status 0, stacks printed): {}'.format(sum(run.cut_short for run in done)))
    bad = hung or left or tracebacks
    if options.keep is None and not bad:
        shutil.rmtree(folder, ignore_errors=True)
    else:
        print('output of the runs: {}'.format(folder))
    return 1 if bad else 0


if __name__ == '__main__':
    sys.exit(main())
