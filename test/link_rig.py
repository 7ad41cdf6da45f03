"""An emulated Arduino and the serial link in memory, stepped turn by turn on one clock."""

from typing import Callable, List, Optional

from wmr_backstepping.core.clock import ManualClock
from wmr_backstepping.hardware.link import EncoderSample, LinkState, SerialLink
from wmr_backstepping.testing.emulator import EmulatedArduino

#: Short timeouts so that faults and recoveries fit in a second or two.
FAST = {'reconnect_timeout': 0.5, 'backoff_initial': 0.05, 'backoff_max': 0.3,
        'handshake_timeout': 0.1, 'stop_timeout': 0.3}

#: One turn of the rig [s]: the host's bytes reach the emulator one turn after they are sent.
TURN = 0.001


class Rig:
    """
    The emulator (memory transport) and a link, both on one :class:`ManualClock`.

    Each turn moves the clock by :data:`TURN`, steps the emulator, then the link: no
    thread, no wait, and the same run every time.

    :param protocol_name: 'wmr' or 'rosarduino'
    :param emulator_options: more EmulatedArduino arguments (seed 7 unless given)
    :param fast: start from :data:`FAST` (False: the link's own defaults)
    :param link_options: more SerialLink arguments
    """

    def __init__(self, protocol_name: str = 'wmr', emulator_options: Optional[dict] = None,
                 fast: bool = True, **link_options) -> None:
        self.clock = ManualClock()
        options = {'seed': 7}
        options.update(emulator_options or {})
        self.emulator = EmulatedArduino(protocol_name=protocol_name, transport='memory',
                                        clock=self.clock, **options)
        self.samples: List[EncoderSample] = []
        self.states: List[LinkState] = []
        settings = dict(FAST) if fast else {}
        settings.update(link_options)
        self.link = SerialLink(self.emulator.url, protocol_name=protocol_name,
                               on_sample=self.samples.append, on_state=self.states.append,
                               clock=self.clock, open_port=self.emulator.open_port, **settings)
        self.emulator_running = False

    def plug_in(self) -> 'Rig':
        """Open the emulator's transport (the device is plugged in); returns self."""
        self.emulator.begin()
        self.emulator_running = True
        return self

    def turn(self) -> None:
        """Move the clock by one turn, then step the emulator and the link."""
        self.clock.advance(TURN)
        if self.emulator_running:
            self.emulator.step()
        self.link.step()

    def run(self, seconds: float, every: Optional[Callable[[], None]] = None) -> None:
        """
        Run for a while.

        :param seconds: how long [s of the clock]
        :param every: called before each turn
        """
        for _ in range(int(round(seconds / TURN))):
            if every is not None:
                every()
            self.turn()

    def run_until(self, condition: Callable[[], bool], timeout: float) -> bool:
        """
        Run until a condition holds, at most ``timeout``.

        :param condition: checked before each turn
        :param timeout: [s of the clock]
        :returns: whether it held
        """
        for _ in range(int(round(timeout / TURN))):
            if condition():
                return True
            self.turn()
        return condition()

    def up(self, timeout: float = 2.0) -> bool:
        """Run until the link is OK; returns whether it got there within ``timeout`` [s]."""
        return self.run_until(lambda: self.link.state == LinkState.OK, timeout)

    def drive(self, left: float, right: float, seconds: float) -> None:
        """Send wheel targets at 20 Hz for ``seconds``, as a cmd_vel subscriber would."""
        turns = int(round(0.05 / TURN))
        count = [0]

        def send() -> None:
            if count[0] % turns == 0:
                self.link.set_wheel_speeds(left, right)
            count[0] += 1

        self.run(seconds, send)

    def close(self) -> None:
        """Close the link and run until it has closed (its STOP answered or given up)."""
        self.link.close()
        closed = self.run_until(lambda: self.link.finished,
                                self.link.settings.stop_timeout + 0.1)
        assert closed, 'the link did not close within its stop_timeout'

    def __enter__(self) -> 'Rig':
        """Plug the emulator in."""
        return self.plug_in()

    def __exit__(self, *exc_info) -> None:
        """Close the link if it is still open, then the emulator."""
        if not self.link.finished:
            self.link.close()
            self.run_until(lambda: self.link.finished, self.link.settings.stop_timeout + 0.1)
        self.emulator.stop()
