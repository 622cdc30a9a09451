"""The three back-ends swapped by the campaign file alone: the quick campaign on a sim-process
child that serves the rig as resolved (a `--set rig.*` override reaches it, it stops quietly when
`daq run` ends it, its own failures still reach stderr), and with `backend = "hardware"` against
a `daq sim serve` started here as a socketcand daemon and a USB serial adapter would be; the
clock follows a served simulator's speed."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
import tomllib
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import h5py
import numpy as np
import pytest

from calib import InputError
from calib.model import pose_errors
from daq.campaign import load_campaign
from daq.overrides import parse_override
from daq.rig_runtime import check_speed, connect, served_rig_document
from daq.rigfile import load_rig
from daq.runfile import read_run
from daq.simulated import true_rig
from tests.conftest import ROOT

N = 5  # postures per run: identification disabled, so any count is a valid campaign
SHORT = ["--set", f"postures.count={N}", "--set", "identify.enabled=false"]
SIM_PROCESS = ["--set", "rig.backend=sim-process"]
SEED = 5  # the quick rig's own is 1


def quick_copy(tmp_path: Path) -> Path:
    """The quick campaign with its rig and geometry in `tmp_path`; returns the campaign."""
    for name in ("quick-campaign.toml", "quick-rig.toml", "hexaslide.toml"):
        shutil.copy(ROOT / "examples" / name, tmp_path / name)
    return tmp_path / "quick-campaign.toml"


def daq(*args: str, cwd: Path, timeout: float = 180) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "daq.cli", *args],
        capture_output=True,
        text=True,
        cwd=cwd,
        timeout=timeout,
        stdin=subprocess.DEVNULL,
    )


def children(pid: int) -> list[int]:
    out: list[int] = []
    for task in Path(f"/proc/{pid}/task").iterdir():
        out += [int(c) for c in (task / "children").read_text().split()]
    return out


def serving_child(proc: subprocess.Popen[str], limit: float = 60.0) -> int:
    """The pid of `proc`'s simulator child once it serves (its endpoints file exists)."""
    t_end = time.monotonic() + limit
    while time.monotonic() < t_end and proc.poll() is None:
        for kid in children(proc.pid):
            try:
                argv = Path(f"/proc/{kid}/cmdline").read_bytes().split(b"\0")
            except OSError:
                continue
            if b"--endpoints" in argv:
                endpoints = Path(os.fsdecode(argv[argv.index(b"--endpoints") + 1]))
                if endpoints.exists():
                    return kid
        time.sleep(0.05)
    raise AssertionError(f"no simulator child served (exit {proc.poll()})")


def opened_pty(proc: subprocess.Popen[str], limit: float = 30.0) -> None:
    """Wait until `proc` holds a pty open (the serial transport of its rig is connected)."""
    t_end = time.monotonic() + limit
    while time.monotonic() < t_end and proc.poll() is None:
        try:
            fds = list(Path(f"/proc/{proc.pid}/fd").iterdir())
        except OSError:
            fds = []
        for fd in fds:
            try:
                if os.readlink(fd).startswith("/dev/pts/"):
                    return
            except OSError:
                continue
        time.sleep(0.05)
    raise AssertionError(f"the parent opened no pty (exit {proc.poll()})")


