"""`daq study`: the same table on one worker, on two, on a cluster of separate `dask scheduler`
and `dask worker` processes, and after a worker was killed in mid-study; bad study files refused
with one line, nothing written. Every Dask process listens on 127.0.0.1 only and none outlives
its test."""

from __future__ import annotations

import csv
import io
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import psutil
import pytest

from daq.cli import main
from daq.commands.study import shared_settings
from daq.study.grid import cell_seeds, cells
from daq.study.results import comparable
from daq.study.run import client_for, run_cells
from daq.study.study_file import load_study
from daq.study.task import columns, run_cell
from tests.conftest import EXAMPLE

BIN = Path(sys.executable).parent
STUDY = """\
[study]
name = "small"
seed = 7
holdout_postures = 30

[grid]
rigs = ["rig.toml"]
strategies = ["random", "grid"]
postures = [14, 20, 30]
seeds = 2
"""


@pytest.fixture
def study_file(tmp_path: Path) -> Path:
    shutil.copy(EXAMPLE, tmp_path / "rig.toml")
    path = tmp_path / "small.toml"
    path.write_text(STUDY)
    return path


@pytest.fixture(scope="module")
def reference(tmp_path_factory: pytest.TempPathFactory) -> list[dict[str, Any]]:
    """The small study's table computed in this process, cell by cell, without Dask."""
    d = tmp_path_factory.mktemp("reference")
    shutil.copy(EXAMPLE, d / "rig.toml")
    (d / "small.toml").write_text(STUDY)
    study = load_study(d / "small.toml")
    shared = shared_settings(study)
    return [run_cell(c, shared) for c in cells(study)]


def _dask_children() -> list[psutil.Process]:
    """This process's children but multiprocessing's resource tracker (started once, by the
    first spawned worker, it ends with this process)."""
    out = []
    for p in psutil.Process().children(recursive=True):
        try:
            if p.status() == psutil.STATUS_ZOMBIE or "resource_tracker" in " ".join(p.cmdline()):
                continue
            out.append(p)
        except psutil.NoSuchProcess:
            pass
    return out


@pytest.fixture(autouse=True)
def no_process_left() -> Iterator[None]:
    """No child process (a worker, a nanny, a scheduler) outlives the test."""
    yield
    deadline = time.monotonic() + 10.0
    while _dask_children() and time.monotonic() < deadline:
        time.sleep(0.1)
    left = [p.pid for p in _dask_children()]
    assert not left, f"processes left running: {left}"


def _listening(procs: list[psutil.Process]) -> list[tuple[int, str, int]]:
    found = []
    for p in procs:
        try:
            conns = p.net_connections(kind="inet")
        except psutil.NoSuchProcess:
            continue
        found += [(p.pid, c.laddr.ip, c.laddr.port) for c in conns if c.status == "LISTEN"]
    return found


def _assert_loopback_only(procs: list[psutil.Process]) -> None:
    listening = _listening(procs)
    assert listening, "expected Dask to listen somewhere"
    assert all(ip == "127.0.0.1" for _, ip, _ in listening), listening
    # and every connection of theirs is between two loopback addresses
    for p in procs:
        with_peer = [c for c in p.net_connections(kind="inet") if c.raddr]
        assert all(c.raddr.ip == "127.0.0.1" for c in with_peer), with_peer


def test_seeds_depend_on_grid_coordinates_only(study_file: Path) -> None:
    study = load_study(study_file)
    grid = cells(study)
    assert [c.index for c in grid] == list(range(len(grid))) == list(range(study.n_cells))
    seeds = {c.coords: cell_seeds(study.spec.study.seed, c) for c in grid}
    a, b = grid[0], grid[1]  # the two replicates of the first design
    assert seeds[a.coords].truth != seeds[b.coords].truth
    # every strategy and count of a replicate calibrates the same true rig, on the same hold-out
    same_rig = [c for c in grid if c.replicate == 0]
    assert len({seeds[c.coords].truth for c in same_rig}) == 1
    assert len({seeds[c.coords].holdout_plan for c in same_rig}) == 1
    assert len({seeds[c.coords].noise for c in grid}) == len(grid)  # one error setting
    assert cell_seeds(8, a) != cell_seeds(7, a)


