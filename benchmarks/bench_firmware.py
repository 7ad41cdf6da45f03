"""
Benchmark: the compiled Uno firmware in simavr, and the host link against it.

``python benchmarks/bench_firmware.py [--seconds S]`` builds the Uno ELF and the harness
(``make -C firmware uno sim`` into a scratch folder) and prints:

- the simulated MCU's speed against real time, free-running and paced, with the harness's
  CPU use (``/proc``);
- the host's ``set_wheel_speeds`` -> serial write latency of :class:`SerialLink` (the
  bridge's ``cmd_vel`` callback calls ``set_wheel_speeds``; the link's I/O thread writes);
- the encoder report -> ``on_sample`` latency (the report's bytes read from the pty to the
  callback that the bridge turns into ``odom``);
- the encoder report -> ``odom`` latency through ``arduino_bridge`` (its own process, as on a
  robot): the time an observer receives each ``odom``, less its stamp (the bridge stamps a
  sample with its arrival on the node clock, the wall clock here).

It measures; it asserts nothing. Needs libsimavr-dev and the AVR toolchain.
"""

import argparse
import os
from pathlib import Path
import statistics
import subprocess
import sys
import tempfile
import time

from wmr_backstepping.hardware.link import LinkState, SerialLink
from wmr_backstepping.testing.simulated_mcu import SimulatedMcu

FIRMWARE = Path(__file__).resolve().parent.parent / 'firmware'
TICKS = os.sysconf('SC_CLK_TCK')


def cpu_seconds(pid: int) -> float:
    """
    Return a process's CPU time so far (user + system).

    :param pid: the process
    :returns: seconds
    """
    fields = Path('/proc/{}/stat'.format(pid)).read_text().rsplit(')', 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / TICKS


def mcu_speed(build: Path, free_running: bool, seconds: float) -> tuple:
    """
    Run the simulated Uno for ``seconds`` of wall time.

    :param build: BUILD_DIR of the firmware and the harness
    :param free_running: as fast as possible, else paced to real time
    :param seconds: wall time [s]
    :returns: (MCU seconds per wall second, harness CPU seconds per wall second)
    """
    with SimulatedMcu(build_dir=build, free_running=free_running) as mcu:
        pid = mcu.pid
        start_wall, start_cpu, start_mcu = time.monotonic(), cpu_seconds(pid), mcu.truth()['t']
        time.sleep(seconds)
        wall = time.monotonic() - start_wall
        return ((mcu.truth()['t'] - start_mcu) / wall, (cpu_seconds(pid) - start_cpu) / wall)


def link_latencies(build: Path, seconds: float) -> tuple:
    """
    Measure the link's command and report latencies against the paced simulated Uno.

    :param build: BUILD_DIR of the firmware and the harness
    :param seconds: how long to measure [s]
    :returns: (set_wheel_speeds -> write latencies, report read -> on_sample latencies) [s]
    """
    report = []

    def on_sample(sample) -> None:
        report.append(time.monotonic() - sample.host_time)

    with SimulatedMcu(build_dir=build) as mcu:
        link = SerialLink(mcu.url, on_sample=on_sample, queue_size=100000)
        writes = []
        original = link.write  # what the protocol session sends through (SessionHost)

        def timed_write(data: bytes) -> None:
            original(data)
            writes.append(time.monotonic())

        link.write = timed_write
        link.start()
        try:
            if not link.wait_for_state(LinkState.OK, 5.0):
                raise RuntimeError('the link to the simulated Uno did not come up')
            command = []
            end = time.monotonic() + seconds
            target = 1000
            while time.monotonic() < end:
                target = 3000 if target == 1000 else 1000  # a new target: written at once
                sent = time.monotonic()
                link.set_wheel_speeds(target, -target)
                time.sleep(0.05)
                after = [t for t in list(writes) if t >= sent]
                if after:
                    command.append(after[0] - sent)
        finally:
            link.close()
    return command, report


def odom_latencies(build: Path, seconds: float) -> list:
    """
    Measure report arrival -> ``odom`` received, through the bridge node, in real time.

    :param build: BUILD_DIR of the firmware and the harness
    :param seconds: how long to measure [s]
    :returns: latencies [s]
    """
    import rclpy
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import QoSProfile
    from nav_msgs.msg import Odometry

    from wmr_backstepping.tools.launcher import stop_all

    domain = 201  # not a test domain (1-100), nor bench_graph's (202-232)
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain))
    context = Context()
    rclpy.init(context=context, domain_id=domain)
    node = rclpy.create_node('bench_firmware_observer', context=context)
    latencies = []

    def on_odom(msg) -> None:
        stamp = msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9
        latencies.append(time.time() - stamp)

    node.create_subscription(Odometry, 'odom', on_odom, QoSProfile(depth=1000))
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    with SimulatedMcu(build_dir=build) as mcu:
        bridge = subprocess.Popen(
            [sys.executable, '-m', 'wmr_backstepping.nodes.arduino_bridge', '--ros-args', '-p',
             'port:=' + mcu.url], env=env, stdout=subprocess.DEVNULL, stderr=subprocess.STDOUT,
            start_new_session=True)
        try:
            end = time.monotonic() + seconds + 5.0  # discovery first
            while time.monotonic() < end:
                executor.spin_once(timeout_sec=0.1)
                if len(latencies) == 1:  # the first odom: measure from here
                    end = time.monotonic() + seconds
        finally:
            stop_all({'bridge': bridge})
            executor.shutdown()
            node.destroy_node()
            rclpy.try_shutdown(context=context)
    return latencies[1:]


def describe(values) -> str:
    """
    Format latencies as p50 and p99.

    :param values: latencies [s]
    :returns: the text
    """
    if not values:
        return 'no samples'
    ordered = sorted(values)
    p99 = ordered[min(len(ordered) - 1, int(round(0.99 * (len(ordered) - 1))))]
    return 'p50 {:6.3f} ms, p99 {:6.3f} ms ({} samples)'.format(
        statistics.median(ordered) * 1e3, p99 * 1e3, len(ordered))


def main(args=None) -> int:
    """
    Run the benchmark and print its figures.

    :param args: command line (``sys.argv[1:]`` when None)
    :returns: exit status
    """
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--seconds', type=float, default=5.0, help='wall time per figure [s]')
    options = parser.parse_args(args)
    with tempfile.TemporaryDirectory(prefix='bench_firmware_') as folder:
        build = Path(folder)
        result = subprocess.run(['make', '-C', str(FIRMWARE), 'BUILD_DIR={}'.format(build),
                                 'uno', 'sim'], capture_output=True, text=True)
        if result.returncode != 0:
            print('bench_firmware: the build failed: {}'.format(
                (result.stdout + result.stderr).strip().splitlines()[-1]), file=sys.stderr)
            return 1
        print('simulated Uno (atmega328p, 16 MHz) in simavr, {:g} s of wall time each:'.format(
            options.seconds))
        for free in (True, False):
            speed, cpu = mcu_speed(build, free, options.seconds)
            print('  {:<13} {:5.2f} x real time, harness CPU {:4.2f} core'.format(
                'free-running' if free else 'paced', speed, cpu))
        command, report = link_latencies(build, options.seconds)
        odom = odom_latencies(build, options.seconds)
        for name, values in (('set_wheel_speeds -> serial write', command),
                             ('report read -> on_sample', report),
                             ('report arrival -> odom received', odom)):
            print('  {:<34} {}'.format(name, describe(values)))
    return 0


if __name__ == '__main__':
    sys.exit(main())
