"""
Benchmark: the web planner's page update rate, odom -> page latency and CPU.

``python benchmarks/bench_web_planner.py [--duration S] [--rates 10,30] [--pages N]`` starts
``web_planner`` (this source tree, wall clock) for each update rate, publishes ``odom`` at
100 Hz from this process with the wall time of publication as its stamp, and connects N
WebSocket clients (aiohttp, as a page does, with the page's Origin). For ``--duration`` S
it counts the ``state`` snapshots each client receives and, for each, the latency from the
odom's publication to the snapshot's receipt (DDS, the node's callback, the snapshot's
wait for its period, JSON and the WebSocket), p50 / p99 / max, and the node process's CPU
(user + system time over wall time, from /proc). The latency includes up to one update
period of sampling: the snapshot carries the newest odom at its instant. It measures; it
asserts nothing. The node runs on ROS_DOMAIN_ID 198 and is stopped at the end.
"""

import argparse
import asyncio
import json
import os
from pathlib import Path
import signal
import socket
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from typing import Dict, List

import aiohttp
from nav_msgs.msg import Odometry
import rclpy
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node

SOURCE = Path(__file__).resolve().parents[1]
DOMAIN = 198
ODOM_RATE = 100.0


def _free_port() -> int:
    with socket.socket() as probe:
        probe.bind(('127.0.0.1', 0))
        return probe.getsockname()[1]


def _cpu_seconds(pid: int) -> float:
    fields = Path('/proc/{}/stat'.format(pid)).read_text().rsplit(')', 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf('SC_CLK_TCK')


class OdomSource:
    """Odometry at a fixed rate, stamped with the wall time of its publication."""

    def __init__(self) -> None:
        self.context = Context()
        rclpy.init(context=self.context, domain_id=DOMAIN)
        self.node = Node('bench_odom', context=self.context)
        self.publisher = self.node.create_publisher(Odometry, 'odom', 10)
        self.node.create_timer(1.0 / ODOM_RATE, self._tick)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self._thread = threading.Thread(target=self._spin, daemon=True)
        self._thread.start()

    def _spin(self) -> None:
        try:
            self.executor.spin()
        except Exception:  # shut down while spinning
            pass

    def _tick(self) -> None:
        now = time.time()
        msg = Odometry()
        msg.header.stamp.sec = int(now)
        msg.header.stamp.nanosec = int((now - int(now)) * 1e9)
        msg.pose.pose.position.x = now % 10.0
        msg.pose.pose.orientation.w = 1.0
        self.publisher.publish(msg)

    def close(self) -> None:
        self.executor.shutdown(timeout_sec=1.0)
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)
        self._thread.join(timeout=2.0)


async def _page(port: int, duration: float, latencies: List[float]) -> int:
    url = 'http://127.0.0.1:{}/ws'.format(port)
    received = 0
    async with aiohttp.ClientSession() as session:
        async with session.ws_connect(url, origin='http://127.0.0.1:{}'.format(port)) as ws:
            end = time.monotonic() + duration
            while time.monotonic() < end:
                message = await ws.receive(timeout=5.0)
                now = time.time()
                data = json.loads(message.data)
                if data['type'] != 'state' or data['odom'] is None:
                    continue
                received += 1
                latencies.append(now - data['odom']['stamp'])
    return received


async def _pages(port: int, duration: float, count: int, latencies: List[float]) -> List[int]:
    return await asyncio.gather(*[_page(port, duration, latencies) for _ in range(count)])


def _percentile(values: List[float], q: float) -> float:
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, int(round(q * (len(ordered) - 1))))]


def measure(rate: float, duration: float, pages: int) -> Dict[str, float]:
    """
    Run the node at one update rate and measure it.

    :param rate: update_rate [Hz]
    :param duration: measuring time [s]
    :param pages: WebSocket clients
    :returns: the figures
    """
    port = _free_port()
    folder = tempfile.mkdtemp(prefix='bench_web_planner_')
    params = Path(folder) / 'params.yaml'
    params.write_text('/**/web_planner:\n  ros__parameters:\n    port: {}\n    update_rate: {}\n'
                      .format(port, float(rate)))
    env = dict(os.environ, ROS_DOMAIN_ID=str(DOMAIN), PYTHONPATH=str(SOURCE))
    process = subprocess.Popen(
        [sys.executable, '-m', 'wmr_backstepping.nodes.web_planner', '--ros-args',
         '--params-file', str(params)], env=env, stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL, start_new_session=True)
    try:
        deadline = time.monotonic() + 30.0
        while time.monotonic() < deadline:
            try:
                socket.create_connection(('127.0.0.1', port), timeout=0.2).close()
                break
            except OSError:
                time.sleep(0.1)
        time.sleep(1.0)  # DDS discovery of the odom source
        latencies: List[float] = []
        cpu0, wall0 = _cpu_seconds(process.pid), time.monotonic()
        counts = asyncio.run(_pages(port, duration, pages, latencies))
        cpu = (_cpu_seconds(process.pid) - cpu0) / (time.monotonic() - wall0)
    finally:
        os.killpg(process.pid, signal.SIGINT)
        try:
            process.wait(timeout=10.0)
        except subprocess.TimeoutExpired:
            os.killpg(process.pid, signal.SIGKILL)
            process.wait()
    return {'update_rate': rate, 'pages': pages,
            'received_per_page_hz': statistics.mean(counts) / duration,
            'latency_p50_ms': 1e3 * _percentile(latencies, 0.5),
            'latency_p99_ms': 1e3 * _percentile(latencies, 0.99),
            'latency_max_ms': 1e3 * max(latencies),
            'cpu_percent': 100.0 * cpu}


def main() -> None:
    """Measure each update rate and print a table."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--duration', type=float, default=10.0)
    parser.add_argument('--rates', default='10,30')
    parser.add_argument('--pages', type=int, default=1)
    options = parser.parse_args()
    source = OdomSource()
    try:
        results = [measure(float(rate), options.duration, options.pages)
                   for rate in options.rates.split(',')]
    finally:
        source.close()
    print('odom at {:g} Hz, {} page(s), {:g} s each'.format(
        ODOM_RATE, options.pages, options.duration))
    print('| update_rate [Hz] | received [Hz] | odom->page p50 [ms] | p99 [ms] | max [ms] | '
          'node CPU [%] |')
    print('|---|---|---|---|---|---|')
    for row in results:
        print('| {update_rate:g} | {received_per_page_hz:.1f} | {latency_p50_ms:.1f} | '
              '{latency_p99_ms:.1f} | {latency_max_ms:.1f} | {cpu_percent:.1f} |'.format(**row))


if __name__ == '__main__':
    main()
