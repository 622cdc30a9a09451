"""The machinery of the hostile-input corpus, its size, and tests that the machinery can fail.

A case is a command line run against a directory of known files (a geometry, a rig file and a run
file, copied in fresh), after a setup that plants the hostile thing. Every case asserts:

- the exit status (2 for bad input unless the case says otherwise);
- exactly one line on stderr, starting `daq: error: `, naming what the case says it must name,
  with no traceback and no Python internals (`FORBIDDEN`), and nothing on stdout;
- no file created, changed or deleted: the case directory's tree (names, file types, modes,
  inodes, sizes, mtimes, SHA-256 of regular files, symlink targets, directory mtimes) is the same
  before and after, and /dev/null and /dev/full are still character devices.

Cases run in this process through `daq.cli.main` (`run_in_process`), which gives the command the
same surroundings a subprocess has: file descriptors 1 and 2 captured (forked HDF5 readers write
there too), UTF-8 streams with the interpreter's error handlers, the logging configuration the CLI
sets up, the interpreter's default warning filters, and the signal handlers put back afterwards.
Stdout can be a closed pipe, `| head -1` or /dev/full in this process too (descriptor 1 is then
that pipe or device), and arguments that are not UTF-8 are decoded as the interpreter decodes
them. `test_in_process_matches_subprocess` checks on a sample of cases, pipes and such arguments
among them, that `python -m daq.cli` gives the same exit status, stdout and stderr. The signal
tests (`tests.test_hostile_signals`) use real or forked processes.

Size of the corpus by command and by kind (`corpus_table()`, kept true by
`test_corpus_table_is_documented`); kinds: geometry TOML, rig TOML, run file (HDF5), endpoints
JSON, hostile path, argument, pipe or stdout, signal during work or a write, campaign TOML,
posture CSV, in that order in the table (`check` and `run` cases: `tests.test_hostile_campaign`):

| command   | geom | rig  | run  | endp | path | arg  | pipe | sig  | camp | post | total |
|-----------|------|------|------|------|------|------|------|------|------|------|-------|
| daq       |    0 |    0 |    0 |    0 |    0 |    5 |    0 |    0 |    0 |    0 |     5 |
| synth     |  114 |    0 |    0 |    0 |   40 |   16 |    1 |    1 |    0 |    0 |   172 |
| identify  |   74 |    0 |  113 |    0 |   77 |   18 |    3 |   32 |    0 |    0 |   317 |
| inspect   |    0 |    0 |   83 |    0 |   14 |    3 |    3 |    0 |    0 |    0 |   103 |
| report    |    0 |    0 |   28 |    0 |   39 |    9 |    0 |    0 |    0 |    0 |    76 |
| probe     |   16 |   54 |    0 |   21 |   13 |    8 |    1 |    1 |    0 |    0 |   114 |
| sim serve |   16 |   52 |    0 |    0 |   42 |    3 |    0 |    5 |    0 |    0 |   118 |
| check     |    0 |    0 |    0 |    0 |   22 |   20 |    0 |    0 |  117 |   22 |   181 |
| run       |    0 |    0 |   15 |    0 |   31 |    9 |    0 |    0 |   51 |    5 |   111 |
| total     |  220 |  106 |  239 |   21 |  278 |   91 |    8 |   39 |  168 |   27 |  1197 |

`python -m tests.test_hostile_kit` prints the table.
"""

from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import logging
import os
import shutil
import signal
import stat
import subprocess
import sys
import tempfile
import warnings
from collections import Counter
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any

import pytest

from tests.conftest import EXAMPLE, ROOT

RIG_EXAMPLE = ROOT / "examples" / "rig.toml"

COMMANDS = (
    "daq",
    "synth",
    "identify",
    "inspect",
    "report",
    "probe",
    "sim serve",
    "check",
    "run",
)
KINDS = (
    "geometry TOML",
    "rig TOML",
    "run file",
    "endpoints JSON",
    "path",
    "argument",
    "pipe",
    "signal",
    "campaign TOML",
    "posture CSV",
)

# what an error line must never show: tracebacks and the interpreter's or libraries' own words
FORBIDDEN = (
    "Traceback",
    "np.int64",
    "np.float64",
    "np.str_",
    "np.bool",
    "numpy.",
    "unsupported operand",
    "unexpected keyword argument",
    ": :",
    "internal error",
    "object at 0x",
    "<class ",
    "dtype(",
    "dtype=",
    "[Errno",
    "Error:",
    "Exception",
    "h5py",
)

