"""The campaign file: defaults, validation in one line, `--set`, the resolved campaign as text."""

from __future__ import annotations

import math
import tomllib
from pathlib import Path

import numpy as np
import pytest

from calib import InputError
from daq.campaign import FAULT_KINDS, CampaignSpec, load_campaign, loads_campaign
from daq.overrides import parse_override
from daq.posture_file import posture_table, read_postures
from sequencer import compare_plans, make_plan
from tests.conftest import ROOT

EXAMPLE = ROOT / "examples" / "campaign.toml"
RIG = ROOT / "examples" / "rig.toml"
GEOMETRY = ROOT / "examples" / "hexaslide.toml"


def write(tmp: Path, text: str, name: str = "c.toml") -> Path:
    p = tmp / name
    p.write_text(text)
    return p


def sets(*texts: str) -> list:
    return [parse_override(t) for t in texts]


def test_the_example_states_every_default() -> None:
    """examples/campaign.toml writes out the defaults: besides its rig, name, posture count, and
    the four values it marks "this campaign" (motion at the servos' limits, shorter settle and
    acquisition windows), it is what a file giving only the rig validates to."""
    doc = tomllib.loads(EXAMPLE.read_text())
    spec = CampaignSpec.model_validate(doc)
    bare = CampaignSpec.model_validate({"rig": "rig.toml"})
    own = {
        "rig": True,
        "campaign": {"name"},
        "postures": {"count"},
        "acquire": {"duration"},
        "motion": {"slider_speed", "slider_acceleration"},
        "settle": {"window"},
    }
    assert spec.model_dump(exclude=own) == bare.model_dump(exclude=own)
    assert EXAMPLE.read_text().count("this campaign") == 4 + 1  # the four, and the header's word
    assert set(spec.faults.rules()) == set(FAULT_KINDS.values())


def test_example_resolves(tmp_path: Path) -> None:
    c = load_campaign(EXAMPLE)
    p = c.spec.postures
    assert (p.count, p.seed, p.strategy) == (100, 1, "optimal")
    assert c.spec.acquire.duration == 0.3
    assert c.rig.spec.backend == "sim" and c.nominal.name == "HexaSlide"
    assert c.rig.spec.sim.stepped
    assert [x.name for x in c.inputs] == ["campaign.toml", "sim-rig.toml", "hexaslide.toml"]
    spec = c.plan_spec()
    assert spec.postures.count == 100 and spec.limits.model_error.lateral == 0.04
    assert spec.adapt is None and spec.return_home


def test_resolved_text_reads_back_to_the_same_campaign_and_plan(tmp_path: Path) -> None:
    c = load_campaign(
        EXAMPLE,
        sets("postures.count=24", "rig.sim.speed=5", "campaign.seed=9", "acquire.samples=100"),
    )
    assert c.acquire_duration == 2.0  # 100 samples of the panel meter at 50 Hz
    text = c.text()
    assert "# --set rig.sim.speed=5" in text
    again = loads_campaign(text, tmp_path / "recorded.toml")
    assert again.spec == c.spec
    assert again.rig.spec.sim.speed == 5.0 and again.spec.postures.seed == 9
    # the rig is inline now and every path absolute: the text stands on its own
    doc = tomllib.loads(text)
    assert isinstance(doc["rig"], dict) and Path(doc["geometry"]).is_absolute()
    a = make_plan(c.plan_spec(), c.nominal)
    b = make_plan(again.plan_spec(), again.nominal)
    assert compare_plans(a, b) == {"sliders": 0.0, "setpoints": 0.0, "durations": 0.0}


def test_overrides_are_read_as_toml_else_text(tmp_path: Path) -> None:
    ov = sets("postures.count=20", "rig.backend=sim-process", "rig.sim.speed=5", "x.y=[1, 2]")
    assert [o.value for o in ov] == [20, "sim-process", 5, [1, 2]]
    c = load_campaign(EXAMPLE, ov[:3])
    assert c.spec.postures.count == 20
    assert c.rig.spec.backend == "sim-process" and c.rig.spec.sim.speed == 5.0
    for bad in ("postures.count", "=3", "a..b=1", " =2"):
        with pytest.raises(InputError, match="--set"):
            parse_override(bad)


