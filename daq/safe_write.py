"""The one safe writer: every file a command writes goes through here.

Rules, checked before any work is done (`check_outputs`), so that a refused output costs nothing:

- an output is a new path or an existing regular file; a directory, FIFO, device node or socket is
  refused (a rename onto `/dev/null` would replace the device node by a regular file);
- an output is never one of the command's inputs, and no two outputs are the same file;
- an existing output is not replaced without `--force`, except where the command declares that it
  may replace a previous output of its own kind (`Output.replaces`), recognised by its content;
- the parent directory exists and the file name fits the file system; a name that ends in `/`,
  is empty, or holds a control character (a newline would forge lines in every listing) is
  refused.

Writing (`atomic_output`, `write_text`, `write_bytes`): to a temporary file in the same directory,
fsynced, renamed over the target, and the directory fsynced, so that a crash at any point leaves
either the old file or the new one, never a half-written one. A symlinked output is written
through to its target (the link stays a link). An interrupted write removes its temporary file;
a SIGKILL can leave one behind (`.hexdaq-*.tmp`), never a damaged output.

What this does not guard against: another process writing the same path at the same moment, and a
power cut on a file system or disk that does not honour fsync.
"""

from __future__ import annotations

import contextlib
import dataclasses
import os
import secrets
import stat
import unicodedata
from collections.abc import Callable, Iterable, Iterator
from pathlib import Path

from calib.errors import InputError
from calib.files import file_kind
from daq.boundary import raise_if_interrupted

TEMP_PREFIX = ".hexdaq-"


class OutputError(InputError):
    """An output that cannot or may not be written; told like any bad input (exit status 2)."""


@dataclasses.dataclass(frozen=True)
class Output:
    """One file a command will write.

    `option` names it for the user (`--json`, `OUT.h5`); `replaces`, when given, recognises an
    existing file as a previous output of the same kind, which may then be replaced without
    `--force`.
    """

    path: str | Path
    option: str
    replaces: Callable[[Path], bool] | None = None


def _resolved(path: Path) -> Path:
    return Path(os.path.realpath(path))


def _same_file(a: Path, b: Path) -> bool:
    try:
        return os.path.samefile(a, b)
    except OSError:
        return _resolved(a) == _resolved(b)


def _name_max(directory: Path) -> int:
    try:
        return int(os.pathconf(directory, "PC_NAME_MAX"))
    except (OSError, ValueError):
        return 255


def check_output(out: Output, inputs: Iterable[Path] = (), *, force: bool = False) -> Path:
    """Check one output against the rules above; returns the path that will be written."""
    raw = os.fspath(out.path)
    path = Path(raw)
    name = str(path)
    if not raw:
        raise OutputError("''", out.option, "empty file name")
    bad = [c for c in path.name if unicodedata.category(c) in ("Cc", "Zl", "Zp")]
    if bad:
        raise OutputError(
            name, out.option, f"file name has a control character ({bad[0]!r}), refused"
        )
    if raw.endswith(os.sep) or not path.name or path.name in (".", ".."):
        raise OutputError(name, out.option, "names a directory, expected a file name")
    target = _resolved(path)
    parent = target.parent
    if len(target.name.encode("utf-8", "surrogateescape")) > _name_max(parent):
        raise OutputError(name, out.option, f"file name longer than {_name_max(parent)} bytes")
    if not parent.is_dir():
        raise OutputError(name, out.option, f"directory {path.parent} does not exist")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise OutputError(name, out.option, f"directory {path.parent} is not writable")
    try:
        st = target.stat()
    except FileNotFoundError:
        st = None
    except OSError as exc:
        raise OutputError(name, out.option, f"cannot check: {exc.strerror or exc}") from None
    if st is not None and not stat.S_ISREG(st.st_mode):
        raise OutputError(name, out.option, f"is {file_kind(st.st_mode)}, refused as an output")
    for src in inputs:
        if Path(src).exists() and _same_file(Path(src), target):
            raise OutputError(name, out.option, "is one of this command's inputs")
    if st is not None and not force and not (out.replaces and out.replaces(target)):
        raise OutputError(name, out.option, "exists; use --force to replace it")
    return target


