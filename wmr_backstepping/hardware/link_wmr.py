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
from typing import List, Optional, Tuple

from wmr_backstepping.core.odometry import EncoderTracker
from wmr_backstepping.hardware import protocol
from wmr_backstepping.hardware.link_types import (
    EncoderSample, LinkLost, LinkSession, LinkState, PidGains, READ_TIMEOUT, SessionHost)
from wmr_backstepping.hardware.protocol import AckResult, StatusFlag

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
    parser: protocol.FrameParser = dataclasses.field(default_factory=protocol.FrameParser)
    replay_pid: Optional[PidGains] = None  # the gains to send once configured
    stop_seq: Optional[int] = None  # the STOP sent on close, awaiting its ACK
    stop_deadline: float = math.inf
    closed: bool = False

    def __post_init__(self) -> None:
        self.last_valid = self.start


class WmrSession(LinkSession):
    """
    Speaks the wmr protocol for a :class:`~wmr_backstepping.hardware.link.SerialLink`.

    The frame sequence and the encoder continuity (clock, counters, MCU
    resets) carry over a reconnect; the rest starts again with each connection.
    """

    def __init__(self, host: SessionHost) -> None:
        """Create the session of a link: no frame sent, no report seen yet."""
        super().__init__(host)
        self._tracker = EncoderTracker(counter_bits=self.settings.counter_bits)
        self._last_status = 0
        self._last_rx_errors: Optional[int] = None
        self._tx_seq = 0
        self._connection = _Connection(start=0.0, closed=True)

    def pid_message(self, gains: PidGains) -> protocol.SetPid:
        """
        Build the SET_PID message for ``gains`` (``ko`` is not used).

        :param gains: the gains
        :returns: the message
        """
        return protocol.SetPid(kp=gains.kp, ki=gains.ki, kd=gains.kd, kf=gains.kf)

    def _send(self, message: protocol.Message) -> int:
        seq = self._tx_seq
        self._tx_seq = (self._tx_seq + 1) & 0xFF
        self._host.write(protocol.encode(message, seq))
        return seq

    def connect(self, now: float) -> None:
        """
        Begin a connection: greet the MCU at the next step.

        :param now: the link's clock [s]
        """
        # Replay the PID gains after every (re)connect; drop stale commands.
        self._connection = _Connection(start=now, replay_pid=self._host.begin_connection())

    def begin_close(self, now: float) -> None:
        """
        Stop the motors (when the MCU ever answered) and wait for the STOP's ACK.

        :param now: the link's clock [s]
        """
        connection = self._connection
        if connection.handshake_done or connection.last_valid > connection.start:
            connection.stop_seq = self._send(protocol.Stop())
            connection.stop_deadline = now + self.settings.stop_timeout
        else:
            connection.closed = True

    def closed(self) -> bool:
        """Return whether the close is complete (the STOP answered, or given up on)."""
        return self._connection.closed

    def step(self, now: float, data: bytes) -> None:
        """
        Decode what arrived, then greet, configure and feed the watchdog as due.

        :param now: the link's clock [s]
        :param data: the bytes read since the last step
        :raises LinkLost: no valid frame for ``reconnect_timeout``, or the
            firmware speaks another protocol version
        """
        connection = self._connection
        if connection.stop_seq is not None:
            self._await_stop(now, data)
            return
        if connection.closed:
            return
        settings = self.settings
        if data:
            parser = connection.parser
            bad_before = parser.stats.bad_frames
            packets = parser.feed(data)
            bad = parser.stats.bad_frames - bad_before
            if bad:
                with self._host.counters() as counts:
                    counts.frames_bad += bad
                self._host.report_error(f'bad frame: {parser.last_error}')
            for packet in packets:
                self._handle(packet, now, connection)
        if not connection.handshake_done:
            if now - connection.hello_sent >= settings.handshake_timeout:
                self._send(protocol.Hello())
                connection.hello_sent = now
        else:
            if connection.configure:
                connection.configure = False
                self._send_config(protocol.SetConfig(
                    sample_period_ms=int(round(1000.0 / settings.sample_rate)),
                    watchdog_ms=int(round(1000.0 * settings.watchdog_timeout))), now, connection)
                if connection.replay_pid is not None:
                    self._send_pid(self.pid_message(connection.replay_pid), now, connection)
            self._send_commands(now, connection)
            if connection.config is not None and \
                    now - connection.config_sent >= settings.handshake_timeout:
                if connection.config_tries >= ACK_TRIES:
                    connection.config = None  # samples come at the firmware's own rate
                    self._host.report_error('no ACK for SET_CONFIG: samples at the firmware rate')
                else:
                    self._send_config(connection.config, now, connection, retry=True)
            if connection.pid is not None and \
                    now - connection.pid_sent >= settings.handshake_timeout:
                if connection.pid_tries >= ACK_TRIES:
                    connection.pid = None
                    self._host.pid_result('no ACK')
                else:
                    self._send_pid(connection.pid, now, connection, retry=True)
        silence = now - connection.last_valid
        if silence > settings.reconnect_timeout:
            raise LinkLost(f'no valid frame for {silence:.2f} s')
        if connection.handshake_done:
            last_report = connection.last_report or connection.start
            if now - last_report > settings.stale_timeout:
                self._host.set_state(LinkState.STALE)

    def next_event(self, now: float) -> float:
        """
        Return when the next HELLO or re-sent target is due.

        :param now: the link's clock [s]
        :returns: that time [s]
        """
        connection = self._connection
        if connection.closed or connection.stop_seq is not None:
            return now + READ_TIMEOUT
        if not connection.handshake_done:
            return connection.hello_sent + self.settings.handshake_timeout
        return connection.target_sent + self.settings.tx_period

    def _await_stop(self, now: float, data: bytes) -> None:
        connection = self._connection
        for packet in connection.parser.feed(data):
            message = packet.message
            if isinstance(message, protocol.Ack) and message.cmd_type == protocol.MsgType.STOP \
                    and message.cmd_seq == connection.stop_seq:
                connection.stop_seq = None
                connection.closed = True
                return
        if now >= connection.stop_deadline:
            self._host.report_error('no ACK for the stop sent on close')
            connection.stop_seq = None
            connection.closed = True

    def _send_commands(self, now: float, connection: _Connection) -> None:
        commands, dirty = self._host.take_commands()
        for command in commands:
            if isinstance(command, protocol.SetPid):
                self._send_pid(command, now, connection)
            else:
                self._send(command)
        target = self._host.current_target(now)
        if dirty or target != connection.sent_target \
                or now - connection.target_sent >= self.settings.tx_period:
            self._send(protocol.SetSpeed(left=target[0], right=target[1]))
            connection.sent_target = target
            connection.target_sent = now

    def _send_config(self, message: protocol.SetConfig, now: float,
                     connection: _Connection, retry: bool = False) -> None:
        # Samples wait for its answer (see _on_report); re-sent if none comes (see step).
        connection.config_tries = connection.config_tries + 1 if retry else 1
        connection.config = message
        connection.config_seq = self._send(message)
        connection.config_sent = now

    def _send_pid(self, message: protocol.SetPid, now: float,
                  connection: _Connection, retry: bool = False) -> None:
        # SET_PID is checked by its ACK: re-sent if none comes (see step).
        connection.pid_tries = connection.pid_tries + 1 if retry else 1
        connection.pid = message
        connection.pid_seq = self._send(message)
        connection.pid_sent = now
        self._host.pid_result('sent')

    def _handle(self, packet: protocol.Packet, now: float, connection: _Connection) -> None:
        host = self._host
        message = packet.message
        if int(packet.msg_type) & 0x80 == 0:
            with host.counters() as counts:
                counts.frames_bad += 1  # a host -> MCU frame: an echo or a loop-back
            host.report_error(f'unexpected {type(message).__name__} frame from the MCU')
            return
        gap = 0
        if connection.last_seq is not None:
            gap = (packet.seq - connection.last_seq - 1) & 0xFF
        connection.last_seq = packet.seq
        with host.counters() as counts:
            counts.frames_ok += 1
            counts.frames_dropped += gap
        connection.last_valid = now
        if isinstance(message, protocol.HelloReply):
            self._on_hello_reply(message, connection)
        elif isinstance(message, protocol.EncoderReport):
            self._on_report(packet.seq, gap, message, now, connection)
        elif isinstance(message, protocol.Ack):
            self._on_ack(message, connection)

    def _on_ack(self, message: protocol.Ack, connection: _Connection) -> None:
        host = self._host
        if connection.config is not None and \
                message.cmd_type == protocol.MsgType.SET_CONFIG and \
                message.cmd_seq == connection.config_seq:
            connection.config = None  # answered; refused: the firmware rate (error below)
        if connection.pid is not None and message.cmd_type == protocol.MsgType.SET_PID \
                and message.cmd_seq == connection.pid_seq:
            connection.pid = None
            host.pid_result('acknowledged' if message.result == AckResult.OK else
                            'refused: ' + (AckResult(message.result).name
                                           if message.result in AckResult._value2member_map_
                                           else f'code {message.result}'))
        if message.result != AckResult.OK:
            name = protocol.MsgType(message.cmd_type).name \
                if message.cmd_type in protocol.MESSAGE_CLASSES else hex(message.cmd_type)
            host.report_error(f'MCU refused {name}: {AckResult(message.result).name}'
                              if message.result in AckResult._value2member_map_
                              else f'MCU refused {name}: code {message.result}')

    def _on_hello_reply(self, reply: protocol.HelloReply, connection: _Connection) -> None:
        if reply.protocol_version != protocol.PROTOCOL_VERSION:
            raise LinkLost(f'firmware speaks protocol {reply.protocol_version}, '
                           f'this host speaks {protocol.PROTOCOL_VERSION}: reflash the firmware')
        board = protocol.Board(reply.board).name \
            if reply.board in protocol.Board._value2member_map_ else str(reply.board)
        known = self._host.identify(f'{reply.fw_major}.{reply.fw_minor} ({board})',
                                    reply.boot_id)
        if known is not None and known != reply.boot_id and not connection.restart_since_hello:
            connection.pending_restart = True
        connection.restart_since_hello = False
        if not connection.handshake_done:
            connection.handshake_done = True
            connection.configure = True
            self._host.reached_ok()
            self._host.set_state(LinkState.OK)

    def _on_report(self, seq: int, gap: int, report: protocol.EncoderReport, now: float,
                   connection: _Connection) -> None:
        host = self._host
        booting = bool(report.status & StatusFlag.BOOT)
        restart = connection.pending_restart or (
            booting and self._tracker.last is not None and not self._last_status & StatusFlag.BOOT)
        connection.pending_restart = False
        if booting and connection.handshake_done and now - connection.hello_sent > \
                self.settings.handshake_timeout:
            connection.handshake_done = False  # not greeted: the MCU rebooted, greet it again
        restarts_before = self._tracker.restarts
        time_s, left, right = self._tracker.update(
            report.time_us, report.left, report.right, restart=restart,
            zeroed_after=bool(report.status & StatusFlag.COUNTERS_ZEROED))
        restarted = self._tracker.restarts > restarts_before
        if restarted:
            connection.restart_since_hello = True
        self._last_status = report.status
        with host.counters() as counts:
            if restarted:
                counts.frames_dropped -= gap  # the sequence restarted: not a loss
                counts.mcu_resets += 1
            if self._last_rx_errors is not None:
                counts.mcu_rx_errors += (report.rx_errors - self._last_rx_errors) & 0xFF
        if restarted:
            gap = 0
            host.report_error('MCU reset detected; odometry continued')
        self._last_rx_errors = report.rx_errors
        connection.last_report = now
        if not connection.handshake_done or connection.configure or \
                connection.config is not None:
            # Tracked (for the continuity and reset detection), never handed on: no sample
            # before the firmware has answered HELLO with our version, and none at its
            # default rate before it has answered SET_CONFIG (not yet sent, or awaited).
            return
        host.set_state(LinkState.OK)
        host.deliver(EncoderSample(
            host_time=now, time=time_s, left=left, right=right, raw_time_us=report.time_us,
            raw_left=report.left, raw_right=report.right, seq=seq, status=report.status,
            epoch=self._tracker.restarts, gap=gap))
