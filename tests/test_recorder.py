"""The crash-safe recorder: a reader sees the file while it is written, and after a SIGKILL
every posture whose `add_posture` had returned is intact and readable as a run file."""

from __future__ import annotations

import asyncio
import contextlib
import os
import signal
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path

import h5py
import numpy as np
import pytest

from daq.recorder import CHUNK_ROWS, Column, Layout, Recorder, can_columns, event_columns
from daq.report.data import read_extras
from daq.runfile import read_run, readable_rows
from drivers.stepped import SteppedLoop
from tests.conftest import EXAMPLE

NOMINAL = EXAMPLE.read_text()


def posture_row(i: int) -> dict[str, object]:
    v = float(i)
    return {
        "pose_cmd": np.full(6, v),
        "joints": np.full(6, 0.1 + v * 1e-3),
        "lvdt": 0.52 + v * 1e-6,
        "alpha": v * 1e-3,
        "beta": -v * 1e-3,
        "phi": v * 2e-3,
        "valid": i % 3 != 0,
        "plan_index": i,
        "t_clock": v,
    }


def layout() -> Layout:
    return Layout(
        strings={"model/nominal": NOMINAL, "campaign": "[campaign]\nname = 't'\n"},
        arrays={"plan/pose": np.zeros((5, 6))},
        posture_columns=[Column("plan_index", "i8"), Column("t_clock", "f8", (), "s")],
        tables={"events": event_columns(), "raw/can/bus": can_columns()},
    )


def test_rows_streams_and_strings_round_trip(tmp_path: Path) -> None:
    p = tmp_path / "run.h5"
    with Recorder.create(p, layout()) as rec:
        for i in range(4):
            rec.add(
                "raw/can/bus",
                {
                    "t_clock": i,
                    "t_host": i,
                    "stamp": 0.0,
                    "id": 0x100 + i,
                    "flags": 0,
                    "dlc": 8,
                    "data": np.arange(8) + i,
                },
            )
            rec.add(
                "events",
                {
                    "t_clock": i,
                    "t_host": i,
                    "kind": "Stale",
                    "source": "sliders",
                    "posture": i,
                    "detail": "é" * 150,
                },
            )
            rec.add_posture(posture_row(i))
        assert rec.n_postures == 4
    run = read_run(p)
    assert len(run.measurements) == 4
    assert run.valid.tolist() == [False, True, True, False]
    with h5py.File(p, "r") as f:
        assert f["raw/can/bus/id"][()].tolist() == [0x100, 0x101, 0x102, 0x103]
        assert f["raw/can/bus/data"][3].tolist() == list(range(3, 11))
        detail = f["events/detail"][0].decode("utf-8", "ignore")
        assert len(detail.encode()) <= 200 and detail.startswith("é")  # truncated to its width
        assert f["postures/plan_index"][()].tolist() == [0, 1, 2, 3]
        assert f["campaign"][()].decode().startswith("[campaign]")


def test_a_reader_sees_postures_while_the_file_is_written(tmp_path: Path) -> None:
    p = tmp_path / "run.h5"
    rec = Recorder.create(p, layout())
    try:
        seen = []
        for i in range(3):
            rec.add_posture(posture_row(i))
            with h5py.File(p, "r", swmr=True, libver=("v110", "v114")) as f:
                seen.append(f["postures/valid"].shape[0])
        assert seen == [1, 2, 3]
        assert len(read_run(p).measurements) == 3  # the run reader opens a file being written
    finally:
        rec.close()


WRITER = textwrap.dedent(
    """
    import sys, numpy as np
    from tests.test_recorder import layout, posture_row
    from daq.recorder import Recorder
    rec = Recorder.create(sys.argv[1], layout())
    for i in range(100000):
        for k in range(50):
            rec.add("raw/can/bus", {"t_clock": i, "t_host": k, "stamp": 0.0, "id": k, "flags": 0,
                                    "dlc": 8, "data": np.zeros(8)})
        rec.add_posture(posture_row(i))
        print(i, flush=True)
    """
)


@pytest.mark.slow
@pytest.mark.parametrize("seed", range(8))
def test_sigkill_keeps_every_completed_posture(tmp_path: Path, seed: int) -> None:
    p = tmp_path / "run.h5"
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parent.parent)}
    child = subprocess.Popen(
        [sys.executable, "-c", WRITER, str(p)], stdout=subprocess.PIPE, text=True, env=env
    )
    assert child.stdout is not None
    want = int(np.random.default_rng(seed).integers(5, 60))
    done = -1
    t_end = time.monotonic() + 60
    while done < want and time.monotonic() < t_end:
        line = child.stdout.readline()
        if not line:
            break
        done = int(line)
    child.send_signal(signal.SIGKILL)
    child.wait(10)
    assert done >= want, "the writer did not get far enough"
    run = read_run(p)
    n = len(run.measurements)
    assert n >= done + 1  # every posture reported done is there (the next may be too)
    for i in range(n):
        row = posture_row(i)
        assert run.measurements.lvdt[i] == row["lvdt"]
        assert run.valid[i] == row["valid"]
        assert run.measurements.joints[i].tolist() == list(row["joints"])  # type: ignore[call-overload]