def check_outputs(
    outputs: Iterable[Output | None], inputs: Iterable[Path] = (), *, force: bool = False
) -> list[Path]:
    """Check every output (None entries are options not given) and that no two coincide."""
    inputs = [Path(p) for p in inputs]
    seen: list[tuple[Path, Output]] = []
    for out in outputs:
        if out is None:
            continue
        target = check_output(out, inputs, force=force)
        for other_target, other in seen:
            if other_target == target:
                raise OutputError(
                    str(out.path), out.option, f"is the same file as {other.option} {other.path}"
                )
        seen.append((target, out))
    return [t for t, _ in seen]


def check_in_place(path: str | Path, option: str) -> Path:
    """Check that an input may be rewritten in place (`--save`): a regular file in a directory
    where its replacement can be written beside it. Returns the path that will be replaced."""
    path = Path(path)
    target = _resolved(path)
    try:
        st = target.stat()
    except OSError as exc:
        raise OutputError(str(path), option, f"cannot check: {exc.strerror or exc}") from None
    if not stat.S_ISREG(st.st_mode):
        raise OutputError(str(path), option, f"is {file_kind(st.st_mode)}, cannot be rewritten")
    if not os.access(target.parent, os.W_OK | os.X_OK):
        raise OutputError(str(path), option, f"directory {target.parent} is not writable")
    return target


def _fsync_path(path: Path, directory: bool = False) -> None:
    fd = os.open(path, os.O_RDONLY | (os.O_DIRECTORY if directory else 0))
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def temp_path_for(target: Path) -> Path:
    """A fresh temporary name beside `target`, short enough for any file name `target` has."""
    return target.parent / f"{TEMP_PREFIX}{os.getpid()}-{secrets.token_hex(4)}.tmp"


def _writing_error(path: Path, exc: OSError) -> OutputError:
    return OutputError(str(path), "", f"cannot write: {exc.strerror or exc}")


@contextlib.contextmanager
def atomic_output(path: str | Path, *, copy_from: Path | None = None) -> Iterator[Path]:
    """Yield a temporary path to write (by any library); on success it replaces `path`.

    Call `check_outputs` first. With `copy_from`, the temporary file starts as a copy of that file
    (for an edit that must be all or nothing, such as appending to a run file). The target's
    permission bits are kept when it exists.
    """
    target = _resolved(Path(path))
    tmp = temp_path_for(target)
    try:
        if copy_from is not None:
            _copy(copy_from, tmp)
        yield tmp
        if not tmp.exists():
            raise OutputError(str(path), "", "nothing was written")
        with contextlib.suppress(FileNotFoundError):
            os.chmod(tmp, stat.S_IMODE(target.stat().st_mode))
        _fsync_path(tmp)
        raise_if_interrupted()  # a signal that came during the write: the old file stays
        os.replace(tmp, target)
        _fsync_path(target.parent, directory=True)
    except OSError as exc:
        raise _writing_error(Path(path), exc) from None
    finally:
        with contextlib.suppress(FileNotFoundError):
            tmp.unlink()


def _copy(src: Path, dst: Path) -> None:
    chunk = 1 << 20
    with open(src, "rb") as fin, open(dst, "xb") as fout:
        while block := fin.read(chunk):
            fout.write(block)


def write_bytes(path: str | Path, data: bytes) -> int:
    """Write `data` to `path` atomically (checked first with `check_outputs`); returns the
    written file's inode (taken before it was renamed into place: by the time the caller looks
    at `path`, someone else may have replaced it)."""
    with atomic_output(path) as tmp, open(tmp, "xb") as fh:
        fh.write(data)
        inode = os.fstat(fh.fileno()).st_ino
    return inode


def write_text(path: str | Path, text: str) -> int:
    """Write UTF-8 `text` to `path` atomically (checked first with `check_outputs`); returns
    the written file's inode (see `write_bytes`)."""
    return write_bytes(path, text.encode("utf-8"))


def remove_if_same(path: Path, inode: int) -> None:
    """Remove `path` only if it is still the file with `inode` (the one this process wrote)."""
    with contextlib.suppress(FileNotFoundError):
        if path.stat().st_ino == inode:
            path.unlink()
