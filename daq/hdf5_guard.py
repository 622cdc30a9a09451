"""Reading an HDF5 file with a deadline, because a corrupt file can hang the HDF5 library.

Found by trying: a run file with 2 KB of zeros over its global heap (where variable-length
strings such as `/model/nominal` live) opens, lists its groups and attributes, and then loops
forever inside H5Dread when the string is read, holding the GIL and deaf to SIGINT. A reader
thread cannot be abandoned either (the interpreter cannot exit while it holds the GIL). So the
read runs in a forked child process that sends its result back through a pipe; the parent waits
with a deadline, stays responsive to SIGINT, and kills the child when the deadline passes.

What this does not do: repair or salvage a corrupt file, or guard writes (a file is written only
after it has been read through here). It needs the `fork` start method (Linux, macOS).
"""

from __future__ import annotations

import multiprocessing
import os
import pickle
import traceback
from collections.abc import Callable
from pathlib import Path
from typing import Any, TypeVar

from calib.errors import InputError

T = TypeVar("T")
DEFAULT_DEADLINE_S = 10.0
DEADLINE_ENV = "HEXDAQ_HDF5_DEADLINE_S"  # overrides the default deadline, in seconds


def default_deadline() -> float:
    """The deadline of a read: `HEXDAQ_HDF5_DEADLINE_S` when it is a positive number, else 10 s."""
    try:
        value = float(os.environ.get(DEADLINE_ENV, DEFAULT_DEADLINE_S))
    except ValueError:
        return DEFAULT_DEADLINE_S
    return value if 0.0 < value < float("inf") else DEFAULT_DEADLINE_S


def _child(conn: Any, fn: Callable[..., Any], args: tuple[Any, ...]) -> None:
    try:
        result: tuple[str, Any] = ("ok", fn(*args))
    except InputError as exc:
        result = ("input", (exc.source, exc.key, exc.message))
    except BaseException as exc:  # reported to the parent, which decides
        reason = exc.args[0] if exc.args and isinstance(exc.args[0], str) else str(exc)
        reason = reason.replace("synchronously ", "").strip() or type(exc).__name__
        result = ("error", f"{reason}\n{type(exc).__name__}\n{traceback.format_exc()}")
    try:
        conn.send_bytes(pickle.dumps(result))
    except BaseException:
        conn.send_bytes(pickle.dumps(("error", "result could not be sent")))
    finally:
        conn.close()


def call_with_deadline(
    fn: Callable[..., T], path: Path, *args: Any, deadline_s: float | None = None
) -> T:
    """`fn(path, *args)` in a forked child; an `InputError` if it takes longer than the deadline.

    `InputError`s raised by `fn` come back as they were; other exceptions become an
    `InputError` naming the file, since they mean the library could not read it.
    """
    deadline_s = default_deadline() if deadline_s is None else deadline_s
    ctx = multiprocessing.get_context("fork")
    parent, child = ctx.Pipe(duplex=False)
    proc = ctx.Process(target=_child, args=(child, fn, (path, *args)), daemon=True)
    proc.start()
    child.close()
    try:
        if not parent.poll(deadline_s):
            raise InputError(
                str(path),
                "",
                f"the HDF5 library did not finish reading the file in {deadline_s:g} s: "
                "the file is corrupt (hexdaq gave up on it)",
            )
        try:
            kind, value = pickle.loads(parent.recv_bytes())
        except EOFError:
            raise InputError(
                str(path), "", "the HDF5 library crashed reading the file: it is corrupt"
            ) from None
    finally:
        if proc.is_alive():
            proc.kill()
        proc.join(1.0)
        parent.close()
    if kind == "ok":
        return value  # type: ignore[no-any-return]
    if kind == "input":
        raise InputError(*value)
    first = (str(value).splitlines() or ["unknown reason"])[0]
    raise InputError(str(path), "", f"cannot be read as a run file ({first})")
