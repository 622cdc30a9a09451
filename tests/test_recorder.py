"""The crash-safe recorder: a reader sees the file while it is written, and after a SIGKILL
every posture whose `add_posture` had returned is intact and readable as a run file."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import h5py
import numpy as np
import pytest

from daq.recorder import Column, Layout, Recorder, can_columns, event_columns
from daq.runfile import read_run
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
    }


def layout() -> Layout:
    return Layout(
        strings={"model/nominal": NOMINAL, "campaign": "[campaign]\nname = 't'\n"},
        arrays={"plan/pose": np.zeros((5, 6))},
        posture_columns=[Column("plan_index", "i8")],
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
