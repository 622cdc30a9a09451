"""The `daq` command line as a user runs it: synth, identify, inspect, and bad input."""

from __future__ import annotations

import hashlib
import json
import subprocess
import sys
from pathlib import Path

import h5py
import pytest

from calib import Geometry
from tests.conftest import EXAMPLE

REQUIRED_KEYS = {
    "n_postures",
    "n_holdout",
    "rms_before",
    "rms_after",
    "mean_before",
    "mean_after",
    "ci95_before",
    "ci95_after",
    "holdout_rms_before",
    "holdout_rms_after",
    "cost_history",
    "singular_values",
    "condition_number",
    "parameter_std",
    "elapsed_s",
}


def daq(*args: str, cwd: Path | None = None) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "daq.cli", *args],
        capture_output=True,
        text=True,
        cwd=cwd,
        timeout=300,
    )


def digest(p: Path) -> str:
    return hashlib.sha256(p.read_bytes()).hexdigest()


@pytest.fixture(scope="module")
def synth_run(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("cli") / "synth.h5"
    r = daq("synth", str(out), "--model", str(EXAMPLE), "--postures", "100", "--seed", "1")
    assert r.returncode == 0, r.stderr
    assert "100 postures" in r.stdout
    return out


def test_identify_writes_json_model_and_tables(synth_run: Path, tmp_path: Path) -> None:
    before = digest(synth_run)
    js, model = tmp_path / "id.json", tmp_path / "id.toml"
    r = daq(
        "identify",
        str(synth_run),
        "--holdout",
        "0.2",
        "--seed",
        "3",
        "--json",
        str(js),
        "--out-model",
        str(model),
    )
    assert r.returncode == 0, r.stderr
    for words in (
        "TABLE I",
        "RMS",
        "MEAN",
        "95 % INTERVAL",
        "Nominal",
        "Calibrated",
        "hold-out set",
        "chain3.A0.y",
        "condition number",
        "weakest direction",
    ):
        assert words in r.stdout
    summary = json.loads(js.read_text())
    assert summary.keys() >= REQUIRED_KEYS
    for key in ("rms_before", "rms_after", "mean_after", "holdout_rms_after"):
        assert set(summary[key]) == {"x", "y", "z", "phi"}
    assert len(summary["ci95_after"]["y"]) == 2
    assert (
        summary["ci95_after"]["y"][0] <= summary["mean_after"]["y"] <= summary["ci95_after"]["y"][1]
    )
    assert summary["rms_before"]["y"] > 0.02 > 1000 * summary["rms_after"]["y"]
    assert summary["n_postures"] + summary["n_holdout"] + summary["n_invalid"] == 100
    assert len(summary["parameter_std"]) == 56 and len(summary["singular_values"]) == 56
    ident = Geometry.load(model)  # loadable as a nominal
    assert abs(ident.A0[0, 1] - Geometry.load(EXAMPLE).A0[0, 1]) > 0.02
    assert digest(synth_run) == before  # identify without --save leaves the run file alone


def test_identified_model_as_nominal_changes_nothing_more(synth_run: Path, tmp_path: Path) -> None:
    model, js = tmp_path / "id.toml", tmp_path / "again.json"
    assert daq("identify", str(synth_run), "--out-model", str(model), "-q").returncode == 0
    r = daq("identify", str(synth_run), "--model", str(model), "--json", str(js), "--quiet")
    assert r.returncode == 0, r.stderr
    s = json.loads(js.read_text())
    assert s["rms_before"]["y"] == pytest.approx(s["rms_after"]["y"], rel=1e-3)


def test_save_ik_method_and_fix(tmp_path: Path, synth_run: Path) -> None:
    run = tmp_path / "copy.h5"
    run.write_bytes(synth_run.read_bytes())
    js = tmp_path / "s.json"
    r = daq(
        "identify",
        str(run),
        "--method",
        "ik-residual",
        "--fix",
        "chain*.l,device.gamma",
        "--save",
        "--json",
        str(js),
        "--no-parameters",
    )
    assert r.returncode == 0, r.stderr
    s = json.loads(js.read_text())
    assert s["method"] == "ik-residual" and len(s["parameter_std"]) == 49
    assert s["parameters"]["chain2.l"]["free"] is False
    with h5py.File(run) as f:
        assert "calibration/001/geometry" in f and f["calibration"].attrs["latest"] == "001"
    r = daq("inspect", str(run))
    assert r.returncode == 0 and "calibration 001" in r.stdout and "/postures/joints" in r.stdout


def _bad_geometries(tmp_path: Path) -> list[tuple[Path, str]]:
    good = EXAMPLE.read_text()
    five = good[: good.rindex("[[mechanism.chain]]")] + good[good.index("[device]") :]
    cases = {
        "five.toml": (five, "mechanism.chain"),
        "zero.toml": (
            good.replace(
                "a = [-0.847100670886274, 0.18005680599195542, 0.49999999999999994]",
                "a = [0.0, 0.0, 0.0]",
                1,
            ),
            "mechanism.chain[1].a",
        ),
        "negative.toml": (good.replace("l = 0.69", "l = -0.69", 1), "mechanism.chain[1].l"),
        "typo.toml": (good.replace("L0 = 0.52", "LO = 0.52"), "device.LO"),
    }
    out = []
    for name, (text, key) in cases.items():
        p = tmp_path / name
        p.write_text(text)
        out.append((p, key))
    return out


def _one_line_error(r: subprocess.CompletedProcess[str], *words: str) -> None:
    assert r.returncode == 2, (r.returncode, r.stderr)
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1, r.stderr
    assert "Traceback" not in r.stderr
    for w in words:
        assert w in lines[0], (w, lines[0])


def test_bad_geometry_files(tmp_path: Path, synth_run: Path) -> None:
    for path, key in _bad_geometries(tmp_path):
        out = tmp_path / f"{path.stem}.h5"
        _one_line_error(daq("synth", str(out), "--model", str(path)), str(path), key)
        assert not out.exists()
        model, js = tmp_path / "m.toml", tmp_path / "m.json"
        _one_line_error(
            daq(
                "identify",
                str(synth_run),
                "--model",
                str(path),
                "--out-model",
                str(model),
                "--json",
                str(js),
            ),
            str(path),
            key,
        )
        assert not model.exists() and not js.exists()


def test_run_file_without_postures(tmp_path: Path, synth_run: Path) -> None:
    run = tmp_path / "broken.h5"
    run.write_bytes(synth_run.read_bytes())
    with h5py.File(run, "r+") as f:
        del f["postures"]
    before = digest(run)
    js = tmp_path / "x.json"
    _one_line_error(daq("identify", str(run), "--json", str(js), "--save"), str(run), "/postures")
    assert not js.exists() and digest(run) == before


def test_other_bad_input(tmp_path: Path, synth_run: Path) -> None:
    _one_line_error(daq("identify", str(tmp_path / "none.h5")), "no such file")
    _one_line_error(daq("identify", str(synth_run), "--fix", "chain9.l"), "chain9.l")
    _one_line_error(daq("identify", str(synth_run), "--holdout", "1.5"), "--holdout")
    _one_line_error(
        daq("identify", str(synth_run), "--json", str(tmp_path / "no" / "x.json")), "does not exist"
    )


def test_a_library_error_that_escaped_is_an_internal_error(capsys: pytest.CaptureFixture) -> None:
    # HDF5's errors are OSErrors with no error number and no file: not standard output's (a
    # system call's), but a read the code should have told with its file
    from daq.boundary import EXIT_INTERNAL, run_command

    def fails() -> int:
        raise OSError("Can't synchronously read data (filter returned failure during read)")

    assert run_command(fails) == EXIT_INTERNAL
    err = capsys.readouterr().err
    assert err.startswith("daq: error: internal error (OSError: Can't synchronously read")
    assert "standard output" not in err
