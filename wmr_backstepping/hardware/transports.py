"""
Byte transports of the emulated Arduino: a pty (the serial device) or a TCP listener.

Both offer the same non-blocking interface to ``emulator``'s select() loop:
``listen``, ``close``, ``url``, ``fds``, ``on_readable`` and ``write``; a
write nobody reads is dropped, as a UART would drop it.
"""

import errno
import os
import pty
import socket
import tty
from typing import List, Optional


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
