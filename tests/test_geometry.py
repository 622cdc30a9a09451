"""Geometry file: loading, saving, and bad input named by file and key."""

from __future__ import annotations

import math
import re

import numpy as np
import pytest

from calib import Geometry, GeometryError, hexaslide, inverse_kinematics
from calib.errors import InputError
from calib.parameters import PARAMETER_NAMES, ParameterSpace, match_names
from tests.conftest import EXAMPLE

GOOD = EXAMPLE.read_text()


def test_example_is_the_default_rig(rig: Geometry) -> None:
    assert rig.allclose(hexaslide(), atol=0.0)
    assert rig.L0 == 0.52 and math.isclose(math.degrees(rig.gamma), 90.0)
    lam = inverse_kinematics(rig, [[0.0, 0.0, 0.520, 0.0, 0.0, 0.0]])
    np.testing.assert_allclose(
        lam, 0.1494, atol=5e-5
    )  # DESIGN.md: every lambda is 0.1494 m at home


def test_round_trip_is_exact(tmp_path, rig: Geometry) -> None:
    p = tmp_path / "g.toml"
    changed = rig.replace(L0=0.5123456789, gamma=math.radians(89.87))
    p.write_text(changed.dumps(), encoding="utf-8")
    again = Geometry.load(p)
    assert again.allclose(changed, atol=0.0)
    np.testing.assert_array_equal(again.stroke, changed.stroke)


def test_rail_directions_are_normalised() -> None:
    text = GOOD.replace(
        "a = [-0.847100670886274, 0.18005680599195542, 0.49999999999999994]",
        "a = [-1.6942, 0.3601, 1.0]",
    )
    g = Geometry.loads(text)
    np.testing.assert_allclose(np.linalg.norm(g.a, axis=1), 1.0, rtol=0, atol=1e-15)


def _drop_last_chain(text: str) -> str:
    start = text.rindex("[[mechanism.chain]]")
    end = text.index("[device]")
    return text[:start] + text[end:]


def _copy_chain(text: str, source: int, targets: tuple[int, ...]) -> str:
    """Chains `targets` (numbered from 1) given chain `source`'s B, A0, a and l lines."""
    head, *blocks = text.split("[[mechanism.chain]]")
    keys = ("B = ", "A0 = ", "a = ", "l = ")
    lines = {k: ln for ln in blocks[source - 1].splitlines() for k in keys if ln.startswith(k)}
    for t in targets:
        blocks[t - 1] = "\n".join(
            next((lines[k] for k in keys if ln.startswith(k)), ln)
            for ln in blocks[t - 1].split("\n")
        )
    return "[[mechanism.chain]]".join([head, *blocks])


def _joints_on_a_line(text: str) -> str:
    head, *blocks = text.split("[[mechanism.chain]]")
    for i, b in enumerate(blocks):
        lines = b.split("\n")
        lines = [
            f"B = [{0.05 * i - 0.1}, {0.02 * i}, 0.0]" if ln.startswith("B = ") else ln
            for ln in lines
        ]
        blocks[i] = "\n".join(lines)
    return "[[mechanism.chain]]".join([head, *blocks])