BASE_FILES = ("geo.toml", "rig.toml", "run.h5")
N_BASE_POSTURES = 30
FAST_HDF5_DEADLINE = {"HEXDAQ_HDF5_DEADLINE_S": "2"}

Setup = Callable[[Path], None]


@dataclasses.dataclass(frozen=True)
class Case:
    """One hostile command line. `argv` is relative to the case directory (the working directory);
    bytes are file names that are not UTF-8.

    `says`: words the error line must contain. `creates`: names a successful case may add (they
    must then be regular files). `stdout`: "pipe" (captured), "devfull", "closed" (the reader
    closed the pipe before the command wrote) or "head" (`| head -1`). `subprocess`: run as
    `python -m daq.cli` rather than in this process.
    """

    name: str
    command: str
    kind: str
    argv: tuple[str | bytes, ...]
    setup: Setup | None = None
    status: int = 2
    says: tuple[str, ...] = ()
    env: tuple[tuple[str, str], ...] = ()
    subprocess: bool = False
    stdout: str = "pipe"
    creates: tuple[str, ...] = ()
    xfail: str | None = None
    timeout: float = 30.0

    def __post_init__(self) -> None:
        assert self.command in COMMANDS, self.command
        assert self.kind in KINDS, self.kind

    @property
    def id(self) -> str:
        return f"{self.command}/{self.kind}/{self.name}".replace(" ", "-")


def params(cases: Sequence[Case]) -> list[Any]:
    """pytest parameters of `cases`, xfail-marked (strict) where a case names a known cause."""
    ids = [c.id for c in cases]
    dup = [i for i, n in Counter(ids).items() if n > 1]
    assert not dup, f"duplicate case ids: {dup}"
    return [
        pytest.param(
            c,
            id=c.id,
            marks=[pytest.mark.xfail(reason=c.xfail, strict=True)] if c.xfail else [],
        )
        for c in cases
    ]


# -- the known files of a case directory --------------------------------------------------------

_base_dir: Path | None = None


def rig_text() -> str:
    """The example rig file with its geometry at `geo.toml` beside it."""
    rig = RIG_EXAMPLE.read_text().replace('geometry = "hexaslide.toml"', 'geometry = "geo.toml"')
    assert 'geometry = "geo.toml"' in rig
    return rig


