"""The run file contract: written and read back, validated with precise messages."""

from __future__ import annotations

import os

import h5py
import numpy as np
import pytest

from calib import InputError
from daq.runfile import FORMAT, read_run, save_calibration, write_run
from sim_devices import synthesize


@pytest.fixture
def run_path(tmp_path, rig):
    camp = synthesize(rig, 30, 2)
    p = tmp_path / "run.h5"
    write_run(p, rig, camp.measurements, camp.valid, truth=camp.truth)
    return p, camp


def test_round_trip(run_path, rig) -> None:
    p, camp = run_path
    run = read_run(p)
    assert run.nominal.allclose(rig, atol=0) and run.truth.allclose(camp.truth, atol=0)
    np.testing.assert_array_equal(run.valid, camp.valid)
    for name in ("joints", "lvdt", "alpha", "beta", "phi", "pose_cmd"):
        np.testing.assert_array_equal(
            getattr(run.measurements, name), getattr(camp.measurements, name)
        )
    with h5py.File(p) as f:
        assert f.attrs["format"] == FORMAT and f.attrs["format_version"] == 1
        assert f["postures/joints"].attrs["units"] == "m"
        assert f["postures/alpha"].attrs["units"] == "rad"
        assert f["model/nominal"].shape == ()


def test_missing_postures_group(tmp_path, run_path) -> None:
    p, _ = run_path
    with h5py.File(p, "r+") as f:
        del f["postures"]
    with pytest.raises(InputError) as info:
        read_run(p)
    assert str(info.value) == f"{p}: /postures: missing group"


@pytest.mark.parametrize(
    ("edit", "key"),
    [
        (lambda f: f.__delitem__("postures/lvdt"), "/postures/lvdt"),
        (lambda f: f.__delitem__("model/nominal"), "/model/nominal"),
        (lambda f: f.attrs.__setitem__("format", "other"), "format"),
        (lambda f: f.attrs.__setitem__("format_version", 7), "format_version"),
    ],
)
def test_broken_run_files(run_path, edit, key) -> None:
    p, _ = run_path
    with h5py.File(p, "r+") as f:
        edit(f)
    with pytest.raises(InputError) as info:
        read_run(p)
    assert info.value.key == key


def test_rows_of_unequal_length(run_path) -> None:
    p, _ = run_path
    with h5py.File(p, "r+") as f:
        del f["postures/phi"]
        f["postures/phi"] = np.zeros(7)
    with pytest.raises(InputError, match="has 7 rows, expected 30"):
        read_run(p)


def test_not_hdf5(tmp_path) -> None:
    p = tmp_path / "x.h5"
    p.write_text("hello")
    with pytest.raises(InputError, match="not an HDF5 file"):
        read_run(p)


def test_save_calibration_appends(run_path, rig) -> None:
    p, _ = run_path
    summary = {
        "method": "fk",
        "n_postures": 3,
        "cost_history": [3.0, 1.0],
        "parameters": {
            "device.L0": {"nominal": 0.52, "identified": 0.521, "std": None, "free": False}
        },
    }
    assert save_calibration(p, summary, rig) == "001"
    assert save_calibration(p, summary, rig) == "002"
    run = read_run(p)
    assert run.calibrations == ("001", "002")
    with h5py.File(p) as f:
        assert f["calibration"].attrs["latest"] == "002"
        assert np.isnan(f["calibration/001/std"][0])


def test_array_datasets_carry_checksums_that_tell_damage(run_path) -> None:
    p, _ = run_path
    with h5py.File(p) as f:
        for name in ("pose_cmd", "joints", "lvdt", "alpha", "beta", "phi", "valid"):
            assert f[f"postures/{name}"].fletcher32, name
        offset = f["postures/joints"].id.get_chunk_info(0).byte_offset
    data = bytearray(p.read_bytes())
    data[offset + 100 : offset + 108] = bytes(8)  # eight bytes of the joints' data zeroed
    p.write_bytes(bytes(data))
    with pytest.raises(InputError) as info:
        read_run(p)
    assert info.value.key == "/postures/joints" and "checksum" in info.value.message


def test_a_truncated_file_is_refused(run_path) -> None:
    p, _ = run_path
    data = p.read_bytes()
    p.write_bytes(data[: len(data) - 64])  # the last 64 bytes gone
    with pytest.raises(InputError, match="truncated"):
        read_run(p)


def test_a_file_left_open_by_a_writer_is_read_and_says_so(run_path) -> None:
    p, camp = run_path
    assert read_run(p).open_for_writing is False
    pid = os.fork()
    if pid == 0:  # a SWMR writer that dies without closing the file
        try:
            f = h5py.File(p, "a", libver=("v110", "v114"))
            f.swmr_mode = True
            f.flush()
        finally:
            os._exit(0)
    os.waitpid(pid, 0)
    with pytest.raises(OSError, match="consistency flags"):
        h5py.File(p, "r").close()
    run = read_run(p)
    assert run.open_for_writing is True
    np.testing.assert_array_equal(run.valid, camp.valid)