# -- on the event loop: the recorder holds the loop a column at a time --------------------------
def can_rows(first: int, n: int) -> dict[str, object]:
    ids = np.arange(first, first + n)
    return {
        "t_clock": ids * 1e-3,
        "t_host": ids * 1e-3,
        "stamp": 0.0,
        "id": ids,
        "flags": 0,
        "dlc": 8,
        "data": np.zeros((n, 8), dtype=np.uint8),
    }


async def test_stepwise_writes_let_the_loop_turn_and_keep_the_order(tmp_path: Path) -> None:
    p = tmp_path / "run.h5"
    rec = Recorder.create(p, layout())
    turns = 0

    async def ticker() -> None:
        nonlocal turns
        while True:  # one count per turn of the loop it gets
            turns += 1
            await asyncio.sleep(0)

    def table(name: str) -> np.ndarray:
        return rec.tables["raw/can/bus"].ds[name][()]

    tick = asyncio.create_task(ticker())
    try:
        # alone, the loop turns after every column
        rec.add_block("raw/can/bus", can_rows(0, 100))
        await rec.write_streams()
        assert turns >= len(can_columns())
        # a whole flush while a stepwise write is under way finishes its columns first: what
        # it makes durable has every row in every column, in order
        rec.add_block("raw/can/bus", can_rows(100, 100))
        writing = asyncio.create_task(rec.write_streams())
        await asyncio.sleep(0)
        await asyncio.sleep(0)  # under way: some columns written, not all
        assert len(table("t_clock")) == 200 and len(table("dlc")) == 100
        rec.add_block("raw/can/bus", can_rows(200, 50))
        rec.add_posture(posture_row(0))
        assert table("id").tolist() == list(range(250))
        assert table("t_clock").tolist() == list(np.arange(250) * 1e-3)
        await writing
        # a stepwise write cut short (cancelled) is finished by the next write, or by close
        rec.add_block("raw/can/bus", can_rows(250, 50))
        cut = asyncio.create_task(rec.write_streams())
        await asyncio.sleep(0)
        cut.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await cut
        await rec.add_posture_on_loop(posture_row(1))
    finally:
        tick.cancel()
        rec.close()
    with h5py.File(p, "r") as f:
        assert f["raw/can/bus/id"][()].tolist() == list(range(300))
        assert f["raw/can/bus/t_clock"][()].tolist() == list(np.arange(300) * 1e-3)
        assert {f[f"raw/can/bus/{c.name}"].shape[0] for c in can_columns()} == {300}
    run = read_run(p)
    assert run.measurements.lvdt.tolist() == [posture_row(i)["lvdt"] for i in range(2)]


async def test_a_stepwise_write_cancelled_half_way_is_finished_at_close(tmp_path: Path) -> None:
    p = tmp_path / "run.h5"
    with Recorder.create(p, layout()) as rec:
        rec.add_block("raw/can/bus", can_rows(0, 80))
        cut = asyncio.create_task(rec.write_streams())
        await asyncio.sleep(0)
        await asyncio.sleep(0)
        cut.cancel()  # as runtime.stop() cancels the periodic drain
        with contextlib.suppress(asyncio.CancelledError):
            await cut
    with h5py.File(p, "r") as f:
        assert f["raw/can/bus/id"][()].tolist() == list(range(80))
        assert {f[f"raw/can/bus/{c.name}"].shape[0] for c in can_columns()} == {80}


def fsync_threads(monkeypatch: pytest.MonkeyPatch) -> list[str]:
    names: list[str] = []
    real = os.fsync

    def fsync(fd: int) -> None:
        names.append(threading.current_thread().name)
        real(fd)

    monkeypatch.setattr(os, "fsync", fsync)
    return names


