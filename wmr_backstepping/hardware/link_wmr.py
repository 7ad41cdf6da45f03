"""
The wmr protocol's side of the serial link (ours, ``docs/serial_protocol.md``).

:class:`WmrSession` greets the MCU with HELLO until it answers, configures
its sample period, watchdog and PID gains (checked by their ACK), keeps the watchdog fed with
the link's wheel targets, turns encoder reports into continuous samples (across
clock and counter wrap and MCU resets; none is handed on before HELLO and
SET_CONFIG are answered), watches the ACKs and, when the link closes, stops the motors and
waits for the STOP's ACK.
"""

import dataclasses
import math
import time
from typing import List, Optional, Tuple, TYPE_CHECKING

import serial

from wmr_backstepping.core.odometry import EncoderTracker
from wmr_backstepping.hardware import protocol
from wmr_backstepping.hardware.link_types import (
    EncoderSample, LinkLost, LinkSession, LinkState, PidGains)
from wmr_backstepping.hardware.protocol import AckResult, StatusFlag

if TYPE_CHECKING:  # link imports this module: no import at run time
    from wmr_backstepping.hardware.link import SerialLink

#: SET_PID and SET_CONFIG are sent this many times at most (each ``handshake_timeout``
#: without their ACK).
ACK_TRIES = 3


@dataclasses.dataclass
class _Connection:
    """State of one connection (a reconnect starts a new one)."""

    start: float
    hello_sent: float = -math.inf
    handshake_done: bool = False
    configure: bool = False
    config: Optional[protocol.SetConfig] = None  # SET_CONFIG awaiting its answer
    config_seq: int = -1
    config_sent: float = -math.inf
    config_tries: int = 0
    last_valid: float = dataclasses.field(default=0.0)
    last_report: Optional[float] = None
    last_seq: Optional[int] = None
    pending_restart: bool = False
    restart_since_hello: bool = False
    sent_target: Optional[Tuple[int, int]] = None
    target_sent: float = -math.inf
    acks: List[Tuple[int, int]] = dataclasses.field(default_factory=list)
    pid: Optional[protocol.SetPid] = None  # SET_PID awaiting its ACK
    pid_seq: int = -1
    pid_sent: float = -math.inf
    pid_tries: int = 0

    def __post_init__(self) -> None:
        self.last_valid = self.start


