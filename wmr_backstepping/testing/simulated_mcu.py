"""
The real firmware on a simulated MCU: the simavr harness of ``firmware/sim``, for tests.

:class:`SimulatedMcu` starts ``wmr_sim`` (built by ``make -C firmware sim``)
on the Uno ELF (``make -C firmware uno``), reads the pseudo-terminal it
serves the firmware's UART on (:attr:`~SimulatedMcu.url`, a ``port`` for the
link or ``arduino_bridge``), and speaks its control channel: ground truth of
the wheel model, load torques on the wheels, MCU resets.  Free of ROS.
"""

import os
import pathlib
import subprocess
import tempfile
import threading
from typing import Dict, Optional

ROOT = pathlib.Path(__file__).resolve().parent.parent.parent
BUILD_DIR = ROOT / 'firmware' / 'build'
START_TIMEOUT = 10.0  # [s] for the harness to print its pty
#: The harness's nice value where it may be raised: a real MCU does not share the host's cores.
PRIORITY = -10


class SimulatedMcuError(RuntimeError):
    """The harness is missing, did not start or stopped answering."""


def raise_priority(pid: int, nice: int) -> bool:
    """
    Give a process that leads its own session a nice value, and its autogroup too.

    :param pid: the process
    :param nice: the nice value (negative: needs root)
    :returns: whether it was applied
    """
    try:
        os.setpriority(os.PRIO_PROCESS, pid, nice)
    except OSError:
        return False  # not root: the host's default priority
    try:
        pathlib.Path(f'/proc/{pid}/autogroup').write_text(f'{nice}\n')
    except OSError:
        pass  # no autogroup scheduling: the process's nice value is what counts
    return True