@pytest.mark.parametrize(
    ("text", "overrides", "key", "says"),
    [
        ('rig = "rig.toml"\n[postures]\ncont = 20\n', (), "postures.cont", "unknown key"),
        ('rig = "rig.toml"\n', ("postures.cont=3",), "postures.cont", "set by --set"),
        ('rig = "rig.toml"\n[postures]\ncount = "many"\n', (), "postures.count", "'many'"),
        ('rig = "rig.toml"\n[postures]\ncount = 0\n', (), "postures.count", "greater than 0"),
        ('rig = "rig.toml"\n[postures]\nstrategy = "optimul"\n', (), "postures.strategy", "got"),
        ('rig = "rig.toml"\ngeometry = "gone.toml"\n', (), "geometry", "no such file"),
        ("[postures]\ncount = 5\n", (), "rig", "missing"),
        ('rig = "none.toml"\n', (), "rig", "no such file"),
        ('rig = "rig.toml"\n[settle]\nwindow = 6.0\n', (), "settle.timeout", "longer"),
        ('rig = "rig.toml"\n[acquire]\nduration = 1.0\nsamples = 5\n', (), "acquire", "not both"),
        ('rig = "rig.toml"\n[faults]\nstale = "ignore"\n', (), "faults.stale.action", "got"),
        ('rig = "rig.toml"\n[identify]\nfix = ["chain9.l"]\n', (), "identify.fix", "matches no"),
        ('rig = "rig.toml"\n[postures]\nstrategy = "file"\n', (), "postures.file", "missing"),
        ('rig = "rig.toml"\n[postures]\ncount = 10\n', (), "postures.count", "at least 19"),
        (
            'rig = "rig.toml"\n[postures]\ncount = 20\n[postures.adapt]\nenabled = true\n',
            (),
            "postures.adapt.count",
            "no posture for the second stage",
        ),
        ('rig = "rig.toml"\n', ("rig.sim.speed=-1",), "sim.speed", "set by --set rig.sim.speed"),
        ('rig = "rig.toml"\n', ("postures=3",), "postures", "should be a table"),
    ],
)
def test_bad_campaigns_are_one_line(
    tmp_path: Path, text: str, overrides: tuple, key: str, says: str
) -> None:
    for f in (RIG, GEOMETRY):
        (tmp_path / f.name).write_text(f.read_text())
    path = write(tmp_path, text)
    with pytest.raises(InputError) as err:
        load_campaign(path, sets(*overrides))
    assert err.value.key == key, str(err.value)
    assert says in err.value.message
    assert "\n" not in str(err.value)


def test_an_inline_rig_is_told_under_rig(tmp_path: Path) -> None:
    rig = RIG.read_text().replace('geometry = "hexaslide.toml"', f'geometry = "{GEOMETRY}"')
    inline = "\n".join(
        line if not line.startswith("[") else "[rig." + line[1:] for line in rig.splitlines()
    )
    head, _, rest = inline.partition("[rig.")
    text = "[rig]\n" + head + "\n[rig." + rest
    c = load_campaign(write(tmp_path, text))
    assert c.rig.spec.name == "HexaSlide default rig"
    bad = text.replace('backend = "sim"', 'backend = "simulated"')
    with pytest.raises(InputError) as err:
        load_campaign(write(tmp_path, bad))
    assert err.value.key == "rig.backend" and err.value.source.endswith("c.toml")


def test_posture_files(tmp_path: Path) -> None:
    poses = np.array([[0.001, -0.002, 0.52, 0.01, -0.02, 0.1], [0.0, 0.0, 0.519, 0.0, 0.0, 0.0]])
    text = posture_table(poses, {"note": np.array(["a", "b"])})
    got = read_postures(write(tmp_path, text, "p.csv"))
    np.testing.assert_allclose(got.poses, poses, atol=1e-9)
    assert got.where(2) == "row 2 (line 3)"
    bare = "# postures\nphi,x,y,z,psi,theta\n\n5.0,1,2,520,0,0\n"
    got = read_postures(write(tmp_path, bare, "q.csv"))
    np.testing.assert_allclose(got.poses[0], [0.001, 0.002, 0.52, 0, 0, math.radians(5)])
    for body, says in [
        ("", "is empty"),
        ("x,y,z,psi,theta\n", "no column phi_deg"),
        ("x,y,z,psi,theta,phi\n", "no postures"),
        ("x,y,z,psi,theta,phi\n1,2,3,4,5\n", "row 1 (line 2)"),
        ("x,y,z,psi,theta,phi\n1,2,3,4,5,six\n", "phi_deg: 'six' is not a number"),
        ("x,y,z,psi,theta,phi\n1,2,nan,4,5,6\n", "not finite"),
    ]:
        with pytest.raises(InputError) as err:
            read_postures(write(tmp_path, body, "bad.csv"))
        assert says in str(err.value), str(err.value)


def test_a_file_campaign_counts_its_rows(tmp_path: Path) -> None:
    poses = make_plan(load_campaign(EXAMPLE, sets("postures.count=30")).plan_spec(), _g()).poses
    write(tmp_path, posture_table(poses), "p.csv")
    for f in (RIG, GEOMETRY):
        (tmp_path / f.name).write_text(f.read_text())
    c = load_campaign(
        write(tmp_path, 'rig = "rig.toml"\n[postures]\nstrategy = "file"\nfile = "p.csv"\n')
    )
    assert c.spec.postures.count == 30 and c.postures_file is not None
    assert Path(c.spec.postures.file).is_absolute()
    plan = make_plan(c.plan_spec(), c.nominal)
    assert len(plan) == 30
    with pytest.raises(InputError, match="does not match the 30 postures"):
        load_campaign(c.path, sets("postures.count=31"))


def _g():
    from calib import Geometry

    return Geometry.load(GEOMETRY)