@pytest.mark.slow
def test_one_worker_and_two_give_the_same_table(
    study_file: Path, reference: list[dict[str, Any]]
) -> None:
    study = load_study(study_file)
    grid, shared = cells(study), shared_settings(study)
    assert [r["status"] == "ok" for r in reference].count(True) >= 8
    assert any(r["status"].startswith("not identified") for r in reference)  # 14 postures
    tables = {}
    for n in (1, 2):
        seen: list[list[tuple[int, str, int]]] = []

        def check(done: int, seen: list = seen) -> None:
            if done == 1:
                procs = [psutil.Process(), *_dask_children()]
                _assert_loopback_only(procs)
                seen.append(_listening(procs))

        with client_for(None, n) as client:
            assert len(client.scheduler_info(n_workers=-1)["workers"]) == n
            tables[n] = run_cells(client, grid, shared, on_result=check)
        assert seen
    assert comparable(tables[1]) == comparable(tables[2]) == comparable(reference)
    assert [r["index"] for r in tables[2]] == list(range(len(grid)))
    assert all(r["elapsed_s"] > 0 for r in tables[2])


def _csv_rows(path: Path) -> list[dict[str, str]]:
    rows = list(csv.DictReader(io.StringIO(path.read_text())))
    for r in rows:
        del r["elapsed_s"]
    return rows


