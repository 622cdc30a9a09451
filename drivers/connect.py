"""Opening a transport within bounds: a deadline in clock time, a counted number of attempts with
growing pauses between them, one warning per retry, and an answer to cancellation at once.

`open_with_retries` runs the attempts; `call_in_thread` runs one blocking library call (a python-can
bus constructor) in an explicit, named daemon thread that is abandoned - not waited for - when
the deadline passes or the caller is cancelled: the event loop, `asyncio.run`'s shutdown and the
interpreter's exit never wait for it (the default executor would make each of them wait). What
such a thread opens after it was abandoned is closed by the thread itself. `socketcand_greeting`
checks, with a socket timeout, that a socketcand server answers `< hi >` before python-can's
client (which retries `connect` in a busy loop for 10 s and then waits for the greeting without
any timeout) is let near it.

Not bounded here: a python-can call abandoned while it still runs keeps its thread busy until
the library gives up by itself (for the socketcand client, 10 s at most).
"""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import logging
import math
import socket
import threading
from collections.abc import Awaitable, Callable
from typing import TypeVar

from drivers.clock import Clock
from drivers.stepped import holding

log = logging.getLogger(__name__)

T = TypeVar("T")


class TransportError(RuntimeError):
    """A transport could not be opened or used; the message names the transport and its
    endpoint in the terms of the rig file."""


class ConnectError(TransportError):
    """A transport could not be opened: the endpoint is unreachable, refuses, does not answer
    within the timeout, or is misconfigured. Raised after the last attempt.

    subject: the transport ("CAN transport 'can'"); endpoint: where it points, in the rig file's
    terms ("socketcand at 127.0.0.1:29536 (channel can0)"); reason: what went wrong, with the
    number of attempts and the time they took.
    """

    def __init__(self, subject: str, endpoint: str, reason: str) -> None:
        self.subject, self.endpoint, self.reason = subject, endpoint, reason
        super().__init__(f"{subject}: cannot open {endpoint}: {reason}")


class PermanentError(Exception):
    """An attempt failed in a way that retrying cannot mend (a misconfiguration)."""


@dataclasses.dataclass(frozen=True)
class RetryPolicy:
    """timeout: clock seconds for the whole open, every attempt and pause included; attempts: how
    many tries at most; backoff: the first pause (clock s), doubled after each retry up to
    max_backoff."""

    timeout: float = 3.0
    attempts: int = 4
    backoff: float = 0.2
    max_backoff: float = 1.0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.timeout) and self.timeout > 0):
            raise ValueError(f"timeout: got {self.timeout!r}, expected a finite number > 0 (s)")
        if isinstance(self.attempts, bool) or not isinstance(self.attempts, int):
            raise ValueError(f"attempts: got {self.attempts!r}, expected an integer >= 1")
        if self.attempts < 1:
            raise ValueError(f"attempts: got {self.attempts!r}, expected an integer >= 1")
        if not (math.isfinite(self.backoff) and self.backoff >= 0):
            raise ValueError(f"backoff: got {self.backoff!r}, expected a finite number >= 0 (s)")


def describe_error(exc: BaseException) -> str:
    """An exception in a person's terms, not Python's."""
    if isinstance(exc, ConnectionRefusedError):
        return "connection refused (nothing listens there)"
    if isinstance(exc, socket.gaierror):
        return "unknown host"
    if isinstance(exc, TimeoutError):
        return str(exc) if str(exc) else "no answer in time"
    if isinstance(exc, OSError) and exc.strerror:
        return exc.strerror[0].lower() + exc.strerror[1:]
    text = str(exc) or type(exc).__name__
    return text


