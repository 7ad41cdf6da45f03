"""
Byte transports of the emulated Arduino: a pty (the serial device), a TCP listener, or memory.

All offer the same non-blocking interface to ``emulator``: ``listen``, ``close``, ``url``,
``fds`` (what a waiting thread selects on) and ``receive`` (what the host wrote, without
waiting), and ``write``; a write nobody reads is dropped, as a UART would drop it. The
memory transport has no descriptor: its host side is a pyserial-like port
(:meth:`MemoryTransport.open_port`) for a link stepped on the same clock, so that a test
runs the link and the emulator turn by turn, with no thread and no wait.
"""

import errno
import os
import pty
import select
import socket
import tty
from typing import List, Optional

import serial


def _receive(transport) -> bytes:
    # What select() finds readable now, without waiting (pty and TCP).
    fds = transport.fds()
    if not fds:
        return b''
    try:
        readable, _, _ = select.select(fds, [], [], 0.0)
    except (OSError, ValueError):
        return b''
    data = b''
    for fd in readable:
        if fd in transport.fds():  # an accept may have replaced the client
            try:
                data += transport.on_readable(fd)
            except OSError:
                pass
    return data


class PtyTransport:
    """A pty whose slave is the emulated serial device, optionally behind a symlink."""

    def __init__(self, link_path: Optional[str]) -> None:
        """
        Configure (nothing is opened until :meth:`listen`).

        :param link_path: a symlink path kept pointing at the current slave, or None
        """
        self.link_path = link_path
        self.master: Optional[int] = None
        self.slave: Optional[int] = None
        self.slave_name = ''

    @property
    def url(self) -> str:
        """Return the path the host opens: the symlink, else the slave device."""
        return self.link_path or self.slave_name

    def listen(self) -> None:
        """Open a raw pty and point the symlink (if any) at its slave."""
        master, slave = pty.openpty()
        # Raw now, before any host opens it: no echo of our output back to us.
        tty.setraw(slave)
        os.set_blocking(master, False)
        self.master, self.slave = master, slave
        self.slave_name = os.ttyname(slave)
        if self.link_path:
            temporary = f'{self.link_path}.{os.getpid()}.tmp'
            if os.path.lexists(temporary):
                os.unlink(temporary)
            os.symlink(self.slave_name, temporary)
            os.replace(temporary, self.link_path)

    def close(self) -> None:
        """Close the pty and remove the symlink if it still points at it."""
        if self.link_path and os.path.islink(self.link_path) \
                and os.readlink(self.link_path) == self.slave_name:
            os.unlink(self.link_path)
        for fd in (self.master, self.slave):
            if fd is not None:
                os.close(fd)
        self.master = self.slave = None

    def fds(self) -> List[int]:
        """Return the descriptors to wait on: the master, if open."""
        return [] if self.master is None else [self.master]

    def on_readable(self, fd: int) -> bytes:
        """
        Read what the host wrote.

        :param fd: a descriptor from :meth:`fds` that select() found readable
        :returns: the bytes, or b'' when there were none (no slave open)
        """
        try:
            return os.read(fd, 4096)
        except BlockingIOError:
            return b''
        except OSError as error:
            if error.errno == errno.EIO:  # no slave open: nothing to read
                return b''
            raise

    def receive(self) -> bytes:
        """Return what the host wrote, without waiting (b'' when nothing)."""
        return _receive(self)

    def write(self, data: bytes) -> bool:
        """
        Write to the host without blocking.

        :param data: the bytes
        :returns: whether all of them went out (False: dropped, as by a UART)
        """
        if self.master is None:
            return False
        try:
            return os.write(self.master, data) == len(data)
        except (BlockingIOError, OSError):
            return False  # nobody reading: a UART would drop it too


