"""
Command line of the emulated Arduino: ``emulated_arduino [options]``.

Starts an :class:`~wmr_backstepping.testing.emulator.EmulatedArduino`,
prints ``emulated_arduino: url <url>`` and then reads commands from stdin
(``garbage N``, ``drop N``, ``empty N``, ``reset``, ``disconnect SECONDS``,
``pose``, ``targets`` (the wheel targets the firmware holds), ``quit``) until
``quit``, SIGINT or SIGTERM.  Also runs as
``python -m wmr_backstepping.tools.emulated_arduino``.
"""

import argparse
import signal
import sys
import threading
from typing import Optional, Sequence

from wmr_backstepping.testing.emulated_robot import RobotParams
from wmr_backstepping.testing.emulator import EmulatedArduino, PROTOCOLS


def _handle_command(emulator: EmulatedArduino, line: str, done: threading.Event) -> None:
    parts = line.split()
    if not parts:
        return
    name, args = parts[0], parts[1:]
    try:
        if name == 'garbage':
            emulator.inject_garbage(int(args[0]) if args else 64)
        elif name == 'drop':
            emulator.drop_frames(int(args[0]) if args else 1)
        elif name == 'empty':
            emulator.empty_replies(int(args[0]) if args else 1)
        elif name == 'reset':
            emulator.reset_mcu()
        elif name == 'disconnect':
            emulator.disconnect(float(args[0]) if args else 0.5)
        elif name == 'pose':
            x, y, yaw = emulator.pose()
            print(f'pose {x:.6f} {y:.6f} {yaw:.6f}', flush=True)
        elif name == 'targets':
            left, right = emulator.targets()
            print(f'targets {left} {right}', flush=True)
        elif name in ('quit', 'exit'):
            done.set()
        else:
            print(f'emulated_arduino: unknown command {name!r}', file=sys.stderr, flush=True)
    except (IndexError, ValueError) as error:
        print(f'emulated_arduino: bad command {line!r}: {error}', file=sys.stderr, flush=True)


def build_parser() -> argparse.ArgumentParser:
    """
    Build the command-line parser.

    :returns: the parser
    """
    parser = argparse.ArgumentParser(
        prog='emulated_arduino',
        description='Emulated Arduino robot speaking the wmr or ROSArduinoBridge protocol '
                    'over a pty or TCP.')
    parser.add_argument('--protocol', choices=PROTOCOLS, default='wmr')
    parser.add_argument('--tcp', type=int, metavar='PORT', default=None,
                        help='listen on 127.0.0.1:PORT (0 picks a free port) instead of a pty')
    parser.add_argument('--link', metavar='PATH', default=None,
                        help='pty: keep a symlink at PATH pointing at the slave device')
    parser.add_argument('--sample-rate', type=float, default=50.0, help='[Hz]')
    parser.add_argument('--watchdog', type=float, default=0.5, help='[s]')
    parser.add_argument('--pid-rate', type=float, default=100.0, help='[Hz]')
    parser.add_argument('--wheel-radius', type=float, default=RobotParams.wheel_radius)
    parser.add_argument('--track', type=float, default=RobotParams.track)
    parser.add_argument('--ticks-per-turn', type=int, default=RobotParams.ticks_per_turn)
    parser.add_argument('--quadrature-factor', type=int, default=RobotParams.quadrature_factor)
    parser.add_argument('--max-wheel-speed', type=float, default=RobotParams.max_wheel_speed,
                        help='wheel speed at full PWM [rad/s]')
    parser.add_argument('--motor-time-constant', type=float,
                        default=RobotParams.motor_time_constant, help='[s]')
    parser.add_argument('--garbage-rate', type=float, default=0.0, help='bursts per second')
    parser.add_argument('--drop-rate', type=float, default=0.0, help='fraction of reports')
    parser.add_argument('--seed', type=int, default=None)
    parser.add_argument('--clock-start-us', type=int, default=0)
    parser.add_argument('--counter-start', type=int, default=0)
    return parser


def main(args: Optional[Sequence[str]] = None) -> int:
    """
    Run the emulator until SIGINT/SIGTERM or ``quit`` on stdin.

    :param args: command-line arguments (default: sys.argv[1:])
    :returns: exit status
    """
    options = build_parser().parse_args(args)
    try:
        params = RobotParams(
            wheel_radius=options.wheel_radius, track=options.track,
            ticks_per_turn=options.ticks_per_turn, quadrature_factor=options.quadrature_factor,
            max_wheel_speed=options.max_wheel_speed,
            motor_time_constant=options.motor_time_constant)
        emulator = EmulatedArduino(
            protocol_name=options.protocol, transport='pty' if options.tcp is None else 'tcp',
            link_path=options.link, port=options.tcp or 0, params=params,
            sample_rate=options.sample_rate, watchdog=options.watchdog,
            pid_rate=options.pid_rate, seed=options.seed, garbage_rate=options.garbage_rate,
            drop_rate=options.drop_rate, clock_start_us=options.clock_start_us,
            counter_start=options.counter_start)
        emulator.start()
    except (ValueError, OSError) as error:
        print(f'emulated_arduino: {error}', file=sys.stderr)
        return 2
    done = threading.Event()
    previous = {sig: signal.signal(sig, lambda *_: done.set())
                for sig in (signal.SIGINT, signal.SIGTERM)}

    def read_commands() -> None:
        for line in sys.stdin:
            _handle_command(emulator, line.strip(), done)
            if done.is_set():
                return

    print(f'emulated_arduino: url {emulator.url}', flush=True)
    threading.Thread(target=read_commands, name='commands', daemon=True).start()
    try:
        while not done.wait(0.2):
            pass
    finally:
        emulator.stop()
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    return 0


if __name__ == '__main__':
    sys.exit(main())
