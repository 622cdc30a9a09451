"""Signals during work and during writes.

- `identify RUN.h5 --save` killed with SIGKILL at seeded random points while it writes: the run
  file is readable with every posture intact each time, either as it was (byte for byte) or with
  the new /calibration/001. The points are drawn in the measured window of the write (from the
  moment its temporary file appears to the rename), on a run file made large enough that the write
  takes measurable time. The killed commands are forked from this process (the same code,
  `daq.cli.main`, without an interpreter start for each point); one more point kills a real
  `python -m daq.cli`.
- SIGINT during `--save`: exit status 130, one line `daq: error: interrupted`, the file the old one
  or the new one, no temporary file left.
- SIGINT ends identify (a large run), synth (many postures), probe and sim serve within 1 s of the
  signal, sent once the command has logged that its work started: exit status 130 and one line.
- sim serve exits 130 on SIGINT and on SIGTERM, refuses an endpoints file that names a live server
  (a second `sim serve` on the same file), and removes only what it created.
"""

from __future__ import annotations

import contextlib
import logging
import os
import queue
import shutil
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Iterator, Sequence
from pathlib import Path

import numpy as np
import pytest

from tests.conftest import EXAMPLE
from tests.test_hostile_kit import (
    FORBIDDEN,
    daq_command,
    device_nodes_intact,
    rig_text,
    snapshot,
    subprocess_env,
    tree_diff,
)

KILL_POINTS = 24  # kills that land while the write is under way (counted, not assumed)
INTERRUPT_POINTS = 4
SIGNAL_CASES: dict[tuple[str, str], int] = {
    ("identify", "signal"): KILL_POINTS + 1 + INTERRUPT_POINTS + 1 + 2,
    ("synth", "signal"): 1,
    ("probe", "signal"): 1,
    ("sim serve", "signal"): 5,  # SIGINT, SIGTERM, a live file refused, a stale one replaced,
    # someone else's file left
}
EXTRA_MB = 8  # a raw stream in the run file, so that copying and fsyncing it takes a while
TEMP_PREFIX = ".hexdaq-"


# -- the run file ---------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def big_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A 40-posture synthetic run with an 8 MB raw stream beside its postures."""
    from calib import Geometry
    from daq.runfile import write_run
    from sim_devices import synthesize

    nominal = Geometry.load(EXAMPLE)
    camp = synthesize(nominal, 40, 5)
    p = tmp_path_factory.mktemp("signals") / "pristine.h5"
    stream = np.random.default_rng(0).integers(0, 255, EXTRA_MB << 20, dtype=np.uint8)
    write_run(
        p,
        nominal,
        camp.measurements,
        camp.valid,
        truth=camp.truth,
        extra={"raw/stream": stream},
    )
    return p


def postures_of(path: Path) -> dict[str, np.ndarray]:
    from daq.runfile import read_run

    run = read_run(path)
    m = run.measurements
    out = {k: np.asarray(getattr(m, k)) for k in ("joints", "lvdt", "alpha", "beta", "phi")}
    out["pose_cmd"] = np.asarray(m.pose_cmd)
    out["valid"] = run.valid
    out["calibrations"] = np.array(run.calibrations, dtype=object)
    return out


def assert_intact(path: Path, pristine: Path, original: dict[str, np.ndarray]) -> str:
    """The run file is readable with every posture as it was; returns "old" (the file as it was,
    byte for byte) or "new" (the same postures with /calibration/001)."""
    now = postures_of(path)
    for key in ("joints", "lvdt", "alpha", "beta", "phi", "pose_cmd", "valid"):
        np.testing.assert_array_equal(now[key], original[key], err_msg=key)
    if list(now["calibrations"]) == []:
        assert path.read_bytes() == pristine.read_bytes()
        return "old"
    assert list(now["calibrations"]) == ["001"]
    return "new"


def temp_files(d: Path) -> list[str]:
    return [n for n in os.listdir(d) if n.startswith(TEMP_PREFIX)]


# -- commands forked from this process ------------------------------------------------------------