class TcpTransport:
    """A TCP listener on 127.0.0.1 serving one client at a time (the newest)."""

    def __init__(self, host: str, port: int) -> None:
        """
        Configure (nothing is opened until :meth:`listen`).

        :param host: the address to listen on (loopback)
        :param port: the port; 0 picks a free one
        """
        self.host = host
        self.port = port
        self.listener: Optional[socket.socket] = None
        self.client: Optional[socket.socket] = None

    @property
    def url(self) -> str:
        """Return the ``socket://host:port`` address the host opens."""
        return f'socket://{self.host}:{self.port}'

    def listen(self) -> None:
        """Bind the listening socket; a port of 0 becomes the one picked."""
        listener = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        listener.bind((self.host, self.port))
        listener.listen(1)
        listener.setblocking(False)
        self.port = listener.getsockname()[1]
        self.listener = listener

    def close(self) -> None:
        """Drop the client and close the listener."""
        self._drop_client()
        if self.listener is not None:
            self.listener.close()
            self.listener = None

    def _drop_client(self) -> None:
        if self.client is not None:
            try:
                self.client.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass
            self.client.close()
            self.client = None

    def fds(self) -> List[int]:
        """Return the descriptors to wait on: the listener and the client, if open."""
        fds = [] if self.listener is None else [self.listener.fileno()]
        if self.client is not None:
            fds.append(self.client.fileno())
        return fds

    def on_readable(self, fd: int) -> bytes:
        """
        Accept a new client (replacing the old one), or read from the client.

        :param fd: a descriptor from :meth:`fds` that select() found readable
        :returns: the bytes read, or b'' (a new client, nothing there, or it left)
        """
        if self.listener is not None and fd == self.listener.fileno():
            try:
                client, _ = self.listener.accept()
            except OSError:
                return b''
            self._drop_client()
            client.setblocking(False)
            client.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            self.client = client
            return b''
        if self.client is None or fd != self.client.fileno():
            return b''
        try:
            data = self.client.recv(4096)
        except BlockingIOError:
            return b''
        except OSError:
            data = b''
        if not data:
            self._drop_client()
        return data

    def receive(self) -> bytes:
        """Return what the client sent, accepting a new one, without waiting."""
        return _receive(self)

    def write(self, data: bytes) -> bool:
        """
        Send to the client without blocking.

        :param data: the bytes
        :returns: whether all of them went out (False: no client, or it is not reading)
        """
        if self.client is None:
            return False
        try:
            return self.client.send(data) == len(data)
        except (BlockingIOError, OSError):
            return False


class _Wire:
    """One connection of the memory transport: the bytes in flight each way."""

    def __init__(self) -> None:
        self.to_device = bytearray()
        self.to_host = bytearray()
        self.device_open = True
        self.host: Optional['MemoryPort'] = None


class MemoryPort:
    """
    The host's end of a :class:`MemoryTransport`, as a pyserial port that never blocks.

    Reads return what is there; when the device side closes, reads and writes raise
    ``serial.SerialException``, as pyserial does when a device goes away.
    """

    def __init__(self, wire: _Wire) -> None:
        self._wire = wire
        self.is_open = True

    def _check(self) -> None:
        if not self.is_open:
            raise serial.PortNotOpenError()
        if not self._wire.device_open or self._wire.host is not self:
            raise serial.SerialException('device disconnected')

    def read(self, size: int = 1) -> bytes:
        """Return up to ``size`` bytes the device sent, without waiting."""
        self._check()
        data = bytes(self._wire.to_host[:size])
        del self._wire.to_host[:size]
        return data

    def write(self, data: bytes) -> int:
        """Send bytes to the device."""
        self._check()
        self._wire.to_device += data
        return len(data)

    def reset_input_buffer(self) -> None:
        """Drop what the device sent and nobody read."""
        self._wire.to_host.clear()

    def close(self) -> None:
        """Close this end."""
        self.is_open = False
        if self._wire.host is self:
            self._wire.host = None


class MemoryTransport:
    """
    Bytes between the emulator and a link in the same thread, on the same clock.

    :param name: what the url says (``memory://<name>``)
    """

    def __init__(self, name: str = 'emulated') -> None:
        self.name = name
        self._wire: Optional[_Wire] = None

    @property
    def url(self) -> str:
        """Return the ``memory://`` name (the host opens it with :meth:`open_port`)."""
        return f'memory://{self.name}'

    def listen(self) -> None:
        """Accept a host from now on (a fresh connection)."""
        self._wire = _Wire()

    def close(self) -> None:
        """Drop the connection: the host's port fails from its next read or write."""
        if self._wire is not None:
            self._wire.device_open = False
        self._wire = None

    def open_port(self) -> MemoryPort:
        """
        Open the host's end (a newer one replaces an older one, as a TCP client does).

        :returns: the port
        :raises serial.SerialException: while the transport is closed, as for a device
            that is not plugged in
        """
        if self._wire is None:
            raise serial.SerialException(f'could not open port {self.url}: not listening')
        port = MemoryPort(self._wire)
        self._wire.host = port
        return port

    def fds(self) -> List[int]:
        """Return no descriptor: a memory transport is stepped, never waited on."""
        return []

    def receive(self) -> bytes:
        """Return what the host wrote (b'' when nothing or not connected)."""
        if self._wire is None:
            return b''
        data = bytes(self._wire.to_device)
        self._wire.to_device.clear()
        return data

    def write(self, data: bytes) -> bool:
        """
        Send to the host.

        :param data: the bytes
        :returns: whether a host got them (False: none connected, dropped as by a UART)
        """
        if self._wire is None or self._wire.host is None:
            return False
        self._wire.to_host += data
        return True
