"""A geometry that validates but reaches no posture is told in the user's terms, by file and key,
and quickly; so is a run that leaves too few postures to identify from."""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from calib import (
    Geometry,
    GeometryError,
    IdentificationError,
    IdentifyOptions,
    InputError,
    Measurements,
    hexaslide,
    identify,
)
from calib.workspace import EMPTY_AFTER, Workspace, sample_postures
from sim_devices import synthesize
from tests.conftest import EXAMPLE, ROOT

GOOD = EXAMPLE.read_text()


def _geometry(tmp_path: Path, text: str) -> tuple[Path, Geometry]:
    path = tmp_path / "g.toml"
    path.write_text(text)
    return path, Geometry.load(path)


@pytest.mark.parametrize(
    ("label", "edit", "key", "words"),
    [
        # every slider would sit below its stroke
        ("links of 1 m", lambda t: t.replace("l = 0.69", "l = 1.0"), "mechanism", "stroke"),
        # the platform hangs 3 m below the base: no link reaches a rail
        ("device 3 m long", lambda t: t.replace("L0 = 0.52", "L0 = 3.0"), "mechanism", "close"),
        (
            "LVDT range below the margin",
            lambda t: t + "lvdt_range = 0.001\n",
            "device.lvdt_range",
            "planning margin",
        ),
    ],
)
def test_empty_workspace_is_a_geometry_error(tmp_path, label, edit, key, words) -> None:
    path, g = _geometry(tmp_path, edit(GOOD))
    assert g.source == str(path)
    t0 = time.perf_counter()
    with pytest.raises(GeometryError) as info:
        sample_postures(g, 100_000, np.random.default_rng(1))
    assert time.perf_counter() - t0 < 5.0  # given up after EMPTY_AFTER candidates, not 200 rounds
    msg = str(info.value)
    assert info.value.source == str(path) and info.value.key == key
    assert msg.startswith(f"{path}: {key}: no posture of the workspace is reachable: ")
    assert words in msg and "\n" not in msg


def test_empty_workspace_names_the_chains_and_the_numbers(tmp_path) -> None:
    _, g = _geometry(tmp_path, GOOD.replace("l = 0.69", "l = 1.0"))
    with pytest.raises(GeometryError) as info:
        sample_postures(g, 100, np.random.default_rng(2))
    msg = info.value.message
    assert f"of {EMPTY_AFTER} postures drawn" in msg
    assert "sliders of chains 1, 2, 3, 4, 5, 6 are never inside the stroke" in msg
    assert "0.005 to 0.295 m" in msg  # the stroke less the workspace's 5 mm margin


def test_a_thin_workspace_is_told_apart_from_an_empty_one() -> None:
    # sliders kept 12 cm inside their 30 cm stroke: a few per cent of the candidates remain
    g = hexaslide()
    thin = Workspace(stroke_margin=0.12)
    with pytest.raises(GeometryError, match=r"almost empty: \d+ of 200 .* fewer than the 50"):
        sample_postures(g, 50, np.random.default_rng(3), thin, max_rounds=1)
    x = sample_postures(g, 50, np.random.default_rng(3), thin)  # with the default budget
    assert x.shape == (50, 6)


def test_sampling_keeps_its_stream_and_bounds_its_rounds() -> None:
    # the same seed gives the same postures as before rounds were bounded (n <= MAX_ROUND / 4)
    g = hexaslide()
    a = sample_postures(g, 500, np.random.default_rng(4))
    b = sample_postures(g, 500, np.random.default_rng(4))
    np.testing.assert_array_equal(a, b)
    assert sample_postures(g, 0, np.random.default_rng(4)).shape == (0, 6)


def test_cli_synth_with_an_empty_workspace_is_one_line(tmp_path) -> None:
    path, _ = _geometry(tmp_path, GOOD.replace("l = 0.69", "l = 1.0"))
    out = tmp_path / "run.h5"
    p = subprocess.run(
        [sys.executable, "-m", "daq.cli", "synth", str(out), "--model", str(path)],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=120,
    )
    assert p.returncode == 2, p.stderr
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in p.stderr
    assert lines[0].startswith(f"daq: error: {path}: mechanism: no posture of the workspace")
    assert not out.exists()


def test_too_few_postures_says_why() -> None:
    nominal = hexaslide()
    camp = synthesize(nominal, 40, 11)
    m = camp.measurements.subset(camp.valid)
    joints = m.joints.copy()
    joints[:20] += 0.3  # sliders 30 cm further: outside the stroke
    joints[20:25] = np.nan
    bad = Measurements(joints, m.lvdt, m.alpha, m.beta, m.phi, m.pose_cmd)
    with pytest.raises(IdentificationError) as info:
        identify(nominal, bad)
    msg = str(info.value)
    assert "postures are needed" in msg
    assert f"of {len(m)} postures: 5 with a reading that is not a finite number" in msg
    assert "20 with a slider reading more than 1 cm outside its stroke" in msg
    assert not isinstance(info.value, InputError)


@pytest.mark.parametrize("method", ["fk", "ik-residual"])
def test_identify_from_a_nominal_that_reaches_nothing_is_a_geometry_error(
    tmp_path, method: str
) -> None:
    camp = synthesize(hexaslide(), 40, 12)
    m = camp.measurements.subset(camp.valid)
    path, nominal = _geometry(tmp_path, GOOD.replace("l = 0.69", "l = 1.0"))
    with pytest.raises(GeometryError) as info:
        identify(nominal, m, IdentifyOptions(method=method))
    assert info.value.source == str(path) and info.value.key == "mechanism"
    msg = info.value.message
    assert msg.startswith(f"no posture of the run is reachable with this geometry: at the {len(m)}")
    assert "never inside the stroke" in msg and "10 mm of tolerance is -0.01 to 0.31 m" in msg
    # a nominal off by the Table-I-like errors (35 mm) is no such thing
    assert identify(hexaslide(), m, IdentifyOptions(method=method)).success


def test_cli_identify_from_a_nominal_that_reaches_nothing_is_one_line(tmp_path) -> None:
    run = tmp_path / "run.h5"
    good = subprocess.run(
        [sys.executable, "-m", "daq.cli", "synth", str(run), "--model", str(EXAMPLE)],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=120,
    )
    assert good.returncode == 0, good.stderr
    path, _ = _geometry(tmp_path, GOOD.replace("l = 0.69", "l = 1.0"))
    p = subprocess.run(
        [sys.executable, "-m", "daq.cli", "identify", str(run), "--model", str(path)],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=120,
    )
    assert p.returncode == 2, p.stderr
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in p.stderr
    assert lines[0].startswith(f"daq: error: {path}: mechanism: no posture of the run is reachable")
