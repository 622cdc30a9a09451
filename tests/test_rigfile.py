"""Rig files: validation with precise messages, and bad configuration answered with exit 2."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from calib import InputError
from daq.rigfile import load_rig
from tests.conftest import ROOT

RIG = ROOT / "examples" / "rig.toml"
GOOD = RIG.read_text()


def write(tmp_path: Path, text: str) -> Path:
    p = tmp_path / "rig.toml"
    p.write_text(
        text.replace(
            'geometry = "hexaslide.toml"', f'geometry = "{ROOT / "examples" / "hexaslide.toml"}"'
        )
    )
    return p


def daq(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "daq.cli", *args], capture_output=True, text=True, timeout=120
    )


def one_line(r: subprocess.CompletedProcess[str], *words: str) -> None:
    assert r.returncode == 2, (r.returncode, r.stderr)
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in r.stderr, r.stderr
    for w in words:
        assert w in lines[0], (w, lines[0])


def test_example_rig_loads() -> None:
    rig = load_rig(RIG)
    assert rig.spec.backend == "sim" and set(rig.spec.devices) == {
        "sliders",
        "rotary",
        "inclinometer",
        "lvdt",
        "lvdt_analog",
        "servo",
    }
    assert rig.nominal.L0 == 0.52


@pytest.mark.parametrize(
    ("old", "new", "key", "words"),
    [
        (
            'driver = "ds3002-encoder"',
            'driver = "ds3003-encoder"',
            "devices.sliders.driver",
            "unknown driver 'ds3003-encoder'",
        ),
        (
            'transport = "lvdt"',
            'transport = "meter"',
            "devices.lvdt.transport",
            "no transport named 'meter'",
        ),
        ('backend = "sim"', 'backend = "simulated"', "backend", "'sim'"),
        ("seed = 1", "sede = 1", "sim.sede", "unknown key"),
        ("meter_hz = 50.0", "meter_hz = 33.0", "sim.rates.meter_hz", "must divide tick_hz"),
        ("tick_hz = 1000.0", "tick_hz = 0.0", "sim.rates.tick_hz", "greater than 0"),
        ("speed = 1.0", "speed = inf", "sim.speed", "finite number"),
        (
            "lvdt_noise = 2e-6",
            "lvdt_noise = -2e-6",
            "sim.noise.lvdt_noise",
            "greater than or equal",
        ),
        ("port = 29536", "port = 0", "transports.can.port", "greater than or equal to 1"),
        (
            'driver = "pml1000-lvdt"\ntransport = "lvdt"',
            'driver = "pml1000-lvdt"\ntransport = "can"',
            "devices.lvdt.transport",
            "needs a serial transport",
        ),
    ],
)
def test_bad_rig_files(tmp_path: Path, old: str, new: str, key: str, words: str) -> None:
    assert old in GOOD
    p = write(tmp_path, GOOD.replace(old, new, 1))
    with pytest.raises(InputError) as info:
        load_rig(p)
    assert info.value.key == key, str(info.value)
    assert words in str(info.value)


def test_cli_unknown_driver(tmp_path: Path) -> None:
    p = write(tmp_path, GOOD.replace('driver = "ds3001-rotary"', 'driver = "bei-rotary"'))
    one_line(daq("probe", str(p)), str(p), "devices.rotary.driver", "unknown driver 'bei-rotary'")
    one_line(
        daq("sim", "serve", str(p), "--endpoints", str(tmp_path / "e.json")),
        "devices.rotary.driver",
    )
    assert not (tmp_path / "e.json").exists()


def test_cli_missing_endpoint(tmp_path: Path) -> None:
    ep = tmp_path / "endpoints.json"
    ep.write_text(json.dumps({"serial": "/dev/null"}))
    one_line(daq("probe", str(RIG), "--endpoints", str(ep)), str(ep), "can", "missing endpoint")


def test_cli_port_that_does_not_exist(tmp_path: Path) -> None:
    text = (
        GOOD.replace('backend = "sim"', 'backend = "hardware"')
        .replace('interface = "socketcand"', 'interface = "virtual"')
        .replace("/dev/ttyUSB0", str(tmp_path / "ttyUSB9"))
    )
    p = write(tmp_path, text)
    one_line(daq("probe", str(p)), str(p), "transports.lvdt.port", "does not exist")


def test_cli_missing_rig_file(tmp_path: Path) -> None:
    one_line(daq("probe", str(tmp_path / "none.toml")), "no such file")


def test_probe_in_process_sim() -> None:
    """Rates per second of source time: the frames' own stamps for CAN (a host that falls
    behind and catches up in a burst counts the same), arrival for the serial line."""
    r = daq("probe", str(RIG), "--json")
    assert r.returncode == 0, r.stderr
    doc = json.loads(r.stdout)
    assert doc["healthy"] and doc["backend"] == "sim"
    rows = {c["channel"]: c for c in doc["channels"]}
    for ch in ("slider1", "slider6", "phi", "alpha", "lvdt_analog"):
        assert rows[ch]["rate_hz"] == pytest.approx(1000, abs=0.5), rows[ch]
    assert rows["axis1"]["rate_hz"] == pytest.approx(100, abs=0.5)
    assert rows["lvdt"]["rate_hz"] == pytest.approx(50, rel=0.1)
    assert isinstance(rows["lvdt"]["raw"], str) and rows["lvdt"]["raw"][0] in "+-"


def test_a_campaign_file_holding_the_rig(tmp_path: Path) -> None:
    lines = []
    for line in GOOD.splitlines():
        if line.startswith("[["):
            line = "[[rig." + line[2:]
        elif line.startswith("["):
            line = "[rig." + line[1:]
        lines.append(line)
    body = "\n".join(lines).replace(
        'geometry = "hexaslide.toml"', f'geometry = "{ROOT / "examples" / "hexaslide.toml"}"'
    )
    head, _, rest = body.partition("[rig.transports.can]")
    campaign = tmp_path / "campaign.toml"
    campaign.write_text("[postures]\ncount = 100\n\n[rig]\n" + head + "[rig.transports.can]" + rest)
    rig = load_rig(campaign)
    assert set(rig.spec.devices) == {
        "sliders",
        "rotary",
        "inclinometer",
        "lvdt",
        "lvdt_analog",
        "servo",
    }


def test_probe_with_the_simulator_in_a_child_process(tmp_path: Path) -> None:
    p = write(tmp_path, GOOD.replace('backend = "sim"', 'backend = "sim-process"'))
    r = daq("probe", str(p), "--json")
    assert r.returncode == 0, r.stderr
    doc = json.loads(r.stdout)
    assert doc["healthy"] and doc["backend"] == "sim-process" and len(doc["channels"]) == 17


@pytest.mark.parametrize(
    ("fault", "key", "words"),
    [
        ('kind = "silence"\ntarget = "encoder"', "sim.faults[1].target", "acts on: bus"),
        ('kind = "garble"\ntarget = "adc"', "sim.faults[1].target", "acts on: meter"),
        ('kind = "servo"\ntarget = "meter"', "sim.faults[1].target", "acts on: servo"),
        ('kind = "drop"\ntarget = "encoder"\nduration = -1.0', "sim.faults[1].duration", "0"),
        ('kind = "drop"\ntarget = "encoder"\nstart = -2.0', "sim.faults[1].start", "0"),
        ('kind = "stuck"\ntarget = "adc"\nchannel = 3', "sim.faults[1].channel", "0 to 2"),
        ('kind = "noise"\ntarget = "encoder"', "sim.faults[1].magnitude", "magnitude > 0"),
        ('kind = "drop"\ntarget = "adc"\nprobability = 0.0', "sim.faults[1].probability", "0"),
    ],
)
def test_faults_need_a_target_they_can_act_on(
    tmp_path: Path, fault: str, key: str, words: str
) -> None:
    p = write(tmp_path, GOOD + f"\n[[sim.faults]]\n{fault}\n")
    with pytest.raises(InputError) as info:
        load_rig(p)
    assert info.value.key == key, str(info.value)
    assert words in info.value.message


def test_every_applicable_fault_is_accepted(tmp_path: Path) -> None:
    from daq.simulated import fault_targets

    FAULT_TARGETS, _ = fault_targets()
    faults = "".join(
        f'\n[[sim.faults]]\nkind = "{kind}"\ntarget = "{target}"\nmagnitude = 1e-3\n'
        for kind, targets in FAULT_TARGETS.items()
        for target in targets
    )
    rig = load_rig(write(tmp_path, GOOD + faults))
    assert len(rig.spec.sim.faults) == sum(len(t) for t in FAULT_TARGETS.values())
