"""Where a report goes: the directory of `--out DIR`, checked before any work, written through the
safe writer (`daq.safe_write`).

- DIR does not exist: its name follows the safe writer's rules for a new output (not empty, no
  control character, fits the file system, its parent exists and is writable; a trailing `/` is
  allowed, it names a directory). The report is written into a new temporary directory beside it
  (`.hexdaq-*.tmp`), every file atomically and fsynced, then the directory is renamed to DIR and
  its parent fsynced: a crash or an interruption leaves either no DIR or the whole report (a
  SIGKILL may leave the temporary directory behind).
- DIR exists as a directory: refused without `--force`, like any existing output. With
  `--force` the report's own files (`daq.report.build.FILE_NAMES`) are replaced in it one by one
  through the safe writer, the figures first and `index.html` last; every other file in DIR is
  left alone, a figure of a previous report that this one does not make among them (the page
  does not refer to it). Each of the report's names that exists in DIR must be a regular file
  and none of the command's inputs (the safe writer's rules).
- DIR exists and is anything else (a regular file, a FIFO, a device node, or a symlink to one):
  refused, whatever `--force` says.

What this does not do: lock DIR against another process writing it at the same time.
"""

from __future__ import annotations

import contextlib
import dataclasses
import errno
import os
import shutil
import stat
from collections.abc import Iterable, Mapping
from pathlib import Path

from calib.files import file_kind
from daq.safe_write import (
    Output,
    OutputError,
    check_output,
    check_outputs,
    temp_path_for,
    write_bytes,
)

OPTION = "--out"


@dataclasses.dataclass(frozen=True)
class ReportDir:
    """A checked output directory: `target` (symlinks resolved) and whether it exists."""

    given: str
    target: Path
    exists: bool


def _same_file(a: Path, b: Path) -> bool:
    try:
        return os.path.samefile(a, b)
    except OSError:
        return False


def check_report_dir(
    raw: str, names: Iterable[str], inputs: Iterable[Path] = (), *, force: bool = False
) -> ReportDir:
    """Check `--out DIR` against the rules above, for a report of the files `names`."""
    inputs = [Path(p) for p in inputs]
    if not raw:
        raise OutputError("''", OPTION, "empty directory name")
    path = Path(raw.rstrip(os.sep) or raw)
    try:
        st = os.stat(path)
    except OSError as exc:
        if not isinstance(exc, FileNotFoundError) and exc.errno != errno.ENAMETOOLONG:
            raise OutputError(raw, OPTION, f"cannot check: {exc.strerror or exc}") from None
        st = None  # a new name, which the safe writer checks
    if st is None:
        if os.path.islink(path):
            raise OutputError(raw, OPTION, "is a symbolic link to nothing, refused")
        target = check_output(Output(path, OPTION), inputs)
        return ReportDir(raw, target, exists=False)
    if not stat.S_ISDIR(st.st_mode):
        if any(p.exists() and _same_file(p, path) for p in inputs):
            raise OutputError(raw, OPTION, "is one of this command's inputs")
        raise OutputError(raw, OPTION, f"is {file_kind(st.st_mode)}, expected a directory")
    if not force:
        raise OutputError(raw, OPTION, "exists; use --force to write the report into it")
    target = Path(os.path.realpath(path))
    if not os.access(target, os.W_OK | os.X_OK):
        raise OutputError(raw, OPTION, "directory is not writable")
    check_outputs([Output(target / n, OPTION) for n in names], inputs, force=True)
    return ReportDir(raw, target, exists=True)


def write_report_dir(out: ReportDir, files: Mapping[str, bytes]) -> None:
    """Write `files` (name -> bytes, in order) into the checked directory `out`."""
    if out.exists:
        for name, data in files.items():
            write_bytes(out.target / name, data)
        return
    tmp = temp_path_for(out.target)
    try:
        os.mkdir(tmp, 0o777)
        for name, data in files.items():
            write_bytes(tmp / name, data)
        os.rename(tmp, out.target)
        _fsync_dir(out.target.parent)
    except OSError as exc:
        raise OutputError(out.given, OPTION, f"cannot write: {exc.strerror or exc}") from None
    finally:
        if tmp.exists():
            with contextlib.suppress(OSError):
                shutil.rmtree(tmp)


def _fsync_dir(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY | os.O_DIRECTORY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)