async def open_with_retries(
    attempt: Callable[[float], Awaitable[T]],
    *,
    subject: str,
    endpoint: str,
    clock: Clock,
    policy: RetryPolicy,
) -> T:
    """Call `attempt(remaining_clock_seconds)` until it returns, the attempts are used up or the
    deadline passes; raise ConnectError(subject, endpoint, "REASON; N attempts in S s") then.

    An attempt raises OSError, TimeoutError or any other Exception to be retried, or
    PermanentError to stop at once. Cancellation is not caught: it ends the open at once.
    """
    start = clock.now()
    deadline = start + policy.timeout
    pause = policy.backoff
    reason = "no attempt made"
    n = 0
    for n in range(1, policy.attempts + 1):
        remaining = deadline - clock.now()
        if remaining <= 0:
            n -= 1
            break
        try:
            return await attempt(remaining)
        except PermanentError as exc:
            raise ConnectError(subject, endpoint, describe_error(exc.__cause__ or exc)) from None
        except Exception as exc:  # every failure of an attempt is retried or reported
            reason = describe_error(exc)
        left = deadline - clock.now()
        if n == policy.attempts or left <= 0:
            break
        wait = min(pause, left)
        log.warning(
            "%s: cannot open %s: %s; attempt %d of %d, next in %.2f s",
            subject,
            endpoint,
            reason,
            n,
            policy.attempts,
            wait,
        )
        await clock.sleep(wait)
        pause = min(pause * 2.0, policy.max_backoff)
    spent = clock.now() - start
    tries = f"{n} attempt{'s' if n != 1 else ''} in {spent:.1f} s"
    raise ConnectError(subject, endpoint, f"{reason}; {tries}") from None


async def call_in_thread(
    fn: Callable[[], T],
    *,
    name: str,
    timeout: float,
    discard: Callable[[T], None],
) -> T:
    """fn() in a new daemon thread called `name`; its result within `timeout` wall seconds, else
    TimeoutError. On timeout or cancellation the thread is abandoned at once; if fn returns
    later, `discard(result)` is called (in that thread) to undo it. On a stepped loop the loop's
    time follows real time while the thread runs (`drivers.stepped.holding`)."""
    loop = asyncio.get_running_loop()
    fut: asyncio.Future[T] = loop.create_future()
    lock = threading.Lock()
    abandoned = False

    def deliver(result: T | None, exc: BaseException | None) -> None:  # in the loop's thread
        if fut.done():
            if exc is None:
                discard(result)  # type: ignore[arg-type]
            return
        if exc is not None:
            fut.set_exception(exc)
        else:
            fut.set_result(result)  # type: ignore[arg-type]

    def run() -> None:
        result: T | None = None
        error: BaseException | None = None
        try:
            result = fn()
        except BaseException as exc:  # handed to the waiting coroutine, never swallowed
            error = exc
        with lock:
            gone = abandoned
        if not gone:
            try:
                loop.call_soon_threadsafe(deliver, result, error)
                return
            except RuntimeError:  # the loop is closed: nobody waits any more
                pass
        if error is None:
            discard(result)  # type: ignore[arg-type]

    threading.Thread(target=run, name=name, daemon=True).start()
    try:
        with holding(loop):  # on simulated time, the wait is in real time
            return await asyncio.wait_for(fut, timeout)
    finally:
        if not fut.done() or fut.cancelled():
            with lock:
                abandoned = True


async def socketcand_greeting(host: str, port: int, timeout: float) -> None:
    """Connect to a socketcand server and wait up to `timeout` wall seconds for its `< hi >`;
    then close. Raises OSError (refused, unreachable), TimeoutError (a peer that accepts and says
    nothing) or PermanentError (a peer that speaks something else)."""
    reader, writer = await asyncio.wait_for(asyncio.open_connection(host, port), timeout)
    try:
        try:
            greeting = await asyncio.wait_for(reader.readuntil(b">"), timeout)
        except TimeoutError:
            raise TimeoutError(
                f"accepted the connection but sent no socketcand greeting within {timeout:.1f} s"
            ) from None
        except asyncio.IncompleteReadError as exc:
            raise ConnectionResetError(
                f"closed the connection after {exc.partial!r} without a socketcand greeting"
            ) from None
        except asyncio.LimitOverrunError:
            greeting = b"(a long stream without '>')"
        if greeting.strip() != b"< hi >":
            raise PermanentError(f"answered {greeting[:40]!r}, which is not a socketcand greeting")
    finally:
        writer.close()
        with contextlib.suppress(OSError, TimeoutError):
            await asyncio.wait_for(writer.wait_closed(), 0.5)
