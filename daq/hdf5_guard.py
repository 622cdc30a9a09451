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
DEFAULT_DEADLINE_S = float(os.environ.get("HEXDAQ_HDF5_DEADLINE_S", "10"))


def _child(conn: Any, fn: Callable[..., Any], args: tuple[Any, ...]) -> None:
    try:
        result: tuple[str, Any] = ("ok", fn(*args))
    except InputError as exc:
        result = ("input", (exc.source, exc.key, exc.message))
    except BaseException as exc:  # reported to the parent, which decides
        result = ("error", f"{type(exc).__name__}: {exc}\n{traceback.format_exc()}")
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
    deadline_s = DEFAULT_DEADLINE_S if deadline_s is None else deadline_s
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
    first = str(value).splitlines()[0]
    raise InputError(str(path), "", f"cannot be read as a run file ({first})")