BAD = [
    (
        "six identical chains",
        lambda t: _copy_chain(t, 1, (2, 3, 4, 5, 6)),
        "mechanism.chain",
        "chains 1, 2, 3, 4, 5, 6 coincide",
    ),
    (
        "two identical chains",
        lambda t: _copy_chain(t, 2, (5,)),
        "mechanism.chain",
        "chains 2, 5 coincide",
    ),
    (
        "S joints on a line",
        _joints_on_a_line,
        "mechanism.chain",
        "lie on one line",
    ),
    ("five chains", _drop_last_chain, "mechanism.chain", "expected 6 chains, found 5"),
    (
        "zero rail",
        lambda t: t.replace(
            "a = [-0.847100670886274, 0.18005680599195542, 0.49999999999999994]",
            "a = [0.0, 0.0, 0.0]",
            1,
        ),
        "mechanism.chain[1].a",
        "rail direction is zero",
    ),
    (
        "negative length",
        lambda t: t.replace("l = 0.69", "l = -0.69", 1),
        "mechanism.chain[1].l",
        "must be positive",
    ),
    (
        "misspelled key",
        lambda t: t.replace("l = 0.69", "lenght = 0.69", 1),
        "mechanism.chain[1].lenght",
        "did you mean 'l'",
    ),
    ("missing key", lambda t: t.replace("L0 = 0.52\n", ""), "device.L0", "missing"),
    (
        "bad gamma",
        lambda t: t.replace("gamma_deg = 90.0", "gamma_deg = 190.0"),
        "device.gamma_deg",
        "between",
    ),
    (
        "string number",
        lambda t: t.replace("l = 0.69", 'l = "0.69"', 1),
        "mechanism.chain[1].l",
        "finite number",
    ),
    (
        "integer beyond a float",
        lambda t: t.replace("l = 0.69", "l = 1" + "0" * 400, 1),
        "mechanism.chain[1].l",
        "finite number, got an integer of about 401 digits",
    ),
    (
        "short vector",
        lambda t: t.replace(
            "B = [0.12256711089903649, -0.10284601754984628, 0.0]", "B = [0.1, 0.2]", 1
        ),
        "mechanism.chain[1].B",
        "list of 3",
    ),
    (
        "bad stroke",
        lambda t: t.replace("stroke = [0.0, 0.3]", "stroke = [0.3, 0.0]", 1),
        "mechanism.chain[1].stroke",
        "low < high",
    ),
]


@pytest.mark.parametrize(("label", "edit", "key", "words"), BAD, ids=[b[0] for b in BAD])
def test_bad_geometry_names_file_and_key(tmp_path, label, edit, key, words) -> None:
    p = tmp_path / "bad.toml"
    p.write_text(edit(GOOD))
    with pytest.raises(GeometryError) as info:
        Geometry.load(p)
    msg = str(info.value)
    assert info.value.key == key
    assert msg.startswith(f"{p}: {key}: ")
    assert words in msg
    assert "\n" not in msg


def test_chains_that_share_a_joint_but_not_a_rail_are_a_mechanism() -> None:
    # two chains on one S joint (as in 3-6 platforms), each with its own rail, are legitimate
    b1 = "B = [0.12256711089903649, -0.10284601754984628, 0.0]"
    b2 = "B = [0.12256711089903649, 0.10284601754984628, 0.0]"
    g = Geometry.loads(GOOD.replace(b2, b1, 1))
    np.testing.assert_array_equal(g.B[0], g.B[1])


def test_a_loaded_geometry_knows_its_file(tmp_path, rig: Geometry) -> None:
    assert rig.source == str(EXAMPLE)
    space = ParameterSpace(rig)
    assert space.to_geometry(space.to_vector(rig)).source == str(EXAMPLE)
    assert hexaslide().source == "<geometry>"
    assert rig.allclose(rig.replace(source="elsewhere"), atol=0.0)


def test_not_toml_and_missing_file(tmp_path) -> None:
    p = tmp_path / "x.toml"
    p.write_text("[mechanism\n")
    with pytest.raises(GeometryError, match=re.escape(str(p)) + ": not valid TOML"):
        Geometry.load(p)
    with pytest.raises(GeometryError, match="no such file"):
        Geometry.load(tmp_path / "nope.toml")


def test_parameter_names_and_charts(rig: Geometry) -> None:
    assert len(PARAMETER_NAMES) == 56
    assert PARAMETER_NAMES[9 * 2 + 4] == "chain3.A0.y"
    assert PARAMETER_NAMES[-2:] == ("device.L0", "device.gamma")
    space = ParameterSpace(rig)
    p = space.to_vector(rig)
    np.testing.assert_allclose(
        p[[i for i, n in enumerate(PARAMETER_NAMES) if ".a." in n]], 0.0, atol=1e-15
    )
    assert space.to_geometry(p).allclose(rig, atol=1e-15)
    # a perturbed geometry maps to a vector and back exactly (the chart is not linearised)
    q = p + np.random.default_rng(1).normal(0, 0.05, 56)
    g = space.to_geometry(q)
    np.testing.assert_allclose(space.to_vector(g), q, atol=1e-13)


def test_name_patterns() -> None:
    assert match_names(["chain*.l"]).sum() == 6
    assert match_names(["chain2.B"]).sum() == 3
    assert match_names(["device.*", "chain1.A0.x"]).sum() == 3
    with pytest.raises(InputError, match="matches no parameter"):
        match_names(["chain7.l"])