@pytest.mark.slow
def test_command_writes_the_table_and_figures(
    study_file: Path, reference: list[dict[str, Any]]
) -> None:
    out = study_file.parent / "out"
    proc = subprocess.run(
        [str(BIN / "daq"), "study", str(study_file), "--out", str(out), "--workers", "2"],
        capture_output=True,
        text=True,
        timeout=300,
        cwd=study_file.parent,
    )
    assert proc.returncode == 0, proc.stderr
    assert proc.stderr == ""
    assert "12 campaigns (8 calibrated, 8 converged) on 2 workers" in proc.stdout
    names = sorted(p.name for p in out.iterdir())
    assert names == ["error_sources.png", "holdout_rms.png", "study.csv", "study.json"]
    for png in ("error_sources.png", "holdout_rms.png"):
        assert (out / png).read_bytes().startswith(b"\x89PNG")
    doc = json.loads((out / "study.json").read_text())
    assert doc["format"] == "hexdaq-study" and doc["columns"] == columns()
    assert doc["study"]["grid"]["postures"] == [14, 20, 30]
    assert doc["run"]["workers"] == 2 and doc["run"]["campaigns"] == 12
    rows = [dict(zip(doc["columns"], r, strict=True)) for r in doc["rows"]]
    assert comparable(rows) == comparable(reference)
    expected = [{k: "" if v is None else str(v) for k, v in r.items()} for r in reference]
    for r in expected:
        del r["elapsed_s"]
    assert _csv_rows(out / "study.csv") == expected
    # an existing DIR is written into only with --force
    before = (out / "study.csv").read_bytes()
    again = subprocess.run(
        [str(BIN / "daq"), "study", str(study_file), "--out", str(out)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert again.returncode == 2
    assert again.stderr.count("\n") == 1 and "--out" in again.stderr and "--force" in again.stderr
    assert (out / "study.csv").read_bytes() == before


# -- a cluster of separate processes ------------------------------------------------------------


def _env() -> dict[str, str]:
    return {**os.environ, "OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1"}


class Cluster:
    """A `dask scheduler` and `dask worker` processes on 127.0.0.1, each in its own session;
    `close()` ends every one of them (SIGTERM, then SIGKILL) and waits for it."""

    def __init__(self, tmp: Path) -> None:
        self.tmp = tmp
        self.file = tmp / "scheduler.json"
        self.procs: list[subprocess.Popen[bytes]] = []
        self.log = open(tmp / "dask.log", "wb")  # noqa: SIM115 (closed by close())
        self.scheduler = self._start(
            "scheduler",
            "--host",
            "127.0.0.1",
            "--port",
            "0",
            "--no-dashboard",
            "--dashboard-address",
            "127.0.0.1:0",
            "--scheduler-file",
            str(self.file),
        )
        deadline = time.monotonic() + 60
        while not (self.file.exists() and self.file.stat().st_size) and time.monotonic() < deadline:
            assert self.scheduler.poll() is None, self.logs()
            time.sleep(0.1)
        self.address = json.loads(self.file.read_text())["address"]
        assert self.address.startswith("tcp://127.0.0.1:")
        self.workers: list[subprocess.Popen[bytes]] = []

    def _start(self, *args: str) -> subprocess.Popen[bytes]:
        p = subprocess.Popen(
            [str(BIN / "dask"), *args],
            stdout=self.log,
            stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL,
            env=_env(),
            cwd=self.tmp,
            start_new_session=True,
        )
        self.procs.append(p)
        return p

    def add_worker(self, name: str) -> subprocess.Popen[bytes]:
        w = self._start(
            "worker",
            "--scheduler-file",
            str(self.file),
            "--host",
            "127.0.0.1",
            "--nthreads",
            "1",
            "--no-nanny",
            "--no-dashboard",
            # without it the worker's HTTP endpoints listen on every interface
            "--dashboard-address",
            "127.0.0.1:0",
            "--name",
            name,
            "--local-directory",
            str(self.tmp / f"worker-{name}"),
        )
        self.workers.append(w)
        return w

    def wait_for_workers(self, client: Any, n: int) -> None:
        deadline = time.monotonic() + 60
        while len(client.scheduler_info(n_workers=-1)["workers"]) < n:
            assert time.monotonic() < deadline, self.logs()
            for w in self.workers:
                assert w.poll() is None, self.logs()
            time.sleep(0.1)

    def logs(self) -> str:
        self.log.flush()
        return (self.tmp / "dask.log").read_text(errors="replace")[-4000:]

    def close(self) -> None:
        for p in reversed(self.procs):
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
        for p in reversed(self.procs):
            try:
                p.wait(timeout=10)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait(timeout=10)
        self.log.close()


@pytest.fixture
def cluster_dir(tmp_path: Path) -> Path:
    d = tmp_path / "cluster"
    d.mkdir()
    return d


@pytest.mark.slow
def test_a_study_runs_on_a_cluster_of_separate_processes(
    cluster_dir: Path, study_file: Path, reference: list[dict[str, Any]]
) -> None:
    c = Cluster(cluster_dir)
    try:
        c.add_worker("w1")
        from distributed import Client

        with Client(c.address, timeout=30) as client:
            c.wait_for_workers(client, 1)
        _assert_loopback_only([psutil.Process(p.pid) for p in c.procs])
        out = study_file.parent / "remote"
        proc = subprocess.run(
            [
                str(BIN / "daq"),
                "study",
                str(study_file),
                "--scheduler",
                c.address,
                "--out",
                str(out),
            ],
            capture_output=True,
            text=True,
            timeout=300,
        )
        assert proc.returncode == 0, proc.stderr + c.logs()
        assert "on 1 workers" in proc.stdout
        doc = json.loads((out / "study.json").read_text())
        assert doc["run"]["scheduler"] == c.address
        rows = [dict(zip(doc["columns"], r, strict=True)) for r in doc["rows"]]
        assert comparable(rows) == comparable(reference)
        # the cluster is left running for the next study
        assert all(p.poll() is None for p in c.procs)
    finally:
        c.close()


@pytest.mark.slow
def test_a_worker_killed_in_mid_study_loses_no_result(
    cluster_dir: Path, study_file: Path, reference: list[dict[str, Any]]
) -> None:
    study = load_study(study_file)
    grid, shared = cells(study), shared_settings(study)
    c = Cluster(cluster_dir)
    try:
        victim = c.add_worker("victim")
        c.add_worker("survivor")
        killed: list[list[str]] = []
        with client_for(c.address, 0) as client:
            c.wait_for_workers(client, 2)
            workers = client.scheduler_info(n_workers=-1)["workers"]
            victim_addr = next(a for a, w in workers.items() if w["name"] == "victim")

            def kill(done: int) -> None:
                if killed:
                    return
                busy = client.processing(workers=[victim_addr])[victim_addr]
                if busy:  # its task(s) in hand: lost with it, to be run again elsewhere
                    os.kill(victim.pid, signal.SIGKILL)
                    killed.append(list(busy))

            rows = run_cells(client, grid, shared, on_result=kill)
            left = client.scheduler_info(n_workers=-1)["workers"]
        assert killed and killed[0], "the victim was never killed with work in hand"
        assert victim.wait(timeout=10) == -signal.SIGKILL
        assert [w["name"] for w in left.values()] == ["survivor"]
        assert len(rows) == len(grid)
        assert comparable(rows) == comparable(reference)
    finally:
        c.close()


# -- bad input ---------------------------------------------------------------------------------


def _bad(tmp: Path, text: str | None, capsys: pytest.CaptureFixture[str]) -> tuple[int, str]:
    path = tmp / "bad.toml"
    if text is not None:
        shutil.copy(EXAMPLE, tmp / "rig.toml")
        path.write_text(text)
    out = tmp / "out"
    capsys.readouterr()
    status = main(["study", str(path), "--out", str(out)])
    err = capsys.readouterr().err
    assert not out.exists()
    assert not [p for p in tmp.iterdir() if p.name.startswith(".hexdaq-")]
    return status, err


GOOD_GRID = '[grid]\nrigs = ["rig.toml"]\npostures = [20]\n'


@pytest.mark.parametrize(
    ("text", "key", "says"),
    [
        (GOOD_GRID + "colour = 1\n", "grid.colour", "unknown key"),
        ("[study]\nname = 'x'\n", "grid", "missing (required)"),
        (GOOD_GRID.replace("[20]", "[0]"), "grid.postures[1]", "greater than or equal to 1"),
        (GOOD_GRID.replace("[20]", "[20, 20]"), "grid.postures", "given twice"),
        (GOOD_GRID + "seeds = '3'\n", "grid.seeds", "valid integer"),
        (GOOD_GRID + "noise = [-1.0]\n", "grid.noise[1]", "greater than or equal to 0"),
        (GOOD_GRID + "strategies = ['file']\n", "grid.strategies[1]", "'random', 'grid'"),
        (GOOD_GRID + "errors = ['table1', 'tabel1']\n", "grid.errors[2]", "unknown error preset"),
        (GOOD_GRID + "errors = ['table1 without nothing']\n", "grid.errors[1]", "effect"),
        (GOOD_GRID.replace("rig.toml", "nowhere.toml"), "grid.rigs[1]", "nowhere.toml"),
        (
            GOOD_GRID + "[identify]\nfix = ['chain9.l']\n",
            "identify.fix[1]",
            "'chain9.l' matches no",
        ),
        (GOOD_GRID + "[study]\nseed = -1\n", "study.seed", "greater than or equal to 0"),
        (GOOD_GRID + "[workspace]\ntilt_limit_deg = 0\n", "workspace.tilt_limit_deg", "greater"),
        (
            GOOD_GRID + "model_extensions = ['none', 'ujoint,gears']\n",
            "grid.model_extensions[2]",
            "gears",
        ),
        (
            GOOD_GRID + "model_extensions = ['all']\n[identify]\nmethod = 'ik-residual'\n",
            "grid.model_extensions",
            "needs identify.method = 'fk'",
        ),
        (GOOD_GRID + "[identify]\nmax_evaluations = 0\n", "identify.max_evaluations", "greater"),
        ("[grid\n", "", "TOML"),
    ],
)
def test_bad_study_files_are_one_line_exit_2_nothing_written(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], text: str, key: str, says: str
) -> None:
    status, err = _bad(tmp_path, text, capsys)
    assert status == 2
    assert err.count("\n") == 1 and err.startswith("daq: error: "), err
    assert f"{tmp_path / 'bad.toml'}: {key}" in err, err
    assert says in err, err


def test_a_missing_study_file_and_bad_options(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    status, err = _bad(tmp_path, None, capsys)
    assert status == 2 and err.count("\n") == 1 and "bad.toml" in err, err
    (tmp_path / "s.toml").write_text(GOOD_GRID)
    shutil.copy(EXAMPLE, tmp_path / "rig.toml")
    for argv, says in (
        (["--workers", "0"], "--workers"),
        (["--workers", "2", "--scheduler", "tcp://127.0.0.1:1"], "--workers"),
        (["--out", str(tmp_path / "s.toml")], "is one of this command's inputs"),
        (["--out", str(tmp_path / "no" / "dir")], "does not exist"),
    ):
        assert main(["study", str(tmp_path / "s.toml"), *argv]) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and says in err, err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["rig.toml", "s.toml"]


def test_error_settings_and_model_extensions_reach_the_simulator_and_identifier(
    tmp_path: Path,
) -> None:
    shutil.copy(EXAMPLE, tmp_path / "rig.toml")
    path = tmp_path / "ext.toml"
    path.write_text(
        '[study]\nholdout_postures = 20\n[grid]\nrigs = ["rig.toml"]\npostures = [40]\n'
        'errors = ["table1", "paper only encoder_coupling"]\n'
        'model_extensions = ["none", "encoder"]\n'
        # a pattern of a group no cell identifies is left out (of the plan's too)
        '[identify]\nfix = ["incl.misalign_z"]\n'
    )
    study = load_study(path)
    shared = shared_settings(study)
    rows = {(c.errors, c.model_extension): run_cell(c, shared) for c in cells(study)}
    plain, coupled = rows["table1", "none"], rows["paper only encoder_coupling", "none"]
    extended = rows["paper only encoder_coupling", "encoder"]
    assert plain["status"] == extended["status"] == "ok", rows
    # the same true rig and postures: the coupling turns phi only
    assert plain["holdout_before_x_mm"] == pytest.approx(coupled["holdout_before_x_mm"], rel=1e-6)
    assert coupled["holdout_after_phi_deg"] > 3 * plain["holdout_after_phi_deg"]
    assert (extended["n_free"], coupled["n_free"]) == (57, 56)
    assert extended["n_valid"] == coupled["n_valid"]  # the same campaign, identified twice
    assert extended["holdout_after_phi_deg"] < coupled["holdout_after_phi_deg"]


@pytest.mark.slow
def test_sigint_stops_the_study_and_its_cluster(tmp_path: Path) -> None:
    """SIGINT in mid-study: exit status 130, one line, no output, no worker left."""
    shutil.copy(EXAMPLE, tmp_path / "hexaslide.toml")
    study = tmp_path / "long.toml"
    study.write_text(
        STUDY.replace('"rig.toml"', '"hexaslide.toml"').replace("seeds = 2", "seeds = 50")
    )
    out = tmp_path / "out"
    proc = subprocess.Popen(
        [str(BIN / "daq"), "study", str(study), "--out", str(out), "--workers", "2"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        deadline = time.monotonic() + 120
        workers: list[psutil.Process] = []
        while len(workers) < 2 and time.monotonic() < deadline:  # the nannies and their workers
            assert proc.poll() is None, proc.communicate()
            workers = psutil.Process(proc.pid).children(recursive=True)
            time.sleep(0.2)
        time.sleep(2.0)
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 130
    assert err == "daq: error: interrupted\n", err
    assert not out.exists()
    psutil.wait_procs(workers, timeout=10)
    assert not [w.pid for w in workers if w.is_running() and w.status() != psutil.STATUS_ZOMBIE]
