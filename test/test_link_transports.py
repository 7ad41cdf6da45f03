"""
The serial link and the emulated Arduino over the real transports, in real time.

test_link checks the link's behaviour stepped in memory; here the same two run as they
do beside a robot, each in its own thread (the emulator also as its own process), over a
pty behind a symlink and over TCP, through pyserial's own code paths. Only events are
waited for; the timeouts are liveness limits (docs/performance.md, "The real-time tier").
"""

import os
import subprocess
import sys
import threading

import pytest

from wmr_backstepping.hardware.link import LinkState, SerialLink
from wmr_backstepping.testing.emulator import EmulatedArduino

#: Longest wait for a link to come up, to deliver or to notice a loss [s].
LIVENESS = 5.0
#: The link's options: a quick back-off, so a device that returns is found soon.
OPTIONS = {'reconnect_timeout': 0.5, 'backoff_initial': 0.05, 'backoff_max': 0.3,
           'handshake_timeout': 0.1}


class Samples:
    """What the link's thread delivers (samples or states), with a wait for a count."""

    def __init__(self) -> None:
        self._changed = threading.Condition()
        self.items = []

    def add(self, item) -> None:
        with self._changed:
            self.items.append(item)
            self._changed.notify_all()

    def wait_for(self, count: int) -> bool:
        with self._changed:
            return self._changed.wait_for(lambda: len(self.items) >= count, LIVENESS)

    def snapshot(self):
        with self._changed:
            return list(self.items)


def _emulator(tmp_path, transport):
    link_path = str(tmp_path / 'ttyEMU') if transport == 'pty' else None
    return EmulatedArduino(transport=transport, link_path=link_path, seed=7)


@pytest.mark.parametrize('transport', ['pty', 'tcp'])
def test_the_link_speaks_to_the_emulator_and_stops_it_on_close(tmp_path, transport):
    samples = Samples()
    with _emulator(tmp_path, transport) as emulator:
        link = SerialLink(emulator.url, on_sample=samples.add, sample_rate=40.0,
                          command_timeout=5.0, **OPTIONS).start()
        try:
            assert link.wait_for_state(LinkState.OK, LIVENESS), link.stats()
            link.set_wheel_speeds(2000, -2000)
            assert samples.wait_for(20)
        finally:
            link.close()
        stats = link.stats()
        targets = emulator.targets()
    received = samples.snapshot()
    periods = [b.time - a.time for a, b in zip(received, received[1:])]
    off = [(index, p) for index, p in enumerate(periods) if abs(p - 0.025) > 1e-9]
    assert not off, (off, len(periods), stats)  # the MCU clock's report period, every one
    assert stats.firmware.endswith('(EMULATOR)')
    assert stats.frames_bad == 0 and stats.frames_dropped == 0, stats
    assert targets == (0, 0)  # the STOP sent on close
    assert 'stop' not in stats.last_error


@pytest.mark.parametrize('transport', ['pty', 'tcp'])
def test_a_device_that_goes_away_is_found_again_where_it_was(tmp_path, transport):
    samples = Samples()
    with _emulator(tmp_path, transport) as emulator:
        url = emulator.url
        with SerialLink(url, on_sample=samples.add, **OPTIONS) as link:
            assert link.wait_for_state(LinkState.OK, LIVENESS), link.stats()
            assert samples.wait_for(5)
            emulator.disconnect(downtime=0.3)
            assert link.wait_for_state(LinkState.DISCONNECTED, LIVENESS), link.stats()
            seen = len(samples.snapshot())
            assert link.wait_for_state(LinkState.OK, LIVENESS), link.stats()
            assert samples.wait_for(seen + 5)
            stats = link.stats()
    assert emulator.url == url  # the same path or port
    assert stats.reconnects >= 1 and stats.mcu_resets == 0, stats


def test_a_device_path_that_appears_later_is_opened(tmp_path):
    path = tmp_path / 'ttyLATE'
    states = Samples()
    with SerialLink(str(path), on_state=states.add, **OPTIONS) as link:
        # Nothing there yet: an attempt (CONNECTING), its failure, and the next attempt.
        assert states.wait_for(3), states.snapshot()
        assert states.snapshot()[:3] == [LinkState.CONNECTING, LinkState.DISCONNECTED,
                                         LinkState.CONNECTING]
        assert 'could not open port' in link.stats().last_error
        with EmulatedArduino(transport='pty', link_path=str(path), seed=3):
            assert link.wait_for_state(LinkState.OK, LIVENESS), link.stats()
    assert not path.exists()  # the emulator removed its symlink


def test_emulator_command_line(tmp_path):
    link_path = tmp_path / 'ttyCLI'
    process = subprocess.Popen(
        [sys.executable, '-m', 'wmr_backstepping.tools.emulated_arduino',
         '--link', str(link_path), '--seed', '5', '--sample-rate', '25'],
        stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True,
        env=dict(os.environ, PYTHONPATH=os.pathsep.join(sys.path)))
    try:
        line = process.stdout.readline()
        assert line.strip() == f'emulated_arduino: url {link_path}'
        samples = Samples()
        with SerialLink(str(link_path), on_sample=samples.add, sample_rate=25.0,
                        **OPTIONS) as link:
            assert link.wait_for_state(LinkState.OK, LIVENESS), link.stats()
            assert samples.wait_for(5)
        process.stdin.write('pose\nquit\n')
        process.stdin.flush()
        assert process.stdout.readline().startswith('pose ')
        assert process.wait(timeout=LIVENESS) == 0
    finally:
        if process.poll() is None:
            process.kill()
            process.wait()
        process.stdin.close()
        process.stdout.close()
    assert not link_path.exists()