def test_a_posture_fsyncs_beside_a_real_time_loop_and_on_a_stepped_one(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    names = fsync_threads(monkeypatch)

    async def one(path: Path) -> list[str]:
        with Recorder.create(path, layout()) as rec:
            names.clear()
            await rec.add_posture_on_loop(posture_row(0))
            assert len(read_run(path).measurements) == 1  # durable when it returned
            return list(names)  # (close fsyncs once more, on the loop)

    posture = asyncio.run(one(tmp_path / "real.h5"))
    assert len(posture) == 1 and posture[0].startswith("recorder-fsync")
    with asyncio.Runner(loop_factory=SteppedLoop) as runner:
        posture = runner.run(one(tmp_path / "stepped.h5"))
    assert posture == [threading.main_thread().name]  # a thread would let stepped time jump


def test_a_posture_cut_short_between_its_columns_is_left_out(tmp_path: Path) -> None:
    p = tmp_path / "run.h5"
    with Recorder.create(p, layout()) as rec:
        for i in range(3):
            rec.add(
                "events",
                {
                    "t_clock": i,
                    "t_host": i,
                    "kind": "start",
                    "source": "runtime",
                    "posture": i,
                    "detail": "",
                },
            )
            rec.add_posture(posture_row(i))
    with h5py.File(p, "r+") as f:
        for name in ("phi", "valid"):  # the required columns written last lack the third row
            ds = f[f"postures/{name}"]
            ds.resize((2, *ds.shape[1:]))
        f["events/detail"].resize((1,))  # an events row cut short in the same way
    run = read_run(p)
    assert len(run.measurements) == 2 and run.valid.tolist() == [False, True]
    # the report's reader of the further columns (written before the required ones) agrees
    extras = read_extras(p, len(run.valid))
    assert extras.columns["t_clock"].tolist() == [0.0, 1.0]
    assert extras.events is not None and extras.events.t_clock.tolist() == [0.0]  # every column


ASYNC_WRITER = textwrap.dedent(
    """
    import asyncio, sys
    from tests.test_recorder import can_rows, layout, posture_row
    from daq.recorder import Recorder
    async def main():
        rec = Recorder.create(sys.argv[1], layout(), flush_interval_s=0.0)
        for i in range(100000):
            rec.add_block("raw/can/bus", can_rows(400 * i, 400))
            await rec.flush_when_due()
            await rec.add_posture_on_loop(posture_row(i))
            print(i, flush=True)
    asyncio.run(main())
    """
)


@pytest.mark.slow
@pytest.mark.parametrize("seed", range(6))
def test_sigkill_during_stepwise_writes_keeps_every_completed_posture(
    tmp_path: Path, seed: int
) -> None:
    p = tmp_path / "run.h5"
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parent.parent)}
    child = subprocess.Popen(
        [sys.executable, "-c", ASYNC_WRITER, str(p)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
    )
    assert child.stdout is not None and child.stderr is not None
    first = child.stdout.readline()  # the file exists and a posture is in it
    pause = float(np.random.default_rng(seed).uniform(0.05, 0.6))  # a random point of its loop
    time.sleep(pause)
    child.send_signal(signal.SIGKILL)
    child.wait(10)
    lines = [first, *child.stdout.read().split()]
    assert first.strip(), f"the writer printed nothing: {child.stderr.read()}"
    done = int(lines[-1])
    run = read_run(p)
    n = len(run.measurements)
    seen = f"killed {pause:.2f} s after the first posture, {done + 1} reported, {n} in the file"
    assert n >= done + 1, seen  # every posture reported done is there (the next may be too)
    for i in range(n):
        assert run.measurements.lvdt[i] == posture_row(i)["lvdt"], seen
    with h5py.File(p, "r", swmr=True, libver=("v110", "v114")) as f:
        shapes = [f[f"raw/can/bus/{c.name}"].shape[0] for c in can_columns()]
        rows = min(shapes)
        # (the chunk being rewritten may be torn: the rows before it)
        ids = f["raw/can/bus/id"][: readable_rows(f["raw/can/bus/id"], rows)]
    assert rows >= 400 * (done + 1), (seen, shapes)  # every posture's frames came before it
    # the frames of every posture reported done are there, but for those of the raw table's
    # last chunk when the kill tore it (at most a chunk's rows)
    assert len(ids) >= min(rows, 400 * (done + 1)) - CHUNK_ROWS, (seen, shapes, len(ids))
    assert ids.tolist() == list(range(len(ids))), (seen, shapes)  # intact, in order


MEMORY = textwrap.dedent(
    """
    import sys, numpy as np
    from tests.test_recorder import can_rows, layout, posture_row
    from daq.recorder import Recorder
    def rss_kib():
        with open("/proc/self/status") as f:
            return next(int(line.split()[1]) for line in f if line.startswith("VmRSS"))
    rec = Recorder.create(sys.argv[1], layout())
    seen = []
    for i in range(500):
        rec.add_block("raw/can/bus", can_rows(2000 * i, 2000))
        rec.add_posture(posture_row(i))
        if i % 100 == 99:
            seen.append(rss_kib())
    rec.close()
    print(*seen)
    """
)


@pytest.mark.slow
def test_resident_memory_stays_flat_while_a_million_rows_are_appended(tmp_path: Path) -> None:
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parent.parent)}
    r = subprocess.run(
        [sys.executable, "-c", MEMORY, str(tmp_path / "run.h5")],
        capture_output=True,
        text=True,
        env=env,
        timeout=120,
    )
    assert r.returncode == 0, r.stderr
    rss = [int(x) for x in r.stdout.split()]  # KiB after 200,000 rows, 400,000, ... 1,000,000
    # with no chunk cache set on the file it grew about 40 B a row: 31 MiB over these 800,000 rows
    assert rss[-1] - rss[0] < 4 * 1024, rss
