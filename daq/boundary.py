"""The one error boundary of the command line: every failure reaches the user as one line.

`run_command` calls a command and turns what escapes it into an exit status and at most one line
on stderr, `daq: error: FILE: KEY: what is wrong, what was expected`:

- `InputError` (bad input, a refused output, a usage error): exit 2, its message;
- `CommandFaultError` (a fault stopped the command, data kept) or a `TransportError` that
  escaped (a device lost while in use): exit 3, its message; a transport that cannot be opened
  is told as an `InputError` by the code that opens it (nothing was acquired: exit 2);
- SIGINT (`KeyboardInterrupt`) or SIGTERM (`Terminated`): exit 130, `interrupted`;
- `BrokenPipeError` (stdout closed early by `head` or `less`): exit 0, no line;
- `MemoryError`: exit 2, not enough memory for the request;
- an `OSError` of a system call that names no file (stdout on a full device): exit 2;
- an `OSError` without an error number (a library's, such as HDF5's, that the code calling it
  should have told with its file) and any other exception, which is a bug: exit 1, `internal
  error`, the traceback with `-v`.

The line never carries a raw newline or control character (a hostile file name cannot forge a
second line). Standard output is flushed inside the boundary, so a full or closed stdout is
handled here and not by the interpreter at exit.
"""

from __future__ import annotations

import asyncio
import errno
import os
import signal
import sys
import traceback
from collections.abc import Callable
from types import FrameType
from typing import Any

from calib.errors import InputError
from drivers.connect import TransportError

EXIT_OK, EXIT_INTERNAL, EXIT_BAD_INPUT, EXIT_FAULT, EXIT_INTERRUPTED = 0, 1, 2, 3, 130


class CommandFaultError(RuntimeError):
    """A fault of the rig or the environment stopped the command; what was acquired is kept."""


class Terminated(KeyboardInterrupt):
    """SIGTERM, raised in the main thread like SIGINT's KeyboardInterrupt."""


class SignalStop:
    """SIGINT and SIGTERM cancel the task of a command's asyncio main coroutine (`install`,
    called inside it), so that its `finally` blocks run on the loop; `interruption()` is what the
    command then raises to this boundary: Terminated for SIGTERM, KeyboardInterrupt for SIGINT,
    whichever came first."""

    def __init__(self, signals: tuple[int, ...] = (signal.SIGINT, signal.SIGTERM)) -> None:
        self.signals = signals
        self.received: list[int] = []

    def install(self) -> asyncio.Task[Any]:
        """Handle the signals on the running loop; returns the task they cancel."""
        loop = asyncio.get_running_loop()
        task = asyncio.current_task()
        assert task is not None
        for sig in self.signals:
            loop.add_signal_handler(sig, lambda s=sig: (self.received.append(s), task.cancel()))
        return task

    def interruption(self) -> KeyboardInterrupt:
        return Terminated() if self.received[:1] == [signal.SIGTERM] else KeyboardInterrupt()


def one_line(text: str) -> str:
    """`text` with control characters escaped, so that it prints as exactly one line."""
    return "".join(c if c.isprintable() or c == " " else repr(c)[1:-1] for c in text)


def emit(message: str) -> None:
    """Print `daq: error: MESSAGE` on stderr as one line (stderr failures are ignored)."""
    try:
        sys.stderr.write(f"daq: error: {one_line(message)}\n")
        sys.stderr.flush()
    except (OSError, ValueError):
        pass


def _silence_stdout() -> None:
    """Point stdout at /dev/null so that the interpreter's final flush cannot fail again."""
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        os.close(devnull)
    except (OSError, ValueError):
        pass


def _on_sigterm(signum: int, frame: FrameType | None) -> None:
    raise Terminated()


def install_sigterm() -> None:
    """SIGTERM interrupts the command the way SIGINT does (exit status 130, data kept); and an
    interruption that lands where Python cannot raise it is kept (`raise_if_interrupted`)."""
    signal.signal(signal.SIGTERM, _on_sigterm)
    sys.unraisablehook = _keep_interruptions


# Interruptions (SIGINT's KeyboardInterrupt, SIGTERM's Terminated) raised where Python can only
# ignore them - in a weak reference's callback or a destructor (h5py's objects have both) - would
# otherwise be lost, the command going on as if no signal had come. They are kept here, and
# raised again at the next point that asks (`raise_if_interrupted`: before a file is renamed into
# place, and when the command returns).
_kept: list[BaseException] = []
_default_unraisablehook = sys.unraisablehook


def _keep_interruptions(unraisable: sys.UnraisableHookArgs) -> None:
    exc_type = unraisable.exc_type
    if exc_type is not None and issubclass(exc_type, KeyboardInterrupt):
        _kept.append(unraisable.exc_value or exc_type())
        return
    _default_unraisablehook(unraisable)


def raise_if_interrupted() -> None:
    """Raise the interruption that was kept (see `_keep_interruptions`), if any."""
    if _kept:
        exc = _kept.pop(0)
        _kept.clear()
        raise exc


def run_command(call: Callable[[], int], *, verbose: int = 0) -> int:
    """Run `call` inside the boundary; returns the exit status (see the module's table)."""
    try:
        try:
            status = int(call())
            raise_if_interrupted()  # a signal that came where it could not be raised
        finally:
            sys.stdout.flush()
        return status
    except InputError as exc:
        _trace(verbose)
        emit(str(exc))
        return EXIT_BAD_INPUT
    except (CommandFaultError, TransportError) as exc:
        _trace(verbose)
        emit(str(exc))
        return EXIT_FAULT
    except Terminated:
        emit("terminated (SIGTERM)")
        return EXIT_INTERRUPTED
    except KeyboardInterrupt:
        emit("interrupted")
        return EXIT_INTERRUPTED
    except BrokenPipeError:
        _silence_stdout()
        return EXIT_OK
    except MemoryError:
        emit("not enough memory for this request; ask for fewer postures or samples")
        return EXIT_BAD_INPUT
    except OSError as exc:
        if exc.errno is None and exc.filename is None:  # not a system call's: a library's
            return _internal(exc, verbose)
        _trace(verbose)
        if exc.errno == errno.EPIPE:
            _silence_stdout()
            return EXIT_OK
        if exc.filename is None:
            _silence_stdout()
            emit(f"standard output: cannot write: {exc.strerror or exc}")
        else:  # a file the command read or wrote
            emit(f"{exc.filename}: {exc.strerror or exc}")
        return EXIT_BAD_INPUT
    except Exception as exc:
        return _internal(exc, verbose)


def _internal(exc: BaseException, verbose: int) -> int:
    emit(
        f"internal error ({type(exc).__name__}: {exc}); "
        "please report it with the output of the same command run with -v"
    )
    if verbose:
        traceback.print_exc()
    return EXIT_INTERNAL


def _trace(verbose: int) -> None:
    if verbose > 1:
        traceback.print_exc()
