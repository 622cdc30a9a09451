"""`daq check` as a user runs it: a subprocess, its exit status, its one stderr line, its files."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from daq.posture_file import read_postures
from tests.conftest import ROOT

EXAMPLES = ROOT / "examples"


def daq(*args: str, cwd: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "daq.cli", "check", *args],
        cwd=cwd,
        capture_output=True,
        text=True,
        timeout=120,
    )


@pytest.fixture
def work(tmp_path: Path) -> Path:
    for name in ("rig.toml", "hexaslide.toml"):
        (tmp_path / name).write_text((EXAMPLES / name).read_text())
    return tmp_path


RIG = 'rig = "rig.toml"\n'
NO_IDENTIFY = "[identify]\nenabled = false\n"
HEADER = "x_mm,y_mm,z_mm,psi_deg,theta_deg,phi_deg\n"

BROKEN = {
    "unknown key": (RIG + "[postures]\ncont = 20\n", (), "c.toml: postures.cont: unknown key"),
    "wrong type": (
        RIG + "[motion]\nslider_speed = [1]\n",
        (),
        "c.toml: motion.slider_speed: Input should be a valid number",
    ),
    "missing geometry file": (
        RIG + 'geometry = "nowhere.toml"\n',
        (),
        "c.toml: geometry: nowhere.toml: no such file",
    ),
    "CSV row outside the subspace": (
        RIG + '[postures]\nstrategy = "file"\nfile = "p.csv"\n' + NO_IDENTIFY,
        (HEADER + "0,0,520,0,0,0\n0,0,531,0,0,0\n",),
        "p.csv: row 2 (line 3): LVDT +11.00 mm at the nominal",
    ),
    "unreachable posture": (
        RIG + '[postures]\nstrategy = "file"\nfile = "p.csv"\n' + NO_IDENTIFY,
        (HEADER + "0,0,520,0,0,0\n0,0,520,0,0,0\n0,0,1200,0,0,0\n",),
        "p.csv: row 3 (line 4): unreachable: chain 1, 2, 3, 4, 5, 6 cannot close",
    ),
    "count = 0": (RIG + "[postures]\ncount = 0\n", (), "c.toml: postures.count: Input should"),
    "misspelled strategy": (
        RIG + '[postures]\nstrategy = "optimall"\n',
        (),
        "c.toml: postures.strategy: Input should be 'random', 'grid', 'file' or 'optimal'",
    ),
    "subspace too small": (
        RIG + '[postures]\nstrategy = "random"\ncount = 100\nmin_separation = 0.03\n',
        (),
        "c.toml: postures.count: 100 postures asked for, but the subspace holds only",
    ),
}


@pytest.mark.parametrize("case", list(BROKEN))
def test_broken_campaigns_exit_2_with_one_line(work: Path, case: str) -> None:
    text, csv, says = BROKEN[case]
    (work / "c.toml").write_text(text)
    if csv:
        (work / "p.csv").write_text(csv[0])
    before = sorted(p.name for p in work.iterdir())
    r = daq("c.toml", "--plan-out", "plan.csv", cwd=work)
    assert r.returncode == 2, r.stderr
    lines = r.stderr.splitlines()
    assert len(lines) == 1 and lines[0].startswith("daq: error: "), r.stderr
    assert says in lines[0], lines[0]
    assert "Traceback" not in r.stderr and r.stdout == ""
    assert sorted(p.name for p in work.iterdir()) == before  # nothing written


def test_set_errors_name_the_override(work: Path) -> None:
    (work / "c.toml").write_text(RIG)
    r = daq("c.toml", "--set", "postures.strategy=optimul", cwd=work)
    assert r.returncode == 2
    assert "(set by --set postures.strategy=optimul)" in r.stderr
    r = daq("c.toml", "--set", "nonsense", cwd=work)
    assert r.returncode == 2 and r.stderr.startswith("daq: error: --set: nonsense: expected")


@pytest.mark.slow
def test_check_the_example_and_write_the_plan(work: Path) -> None:
    r = daq(str(EXAMPLES / "campaign.toml"), "--plan-out", "plan.csv", cwd=work)
    assert r.returncode == 0, r.stderr
    out = r.stdout
    for text in (
        "100 postures",
        "all checked and inside",
        "estimated duration",
        "condition number",
        "weak (s = ",
        "nearest approach to each limit",
        "LVDT reading, worst case",
        "distance to a stroke end",
        "plan written to plan.csv",
    ):
        assert text in out, text
    table = read_postures(work / "plan.csv")
    assert len(table.poses) == 100
    # the written plan is a posture file: a campaign of it plans the same postures
    from daq.campaign import load_campaign
    from daq.overrides import parse_override
    from sequencer import make_plan

    again = load_campaign(
        EXAMPLES / "campaign.toml",
        [
            parse_override("postures.strategy=file"),
            parse_override(f"postures.file={work / 'plan.csv'}"),
            parse_override("postures.order=as-given"),
        ],
    )
    plan = make_plan(again.plan_spec(), again.nominal)
    assert len(plan) == 100 and plan.moves.setpoint_check.ok.all()
    # an existing output is kept unless --force, and never one of the campaign's inputs (the rig
    # file it names), not even with --force
    r = daq(str(EXAMPLES / "campaign.toml"), "--plan-out", "plan.csv", "-q", cwd=work)
    assert r.returncode == 2 and "exists; use --force" in r.stderr
    rig = EXAMPLES / "sim-rig.toml"  # the campaign's rig file
    before = rig.read_bytes()
    r = daq(str(EXAMPLES / "campaign.toml"), "--plan-out", str(rig), "--force", cwd=work)
    assert r.returncode == 2 and "is one of this command's inputs" in r.stderr
    assert rig.read_bytes() == before
