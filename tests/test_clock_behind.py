"""A scaled clock the host cannot hold is told, never a silently slower rig: `daq probe` is not
healthy, and a run records `behind` events and the ratio it achieved."""

from __future__ import annotations

import json
from pathlib import Path

import h5py

from tests.test_run import daq

ROOT = Path(__file__).resolve().parent.parent
EXAMPLES = ROOT / "examples"
SPEED = 50.0  # 1 kHz boards 50 times faster than real time: far beyond one process on any host


def fast_rig(tmp_path: Path) -> Path:
    text = (EXAMPLES / "rig.toml").read_text()
    text = text.replace(
        'geometry = "hexaslide.toml"', f'geometry = "{EXAMPLES / "hexaslide.toml"}"'
    )
    assert "speed = 1.0" in text
    rig = tmp_path / "rig.toml"
    rig.write_text(text.replace("speed = 1.0", f"speed = {SPEED}"))
    return rig


def test_probe_of_a_rig_that_falls_behind_is_not_healthy(tmp_path: Path) -> None:
    r = daq("probe", str(fast_rig(tmp_path)), "--json", "--seconds", "3", cwd=tmp_path)
    assert r.returncode == 3, r.stderr
    doc = json.loads(r.stdout)
    assert not doc["healthy"]
    [row] = [c for c in doc["channels"] if c["device"] == "sim"]
    assert row["channel"] == "clock" and row["value"] > 0 and "fell behind" in row["status"]


def test_a_run_that_falls_behind_records_it(tmp_path: Path) -> None:
    rig = fast_rig(tmp_path)
    camp = tmp_path / "campaign.toml"
    camp.write_text(f'rig = "{rig}"\n[postures]\ncount = 3\nstrategy = "random"\n')
    r = daq(
        "run", str(camp), "--out", "run.h5", "--set", "identify.enabled=false", "-q", cwd=tmp_path
    )
    assert r.returncode in (0, 3), r.stderr
    with h5py.File(tmp_path / "run.h5", "r") as f:
        kinds = [k.decode() for k in f["events/kind"][()]]
        details = [d.decode() for d in f["events/detail"][()]]
        ratio = float(f.attrs["clock_ratio"])
    behind = [d for k, d in zip(kinds, details, strict=True) if k == "behind"]
    assert behind and all("not simulated" in d for d in behind)
    assert ratio < SPEED / 2  # the ratio achieved is recorded, well short of the speed asked
