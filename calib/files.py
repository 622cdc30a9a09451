"""Reading input files defensively: regular files only, bounded size, UTF-8 text, TOML, JSON.

Every input a command reads goes through here, so that a FIFO never blocks the command, a device
node or directory is refused, a binary or latin-1 file is told as such, and a TOML syntax error
names the line. Errors are `InputError(path, key, message)` in the user's terms.

What this does not do: follow the file while it changes, or guard against a file replaced between
the check and the read (a local user racing the command); both are beyond a calibration tool.
"""

from __future__ import annotations

import json
import os
import stat
import tomllib
from pathlib import Path
from typing import Any

from calib.errors import InputError

MAX_TEXT_BYTES = 16 * 1024 * 1024  # a geometry, rig or campaign file is a few kilobytes


def file_kind(mode: int) -> str:
    """A person's name for the type of file `mode` (from `os.stat`) describes."""
    if stat.S_ISDIR(mode):
        return "a directory"
    if stat.S_ISFIFO(mode):
        return "a FIFO (named pipe)"
    if stat.S_ISCHR(mode) or stat.S_ISBLK(mode):
        return "a device node"
    if stat.S_ISSOCK(mode):
        return "a socket"
    if stat.S_ISREG(mode):
        return "a regular file"
    return "not a regular file"


def check_regular_input(path: str | Path, key: str = "") -> Path:
    """Refuse a missing path, or anything but a regular file, before it is opened."""
    path = Path(path)
    try:
        st = path.stat()
    except FileNotFoundError:
        raise InputError(str(path), key, "no such file") from None
    except OSError as exc:
        raise InputError(str(path), key, f"cannot read: {exc.strerror or exc}") from None
    if not stat.S_ISREG(st.st_mode):
        raise InputError(str(path), key, f"is {file_kind(st.st_mode)}, expected a regular file")
    return path


def read_bytes(path: str | Path, key: str = "", limit: int = MAX_TEXT_BYTES) -> bytes:
    """The contents of a regular file of at most `limit` bytes."""
    path = check_regular_input(path, key)
    try:
        # O_NONBLOCK: should the path turn into a FIFO after the check, open does not block
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK)
    except OSError as exc:
        raise InputError(str(path), key, f"cannot read: {exc.strerror or exc}") from None
    with os.fdopen(fd, "rb") as fh:
        if not stat.S_ISREG(os.fstat(fd).st_mode):
            raise InputError(str(path), key, "is not a regular file")
        data = fh.read(limit + 1)
    if len(data) > limit:
        raise InputError(str(path), key, f"is larger than {limit // (1024 * 1024)} MiB")
    return data


def read_text(path: str | Path, key: str = "", limit: int = MAX_TEXT_BYTES) -> str:
    """The text of a regular UTF-8 file; other encodings are told with the offending byte."""
    data = read_bytes(path, key, limit)
    if data.startswith(b"\x89HDF"):
        raise InputError(str(path), key, "is an HDF5 file, expected a text (TOML) file")
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        line = data.count(b"\n", 0, exc.start) + 1
        raise InputError(
            str(path),
            key,
            f"is not UTF-8 text (byte 0x{data[exc.start]:02x} at line {line}); save it as UTF-8",
        ) from None


def parse_toml(text: str, source: str, key: str = "") -> dict[str, Any]:
    """Parse TOML text; a syntax error is one line naming the source and the line."""
    try:
        return tomllib.loads(text)
    except RecursionError:  # tomllib parses nested arrays and inline tables recursively
        raise InputError(source, key, "not valid TOML (nested too deeply)") from None
    except tomllib.TOMLDecodeError as exc:
        reason = str(exc).split(" (at ", 1)[0]
        where = str(exc)[len(reason) :].strip(" ()")
        message = f"not valid TOML ({reason.lower()}{', ' + where if where else ''})"
        raise InputError(source, key, message) from None


def load_toml(path: str | Path, key: str = "") -> dict[str, Any]:
    """Read a TOML file defensively (see `read_text`) and parse it."""
    return parse_toml(read_text(path, key), str(path), key)


def load_json(path: str | Path, key: str = "", limit: int = MAX_TEXT_BYTES) -> Any:
    """Read a JSON file defensively (see `read_text`) and parse it; NaN and Infinity, which are
    not JSON, are refused, and so is nesting too deep to parse."""

    def no_constant(name: str) -> Any:
        raise ValueError(f"{name} is not a JSON value")

    text = read_text(path, key, limit)
    if text.startswith("\ufeff"):
        raise InputError(str(path), key, "not valid JSON (starts with a byte-order mark)")
    try:
        return json.loads(text, parse_constant=no_constant)
    except RecursionError:
        raise InputError(str(path), key, "not valid JSON (nested too deeply)") from None
    except json.JSONDecodeError as exc:
        raise InputError(
            str(path), key, f"not valid JSON ({exc.msg.lower()}, line {exc.lineno})"
        ) from None
    except ValueError as exc:
        raise InputError(str(path), key, f"not valid JSON ({exc})") from None
