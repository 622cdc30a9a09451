"""A run file whose writer was killed in the middle of a write: the chunk it was writing at the
end of a growing table can be torn, and fails its checksum. `daq inspect`, `daq report`,
`daq replay` and `read_run` use the rows before it and say what was left out; damage anywhere
else is still refused as damage.

A resumed run measures the posture that was torn again.

The tear is made here by changing bytes inside the table's last chunk on disk (what a kill in
the middle of the chunk's write leaves: part old, part new), in a copy of a short run on the
stepped clock.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import h5py
import pytest

from calib import InputError
from daq.runfile import read_run
from tests.test_run import daq

ROOT = Path(__file__).resolve().parent.parent
CAMPAIGN = ROOT / "examples" / "campaign.toml"
POSTURES = 4


@pytest.fixture(scope="module")
def run_file(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("torn")
    r = daq(
        "run", str(CAMPAIGN), "--out", "run.h5", "--set", f"postures.count={POSTURES}", "-q",
        "--set", "identify.enabled=false", "--set", "postures.strategy=random", cwd=d,
    )  # fmt: skip
    assert r.returncode == 0, r.stderr
    return d / "run.h5"


def torn_copy(src: Path, dst: Path, dataset: str, chunk: int = -1) -> int:
    """A copy of `src` with chunk `chunk` (the last by default) of `dataset` torn; returns the
    rows of the dataset that lie before that chunk."""
    shutil.copy(src, dst)
    with h5py.File(dst, "r") as f:
        ds = f[dataset]
        k = chunk % ds.id.get_num_chunks()
        info = ds.id.get_chunk_info(k)
        before = info.chunk_offset[0]
    with dst.open("r+b") as fh:
        fh.seek(info.byte_offset + 8)
        old = fh.read(16)
        fh.seek(info.byte_offset + 8)
        fh.write(bytes(b ^ 0x5A for b in old))  # (Fletcher-32 takes 0xffff for 0)
    with h5py.File(dst, "r") as f, pytest.raises(OSError):
        f[dataset][()]  # the tear is there: the chunk fails its checksum
    return int(before)


def inspected_torn(run_file: Path, tmp_path: Path, dataset: str) -> tuple[Path, int, str]:
    """A copy of the run with the last chunk of `dataset` torn, the rows that tear takes, and
    what `daq inspect` printed of it (which it says it left out)."""
    p = tmp_path / "run.h5"
    with h5py.File(run_file, "r") as f:
        rows = f[dataset].shape[0]
    lost = rows - torn_copy(run_file, p, dataset)
    r = daq("inspect", str(p), cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    table = dataset.partition("/")[0]
    assert f"torn: the last {lost} rows of /{table} fail their checksum" in r.stdout
    return p, lost, r.stdout


def test_a_torn_events_table_is_read_up_to_the_tear(run_file: Path, tmp_path: Path) -> None:
    p, lost, shown = inspected_torn(run_file, tmp_path, "events/kind")
    assert f"run: {POSTURES} of {POSTURES} planned postures completed" in shown
    r = daq("report", str(p), "--out", "report", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    page = (tmp_path / "report" / "index.html").read_text()
    assert f"The last {lost} rows of /events fail their checksum" in page
    r = daq("replay", str(p), "--out", "replay.h5", "--no-identify", cwd=tmp_path)
    assert r.returncode == 0, r.stderr  # (the file says it was not resumed: root attribute)
    assert f"original: the last {lost} rows of /events fail" in r.stdout
    with h5py.File(p, "r+") as f:
        del f.attrs["resumed"]  # a file from before the attribute: its events must tell
    r = daq("replay", str(p), "--out", "replay2.h5", "--no-identify", cwd=tmp_path)
    assert r.returncode == 2 and "whether the run was resumed cannot be told" in r.stderr


def test_a_torn_trajectory_table_is_read_up_to_the_tear(run_file: Path, tmp_path: Path) -> None:
    inspected_torn(run_file, tmp_path, "trajectory/t_host")


def test_the_posture_being_written_when_killed_is_left_out(run_file: Path, tmp_path: Path) -> None:
    p = tmp_path / "run.h5"
    assert torn_copy(run_file, p, "postures/joints") == POSTURES - 1  # a posture a chunk
    assert len(read_run(p).valid) == POSTURES - 1
    r = daq("inspect", str(p), cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert f"run: {POSTURES - 1} of {POSTURES} planned postures completed" in r.stdout
    r = daq("replay", str(p), "--out", "replay.h5", "--no-identify", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    # the replay has every posture the recording holds; those of the original are compared
    n = POSTURES - 1
    assert f"postures: {n} of {n} identical (original {n}, replay {POSTURES})" in r.stdout


def test_a_torn_posture_before_the_last_is_damage(run_file: Path, tmp_path: Path) -> None:
    p = tmp_path / "run.h5"
    torn_copy(run_file, p, "postures/joints", chunk=0)
    with pytest.raises(InputError) as info:
        read_run(p)
    assert info.value.key == "/postures/joints" and "checksum" in info.value.message


def test_a_resumed_run_measures_the_torn_posture_again(run_file: Path, tmp_path: Path) -> None:
    p = tmp_path / "run.h5"
    shutil.copy(run_file, p)
    with h5py.File(p, "r+") as f:
        f.attrs["state"] = "stopped"  # as a run stopped after its last posture
    torn_copy(p, tmp_path / "torn.h5", "postures/joints")
    r = daq("run", "--resume", "torn.h5", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert f"{POSTURES} of {POSTURES} postures, {POSTURES} valid" in r.stdout
    data = read_run(tmp_path / "torn.h5")
    assert len(data.valid) == POSTURES and data.valid.all()
    with h5py.File(tmp_path / "torn.h5", "r") as f:
        assert f.attrs["state"] == "complete" and f.attrs["resumed"] == 1
        kinds, details = f["events/kind"][()].tolist(), f["events/detail"][()].tolist()
    assert details[kinds.index(b"resume")] == f"continuing at posture {POSTURES}".encode()


def test_a_torn_row_of_an_extra_posture_column_where_all_have_it_is_damage(
    run_file: Path, tmp_path: Path
) -> None:
    # the recorder writes a posture's extra columns first, the required ones last: a kill in
    # the middle of an extra column's write leaves the required columns without that row, so a
    # torn extra row that every required column has is damage, for every reader
    p = tmp_path / "run.h5"
    torn_copy(run_file, p, "postures/quality")
    for args in (["inspect", str(p)], ["report", str(p), "--out", "r"], ["replay", str(p)]):
        if args[0] == "replay":
            args += ["--out", "replay.h5", "--no-identify"]
        r = daq(*args, cwd=tmp_path)
        assert r.returncode == 2, (args, r.stdout, r.stderr)
        assert "/postures/quality" in r.stderr and "checksum" in r.stderr, (args, r.stderr)


def test_a_torn_last_posture_in_a_chunk_of_many_rows_is_damage(
    run_file: Path, tmp_path: Path
) -> None:
    # a file written with postures in chunks of many rows (before a row was a chunk): a torn
    # last chunk takes completed postures with it; that is refused as damage, not cut short
    p = tmp_path / "run.h5"
    with h5py.File(run_file, "r") as src, h5py.File(p, "w") as dst:
        for k, v in src.attrs.items():
            dst.attrs[k] = v
        for name in src:
            if name != "postures":
                src.copy(src[name], dst, name)
        g = dst.create_group("postures")
        for k, ds in src["postures"].items():
            g.create_dataset(
                k, data=ds[()], chunks=(2, *ds.shape[1:]), maxshape=(None, *ds.shape[1:]),
                fletcher32=True,
            )  # fmt: skip
    torn_copy(p, tmp_path / "torn.h5", "postures/joints")
    with pytest.raises(InputError) as info:
        read_run(tmp_path / "torn.h5")
    assert info.value.key == "/postures/joints" and "checksum" in info.value.message
    r = daq("inspect", "torn.h5", cwd=tmp_path)
    assert r.returncode == 2 and "/postures/joints" in r.stderr