class WmrSession(LinkSession):
    """
    Speaks the wmr protocol for a :class:`~wmr_backstepping.hardware.link.SerialLink`.

    The frame sequence and the encoder continuity (clock, counters, MCU
    resets) carry over a reconnect; the rest starts again with each connection.
    """

    def __init__(self, link: 'SerialLink') -> None:
        """Create the session of ``link``: no frame sent, no report seen yet."""
        super().__init__(link)
        self._tracker = EncoderTracker(counter_bits=link.counter_bits)
        self._last_status = 0
        self._last_rx_errors: Optional[int] = None
        self._tx_seq = 0

    def pid_message(self, gains: PidGains) -> protocol.SetPid:
        """
        Build the SET_PID message for ``gains`` (``ko`` is not used).

        :param gains: the gains
        :returns: the message
        """
        return protocol.SetPid(kp=gains.kp, ki=gains.ki, kd=gains.kd, kf=gains.kf)

    def _send(self, port: serial.SerialBase, message: protocol.Message) -> int:
        seq = self._tx_seq
        self._tx_seq = (self._tx_seq + 1) & 0xFF
        self._link._write(port, protocol.encode(message, seq))
        return seq

    def serve(self, port: serial.SerialBase) -> None:
        """
        Handshake, then configure, feed the watchdog and decode reports until closed.

        :param port: the port the link opened
        :raises LinkLost: no valid frame for ``reconnect_timeout``, or the
            firmware speaks another protocol version
        """
        link = self._link
        parser = protocol.FrameParser()
        connection = _Connection(start=time.monotonic())
        # Replay the PID gains after every (re)connect; drop stale commands.
        pid = link._begin_session()
        while True:
            now = time.monotonic()
            if link._closing.is_set():
                if connection.handshake_done or connection.last_valid > connection.start:
                    self._stop_on_close(port, parser)
                return
            data = link._read(port)
            now = time.monotonic()
            if data:
                bad_before = parser.stats.bad_frames
                packets = parser.feed(data)
                bad = parser.stats.bad_frames - bad_before
                if bad:
                    link._count('_frames_bad', bad)
                    link._error(f'bad frame: {parser.last_error}')
                for packet in packets:
                    self._handle(packet, now, connection)
            if not connection.handshake_done:
                if now - connection.hello_sent >= link.handshake_timeout:
                    self._send(port, protocol.Hello())
                    connection.hello_sent = now
            else:
                if connection.configure:
                    connection.configure = False
                    self._send_config(port, protocol.SetConfig(
                        sample_period_ms=int(round(1000.0 / link.sample_rate)),
                        watchdog_ms=int(round(1000.0 * link.watchdog_timeout))), now, connection)
                    if pid is not None:
                        self._send_pid(port, self.pid_message(pid), now, connection)
                self._send_commands(port, now, connection)
                if connection.config is not None and \
                        now - connection.config_sent >= link.handshake_timeout:
                    if connection.config_tries >= ACK_TRIES:
                        connection.config = None  # samples come at the firmware's own rate
                        link._error('no ACK for SET_CONFIG: samples at the firmware rate')
                    else:
                        self._send_config(port, connection.config, now, connection,
                                          retry=True)
                if connection.pid is not None and \
                        now - connection.pid_sent >= link.handshake_timeout:
                    if connection.pid_tries >= ACK_TRIES:
                        connection.pid = None
                        link._pid_result('no ACK')
                    else:
                        self._send_pid(port, connection.pid, now, connection, retry=True)
            silence = now - connection.last_valid
            if silence > link.reconnect_timeout:
                raise LinkLost(f'no valid frame for {silence:.2f} s')
            if connection.handshake_done:
                last_report = connection.last_report or connection.start
                if now - last_report > link.stale_timeout:
                    link._set_state(LinkState.STALE)

    def _send_commands(self, port: serial.SerialBase, now: float,
                       connection: _Connection) -> None:
        link = self._link
        commands, dirty = link._take_commands()
        for command in commands:
            if isinstance(command, protocol.SetPid):
                self._send_pid(port, command, now, connection)
            else:
                self._send(port, command)
        target = link._current_target(now)
        if dirty or target != connection.sent_target \
                or now - connection.target_sent >= link.tx_period:
            self._send(port, protocol.SetSpeed(left=target[0], right=target[1]))
            connection.sent_target = target
            connection.target_sent = now

    def _send_config(self, port: serial.SerialBase, message: protocol.SetConfig, now: float,
                     connection: _Connection, retry: bool = False) -> None:
        # Samples wait for its answer (see _on_report); re-sent if none comes (see serve).
        connection.config_tries = connection.config_tries + 1 if retry else 1
        connection.config = message
        connection.config_seq = self._send(port, message)
        connection.config_sent = now

    def _send_pid(self, port: serial.SerialBase, message: protocol.SetPid, now: float,
                  connection: _Connection, retry: bool = False) -> None:
        # SET_PID is checked by its ACK: re-sent if none comes (see serve).
        connection.pid_tries = connection.pid_tries + 1 if retry else 1
        connection.pid = message
        connection.pid_seq = self._send(port, message)
        connection.pid_sent = now
        self._link._pid_result('sent')

    def _handle(self, packet: protocol.Packet, now: float, connection: _Connection) -> None:
        link = self._link
        message = packet.message
        if int(packet.msg_type) & 0x80 == 0:
            link._count('_frames_bad')  # a host -> MCU frame: an echo or a loop-back
            link._error(f'unexpected {type(message).__name__} frame from the MCU')
            return
        gap = 0
        if connection.last_seq is not None:
            gap = (packet.seq - connection.last_seq - 1) & 0xFF
        connection.last_seq = packet.seq
        with link._lock:
            link._frames_ok += 1
            link._frames_dropped += gap
        connection.last_valid = now
        if isinstance(message, protocol.HelloReply):
            self._on_hello_reply(message, connection)
        elif isinstance(message, protocol.EncoderReport):
            self._on_report(packet.seq, gap, message, now, connection)
        elif isinstance(message, protocol.Ack):
            connection.acks.append((message.cmd_type, message.cmd_seq))
            if connection.config is not None and \
                    message.cmd_type == protocol.MsgType.SET_CONFIG and \
                    message.cmd_seq == connection.config_seq:
                connection.config = None  # answered; refused: the firmware rate (error below)
            if connection.pid is not None and message.cmd_type == protocol.MsgType.SET_PID \
                    and message.cmd_seq == connection.pid_seq:
                connection.pid = None
                link._pid_result('acknowledged' if message.result == AckResult.OK else
                                 'refused: ' + (AckResult(message.result).name
                                                if message.result in AckResult._value2member_map_
                                                else f'code {message.result}'))
            if message.result != AckResult.OK:
                name = protocol.MsgType(message.cmd_type).name \
                    if message.cmd_type in protocol.MESSAGE_CLASSES else hex(message.cmd_type)
                link._error(f'MCU refused {name}: {AckResult(message.result).name}'
                            if message.result in AckResult._value2member_map_
                            else f'MCU refused {name}: code {message.result}')

    def _on_hello_reply(self, reply: protocol.HelloReply, connection: _Connection) -> None:
        link = self._link
        if reply.protocol_version != protocol.PROTOCOL_VERSION:
            raise LinkLost(f'firmware speaks protocol {reply.protocol_version}, '
                           f'this host speaks {protocol.PROTOCOL_VERSION}: reflash the firmware')
        board = protocol.Board(reply.board).name \
            if reply.board in protocol.Board._value2member_map_ else str(reply.board)
        with link._lock:
            known = link._boot_id
            link._boot_id = reply.boot_id
            link._firmware = f'{reply.fw_major}.{reply.fw_minor} ({board})'
        if known is not None and known != reply.boot_id and not connection.restart_since_hello:
            connection.pending_restart = True
        connection.restart_since_hello = False
        if not connection.handshake_done:
            connection.handshake_done = True
            connection.configure = True
            link._reached_ok = True
            link._set_state(LinkState.OK)

    def _on_report(self, seq: int, gap: int, report: protocol.EncoderReport, now: float,
                   connection: _Connection) -> None:
        link = self._link
        booting = bool(report.status & StatusFlag.BOOT)
        restart = connection.pending_restart or (
            booting and self._tracker.last is not None and not self._last_status & StatusFlag.BOOT)
        connection.pending_restart = False
        if booting and connection.handshake_done and now - connection.hello_sent > \
                link.handshake_timeout:
            connection.handshake_done = False  # not greeted: the MCU rebooted, greet it again
        restarts_before = self._tracker.restarts
        time_s, left, right = self._tracker.update(
            report.time_us, report.left, report.right, restart=restart,
            zeroed_after=bool(report.status & StatusFlag.COUNTERS_ZEROED))
        restarted = self._tracker.restarts > restarts_before
        if restarted:
            connection.restart_since_hello = True
            with link._lock:
                link._frames_dropped -= gap  # the sequence restarted: not a loss
            gap = 0
        self._last_status = report.status
        with link._lock:
            if restarted:
                link._mcu_resets += 1
                link._last_error = 'MCU reset detected; odometry continued'
            if self._last_rx_errors is not None:
                link._mcu_rx_errors += (report.rx_errors - self._last_rx_errors) & 0xFF
            self._last_rx_errors = report.rx_errors
        connection.last_report = now
        if not connection.handshake_done or connection.configure or \
                connection.config is not None:
            # Tracked (for the continuity and reset detection), never handed on: no sample
            # before the firmware has answered HELLO with our version, and none at its
            # default rate before it has answered SET_CONFIG (not yet sent, or awaited).
            return
        link._set_state(LinkState.OK)
        link._deliver(EncoderSample(
            host_time=now, time=time_s, left=left, right=right, raw_time_us=report.time_us,
            raw_left=report.left, raw_right=report.right, seq=seq, status=report.status,
            epoch=self._tracker.restarts, gap=gap))

    def _stop_on_close(self, port: serial.SerialBase, parser: protocol.FrameParser) -> None:
        link = self._link
        try:
            seq = self._send(port, protocol.Stop())
            deadline = time.monotonic() + link.stop_timeout
            while time.monotonic() < deadline:
                for packet in parser.feed(link._read(port)):
                    message = packet.message
                    if isinstance(message, protocol.Ack) \
                            and message.cmd_type == protocol.MsgType.STOP \
                            and message.cmd_seq == seq:
                        return
            link._error('no ACK for the stop sent on close')
        except (serial.SerialException, OSError) as error:
            link._error(f'stop on close failed: {error}')
