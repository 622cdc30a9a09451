"""A run stopped after its last posture (on its way home, or before the identification) is
resumed to its end; a finished run is not."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import h5py

from tests.test_run import daq

ROOT = Path(__file__).resolve().parent.parent
EXAMPLES = ROOT / "examples"


def test_a_run_stopped_after_its_last_posture_resumes_to_its_end(tmp_path: Path) -> None:
    sets = ["--set", "postures.count=16", "--set", "rig.sim.speed=max", "-q"]
    r = daq(
        "run",
        str(EXAMPLES / "quick-campaign.toml"),
        "--out",
        "run.h5",
        "--no-identify",
        *sets,
        cwd=tmp_path,
    )
    assert r.returncode == 0, r.stderr
    run = tmp_path / "run.h5"
    with h5py.File(run, "r+") as f:
        assert f.attrs["state"] == "complete" and "calibration" not in f
        f.attrs["state"] = "stopped"  # as a run killed between its last posture and its end
        n = len(f["postures/valid"])
    assert n == 16
    r = daq("run", "--resume", str(run), "-q", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    with h5py.File(run, "r") as f:
        assert f.attrs["state"] == "complete"
        assert len(f["postures/valid"]) == 16  # nothing measured again
        assert "calibration" in f  # the identification ran and was saved
        kinds = [k.decode() for k in f["events/kind"][()]]
    assert "resume" in kinds
    r = daq("run", "--resume", str(run), cwd=tmp_path)
    assert r.returncode == 2 and "the run is finished (16 of 16 postures)" in r.stderr


def test_a_run_being_written_is_not_resumed_by_another(tmp_path: Path) -> None:
    """While a daq run writes its file (it holds a POSIX record lock on it), a second
    `daq run --resume` of that file is refused with exit 2 and the writer goes on."""
    import time

    sets = ["--set", "postures.count=16", "--set", "rig.sim.speed=max", "-q", "--no-identify"]
    camp = str(EXAMPLES / "quick-campaign.toml")
    writer = subprocess.Popen(
        [sys.executable, "-m", "daq.cli", "run", camp, "--out", "run.h5", *sets],
        cwd=tmp_path,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    run = tmp_path / "run.h5"
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and writer.poll() is None:
            try:
                with h5py.File(run, "r", swmr=True, libver=("v110", "v114")) as f:
                    if len(f["postures/valid"]) >= 2:
                        break
            except (OSError, KeyError):
                pass
            time.sleep(0.1)
        assert writer.poll() is None, writer.communicate()
        r = daq("run", "--resume", str(run), cwd=tmp_path)
        assert r.returncode == 2 and "is being written by another daq run" in r.stderr
        assert len(r.stderr.strip().splitlines()) == 1
        _, err = writer.communicate(timeout=300)
        assert writer.returncode == 0, err
    finally:
        if writer.poll() is None:
            writer.kill()
            writer.communicate()
    with h5py.File(run, "r") as f:
        assert f.attrs["state"] == "complete" and len(f["postures/valid"]) == 16
