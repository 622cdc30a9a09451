"""`daq replay`: a logged run through the same drivers and runtime again, without the rig.

- A run on the stepped clock, replayed at `--speed max`: every dataset of `/postures` equal to
  the original's bit for bit, the same frames sent in the same order at the same clock times,
  and the same identified parameters; the file says it is a replay of the original.
- A run killed with SIGKILL after some postures: the replay reproduces every posture it
  completed, and says the recording ended first.
- One thing changed (`--set settle.window=...`): the replay names the postures that now differ.
- `--speed 1` keeps the logged timing: how late each record came is measured and recorded.
- What cannot be replayed is refused with exit status 2 and one line, nothing written.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import h5py
import numpy as np
import pytest

from tests.test_run import daq

ROOT = Path(__file__).resolve().parent.parent
CAMPAIGN = ROOT / "examples" / "campaign.toml"


def reading(path: Path) -> h5py.File:
    """A run file opened as `daq` opens one (a killed writer's file too)."""
    return h5py.File(path, "r", swmr=True, libver=("v110", "v114"))


def postures(path: Path) -> dict[str, bytes]:
    with reading(path) as f:
        return {k: f["postures"][k][()].tobytes() for k in f["postures"]}


def summary(path: Path) -> dict:
    with h5py.File(path, "r") as f:
        return json.loads(f["replay"][()])


@pytest.fixture(scope="module")
def original(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A 22-posture campaign on the stepped clock, identified."""
    d = tmp_path_factory.mktemp("replay")
    r = daq("run", str(CAMPAIGN), "--out", "run.h5", "--set", "postures.count=22", "-q", cwd=d)
    assert r.returncode == 0, r.stderr
    return d / "run.h5"


def test_a_replay_at_max_speed_is_the_original_bit_for_bit(original: Path, tmp_path: Path) -> None:
    r = daq("replay", str(original), "--out", "replay.h5", "-q", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    out = tmp_path / "replay.h5"
    a, b = postures(original), postures(out)
    assert sorted(a) == sorted(b) and len(a) > 20  # every dataset, the required ones and more
    assert [k for k in a if a[k] != b[k]] == []
    s = summary(out)
    assert s["postures"]["compared"] == 22 and s["postures"]["differ"] == []
    [can] = [c for name, c in s["commands"].items() if name == "can"]
    assert can["logged"] > 1000 and can["replayed"] == can["logged"]
    assert can["first_difference"] is None and can["max_time_difference_s"] == 0.0
    assert s["calibration"]["identical"] and s["calibration"]["parameters"] == 56
    with h5py.File(original, "r") as fa, h5py.File(out, "r") as fb:
        assert fb.attrs["source"] == "daq replay"
        assert fb.attrs["replay_of"] == str(original)
        ia = fa["calibration/001/identified"][()]
        ib = fb["calibration/001/identified"][()]
    assert ia.tobytes() == ib.tobytes()
    assert "22 of 22 identical" in r.stdout and "the same frames in the same order" in r.stdout


def test_one_changed_setting_shows_the_postures_that_now_differ(
    original: Path, tmp_path: Path
) -> None:
    r = daq(
        "replay", str(original), "--out", "replay.h5", "--no-identify", "-q",
        "--set", "settle.window=0.2",
        cwd=tmp_path,
    )  # fmt: skip
    assert r.returncode == 0, r.stderr
    s = summary(tmp_path / "replay.h5")
    differ = s["postures"]["differ"]
    # a shorter settle window: most postures settle at another time, and so acquire another window
    assert len(differ) >= 18
    assert sum("settle_s" in d["datasets"] for d in differ) >= len(differ) // 2
    first = differ[0]["posture"]
    assert f"posture {first} differs in" in r.stdout
    assert s["commands"]["can"]["max_time_difference_s"] > 0.0


def test_a_sigkilled_run_replays_every_posture_it_completed(tmp_path: Path) -> None:
    run = tmp_path / "run.h5"
    proc = subprocess.Popen(
        [sys.executable, "-m", "daq.cli", "run", str(CAMPAIGN), "--out", str(run),
         "--set", "postures.count=12", "--set", "postures.strategy=random",
         "--set", "identify.enabled=false"],
        cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )  # fmt: skip
    try:
        assert proc.stderr is not None
        for line in proc.stderr:  # one line a posture (standard error is not a terminal)
            if line.startswith("posture 4 of"):
                break
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == -signal.SIGKILL
    with reading(run) as f:
        done = len(f["postures/valid"])
        assert f.attrs["state"] == "running"  # killed: nothing closed it
    assert 4 <= done < 12
    r = daq("replay", str(run), "--out", "replay.h5", "-q", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    out = tmp_path / "replay.h5"
    s = summary(out)
    assert s["cut_short"]
    a, b = postures(run), postures(out)
    with h5py.File(out, "r") as f:
        assert len(f["postures/valid"]) == done
    assert [k for k in a if a[k] != b[k]] == []
    assert "the recording ended first" in r.stdout


def test_a_replay_at_a_finite_speed_keeps_the_logged_timing(tmp_path: Path) -> None:
    r = daq(
        "run", str(CAMPAIGN), "--out", "run.h5", "-q", "--set", "identify.enabled=false",
        "--set", "postures.count=3", "--set", "postures.strategy=random",
        cwd=tmp_path,
    )  # fmt: skip
    assert r.returncode == 0, r.stderr
    t0 = time.monotonic()
    r = daq("replay", "run.h5", "--out", "replay.h5", "--speed", "1", "-q", cwd=tmp_path)
    wall = time.monotonic() - t0
    assert r.returncode == 0, r.stderr
    s = summary(tmp_path / "replay.h5")
    assert s["speed"] == 1.0, s
    # the recording's clock time, replayed in real time, takes as long (and setting up more)
    assert wall >= s["original_clock_s"], (wall, s)
    # in real time the replay's runtime has its own scheduling: one that falls behind its
    # records (a host busy elsewhere) sees the recording end first, and says it was cut short
    replayed = s["postures"]["replayed"]
    assert 1 <= replayed <= 3 and (replayed == 3 or s["cut_short"]), s
    print(f"\nspeed 1: {replayed} of 3 postures replayed, cut short: {s['cut_short']}")
    late = s["lateness_s"]
    print(
        f"\nspeed 1: records late by p50 {late['p50'] * 1e3:.2f} ms, max {late['max'] * 1e3:.2f} ms"
    )
    assert 0.0 <= late["p50"] <= late["p99"] <= late["max"], s
    assert s["postures"]["compared"] == replayed, s


def test_what_cannot_be_replayed_is_refused(original: Path, tmp_path: Path) -> None:
    synth = tmp_path / "synth.h5"
    r = daq("synth", str(synth), "--model", str(ROOT / "examples" / "hexaslide.toml"), cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    old = tmp_path / "old.h5"
    shutil.copyfile(original, old)
    with h5py.File(old, "r+") as f:
        del f.attrs["wall_map"]  # a run recorded before the wall map was
    taken = tmp_path / "taken.h5"
    taken.write_bytes(b"x")
    cases = [
        ([str(synth), "--out", "a.h5"], "is not a run of daq run; nothing to replay"),
        ([str(old), "--out", "a.h5"], "wall_map: missing"),
        ([str(original), "--out", str(taken)], "exists"),
        ([str(original), "--out", "a.h5", "--speed", "0"], "--speed"),
        ([str(original), "--out", "a.h5", "--set", "postures.count=30"], "same plan"),
    ]
    for argv, words in cases:
        r = daq("replay", *argv, cwd=tmp_path)
        assert r.returncode == 2, (argv, r.stderr)
        lines = r.stderr.strip().splitlines()
        assert len(lines) == 1 and words in lines[0], (argv, r.stderr)
        assert not (tmp_path / "a.h5").exists()
    assert taken.read_bytes() == b"x"
    assert np.isfinite(json.loads(h5py.File(original, "r").attrs["wall_map"])["offset"])


def test_a_run_recorded_in_real_time_replays_at_max_speed(tmp_path: Path) -> None:
    """An original in real time (the campaign's 125 Hz rig at speed 1; its set-up took real time
    before its first frame): replayed on the stepped clock from the time its runtime started,
    every posture, the same commands in the same order (their times differ by the original's
    scheduling)."""
    r = daq(
        "run", str(CAMPAIGN), "--out", "run.h5", "-q", "--set", "rig.sim.speed=1.0",
        "--set", "identify.enabled=false", "--set", "postures.count=2",
        "--set", "postures.strategy=random",
        cwd=tmp_path,
    )  # fmt: skip
    assert r.returncode == 0, r.stderr
    with reading(tmp_path / "run.h5") as f:
        assert json.loads(f.attrs["wall_map"])["stepped"] is False
        assert float(f["raw/can/can/t_clock"][0]) > 0.0  # the first frame after the set-up
    r = daq("replay", "run.h5", "--out", "replay.h5", "-q", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    s = summary(tmp_path / "replay.h5")
    assert not s["cut_short"] and s["postures"]["replayed"] == 2
    can = s["commands"]["can"]
    assert can["first_difference"] is None and can["replayed"] == can["logged"] > 0
    with reading(tmp_path / "replay.h5") as f:
        kinds = set(f["events/kind"][()].tolist())
    assert b"Stale" not in kinds  # the original's set-up is not taken for silence