class SimulatedMcu:
    """The firmware ELF running in the ``wmr_sim`` harness; a context manager."""

    def __init__(self, build_dir: Optional[os.PathLike] = None,
                 binary: Optional[os.PathLike] = None, elf: Optional[os.PathLike] = None,
                 free_running: bool = False, time_scale: float = 1.0,
                 max_speed: float = 25.0,
                 time_constant: float = 0.08, stall_torque: float = 0.5,
                 counts_per_turn: int = 2400, priority: Optional[int] = PRIORITY) -> None:
        """
        Start the harness and wait for its pty.

        :param build_dir: the firmware's BUILD_DIR (default ``firmware/build``)
        :param binary: the harness (default ``<build_dir>/sim/wmr_sim``)
        :param elf: the firmware (default ``<build_dir>/uno/wmr_firmware.elf``)
        :param free_running: run as fast as the host allows instead of in real time
        :param time_scale: paced runs keep this many MCU seconds per host second (>= 1):
            faster than real time, yet the same on every host that keeps up
        :param max_speed: wheel speed at full duty, no load [rad/s]
        :param time_constant: the motor's first-order time constant [s]
        :param stall_torque: torque at full duty, standstill [N m]
        :param counts_per_turn: decoded (x4) encoder counts per wheel turn
        :param priority: nice value for the harness, applied where permitted (root);
            None: the host's default
        :raises SimulatedMcuError: a file is missing or the harness did not start
        """
        build = pathlib.Path(build_dir) if build_dir is not None else BUILD_DIR
        self.binary = pathlib.Path(binary) if binary is not None else build / 'sim' / 'wmr_sim'
        self.elf = pathlib.Path(elf) if elf is not None else build / 'uno' / 'wmr_firmware.elf'
        if not self.binary.is_file():
            raise SimulatedMcuError(f'no simulator harness at {self.binary}: build it with '
                                    f'`make -C firmware sim`')
        if not self.elf.is_file():
            raise SimulatedMcuError(f'no firmware ELF at {self.elf}: build it with '
                                    f'`make -C firmware uno`')
        command = [str(self.binary), '--max-speed', repr(float(max_speed)),
                   '--tau', repr(float(time_constant)),
                   '--stall-torque', repr(float(stall_torque)),
                   '--counts-per-turn', str(int(counts_per_turn))]
        if free_running:
            command.append('--free-running')
        elif time_scale != 1.0:
            if not time_scale >= 1.0:
                raise SimulatedMcuError(f'time_scale must be >= 1, got {time_scale!r}')
            command += ['--time-scale', repr(float(time_scale))]
        command.append(str(self.elf))
        self.free_running = free_running
        self.time_scale = 1.0 if free_running else float(time_scale)
        self._lock = threading.Lock()
        self._stderr = tempfile.TemporaryFile()
        # A session of its own: with autogroup scheduling the host's sessions share the CPU
        # equally whatever their nice values, so its priority is its session's.
        self._process = subprocess.Popen(command, stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                         stderr=self._stderr, text=True, bufsize=1,
                                         start_new_session=True)
        first = self._read_line(START_TIMEOUT)
        if not first.startswith('PTY '):
            self.close()
            raise SimulatedMcuError(f'the harness did not start: {first!r} {self.log()}')
        self.url = first.split(' ', 1)[1].strip()
        #: Whether the harness runs at ``priority`` (False: not permitted, or None asked).
        self.prioritized = priority is not None and raise_priority(self._process.pid, priority)

    def _read_line(self, timeout: float) -> str:
        result = []
        reader = threading.Thread(target=lambda: result.append(self._process.stdout.readline()),
                                  daemon=True)
        reader.start()
        reader.join(timeout)
        if not result or not result[0]:
            raise SimulatedMcuError(f'no answer from the harness within {timeout} s; '
                                    f'exit code {self._process.poll()}; {self.log()}')
        return result[0].rstrip('\n')

    def _ask(self, line: str, timeout: float = 5.0) -> str:
        with self._lock:
            if self._process.poll() is not None:
                raise SimulatedMcuError(f'the harness exited ({self._process.returncode}); '
                                        f'{self.log()}')
            self._process.stdin.write(line + '\n')
            self._process.stdin.flush()
            return self._read_line(timeout)

    @property
    def pid(self) -> int:
        """Return the harness process's id (for its CPU use)."""
        return self._process.pid

    def truth(self) -> Dict[str, float]:
        """
        Read the ground truth of the simulated robot.

        :returns: ``t`` (MCU time [s]), wheel angles ``left``, ``right`` [rad] and
            speeds ``left_speed``, ``right_speed`` [rad/s] (forward positive),
            ``left_duty``, ``right_duty`` (-1..1), pose ``x``, ``y`` [m], ``theta``
            [rad], encoder counts on the pins ``left_counts``, ``right_counts``,
            ``resets`` (MCU resets so far), and when paced: ``lag`` (how far MCU time is
            behind its pace now [host s]; negative: ahead), ``lag_max`` (the largest
            lag it caught up from [host s]) and ``lag_lost`` (lag given up because it
            exceeded 2 s: the harness was stopped [host s]); ``rx_at``: the MCU time at
            which the host's last bytes reached the UART [s] (-1 before any)
        """
        reply = self._ask('truth')
        if not reply.startswith('TRUTH '):
            raise SimulatedMcuError(f'unexpected reply to truth: {reply!r}')
        fields = dict(item.split('=', 1) for item in reply.split()[1:])
        return {key: float(value) for key, value in fields.items()}

    def set_load(self, left: float, right: float, at: Optional[float] = None) -> None:
        """
        Apply a load torque on each wheel (positive opposes forward motion).

        :param left: [N m]
        :param right: [N m]
        :param at: MCU time at which it applies [s]; None: at once
        """
        line = f'load {float(left)!r} {float(right)!r}'
        if at is not None:
            line += f' {float(at)!r}'
        reply = self._ask(line)
        if reply != 'OK load':
            raise SimulatedMcuError(f'unexpected reply to load: {reply!r}')

    def reset(self) -> None:
        """Reset the MCU (as its reset pin would)."""
        reply = self._ask('reset')
        if reply != 'OK reset':
            raise SimulatedMcuError(f'unexpected reply to reset: {reply!r}')

    def log(self) -> str:
        """Return what the harness wrote on stderr so far."""
        try:
            self._stderr.seek(0)
            return self._stderr.read().decode('utf-8', 'replace')
        except (OSError, ValueError):
            return ''

    def close(self) -> None:
        """Kill the harness and wait for it."""
        if self._process.poll() is None:
            self._process.kill()
        self._process.wait(timeout=5.0)
        for stream in (self._process.stdin, self._process.stdout):
            try:
                stream.close()
            except OSError:
                pass
        self._stderr.close()

    def __enter__(self) -> 'SimulatedMcu':
        """Return self (the harness runs already)."""
        return self

    def __exit__(self, *exc_info) -> None:
        """Close."""
        self.close()