@pytest.fixture(scope="session", autouse=True)
def hostile_base(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A directory with geo.toml, rig.toml (backend sim, geometry = geo.toml) and run.h5 (a
    synthetic run of 30 postures), made once per session and never changed. Autouse: a module of
    the corpus imports it."""
    global _base_dir
    if _base_dir is None:
        from calib import Geometry
        from daq.simulated import synthesize_run

        d = tmp_path_factory.mktemp("hostile-base")
        shutil.copyfile(EXAMPLE, d / "geo.toml")
        (d / "rig.toml").write_text(rig_text())
        synthesize_run(d / "run.h5", Geometry.load(EXAMPLE), N_BASE_POSTURES, 2)
        _base_dir = d
    return _base_dir


def base_dir() -> Path:
    assert _base_dir is not None, "the hostile_base fixture makes the known files"
    return _base_dir


def prepare(case: Case, d: Path) -> None:
    """Fill the case directory `d` with the known files, then plant the case's hostile thing."""
    for name in BASE_FILES:
        shutil.copy2(base_dir() / name, d / name)
    if case.setup is not None:
        case.setup(d)


# -- the tree of a directory --------------------------------------------------------------------


def _sha256(path: str) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        while block := fh.read(1 << 20):
            h.update(block)
    return h.hexdigest()


def snapshot(root: Path) -> dict[str, tuple[Any, ...]]:
    """Every entry under `root` (and `root` itself): type, mode, inode, size, mtime, and the
    content hash of a regular file or the target of a symlink. Symlinks are not followed."""
    out: dict[str, tuple[Any, ...]] = {}
    for dirpath, dirnames, filenames in os.walk(root):
        for name in [".", *dirnames, *filenames]:
            p = os.path.join(dirpath, name)
            if name == "." and dirpath != str(root):
                continue
            st = os.lstat(p)
            extra: Any = None
            if stat.S_ISREG(st.st_mode):
                extra = _sha256(p)
            elif stat.S_ISLNK(st.st_mode):
                extra = os.readlink(p)
            out[os.path.relpath(p, root)] = (
                stat.S_IFMT(st.st_mode),
                st.st_mode,
                st.st_ino,
                st.st_size,
                st.st_mtime_ns,
                extra,
            )
    return out


def tree_diff(before: dict[str, tuple[Any, ...]], after: dict[str, tuple[Any, ...]]) -> list[str]:
    """Human-readable differences between two snapshots (empty when equal)."""
    diff = [f"created {k!r}" for k in after.keys() - before.keys()]
    diff += [f"deleted {k!r}" for k in before.keys() - after.keys()]
    diff += [f"changed {k!r}" for k in before.keys() & after.keys() if before[k] != after[k]]
    return sorted(diff)


def device_nodes_intact() -> None:
    """/dev/null and /dev/full are still character devices (a rename onto one replaces it)."""
    for node in ("/dev/null", "/dev/full"):
        assert stat.S_ISCHR(os.stat(node).st_mode), f"{node} is no longer a character device"


# -- running a command --------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class Outcome:
    status: int
    out: str
    err: str


class CaseHang(BaseException):
    """A case ran longer than its limit in this process (raised from SIGALRM)."""


def _on_alarm(signum: int, frame: object) -> None:
    raise CaseHang()


_DEFAULT_WARNING_FILTERS = (
    ("default", DeprecationWarning, "__main__"),
    ("ignore", DeprecationWarning, ""),
    ("ignore", PendingDeprecationWarning, ""),
    ("ignore", ImportWarning, ""),
    ("ignore", ResourceWarning, ""),
)


@contextlib.contextmanager
def _like_a_fresh_process(
    cwd: Path, env: dict[str, str], out_fd: int, err_fd: int
) -> Iterator[None]:
    """Descriptors 1 and 2 on `out_fd`, `err_fd`, sys.stdout/sys.stderr as a subprocess has them,
    root logging unconfigured, default warning filters, `cwd` and `env`; all put back after."""
    sys.stdout.flush()
    sys.stderr.flush()
    saved_fds = os.dup(1), os.dup(2)
    saved_streams = sys.stdout, sys.stderr
    saved_cwd, saved_env = os.getcwd(), dict(os.environ)
    root = logging.getLogger()
    saved_handlers, saved_level = root.handlers[:], root.level
    saved_signals = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    os.dup2(out_fd, 1)
    os.dup2(err_fd, 2)
    sys.stdout = open(1, "w", encoding="utf-8", errors="strict", closefd=False)  # noqa: SIM115
    sys.stderr = open(  # noqa: SIM115
        2, "w", encoding="utf-8", errors="backslashreplace", closefd=False, buffering=1
    )
    root.handlers = []
    os.chdir(cwd)
    os.environ.update(env)
    try:
        with warnings.catch_warnings():
            warnings.resetwarnings()
            for action, category, module in reversed(_DEFAULT_WARNING_FILTERS):
                warnings.filterwarnings(action, category=category, module=module)
            yield
    finally:
        for stream in (sys.stdout, sys.stderr):
            with contextlib.suppress(OSError, ValueError):
                stream.flush()
            with contextlib.suppress(OSError, ValueError):
                stream.close()
        sys.stdout, sys.stderr = saved_streams
        os.dup2(saved_fds[0], 1)
        os.dup2(saved_fds[1], 2)
        for fd in saved_fds:
            os.close(fd)
        for h in root.handlers:
            if h not in saved_handlers:
                root.removeHandler(h)
        root.handlers, root.level = saved_handlers, saved_level
        os.chdir(saved_cwd)
        os.environ.clear()
        os.environ.update(saved_env)
        for s, h in saved_signals.items():
            signal.signal(s, h)


def run_in_process(
    argv: Sequence[str],
    cwd: Path,
    env: dict[str, str] | None = None,
    limit: float = 30.0,
    stdout: str = "pipe",
) -> Outcome:
    """`daq ARGV` through `daq.cli.main` in this process, as a subprocess would see it, with its
    stdout captured ("pipe"), on /dev/full, on a pipe whose reader has gone ("closed"), or read
    by `head -1` ("head")."""
    from daq.cli import main

    with contextlib.ExitStack() as stack:
        err_f = stack.enter_context(tempfile.TemporaryFile())
        out_f = stack.enter_context(tempfile.TemporaryFile())
        write_end: int | None = None
        head: subprocess.Popen[bytes] | None = None
        if stdout == "pipe":
            out_fd = out_f.fileno()
        elif stdout == "devfull":
            out_fd = stack.enter_context(open("/dev/full", "wb")).fileno()
        else:
            read_end, write_end = os.pipe()
            if stdout == "head":
                head = subprocess.Popen(["head", "-1"], stdin=read_end, stdout=subprocess.PIPE)
            else:
                assert stdout == "closed", stdout
            os.close(read_end)
            out_fd = write_end
        try:
            with _like_a_fresh_process(cwd, env or {}, out_fd, err_f.fileno()):
                old_alarm = signal.signal(signal.SIGALRM, _on_alarm)
                signal.setitimer(signal.ITIMER_REAL, limit)
                try:
                    try:
                        status = main(list(argv))
                    except SystemExit as exc:  # --help
                        status = exc.code if isinstance(exc.code, int) else 1
                finally:
                    signal.setitimer(signal.ITIMER_REAL, 0)
                    signal.signal(signal.SIGALRM, old_alarm)
        finally:
            if write_end is not None:
                os.close(write_end)  # the reader sees the end of its input
        out = head.communicate(timeout=limit)[0] if head is not None else b""
        if stdout == "pipe":
            out_f.seek(0)
            out = out_f.read()
        err_f.seek(0)
        err = err_f.read()
    return Outcome(
        status, out.decode("utf-8", "backslashreplace"), err.decode("utf-8", "backslashreplace")
    )


def daq_command(argv: Sequence[str | bytes]) -> list[str | bytes]:
    return [sys.executable, "-m", "daq.cli", *argv]


def subprocess_env(env: dict[str, str] | None = None) -> dict[str, str]:
    return {**os.environ, "PYTHONPATH": str(ROOT), "PYTHONUNBUFFERED": "0", **(env or {})}


def run_subprocess(
    argv: Sequence[str | bytes],
    cwd: Path,
    env: dict[str, str] | None = None,
    stdout: str = "pipe",
    timeout: float = 60.0,
) -> Outcome:
    """`python -m daq.cli ARGV` with its stdout on a pipe, /dev/full, a pipe whose reader has
    already gone ("closed"), or `| head -1` ("head")."""
    cmd = daq_command(argv)
    kw: dict[str, Any] = {"cwd": cwd, "env": subprocess_env(env), "stdin": subprocess.DEVNULL}
    if stdout in ("pipe", "devfull"):
        with open("/dev/full", "wb") if stdout == "devfull" else contextlib.nullcontext() as full:
            r = subprocess.run(
                cmd,
                stdout=full if full is not None else subprocess.PIPE,
                stderr=subprocess.PIPE,
                timeout=timeout,
                **kw,
            )
        out = r.stdout.decode("utf-8", "backslashreplace") if r.stdout else ""
        return Outcome(r.returncode, out, r.stderr.decode("utf-8", "backslashreplace"))
    read_fd, write_fd = os.pipe()
    if stdout == "closed":
        os.close(read_fd)
        proc = subprocess.Popen(cmd, stdout=write_fd, stderr=subprocess.PIPE, **kw)
        os.close(write_fd)
        _, err = proc.communicate(timeout=timeout)
        return Outcome(proc.returncode, "", err.decode("utf-8", "backslashreplace"))
    assert stdout == "head", stdout
    proc = subprocess.Popen(cmd, stdout=write_fd, stderr=subprocess.PIPE, **kw)
    os.close(write_fd)
    head = subprocess.run(
        ["head", "-1"], stdin=read_fd, capture_output=True, timeout=timeout, check=True
    )
    os.close(read_fd)
    _, err = proc.communicate(timeout=timeout)
    return Outcome(proc.returncode, head.stdout.decode(), err.decode("utf-8", "backslashreplace"))


def in_process_argv(argv: Sequence[str | bytes]) -> list[str]:
    """The arguments as the interpreter gives them to a program: bytes decoded as file names."""
    return [os.fsdecode(a) for a in argv]


def run_case(case: Case, d: Path) -> Outcome:
    env = dict(case.env)
    if case.subprocess:
        return run_subprocess(case.argv, d, env, case.stdout, timeout=case.timeout)
    return run_in_process(
        in_process_argv(case.argv), d, env, limit=case.timeout, stdout=case.stdout
    )


# -- what every case asserts --------------------------------------------------------------------


def check_error_line(outcome: Outcome, says: Sequence[str] = ()) -> str:
    """Exactly one stderr line `daq: error: ...` with none of FORBIDDEN; returns it."""
    lines = outcome.err.splitlines()
    assert len(lines) == 1, f"expected one stderr line, got {len(lines)}:\n{outcome.err}"
    line = lines[0]
    assert line.startswith("daq: error: "), line
    for bad in FORBIDDEN:
        assert bad not in line, f"{bad!r} in {line!r}"
    for word in says:
        assert word in line, f"{word!r} not in {line!r}"
    return line


def check_outcome(case: Case, outcome: Outcome) -> None:
    assert outcome.status == case.status, (outcome.status, outcome.err, outcome.out[-500:])
    if case.status == 0:
        assert outcome.err == "", outcome.err
    else:
        check_error_line(outcome, case.says)
        assert outcome.out == "", outcome.out


def check_case(case: Case, d: Path) -> Outcome:
    """Prepare, run and check one case in the empty directory `d`."""
    prepare(case, d)
    before = snapshot(d)
    outcome = run_case(case, d)
    after = snapshot(d)
    device_nodes_intact()
    check_outcome(case, outcome)
    diff = tree_diff(before, after)
    allowed = {f"created {n!r}" for n in case.creates} | (
        {"changed '.'"} if case.creates else set()
    )
    assert [x for x in diff if x not in allowed] == [], diff
    for name in case.creates:
        assert stat.S_ISREG(os.lstat(d / name).st_mode), name
    return outcome


# -- the size of the corpus ---------------------------------------------------------------------


def all_cases() -> list[Case]:
    """Every listed case of the corpus (the hypothesis examples, a few separate tests and the
    signal tests are counted from their own constants in `corpus_counts`)."""
    from tests import test_hostile_campaign, test_hostile_inputs, test_hostile_paths

    return [*test_hostile_inputs.CASES, *test_hostile_paths.CASES, *test_hostile_campaign.CASES]


def corpus_counts() -> Counter[tuple[str, str]]:
    """Cases by (command, kind), the hypothesis examples and the signal tests included."""
    from tests import test_hostile_inputs, test_hostile_signals

    counts: Counter[tuple[str, str]] = Counter((c.command, c.kind) for c in all_cases())
    for key, n in test_hostile_inputs.SEPARATE_TESTS.items():
        counts[key] += n
    for key, n in test_hostile_signals.SIGNAL_CASES.items():
        counts[key] += n
    return counts


# column heads of the table (one per kind, in KINDS order): geometry TOML, rig TOML, run file
# (HDF5), endpoints JSON, hostile path, argument, pipe or stdout, signal during work or a write,
# campaign TOML, posture CSV
HEADS = ("geom", "rig", "run", "endp", "path", "arg", "pipe", "sig", "camp", "post")


def corpus_table() -> str:
    counts = corpus_counts()
    heads = ["command", *HEADS, "total"]
    widths = [max(4, len(h)) for h in heads]
    widths[0] = 9

    def row(cells: Sequence[object]) -> str:
        parts = []
        for i, (cell, w) in enumerate(zip(cells, widths, strict=True)):
            parts.append(f"{cell:<{w}}" if i == 0 else f"{cell:>{w}}")
        return "| " + " | ".join(parts) + " |"

    lines = [
        "| " + " | ".join(f"{h:<{w}}" for h, w in zip(heads, widths, strict=True)) + " |",
        "|" + "|".join("-" * (w + 2) for w in widths) + "|",
    ]
    for cmd in COMMANDS:
        cells = [counts[(cmd, k)] for k in KINDS]
        lines.append(row([cmd, *cells, sum(cells)]))
    totals = [sum(counts[(c, k)] for c in COMMANDS) for k in KINDS]
    lines.append(row(["total", *totals, sum(totals)]))
    return "\n".join(lines)


def test_corpus_table_is_documented() -> None:
    table = corpus_table()
    assert table in (__doc__ or ""), "update the table in the docstring:\n" + table


def test_corpus_covers_every_command_and_kind() -> None:
    counts = corpus_counts()
    assert sum(counts.values()) >= 200
    for cmd in COMMANDS[1:]:
        assert sum(n for (c, _), n in counts.items() if c == cmd) >= 20, cmd
    for kind in KINDS:
        assert sum(n for (_, k), n in counts.items() if k == kind) >= 5, kind


# -- the machinery can fail ---------------------------------------------------------------------


def test_snapshot_sees_every_kind_of_change(tmp_path: Path) -> None:
    (tmp_path / "a").write_bytes(b"one")
    (tmp_path / "sub").mkdir()
    os.symlink("a", tmp_path / "link")
    before = snapshot(tmp_path)
    assert tree_diff(before, snapshot(tmp_path)) == []
    st = os.stat(tmp_path / "a")
    (tmp_path / "a").write_bytes(b"two")  # same size
    os.utime(tmp_path / "a", ns=(st.st_atime_ns, st.st_mtime_ns))  # same mtime
    assert tree_diff(before, snapshot(tmp_path)) == ["changed 'a'"]
    (tmp_path / "a").write_bytes(b"one")
    os.utime(tmp_path / "a", ns=(st.st_atime_ns, st.st_mtime_ns))
    assert tree_diff(before, snapshot(tmp_path)) == []
    tmp = tmp_path / "sub" / ".tmp"
    tmp.write_bytes(b"")
    tmp.unlink()  # created and removed again: the directory's mtime tells
    assert tree_diff(before, snapshot(tmp_path)) == ["changed 'sub'"]


def test_replacing_a_file_by_an_equal_copy_is_seen(tmp_path: Path) -> None:
    (tmp_path / "a").write_bytes(b"one")
    before = snapshot(tmp_path)
    st = os.stat(tmp_path / "a")
    (tmp_path / "b").write_bytes(b"one")
    os.utime(tmp_path / "b", ns=(st.st_atime_ns, st.st_mtime_ns))
    os.replace(tmp_path / "b", tmp_path / "a")
    assert "changed 'a'" in tree_diff(before, snapshot(tmp_path))


def test_check_error_line_refuses_what_it_should() -> None:
    ok = Outcome(2, "", "daq: error: x.toml: l: must be positive\n")
    assert check_error_line(ok, ["x.toml"]).endswith("positive")
    for err in (
        "daq: error: a\ndaq: error: b\n",
        "Traceback (most recent call last):\n",
        "daq: error: x: : not valid TOML\n",
        "daq: error: x: got np.int64(7)\n",
        "error: x\n",
    ):
        with pytest.raises(AssertionError):
            check_error_line(Outcome(2, "", err))


def test_in_process_runs_are_isolated(tmp_path: Path) -> None:
    before = signal.getsignal(signal.SIGTERM), os.getcwd(), logging.getLogger().handlers[:]
    r = run_in_process(["identify", "missing.h5"], tmp_path)
    assert r.status == 2 and r.err == "daq: error: missing.h5: no such file\n", r
    after = signal.getsignal(signal.SIGTERM), os.getcwd(), logging.getLogger().handlers[:]
    assert after == before


SAMPLE_FOR_SUBPROCESS = (
    "synth/geometry-TOML/latin-1",
    "identify/run-file/valid-as-strings",
    "identify/run-file/zeros-2KB-in-the-middle",
    "inspect/run-file/truncated-to-60%",
    "probe/rig-TOML/sim.speed=0",
    "sim-serve/path/endpoints-is-the-rig-file-via-symlink",
    "synth/path/model-FIFO",
    "identify/argument/--holdout-nan",
    "identify/pipe/head-1",
    "identify/pipe/stdout-on-/dev/full",
    "inspect/path/run-name-not-UTF-8",
    "check/campaign-TOML/postures.count-string",
    "check/posture-CSV/far-tilt",
    "run/path/--out-FIFO",
    "run/run-file/--resume-zeroed",
)


@pytest.mark.parametrize("case_id", SAMPLE_FOR_SUBPROCESS)
def test_in_process_matches_subprocess(case_id: str, tmp_path: Path) -> None:
    """The same case run both ways: same exit status, same stderr, same stdout."""
    case = {c.id: c for c in all_cases()}[case_id]
    a, b = tmp_path / "in", tmp_path / "sub"
    a.mkdir()
    b.mkdir()
    prepare(case, a)
    prepare(case, b)
    inside = run_in_process(in_process_argv(case.argv), a, dict(case.env), stdout=case.stdout)
    outside = run_subprocess(case.argv, b, dict(case.env), stdout=case.stdout)
    assert inside == outside
    assert inside.status == case.status


if __name__ == "__main__":
    print(corpus_table())