def fork_daq(argv: Sequence[str], cwd: Path, stderr: Path) -> int:
    """`daq.cli.main(argv)` in a forked child with stderr on `stderr`; returns its pid."""
    pid = os.fork()
    if pid == 0:  # the child: never returns, whatever signal comes when
        status = 99
        try:
            os.chdir(cwd)
            fd = os.open(stderr, os.O_WRONLY | os.O_CREAT | os.O_TRUNC)
            os.dup2(fd, 2)
            null = os.open(os.devnull, os.O_WRONLY)
            os.dup2(null, 1)
            sys.stdout = open(1, "w", closefd=False)  # noqa: SIM115
            sys.stderr = open(2, "w", closefd=False, buffering=1)  # noqa: SIM115
            logging.getLogger().handlers = []
            signal.signal(signal.SIGINT, signal.default_int_handler)
            from daq.cli import main

            status = main(list(argv))
        except BaseException:
            status = 98
        finally:
            try:
                signal.signal(signal.SIGINT, signal.SIG_IGN)  # a late SIGINT cannot escape now
            finally:
                os._exit(status)
    return pid


def wait_status(pid: int, timeout: float = 60.0) -> int:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        done, status = os.waitpid(pid, os.WNOHANG)
        if done:
            return os.waitstatus_to_exitcode(status)
        time.sleep(0.002)
    os.kill(pid, signal.SIGKILL)
    os.waitpid(pid, 0)
    raise AssertionError(f"pid {pid} did not finish in {timeout} s")


def _exited(pid: int) -> bool:
    """True once `pid` has exited; it is left to be reaped (WNOWAIT)."""
    info = os.waitid(os.P_PID, pid, os.WEXITED | os.WNOHANG | os.WNOWAIT)
    return info is not None