def serve(tmp_path: Path, rig: Path, endpoints: Path) -> tuple[subprocess.Popen[str], dict]:
    """`daq sim serve --owned` in its own process; its endpoints once published."""
    proc = subprocess.Popen(
        [sys.executable, "-m", "daq.cli", "sim", "serve", str(rig), "--endpoints", str(endpoints)]
        + ["--owned"],
        cwd=tmp_path,
        stdin=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    t_end = time.monotonic() + 30
    while not endpoints.exists():
        assert proc.poll() is None, proc.communicate()[1]
        assert time.monotonic() < t_end, "no endpoints file"
        time.sleep(0.05)
    return proc, json.loads(endpoints.read_text())


def stop(proc: subprocess.Popen[str]) -> tuple[int, str]:
    """End an `--owned` server by closing its standard input; its status and stderr."""
    _, err = proc.communicate(timeout=10)  # closes stdin
    return proc.returncode, err


def errors(stderr: str) -> list[str]:
    return [line for line in stderr.splitlines() if "error" in line or "behind" in line]


def check_run(path: Path, backend: str, speed: float) -> None:
    """N postures, >= 95 % valid, complete, on `backend`, at `speed` clock seconds per wall s."""
    data = read_run(path)
    assert len(data.measurements) == N
    assert np.mean(data.valid) >= 0.95, data.valid
    with h5py.File(path, "r") as f:
        assert f.attrs["state"] == "complete"
        assert f.attrs["backend"] == backend
        assert f.attrs["clock_ratio"] == pytest.approx(speed, rel=0.01)


# -- the rig a sim-process child serves -------------------------------------------------------


def overridden(tmp_path: Path, *sets: str) -> Any:
    return load_campaign(quick_copy(tmp_path), [parse_override(s) for s in sets])


def test_the_served_rig_is_the_rig_the_campaign_records(tmp_path: Path) -> None:
    fault = 'rig.sim.faults=[{kind = "drop", target = "encoder", start = 1.0, duration = 2.0}]'
    campaign = overridden(tmp_path, "rig.backend=sim-process", f"rig.sim.seed={SEED}", fault)
    doc = served_rig_document(campaign.rig)
    # the resolved campaign's [rig] table (what the run file records), overrides included
    assert doc == campaign.spec.rig
    assert doc["sim"]["seed"] == SEED and doc["sim"]["faults"][0]["kind"] == "drop"
    assert doc["geometry"] == str((tmp_path / "hexaslide.toml").resolve())


def test_an_endpoints_speed_must_be_a_speed() -> None:
    assert check_speed({"speed": 2}, "ep.json") == 2.0
    for bad in ({}, {"speed": "max"}, {"speed": 0}, {"speed": float("nan")}, {"speed": True}):
        with pytest.raises(InputError, match=r"^ep\.json: speed: "):
            check_speed(bad, "ep.json")


@pytest.mark.slow
async def test_connect_serves_the_resolved_rig_at_its_speed(tmp_path: Path) -> None:
    campaign = overridden(
        tmp_path, "rig.backend=sim-process", f"rig.sim.seed={SEED}", "rig.sim.speed=2.5"
    )
    conn = await connect(campaign.rig)
    try:
        ep = conn.endpoints
        assert ep is not None and ep["speed"] == 2.5 and conn.clock.speed == 2.5
        served = load_rig(ep["rig"])  # the file the child was given, read back
        assert served_rig_document(served) == served_rig_document(campaign.rig)
    finally:
        await conn.close()
    assert conn.child is not None and conn.child.returncode == 0  # stopped by its owner


# -- daq run on a sim-process child -----------------------------------------------------------


@pytest.fixture(scope="module")
def sim_process_run(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[Path, Any]]:
    tmp = tmp_path_factory.mktemp("sim-process")
    camp = quick_copy(tmp)
    t0 = time.monotonic()
    args = ["run", str(camp), "--out", "run.h5", *SIM_PROCESS, *SHORT]
    out = daq(*args, "--set", f"rig.sim.seed={SEED}", cwd=tmp)
    print(f"\nsim-process run of {N} postures: {time.monotonic() - t0:.1f} s; {out.stdout}")
    yield tmp / "run.h5", out


@pytest.mark.slow
def test_the_quick_campaign_runs_on_a_sim_process_child(sim_process_run: tuple) -> None:
    path, out = sim_process_run
    assert out.returncode == 0, out.stderr
    check_run(path, "sim-process", 1.5)
    # no error line (the child's "terminated" when daq run ended it) and no falling behind
    assert errors(out.stderr) == [], out.stderr


@pytest.mark.slow
def test_the_child_simulates_the_truth_the_run_records(sim_process_run: tuple) -> None:
    path, out = sim_process_run
    assert out.returncode == 0, out.stderr
    data = read_run(path)
    m = data.measurements.subset(data.valid)
    assert data.truth is not None
    recorded, _ = pose_errors(data.truth, m)
    default_seed = true_rig(load_rig(path.parent / "quick-rig.toml"))  # seed 1, not SEED
    other, _ = pose_errors(default_seed, m)
    # measured against the recorded truth: sensor noise (um, a rotary count); against the rig
    # file's own seed: the Table-I-like errors (mm)
    assert np.max(np.abs(recorded[:, :3])) < 2e-5 and np.max(np.abs(recorded[:, 3])) < 1e-4
    assert np.sqrt(np.mean(other[:, :3] ** 2)) > 5e-4


# -- the child's own messages -----------------------------------------------------------------


def sim_process_rig(tmp_path: Path) -> Path:
    quick_copy(tmp_path)
    text = (tmp_path / "quick-rig.toml").read_text()
    rig = tmp_path / "sp-rig.toml"
    rig.write_text(text.replace('backend = "sim"', 'backend = "sim-process"'))
    return rig


@pytest.mark.slow
def test_a_child_terminated_by_someone_else_is_heard(tmp_path: Path) -> None:
    rig = sim_process_rig(tmp_path)
    proc = subprocess.Popen(
        [sys.executable, "-m", "daq.cli", "probe", str(rig), "--seconds", "3"],
        cwd=tmp_path,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        child = serving_child(proc)
        opened_pty(proc)  # the parent is connected: the child dies under a running probe
        os.kill(child, signal.SIGTERM)
        _, err = proc.communicate(timeout=60)
    finally:
        proc.kill()
    # the child's own line reached the user, and the parent's account of it
    assert "daq: error: terminated (SIGTERM)" in err.splitlines(), err
    assert f"daq sim serve (pid {child}) had exited with status 130" in err, err
    assert proc.returncode in (2, 3), err


@pytest.mark.slow
def test_ctrl_c_reaches_the_parent_which_ends_its_child(tmp_path: Path) -> None:
    rig = sim_process_rig(tmp_path)
    proc = subprocess.Popen(
        [sys.executable, "-m", "daq.cli", "probe", str(rig), "--seconds", "60"],
        cwd=tmp_path,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,  # its own process group, as a terminal's foreground job
    )
    try:
        child = serving_child(proc)
        os.killpg(proc.pid, signal.SIGINT)  # Ctrl-C: the whole group
        _, err = proc.communicate(timeout=20)
    finally:
        proc.kill()
    # one line, the parent's; the child, ended by the parent, is gone
    assert proc.returncode == 130 and err.splitlines() == ["daq: error: interrupted"], err
    assert not Path(f"/proc/{child}").exists()


# -- the clock of a served simulator ----------------------------------------------------------


@pytest.mark.slow
def test_probe_runs_at_the_served_speed(tmp_path: Path) -> None:
    quick_copy(tmp_path)
    text = (tmp_path / "quick-rig.toml").read_text()
    assert "\nspeed = 1.5\n" in text
    (tmp_path / "fast-rig.toml").write_text(text.replace("\nspeed = 1.5\n", "\nspeed = 2.0\n"))
    server, ep = serve(tmp_path, tmp_path / "fast-rig.toml", tmp_path / "ep.json")
    try:
        assert ep["speed"] == 2.0
        out = daq("probe", "quick-rig.toml", "--endpoints", "ep.json", "--json", cwd=tmp_path)
    finally:
        status, err = stop(server)
    assert out.returncode == 0, out.stderr
    rates = {c["channel"]: c["rate_hz"] for c in json.loads(out.stdout)["channels"]}
    # 250 Hz per clock second at the served 2x (on the rig file's 1.5x clock: 333 Hz)
    for ch in ("slider1", "phi", "alpha", "lvdt_analog"):
        assert rates[ch] == pytest.approx(250.0, rel=0.05), rates
    assert out.stderr.splitlines() == [
        "WARNING daq.rig_runtime: the clock runs at 2x, the served simulator's speed; "
        "quick-rig.toml says sim.speed = 1.5"
    ]
    assert status == 0 and err == ""  # the server stopped quietly when its stdin closed


# -- backend = "hardware" against a served simulator ------------------------------------------


def flat(doc: dict, prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in doc.items():
        if isinstance(v, dict):
            out.update(flat(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out


@pytest.mark.slow
def test_the_quick_campaign_on_hardware_that_is_a_served_simulator(tmp_path: Path) -> None:
    camp = quick_copy(tmp_path)
    text = (tmp_path / "quick-rig.toml").read_text()
    # the "hardware": the quick rig's simulator in real time, as a real rig runs
    (tmp_path / "device-rig.toml").write_text(text.replace("\nspeed = 1.5\n", "\nspeed = 1.0\n"))
    server, ep = serve(tmp_path, tmp_path / "device-rig.toml", tmp_path / "ep.json")
    try:
        assert ep["can"] == {
            "interface": "socketcand",
            "host": "127.0.0.1",
            "port": ep["can"]["port"],
            "channel": "can0",
        }
        hw = (
            text.replace('backend = "sim"', 'backend = "hardware"')
            .replace("port = 29536", f"port = {ep['can']['port']}")
            .replace('port = "/dev/ttyUSB0"', f'port = "{ep["serial"]}"')
        )
        (tmp_path / "hw-rig.toml").write_text(hw)
        (tmp_path / "hw-campaign.toml").write_text(
            camp.read_text().replace('rig = "quick-rig.toml"', 'rig = "hw-rig.toml"')
        )
        before, after = flat(tomllib.loads(text)), flat(tomllib.loads(hw))
        changed = {k for k in before.keys() | after.keys() if before.get(k) != after.get(k)}
        # the rig file differs from quick-rig.toml in the backend and the endpoints only
        assert changed == {"backend", "transports.can.port", "transports.lvdt.port"}
        t0 = time.monotonic()
        out = daq("run", "hw-campaign.toml", "--out", "run.h5", *SHORT, cwd=tmp_path)
        print(f"\nhardware run of {N} postures: {time.monotonic() - t0:.1f} s; {out.stdout}")
    finally:
        status, err = stop(server)
    assert out.returncode == 0, out.stderr
    check_run(tmp_path / "run.h5", "hardware", 1.0)
    assert read_run(tmp_path / "run.h5").truth is None  # hardware: no truth known
    assert errors(out.stderr) == [], out.stderr
    # the stand-in rig ended quietly when its stdin closed (whether a loaded host made it fall
    # behind is not this test's business: the run's own checks are above)
    assert status == 0 and [line for line in err.splitlines() if "error" in line] == [], err
