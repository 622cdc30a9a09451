"""The LVDT panel meter's serial line, simulated on a pty.

The simulator owns the master side and keeps its own slave descriptor open (without it the
master reads EIO at once and no client could reconnect); the slave's path is published through a
symlink, replaced atomically, never guessed. A pty ignores baud rate: the simulator paces itself.
A disconnect closes the pty (clients read EOF or EIO) and a reconnect opens a new one and moves
the symlink to it.
"""

from __future__ import annotations

import contextlib
import fcntl
import logging
import os
import struct
import termios
import tty
from pathlib import Path

log = logging.getLogger(__name__)


class PtyPort:
    """A pty whose slave is published at `link`."""

    def __init__(self, link: str | Path) -> None:
        self.link = Path(link)
        self.master: int | None = None
        self.slave: int | None = None
        self.slave_name: str | None = None
        self.lines_sent = 0
        self.lines_dropped = 0
        self.bytes_written = 0  # on the present pty

    @property
    def connected(self) -> bool:
        return self.master is not None

    def open(self) -> None:
        master, slave = os.openpty()
        tty.setraw(slave)
        os.set_blocking(master, False)
        self.master, self.slave, self.slave_name = master, slave, os.ttyname(slave)
        self.bytes_written = 0
        tmp = self.link.with_name(f".{self.link.name}.{os.getpid()}")
        with contextlib.suppress(FileNotFoundError):
            tmp.unlink()
        os.symlink(self.slave_name, tmp)
        os.replace(tmp, self.link)
        log.info("panel meter on %s (published as %s)", self.slave_name, self.link)

    def write(self, data: bytes) -> bool:
        """Write bytes; with no reader the pty's buffer fills and the line is dropped, as a meter
        display simply moves on. True if the line went out whole."""
        if self.master is None:
            return False
        self._drain()
        try:
            n = os.write(self.master, data)
        except BlockingIOError:
            self.lines_dropped += 1
            return False
        except OSError as exc:
            log.warning("panel meter pty write failed: %s", exc)
            self.lines_dropped += 1
            return False
        self.bytes_written += n
        if n != len(data):
            self.lines_dropped += 1
            return False
        self.lines_sent += 1
        return True

    def pending(self) -> int:
        """Bytes written that no client has read yet (0 when not connected)."""
        if self.slave is None:
            return 0
        buf = fcntl.ioctl(self.slave, termios.FIONREAD, b"\0\0\0\0")
        return int(struct.unpack("i", buf)[0])

    def _drain(self) -> None:
        """Discard whatever a client wrote to the meter (it takes no commands)."""
        assert self.master is not None
        with contextlib.suppress(BlockingIOError, OSError):
            while os.read(self.master, 4096):
                pass

    def close(self) -> None:
        """Close the pty and withdraw the symlink (a client sees EOF / EIO)."""
        for fd in (self.master, self.slave):
            if fd is not None:
                with contextlib.suppress(OSError):
                    os.close(fd)
        self.master = self.slave = None
        with contextlib.suppress(FileNotFoundError):
            if self.link.is_symlink():
                self.link.unlink()