def wait_for_temp(d: Path, pid: int, timeout: float = 60.0) -> bool:
    """Wait until the command's temporary file appears (its write began); False if it exited."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if temp_files(d):
            return True
        if _exited(pid):
            return False
        time.sleep(0.0005)
    raise AssertionError("the write did not start")


def measure_write_window(d: Path, run: Path, pristine: Path, saves: int = 3) -> float:
    """Seconds from the temporary file's appearance to its rename: the median of `saves`
    uninterrupted saves (one save's copy and fsync can take several times the usual while the
    disk is busy, and kills aimed over such a window mostly land after the rename); a save this
    process was too busy to see begin is tried again."""
    windows: list[float] = []
    for _ in range(5 * saves):
        shutil.copyfile(pristine, run)
        pid = fork_daq(["identify", run.name, "--save", "-q"], d, d / "err.txt")
        started = wait_for_temp(d, pid)
        t0 = time.monotonic()
        while temp_files(d):
            time.sleep(0.0005)
        window = time.monotonic() - t0
        assert wait_status(pid) == 0, (d / "err.txt").read_text()
        if started:
            windows.append(window)
            if len(windows) == saves:
                return float(np.median(windows))
    raise AssertionError("never saw the save's temporary file")


SAVE = ["identify", "run.h5", "--save", "-q", "--no-parameters"]


def test_sigkill_during_save_leaves_the_old_or_the_new_run_file(
    big_run: Path, tmp_path: Path
) -> None:
    original = postures_of(big_run)
    run = tmp_path / "run.h5"
    window = measure_write_window(tmp_path, run, big_run)
    assert window > 0.005, f"the save took {window * 1e3:.1f} ms: too short to aim at"
    rng = np.random.default_rng(20240611)
    outcomes: list[tuple[float, str, bool]] = []
    mid_write = 0
    for _ in range(3 * KILL_POINTS):
        if mid_write >= KILL_POINTS:
            break
        shutil.copyfile(big_run, run)
        delay = float(rng.uniform(0.0, window))
        pid = fork_daq(SAVE, tmp_path, tmp_path / "err.txt")
        started = wait_for_temp(tmp_path, pid)
        if started:
            time.sleep(delay)
        with contextlib.suppress(ProcessLookupError):
            os.kill(pid, signal.SIGKILL)
        wait_status(pid)
        left = temp_files(tmp_path)
        landed = bool(left)  # the temporary file still there: the kill came before the rename
        mid_write += landed
        outcomes.append((delay, assert_intact(run, big_run, original), landed))
        for name in left:
            os.unlink(tmp_path / name)  # what a SIGKILL may leave behind (documented)
    kinds = [o for _, o, _ in outcomes]
    print(
        f"\nsave window {window * 1e3:.0f} ms; {len(outcomes)} kills, {mid_write} during the "
        f"write; run file old {kinds.count('old')}, new {kinds.count('new')}, all intact"
    )
    assert mid_write >= KILL_POINTS
    assert sorted(os.listdir(tmp_path)) == ["err.txt", "run.h5"]


def signal_a_real_save(d: Path, sig: int) -> subprocess.CompletedProcess[str]:
    """`python -m daq.cli identify run.h5 --save` sent `sig` while its temporary file exists
    (tried again if the save was over before this process saw it)."""
    for _ in range(3):
        proc = subprocess.Popen(
            daq_command(SAVE),
            cwd=d,
            env=subprocess_env(),
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
            text=True,
        )
        try:
            started = wait_for_temp(d, proc.pid, timeout=120)
            if started:
                proc.send_signal(sig)
            _, err = proc.communicate(timeout=30)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
        if started:
            return subprocess.CompletedProcess(proc.args, proc.returncode, "", err)
    raise AssertionError("never saw the save's temporary file")


def test_sigkill_of_a_real_process_during_save(big_run: Path, tmp_path: Path) -> None:
    original = postures_of(big_run)
    run = tmp_path / "run.h5"
    shutil.copyfile(big_run, run)
    r = signal_a_real_save(tmp_path, signal.SIGKILL)
    assert r.returncode == -signal.SIGKILL
    assert assert_intact(run, big_run, original) in ("old", "new")


def test_sigint_during_save_exits_130_with_the_file_intact(big_run: Path, tmp_path: Path) -> None:
    original = postures_of(big_run)
    run = tmp_path / "run.h5"
    window = measure_write_window(tmp_path, run, big_run)
    rng = np.random.default_rng(7)
    seen = []
    for _ in range(4 * INTERRUPT_POINTS):
        if len(seen) == INTERRUPT_POINTS:
            break
        shutil.copyfile(big_run, run)
        err = tmp_path / "err.txt"
        pid = fork_daq(SAVE, tmp_path, err)
        if not wait_for_temp(tmp_path, pid):  # over before this process looked: no point
            assert wait_status(pid) == 0, err.read_text()
            continue
        time.sleep(float(rng.uniform(0.0, window * 0.7)))
        os.kill(pid, signal.SIGINT)
        # the temporary file still there once the signal was sent: it came before the rename
        # (else the write may have been over already: not a point of this test)
        during = bool(temp_files(tmp_path))
        status = wait_status(pid)
        if not during:
            continue
        assert status == 130, err.read_text()
        assert err.read_text() == "daq: error: interrupted\n"
        assert temp_files(tmp_path) == []  # the interrupted write removed its temporary file
        seen.append(assert_intact(run, big_run, original))
    print(f"\nSIGINT during --save: run file {seen}")
    assert len(seen) == INTERRUPT_POINTS


def test_sigint_of_a_real_process_during_save(big_run: Path, tmp_path: Path) -> None:
    original = postures_of(big_run)
    run = tmp_path / "run.h5"
    shutil.copyfile(big_run, run)
    r = signal_a_real_save(tmp_path, signal.SIGINT)
    assert r.returncode == 130 and r.stderr == "daq: error: interrupted\n", r.stderr
    assert temp_files(tmp_path) == []
    assert assert_intact(run, big_run, original) in ("old", "new")


# -- SIGINT ends every command within a second ----------------------------------------------------


class Running:
    """A `python -m daq.cli` whose stderr lines are collected as they come."""

    def __init__(self, argv: Sequence[str], cwd: Path) -> None:
        self.proc = subprocess.Popen(
            daq_command(argv),
            cwd=cwd,
            env=subprocess_env(),
            stdin=subprocess.DEVNULL,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
            text=True,
            errors="backslashreplace",
        )
        self.lines: queue.Queue[str | None] = queue.Queue()
        self.seen: list[str] = []
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        assert self.proc.stderr is not None
        for line in self.proc.stderr:
            self.lines.put(line.rstrip("\n"))
        self.lines.put(None)

    def wait_for(self, words: str, timeout: float = 120.0) -> None:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            try:
                line = self.lines.get(timeout=0.05)
            except queue.Empty:
                continue
            if line is None:
                raise AssertionError(f"exited before {words!r}: {self.seen}")
            self.seen.append(line)
            if words in line:
                return
        raise AssertionError(f"no {words!r} in {timeout} s: {self.seen}")

    def signal_and_time(self, sig: int, timeout: float = 10.0) -> float:
        """Send `sig`, wait for the exit; returns the seconds it took."""
        t0 = time.monotonic()
        self.proc.send_signal(sig)
        try:
            self.proc.wait(timeout)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
            raise
        return time.monotonic() - t0

    def rest(self) -> list[str]:
        while (line := self.lines.get(timeout=10)) is not None:
            self.seen.append(line)
        return self.seen

    def kill(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait()


@contextlib.contextmanager
def running(argv: Sequence[str], cwd: Path) -> Iterator[Running]:
    r = Running(argv, cwd)
    try:
        yield r
    finally:
        r.kill()


def check_interrupted(lines: list[str], message: str = "daq: error: interrupted") -> None:
    """Log lines aside (-v), exactly one line of the boundary: `message`; no traceback."""
    ours = [line for line in lines if line.startswith("daq:")]
    assert ours == [message], lines
    text = "\n".join(lines)
    for bad in ("Traceback", "Error:", "Exception"):
        assert bad not in text, text


TIMINGS: dict[str, float] = {}


def _geometry_and_rig(d: Path) -> None:
    shutil.copyfile(EXAMPLE, d / "geo.toml")
    (d / "rig.toml").write_text(rig_text())


def test_sigint_ends_identify_within_a_second(tmp_path: Path) -> None:
    from calib import Geometry
    from daq.simulated import synthesize_run

    synthesize_run(tmp_path / "run.h5", Geometry.load(EXAMPLE), 15000, 3)
    before = snapshot(tmp_path)
    with running(["identify", "run.h5", "-v", "--json", "s.json"], tmp_path) as r:
        r.wait_for("identifying from run.h5")
        time.sleep(0.5)  # inside the identification (it takes seconds on 15000 postures)
        assert r.proc.poll() is None
        dt = r.signal_and_time(signal.SIGINT)
        assert r.proc.returncode == 130
        check_interrupted(r.rest())
    TIMINGS["identify"] = dt
    assert dt < 1.0, dt
    assert tree_diff(before, snapshot(tmp_path)) == []


def _children(pid: int) -> list[int]:
    try:
        text = Path(f"/proc/{pid}/task/{pid}/children").read_text()
    except FileNotFoundError:
        return []
    return [int(c) for c in text.split()]


@pytest.mark.skipif(not Path("/proc/self/task").exists(), reason="needs Linux's /proc")
def test_sigint_ends_a_hung_hdf5_read_within_a_second(tmp_path: Path) -> None:
    """A run file with zeros over the text of its true geometry (in the global heap) hangs the
    HDF5 library; the read runs in a child with a deadline (10 s here), and SIGINT ends the
    command at once, the reader child with it."""
    from calib import Geometry
    from daq.simulated import synthesize_run

    run = tmp_path / "run.h5"
    synthesize_run(run, Geometry.load(EXAMPLE), 30, 2)
    data = bytearray(run.read_bytes())
    at = data.rfind(b"[mechanism]") - 1024
    data[at : at + 2048] = bytes(2048)
    run.write_bytes(bytes(data))
    with running(["identify", "run.h5"], tmp_path) as r:
        deadline = time.monotonic() + 60
        while not (readers := _children(r.proc.pid)):
            assert r.proc.poll() is None and time.monotonic() < deadline, r.rest()
            time.sleep(0.01)
        time.sleep(0.5)  # inside the read, which would last until the deadline
        assert r.proc.poll() is None
        dt = r.signal_and_time(signal.SIGINT)
        assert r.proc.returncode == 130
        check_interrupted(r.rest())
    TIMINGS["identify (hung HDF5 read)"] = dt
    assert dt < 1.0, dt
    for pid in readers:
        assert not Path(f"/proc/{pid}").exists() or "Z" in _state(pid), pid


def _state(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/stat").read_text().split(") ", 1)[1][:1]
    except (FileNotFoundError, IndexError):
        return "gone"


def test_sigint_ends_synth_within_a_second(tmp_path: Path) -> None:
    _geometry_and_rig(tmp_path)
    before = snapshot(tmp_path)
    with running(
        ["synth", "out.h5", "--model", "geo.toml", "--postures", "100000", "-v"], tmp_path
    ) as r:
        r.wait_for("synthesizing 100000 postures")
        time.sleep(0.5)
        assert r.proc.poll() is None
        dt = r.signal_and_time(signal.SIGINT)
        assert r.proc.returncode == 130
        check_interrupted(r.rest())
    TIMINGS["synth"] = dt
    assert dt < 1.0, dt
    assert tree_diff(before, snapshot(tmp_path)) == []  # no output, no temporary file


def test_sigint_ends_probe_within_a_second(tmp_path: Path) -> None:
    _geometry_and_rig(tmp_path)
    before = snapshot(tmp_path)
    with running(["probe", "rig.toml", "--seconds", "60", "-v"], tmp_path) as r:
        r.wait_for("probing rig.toml")
        time.sleep(1.5)  # connected to the simulated rig, counting samples
        assert r.proc.poll() is None
        dt = r.signal_and_time(signal.SIGINT)
        assert r.proc.returncode == 130
        check_interrupted(r.rest())
    TIMINGS["probe"] = dt
    assert dt < 1.0, dt
    assert tree_diff(before, snapshot(tmp_path)) == []


# -- sim serve ------------------------------------------------------------------------------------


def wait_for_file(p: Path, r: Running, timeout: float = 60.0) -> None:
    deadline = time.monotonic() + timeout
    while not p.exists():
        assert r.proc.poll() is None, r.rest()
        assert time.monotonic() < deadline, "no endpoints file"
        time.sleep(0.02)


SERVE = ["sim", "serve", "rig.toml", "--endpoints", "ep.json"]


def test_sim_serve_refuses_a_live_endpoints_file_and_ends_on_sigint(tmp_path: Path) -> None:
    """A second server on the same endpoints file is refused (with --force too) and changes
    nothing; SIGINT ends the first within a second, which removes the files it made."""
    _geometry_and_rig(tmp_path)
    before = snapshot(tmp_path)
    with running(SERVE, tmp_path) as first:
        wait_for_file(tmp_path / "ep.json", first)
        assert (tmp_path / "ep.lvdt.pty").is_symlink()
        live = snapshot(tmp_path)
        second = subprocess.run(
            daq_command([*SERVE, "--force"]),
            cwd=tmp_path,
            env=subprocess_env(),
            capture_output=True,
            text=True,
            timeout=60,
        )
        assert second.returncode == 2
        line = second.stderr.strip()
        assert line.count("\n") == 0 and "in use" in line and str(first.proc.pid) in line, line
        assert tree_diff(live, snapshot(tmp_path)) == []  # the first one's files untouched
        dt = first.signal_and_time(signal.SIGINT)
        assert first.proc.returncode == 130
        check_interrupted(first.rest())
    TIMINGS["sim serve (SIGINT)"] = dt
    assert dt < 1.0, dt
    assert tree_diff(before, snapshot(tmp_path)) == ["changed '.'"]  # made and removed


def test_sim_serve_ends_on_sigterm_and_removes_only_what_it_made(tmp_path: Path) -> None:
    """Started over the stale endpoints file of a server that has gone (replaced without
    --force); that file is then replaced by someone else's, which the server leaves on exit; its
    pty link it removes. SIGTERM ends it within a second."""
    _geometry_and_rig(tmp_path)
    gone = subprocess.Popen(["true"])
    gone.wait()
    stale = f'{{"can": {{}}, "serial": "x", "pid": {gone.pid}}}'
    (tmp_path / "ep.json").write_text(stale)
    with running(SERVE, tmp_path) as r:
        deadline = time.monotonic() + 60
        while (tmp_path / "ep.json").read_text() == stale:
            assert r.proc.poll() is None and time.monotonic() < deadline, r.rest()
            time.sleep(0.02)
        assert (tmp_path / "ep.lvdt.pty").is_symlink()
        (tmp_path / "other.json").write_text('{"mine": true}')
        os.replace(tmp_path / "other.json", tmp_path / "ep.json")  # someone else's file now
        dt = r.signal_and_time(signal.SIGTERM)
        assert r.proc.returncode == 130
        check_interrupted(r.rest(), "daq: error: terminated (SIGTERM)")
    TIMINGS["sim serve (SIGTERM)"] = dt
    assert dt < 1.0, dt
    assert (tmp_path / "ep.json").read_text() == '{"mine": true}'
    assert sorted(os.listdir(tmp_path)) == ["ep.json", "geo.toml", "rig.toml"]


def test_signal_tests_leave_the_device_nodes() -> None:
    device_nodes_intact()
    assert "Traceback" in FORBIDDEN
    if TIMINGS:
        print("\nSIGINT/SIGTERM to exit:", {k: f"{v * 1e3:.0f} ms" for k, v in TIMINGS.items()})
