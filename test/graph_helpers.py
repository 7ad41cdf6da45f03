"""Helpers for tests that run nodes in separate processes over real DDS."""

import os
from pathlib import Path
import re
import subprocess
import sys
import threading
import time

import rclpy
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node

from wmr_backstepping.tools.launcher import stop_all


#: Domain ids the tests use: 1-201 (Fast DDS takes ids below 233; 202-232 are the
#: benchmarks', which may run beside the tests).
DOMAINS = 201


def domain_id(offset: int = 0) -> int:
    """
    Return a ROS_DOMAIN_ID private to this test run, this xdist worker and this offset.

    Each worker has its own block of ids (no test sees another worker's nodes); within it
    the offset picks the id, shifted by the process id so that two runs at the same time
    seldom meet.

    :param offset: the test's own number (a test with several graphs uses several)
    :returns: the domain id
    """
    worker = os.environ.get('PYTEST_XDIST_WORKER', 'gw0')
    workers = int(os.environ.get('PYTEST_XDIST_WORKER_COUNT', '1'))
    block = DOMAINS // max(1, workers)
    index = int(worker[2:]) if worker[2:].isdigit() else 0
    return 1 + index * block + (os.getpid() * 7 + offset) % block


def environment(domain: int) -> dict:
    """Return the environment for processes of one test."""
    env = dict(os.environ)
    env['ROS_DOMAIN_ID'] = str(domain)
    env['PYTHONUNBUFFERED'] = '1'
    return env


def started_pids(output: str) -> list:
    """Return the pids the launcher reports it started."""
    return [int(pid) for pid in re.findall(r'started \S+ \(pid (\d+)\)', output)]


def stamped_lines(output: str, node: str) -> list:
    """Return (stamp [s], line) of each of ``node``'s log lines in a launcher's output."""
    pattern = re.compile(r'\[(\d+\.\d+)\] \[{}\]: '.format(re.escape(node)))
    return [(float(match.group(1)), line) for line in output.splitlines()
            for match in [pattern.search(line)] if match]


def assert_gone(pids) -> None:
    """Fail if any of these processes is still alive (zombies count as gone)."""
    for pid in pids:
        status = Path('/proc/{}/status'.format(pid))
        if status.exists() and 'zombie' not in status.read_text():
            raise AssertionError('process {} is still running'.format(pid))


def kill_tree(process: subprocess.Popen) -> None:
    """Stop a process started with start_new_session=True, with all its children."""
    stop_all({'process': process})


def run_to_end(argv, domain: int, cwd, timeout: float):
    """
    Run a command in its own session until it ends; stop it and its children if it is late.

    :param argv: the command
    :param domain: its ROS_DOMAIN_ID
    :param cwd: its working folder
    :param timeout: wall-time limit [s] (pytest fails on the TimeoutExpired)
    :returns: (the process, its output: stdout and stderr together)
    """
    process = subprocess.Popen(argv, env=environment(domain), stdout=subprocess.PIPE,
                               stderr=subprocess.STDOUT, text=True, start_new_session=True,
                               cwd=str(cwd))
    try:
        output, _ = process.communicate(timeout=timeout)
    finally:
        kill_tree(process)  # SIGINT, SIGTERM, SIGKILL to the group, whatever is left
    return process, output


def refused_start(argv, domain: int) -> str:
    """
    Run an executable that must refuse to start and return its one error line.

    It must exit with status 2, print exactly one non-empty line on stderr and no
    traceback anywhere.
    """
    result = subprocess.run(argv, env=environment(domain), capture_output=True, text=True,
                            timeout=60)
    assert result.returncode == 2, result.stderr
    lines = [line for line in result.stderr.splitlines() if line.strip()]
    assert len(lines) == 1, result.stderr
    assert 'Traceback' not in result.stderr + result.stdout
    return lines[0]


def once_per_stamp(rows) -> list:
    """
    Return rows sorted by stamp with each stamp once, failing if a repeat differs.

    On a lock-step expiry the plant sends the same odom again (it is reported as a
    timeout): a repeated stamp must carry the very same measurement.

    :param rows: (stamp, value) pairs whose values compare with ``==``
    """
    first = {}
    for stamp, value in sorted(rows, key=lambda row: row[0]):
        if stamp in first:
            assert value == first[stamp], 'stamp {} sent twice with different values'.format(
                stamp)
        else:
            first[stamp] = value
    return list(first.items())


def python_module(module: str, *args: str) -> list:
    """Return the argv that runs a module of the package."""
    return [sys.executable, '-m', module, *args]


#: Longest wait of one spin slice of an observer's executor, either kind [s]: a close is
#: seen within it.
SPIN_SLICE = 0.1


class Observer:
    """
    An rclpy node of the test process, on its own context and spin thread.

    :param domain: the ROS domain id
    :param name: the node's name (what ``wait_for_nodes`` names)
    :param events: spin it with rclpy's EventsExecutor instead of the SingleThreadedExecutor:
        several times cheaper per message, which an observer of a lock-step run at 200 Hz
        needs (under the Python executor it took as much CPU as the whole graph); it runs
        no timers in this Jazzy build, so an observer with a timer keeps the default
    """

    def __init__(self, domain: int, name: str = 'test_observer', events: bool = False) -> None:
        self.context = Context()
        rclpy.init(context=self.context, domain_id=domain)
        self.node = Node(name, context=self.context)
        if events:
            from rclpy.experimental import EventsExecutor
            self.executor = EventsExecutor(context=self.context)
        else:
            self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        #: What ended the spin thread other than a shutdown (a callback's exception), or None.
        self.failure = None
        self._closing = threading.Event()
        self._thread = threading.Thread(target=self._spin, daemon=True)
        self._thread.start()

    def _spin(self) -> None:
        try:
            # Slices, not spin(): the events executor's spin() does not end on shutdown().
            while self.context.ok() and not self._closing.is_set():
                self.executor.spin_once(timeout_sec=SPIN_SLICE)
        except Exception as exc:
            if self.context.ok() and not self._closing.is_set():  # the test is told
                self.failure = exc

    def wait_for(self, condition, timeout: float) -> bool:
        """Poll a condition until true or timeout [s]."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if condition():
                return True
            time.sleep(0.01)
        return condition()

    def close(self) -> None:
        """Destroy the node and shut the context down."""
        self._closing.set()
        self._thread.join(timeout=2.0)
        self.executor.shutdown(timeout_sec=1.0)
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)
