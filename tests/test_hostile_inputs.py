"""Hostile file contents for every command and every file format: mutated and mis-encoded geometry
TOML (synth, identify, and through a rig file probe and sim serve), mutated rig TOML (probe, sim
serve), damaged run files (identify, inspect, report), broken endpoints JSON (probe); generated with
hypothesis where a key and a value are drawn. What each case asserts: `tests.test_hostile_kit`.
"""

from __future__ import annotations

import codecs
import json
import math
import os
import re
import socket
import tempfile
import time
import tomllib
from collections.abc import Callable
from pathlib import Path
from typing import Any

import h5py
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from tests.conftest import EXAMPLE
from tests.test_hostile_kit import (
    FAST_HDF5_DEADLINE,
    N_BASE_POSTURES,
    RIG_EXAMPLE,
    Case,
    Outcome,
    check_case,
    check_error_line,
    device_nodes_intact,
    hostile_base,  # noqa: F401 (the autouse fixture of the known files)
    params,
    prepare,
    run_in_process,
    snapshot,
    tree_diff,
)

DELETE = object()
GOOD_GEO = EXAMPLE.read_text()
NAN, INF = math.nan, math.inf

# -- a small TOML writer (the project writes geometry only; tests need any document) ------------


def _toml_str(s: str) -> str:
    out = []
    for ch in s:
        if ch in '"\\':
            out.append("\\" + ch)
        elif ord(ch) < 0x20 or ord(ch) == 0x7F:
            out.append(f"\\u{ord(ch):04x}")
        else:
            out.append(ch)
    return '"' + "".join(out) + '"'


def _toml_key(k: str) -> str:
    return k if re.fullmatch(r"[A-Za-z0-9_-]+", k) else _toml_str(k)


def toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, str):
        return _toml_str(v)
    if isinstance(v, list):
        return "[" + ", ".join(toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{ " + ", ".join(f"{_toml_key(k)} = {toml_value(x)}" for k, x in v.items()) + " }"
    raise TypeError(type(v))


def _is_table_array(v: Any) -> bool:
    return isinstance(v, list) and len(v) > 0 and all(isinstance(x, dict) for x in v)


def toml_dumps(doc: dict[str, Any], prefix: tuple[str, ...] = ()) -> str:
    lines = []
    for k, v in doc.items():
        if not isinstance(v, dict) and not _is_table_array(v):
            lines.append(f"{_toml_key(k)} = {toml_value(v)}")
    for k, v in doc.items():
        name = ".".join(_toml_key(p) for p in (*prefix, k))
        if isinstance(v, dict):
            lines.append(f"\n[{name}]")
            lines.append(toml_dumps(v, (*prefix, k)))
        elif _is_table_array(v):
            for item in v:
                lines.append(f"\n[[{name}]]")
                lines.append(toml_dumps(item, (*prefix, k)))
    return "\n".join(lines) + "\n"


def mutated(doc: dict[str, Any], path: tuple[str | int, ...], value: Any) -> dict[str, Any]:
    """A deep copy of `doc` with the value at `path` replaced (or deleted: `DELETE`)."""
    doc = json.loads(json.dumps(doc))  # deep copy; nan/inf survive Python's json
    node: Any = doc
    for p in path[:-1]:
        node = node[p]
    if value is DELETE:
        del node[path[-1]]
    else:
        node[path[-1]] = value
    return doc


def key_name(path: tuple[str | int, ...]) -> str:
    """`("mechanism", "chain", 1, "l")` -> `mechanism.chain[2].l` (items counted from 1)."""
    out = ""
    for p in path:
        out += f"[{p + 1}]" if isinstance(p, int) else ("." if out else "") + p
    return out


GEO_DOC = tomllib.loads(GOOD_GEO)
assert toml_dumps(GEO_DOC) and tomllib.loads(toml_dumps(GEO_DOC)) == GEO_DOC
RIG_DOC = tomllib.loads(
    RIG_EXAMPLE.read_text().replace('geometry = "hexaslide.toml"', 'geometry = "geo.toml"')
)
assert tomllib.loads(toml_dumps(RIG_DOC)) == RIG_DOC

# -- setups -------------------------------------------------------------------------------------

Setup = Callable[[Path], None]


def write(name: str, data: bytes | str) -> Setup:
    def setup(d: Path) -> None:
        (d / name).write_bytes(data.encode() if isinstance(data, str) else data)

    return setup


def copy_of(src: str, name: str) -> Setup:
    def setup(d: Path) -> None:
        (d / name).write_bytes((d / src).read_bytes())

    return setup


def sparse(name: str, size: int) -> Setup:
    def setup(d: Path) -> None:
        with open(d / name, "wb") as fh:
            fh.write(b'name = "x"\n')
            fh.truncate(size)

    return setup


def fifo(name: str) -> Setup:
    def setup(d: Path) -> None:
        os.mkfifo(d / name)

    return setup


def both(*setups: Setup) -> Setup:
    def setup(d: Path) -> None:
        for s in setups:
            s(d)

    return setup


def edit_run(fn: Callable[[h5py.File], None], name: str = "run.h5") -> Setup:
    def setup(d: Path) -> None:
        with h5py.File(d / name, "r+") as f:
            fn(f)

    return setup


def replace_dataset(key: str, data: Any = None, **kw: Any) -> Callable[[h5py.File], None]:
    def fn(f: h5py.File) -> None:
        if key in f:
            del f[key]
        f.create_dataset(key, data=data, **kw)

    return fn


def delete(key: str) -> Callable[[h5py.File], None]:
    def fn(f: h5py.File) -> None:
        del f[key]

    return fn


def set_attr(key: str, value: Any) -> Callable[[h5py.File], None]:
    def fn(f: h5py.File) -> None:
        f.attrs[key] = value

    return fn


def del_attr(key: str) -> Callable[[h5py.File], None]:
    def fn(f: h5py.File) -> None:
        del f.attrs[key]

    return fn


def truncate_run(fraction: float | None = None, size: int | None = None) -> Setup:
    def setup(d: Path) -> None:
        p = d / "run.h5"
        n = size if size is not None else int(p.stat().st_size * (fraction or 0))
        os.truncate(p, n)

    return setup


def _object_offset(p: Path, where: str) -> int:
    """The file offset of an object's header (`header:NAME`) or first data byte (`data:NAME`)."""
    kind, name = where.split(":", 1)
    with h5py.File(p) as f:
        obj = f[name]
        if kind == "header":
            return int(h5py.h5o.get_info(obj.id).addr)
        if obj.chunks:
            return int(obj.id.get_chunk_info(0).byte_offset)
        return int(obj.id.get_offset())


def zeros_in_run(where: float | str, n: int = 2048) -> Setup:
    """2 KB of zeros: at a fraction of the file; centred on the first (`text:`) or last
    (`last-text:`) copy of a text the file holds; from the superblock; from an object's header
    or data (`header:NAME`, `data:NAME`)."""

    def setup(d: Path) -> None:
        p = d / "run.h5"
        if isinstance(where, str) and where.startswith(("header:", "data:")):
            at = _object_offset(p, where)
        elif where == "superblock":
            at = 0
        elif isinstance(where, str):
            kind, needle = where.split(":", 1)
            raw = p.read_bytes()
            at = raw.find(needle.encode()) if kind == "text" else raw.rfind(needle.encode())
            assert at >= 0, where
            at = max(0, at - n // 2)
        else:
            at = int(p.stat().st_size * where)
        data = bytearray(p.read_bytes())
        data[at : at + n] = bytes(min(n, len(data) - at))
        p.write_bytes(bytes(data))

    return setup


def scribble_run(offset: int, n: int, seed: int = 0) -> Setup:
    def setup(d: Path) -> None:
        p = d / "run.h5"
        data = bytearray(p.read_bytes())
        data[offset : offset + n] = np.random.default_rng(seed).bytes(n)
        p.write_bytes(bytes(data))

    return setup


def rig_with(**changes: Any) -> dict[str, Any]:
    doc = RIG_DOC
    for dotted, value in changes.items():
        path = tuple(int(p) if p.isdigit() else p for p in dotted.split("__"))
        doc = mutated(doc, path, value)
    return doc


# -- geometry TOML ------------------------------------------------------------------------------

_BAD_TEXTS: dict[str, tuple[bytes, tuple[str, ...]]] = {
    "binary": (bytes(range(256)) * 8, ("not UTF-8",)),
    "latin-1": (GOOD_GEO.replace('"HexaSlide"', '"HexaSlidé"').encode("latin-1"), ("UTF-8",)),
    "utf-16": (GOOD_GEO.encode("utf-16"), ("UTF-8",)),
    "nul-bytes": (b"\0" * 512, ()),
    "empty": (b"", ("mechanism",)),
    "utf-8-bom": (codecs.BOM_UTF8 + GOOD_GEO.encode(), ()),
    "syntax-error": (GOOD_GEO.replace("l = 0.69", "l = = 0.69", 1).encode(), ("TOML", "line")),
    "unclosed-table": ((GOOD_GEO + "\n[device\n").encode(), ("TOML",)),
    "duplicate-key": (GOOD_GEO.replace("L0 = 0.52", "L0 = 0.52\nL0 = 0.53").encode(), ("TOML",)),
    "deep-nesting": (("x = " + "[" * 20000 + "]" * 20000 + "\n").encode(), ()),
    "json": (json.dumps(GEO_DOC).encode(), ("TOML",)),
    "truncated": (GOOD_GEO[: len(GOOD_GEO) // 2].encode(), ()),
    "control-character": (GOOD_GEO.replace('"HexaSlide"', '"Hexa\x07Slide"').encode(), ()),
    "lone-surrogate-escape": (GOOD_GEO.replace('"HexaSlide"', '"\\ud800"').encode(), ("TOML",)),
}
_BAD_GEO_SETUPS: dict[str, tuple[Setup, tuple[str, ...]]] = {
    name: (write("bad.toml", data), says) for name, (data, says) in _BAD_TEXTS.items()
}
_BAD_GEO_SETUPS["hdf5-given-as-toml"] = (copy_of("run.h5", "bad.toml"), ("HDF5",))
_BAD_GEO_SETUPS["larger-than-16-MiB"] = (sparse("bad.toml", 17 * 1024 * 1024), ("MiB",))

GEO_MUTATIONS: list[tuple[tuple[str | int, ...], Any]] = [
    *((("mechanism", "chain", 1, "l"), v) for v in (NAN, INF, -0.69, 0, "0.69", True, [0.69])),
    (("mechanism", "chain", 1, "l"), {"v": 0.69}),
    (("mechanism", "chain", 1, "l"), 10**400),
    *((("mechanism", "chain", 2, "a"), v) for v in ([0, 0, 0], [1, 0], ["x", "y", "z"])),
    *((("mechanism", "chain", 2, "a"), v) for v in ([NAN, 0, 1], [INF, 0, 0], 0.5)),
    (("mechanism", "chain", 0, "B"), [0.1, 0.1]),
    (("mechanism", "chain", 0, "B"), [0.1, 0.1, 0.1, 0.1]),
    (("mechanism", "chain", 0, "B"), [True, 0.0, 0.0]),
    (("mechanism", "chain", 0, "B"), [[0.1, 0.1, 0.0]]),
    (("mechanism", "chain", 5, "A0"), [NAN, 0.0, 0.0]),
    (("mechanism", "chain", 5, "A0"), []),
    *((("mechanism", "chain", 3, "stroke"), v) for v in ([0.3, 0.0], [0.0], [0.0, NAN], "full")),
    *((("device", "L0"), v) for v in (0, -0.5, NAN, INF, "0.52")),
    *((("device", "gamma_deg"), v) for v in (0, 180, -90, NAN, 1e9)),
    *((("device", "lvdt_range"), v) for v in (0, -1, NAN, "big")),
    (("mechanism", "name"), 7),
    (("mechanism", "chain"), "six"),
    (("mechanism", "chain"), []),
    (("mechanism", "chain"), {"B": [0, 0, 0]}),
    (("mechanism",), "HexaSlide"),
    (("device",), 0.52),
    (("device",), DELETE),
    (("mechanism",), DELETE),
    (("mechanism", "chain"), DELETE),
    (("mechanism", "chain", 0, "l"), DELETE),
    (("mechanism", "chain", 4, "a"), DELETE),
    (("device", "L0"), DELETE),
    (("device", "L1"), 0.52),
    (("mechanism", "chain", 2, "lenght"), 0.69),
    (("extra",), 1),
]


def _geo_mutation_name(path: tuple[str | int, ...], value: Any) -> str:
    shown = "deleted" if value is DELETE else toml_value(value).replace(" ", "")
    return f"{key_name(path)}={shown[:24]}"


def _mutated_geo(path: tuple[str | int, ...], value: Any) -> bytes:
    return toml_dumps(mutated(GEO_DOC, path, value)).encode()


def _chains(**per_chain: Any) -> dict[str, Any]:
    doc = json.loads(json.dumps(GEO_DOC))
    for ch in doc["mechanism"]["chain"]:
        ch.update(per_chain)
    return doc


_six_identical = json.loads(json.dumps(GEO_DOC))
_six_identical["mechanism"]["chain"] = [_six_identical["mechanism"]["chain"][0]] * 6

# geometries that validate key by key but describe no usable mechanism
DEGENERATE_GEOS: dict[str, tuple[dict[str, Any], str | None]] = {
    "links-of-1-m-empty-subspace": (
        _chains(l=1.0),
        None,
    ),
    "six-identical-chains": (
        _six_identical,
        None,
    ),
    "links-too-short-to-reach": (_chains(l=0.05), None),
    "stroke-of-1-nm": (_chains(stroke=[0.0, 1e-9]), None),
}


def geometry_cases() -> list[Case]:
    cases: list[Case] = []
    runs = {
        "synth": ("synth", "out.h5", "--model", "bad.toml", "--postures", "5"),
        "identify": (
            "identify",
            "run.h5",
            "--model",
            "bad.toml",
            "--out-model",
            "out.toml",
            "--json",
            "out.json",
            "--save",
        ),
    }
    through_rig = {
        "probe": ("probe", "badrig.toml", "--seconds", "0.05"),
        "sim serve": ("sim", "serve", "badrig.toml", "--endpoints", "ep.json"),
    }
    badrig = write("badrig.toml", toml_dumps(rig_with(geometry="bad.toml")))
    for name, (setup, says) in _BAD_GEO_SETUPS.items():
        for cmd, argv in runs.items():
            cases.append(Case(name, cmd, "geometry TOML", argv, setup, says=("bad.toml", *says)))
        for cmd, argv in through_rig.items():
            cases.append(
                Case(name, cmd, "geometry TOML", argv, both(setup, badrig), says=("bad.toml",))
            )
    for path, value in GEO_MUTATIONS:
        setup = write("bad.toml", _mutated_geo(path, value))
        says = ("bad.toml", key_name(path).split("[")[0])
        for cmd, argv in runs.items():
            cases.append(
                Case(
                    _geo_mutation_name(path, value),
                    cmd,
                    "geometry TOML",
                    argv,
                    setup,
                    says=says,
                )
            )
    for name, (doc, xfail) in DEGENERATE_GEOS.items():
        setup = write("bad.toml", toml_dumps(doc))
        for cmd, argv in runs.items():
            cases.append(
                Case(name, cmd, "geometry TOML", argv, setup, says=("bad.toml",), xfail=xfail)
            )
    return cases


# -- rig TOML -----------------------------------------------------------------------------------

_SETTINGS = "devices__sliders__settings__"

RIG_MUTATIONS: list[tuple[str, dict[str, Any], tuple[str, ...], str | None]] = [
    ("name=7", {"name": 7}, ("name",), None),
    ("geometry-deleted", {"geometry": DELETE}, ("geometry",), None),
    ("geometry=missing-file", {"geometry": "nothere.toml"}, ("nothere.toml",), None),
    ("geometry=directory", {"geometry": "."}, ("directory",), None),
    ("geometry=/dev/null", {"geometry": "/dev/null"}, ("device",), None),
    ("geometry=7", {"geometry": 7}, ("geometry",), None),
    ("backend=bogus", {"backend": "bogus"}, ("backend",), None),
    ("transports-deleted", {"transports": DELETE}, ("transports",), None),
    ("transports-empty", {"transports": {}}, ("transport",), None),
    ("transport-kind=bogus", {"transports__can__kind": "bogus"}, ("kind",), None),
    ("transport-port=text", {"transports__can__port": "x"}, ("port",), None),
    ("devices-deleted", {"devices": DELETE}, ("devices",), None),
    ("driver=bogus", {"devices__sliders__driver": "bogus"}, ("bogus",), None),
    ("transport=nope", {"devices__sliders__transport": "nope"}, ("nope",), None),
    ("lvdt-on-the-can-transport", {"devices__lvdt__transport": "can"}, ("devices.lvdt",), None),
    ("settings=text", {"devices__sliders__settings": "fast"}, ("settings",), None),
    *(
        (f"rate_hz={toml_value(v)}", {_SETTINGS + "rate_hz": v}, ("rate_hz",), None)
        for v in (0, -5, NAN, INF)
    ),
    ("rate_hz=text", {_SETTINGS + "rate_hz": "fast"}, ("rate_hz",), None),
    *(
        (f"lead_m={toml_value(v)}", {_SETTINGS + "lead_m": v}, ("lead_m",), None)
        for v in (0, -0.01)
    ),
    *(
        (f"stale_periods={toml_value(v)}", {_SETTINGS + "stale_periods": v}, ("stale",), None)
        for v in (0, -1)
    ),
    ("counter_bits=0", {_SETTINGS + "counter_bits": 0}, ("counter_bits",), None),
    ("unknown-setting", {_SETTINGS + "bogus": 1}, ("bogus",), None),
    ("update_hz=0", {"devices__lvdt__settings__update_hz": 0}, ("update_hz",), None),
    *((f"sim.speed={toml_value(v)}", {"sim__speed": v}, ("speed",), None) for v in (0, -1)),
    ("sim.speed=nan", {"sim__speed": NAN}, ("speed",), None),
    ("sim.speed=inf", {"sim__speed": INF}, ("speed",), None),
    ("sim.seed=-1", {"sim__seed": -1}, ("seed",), None),
    ("sim.errors=bogus", {"sim__errors": "bogus"}, ("errors",), None),
    ("tick_hz=0", {"sim__rates__tick_hz": 0}, ("tick_hz",), None),
    ("encoder_hz=3", {"sim__rates__encoder_hz": 3.0}, ("encoder_hz",), None),
    ("lvdt_noise=-1", {"sim__noise__lvdt_noise": -1.0}, ("lvdt_noise",), None),
    ("phi_noise=-1", {"sim__noise__phi_noise": -1.0}, ("phi_noise",), None),
    ("servo_error=1", {"sim__noise__servo_error": 1.0}, ("servo_error",), None),
    ("u_joint_limit_deg=0", {"sim__u_joint_limit_deg": 0.0}, ("u_joint_limit_deg",), None),
    (
        "fault-negative-duration",
        {"sim__faults": [{"kind": "drop", "target": "encoder", "duration": -1.0}]},
        ("faults",),
        None,
    ),
    (
        "fault-silence-on-the-meter",
        {"sim__faults": [{"kind": "silence", "target": "meter"}]},
        ("faults",),
        None,
    ),
    (
        "fault-kind=bogus",
        {"sim__faults": [{"kind": "bogus", "target": "meter"}]},
        ("faults",),
        None,
    ),
    (
        "fault-probability=2",
        {"sim__faults": [{"kind": "drop", "target": "adc", "probability": 2.0}]},
        ("probability",),
        None,
    ),
    ("unknown-top-key", {"extra": 1}, ("extra",), None),
]


def rig_cases() -> list[Case]:
    cases: list[Case] = []
    argvs = {
        "probe": ("probe", "bad.toml", "--seconds", "0.05"),
        "sim serve": ("sim", "serve", "bad.toml", "--endpoints", "ep.json"),
    }
    for name, changes, says, xfail in RIG_MUTATIONS:
        setup = write("bad.toml", toml_dumps(rig_with(**changes)))
        for cmd, argv in argvs.items():
            cases.append(
                Case(
                    name,
                    cmd,
                    "rig TOML",
                    argv,
                    setup,
                    says=("bad.toml", *says),
                    xfail=xfail,
                    timeout=8.0,
                )
            )
    return cases


def rig_text_cases() -> list[Case]:
    """The rig file itself mis-encoded (the geometry cases cover a bad geometry behind it)."""
    cases = []
    argvs = {
        "probe": ("probe", "bad.toml", "--seconds", "0.05"),
        "sim serve": ("sim", "serve", "bad.toml", "--endpoints", "ep.json"),
    }
    for name in ("binary", "latin-1", "utf-16", "syntax-error", "deep-nesting", "empty"):
        data, _ = _BAD_TEXTS[name]
        for cmd, argv in argvs.items():
            cases.append(Case(name, cmd, "rig TOML", argv, write("bad.toml", data), says=("bad",)))
    for cmd, argv in argvs.items():
        cases.append(
            Case("hdf5-given-as-toml", cmd, "rig TOML", argv, copy_of("run.h5", "bad.toml"))
        )
    return cases


# -- run files ----------------------------------------------------------------------------------

N = N_BASE_POSTURES
_STRINGS = np.array([[b"0.1"] * 6] * N)
_COMPOUND = np.zeros((N, 6), dtype=[("x", "f8"), ("y", "f8")])


def _run_mutations() -> list[tuple[str, Setup, tuple[str, ...]]]:
    p = "postures/"
    m: list[tuple[str, Setup, tuple[str, ...]]] = [
        ("joints-as-strings", edit_run(replace_dataset(p + "joints", _STRINGS)), ("joints",)),
        (
            "joints-as-variable-strings",
            edit_run(
                replace_dataset(
                    p + "joints",
                    np.array([["x"] * 6] * N, dtype=object),
                    dtype=h5py.string_dtype(),
                )
            ),
            ("joints",),
        ),
        ("joints-compound", edit_run(replace_dataset(p + "joints", _COMPOUND)), ("joints",)),
        ("joints-complex", edit_run(replace_dataset(p + "joints", np.zeros((N, 6), complex))), ()),
        ("joints-booleans", edit_run(replace_dataset(p + "joints", np.ones((N, 6), bool))), ()),
        ("joints-scalar", edit_run(replace_dataset(p + "joints", 1.0)), ("joints",)),
        ("lvdt-scalar", edit_run(replace_dataset(p + "lvdt", 1.0)), ("lvdt",)),
        ("valid-scalar", edit_run(replace_dataset(p + "valid", True)), ("valid",)),
        ("joints-Nx5", edit_run(replace_dataset(p + "joints", np.zeros((N, 5)))), ("joints",)),
        ("joints-Nx6x1", edit_run(replace_dataset(p + "joints", np.zeros((N, 6, 1)))), ()),
        ("joints-1-D", edit_run(replace_dataset(p + "joints", np.zeros(N))), ("joints",)),
        ("lvdt-Nx2", edit_run(replace_dataset(p + "lvdt", np.zeros((N, 2)))), ("lvdt",)),
        ("pose_cmd-Nx7", edit_run(replace_dataset(p + "pose_cmd", np.zeros((N, 7)))), ()),
        ("phi-7-rows", edit_run(replace_dataset(p + "phi", np.zeros(7))), ("phi", "7")),
        (
            "valid-as-strings",
            edit_run(replace_dataset(p + "valid", np.array([b"true", b"false"] * (N // 2)))),
            ("valid", "boolean"),
        ),
        (
            "valid-as-floats",
            edit_run(replace_dataset(p + "valid", np.ones(N))),
            ("valid", "boolean"),
        ),
        (
            "valid-as-int8",
            edit_run(replace_dataset(p + "valid", np.ones(N, np.int8))),
            ("valid",),
        ),
        ("format-deleted", edit_run(del_attr("format")), ("format",)),
        ("format=7", edit_run(set_attr("format", 7)), ("format",)),
        (
            "format-as-array",
            edit_run(set_attr("format", np.array([b"hexdaq-run", b"x"]))),
            ("format",),
        ),
        ("format=other", edit_run(set_attr("format", "other")), ("format",)),
        ("format-not-UTF-8", edit_run(set_attr("format", np.bytes_(b"\xff\xfe"))), ("format",)),
        ("format_version-deleted", edit_run(del_attr("format_version")), ("format_version",)),
        ("format_version-as-string", edit_run(set_attr("format_version", "1")), ("version",)),
        ("format_version=1.0", edit_run(set_attr("format_version", 1.0)), ("format_version",)),
        ("format_version=true", edit_run(set_attr("format_version", True)), ("format_version",)),
        (
            "format_version-as-array",
            edit_run(set_attr("format_version", np.array([1, 1]))),
            ("format_version",),
        ),
        ("format_version=2", edit_run(set_attr("format_version", 2)), ("format_version",)),
        (
            "format_version=uint64-max",
            edit_run(set_attr("format_version", np.uint64(2**64 - 1))),
            ("format_version",),
        ),
        (
            "calibration-as-dataset",
            edit_run(replace_dataset("calibration", np.zeros(3))),
            ("/calibration",),
        ),
        ("postures-as-dataset", edit_run(_as_dataset("postures")), ("/postures",)),
        ("postures-deleted", edit_run(delete("postures")), ("/postures",)),
        ("model-deleted", edit_run(delete("model")), ("/model/nominal",)),
        ("nominal-as-group", edit_run(_nominal_group), ("/model/nominal",)),
        (
            "nominal-as-array",
            edit_run(replace_dataset("model/nominal", np.array([b"a", b"b"]))),
            ("/model/nominal",),
        ),
        ("nominal-as-int", edit_run(replace_dataset("model/nominal", 7)), ("/model/nominal",)),
        (
            "nominal-not-UTF-8",
            edit_run(replace_dataset("model/nominal", np.bytes_(b"[mechanism]\xff"))),
            ("/model/nominal", "UTF-8"),
        ),
        (
            "nominal-not-TOML",
            edit_run(replace_dataset("model/nominal", "[[[")),
            ("/model/nominal", "TOML"),
        ),
        (
            "nominal-bad-geometry",
            edit_run(
                replace_dataset("model/nominal", GOOD_GEO.replace("l = 0.69", "l = -0.69", 1))
            ),
            ("/model/nominal", "chain[1].l"),
        ),
        ("nominal-empty", edit_run(replace_dataset("model/nominal", "")), ("/model/nominal",)),
        (
            "nominal-deeply-nested",
            edit_run(replace_dataset("model/nominal", "x = " + "[" * 20000 + "]" * 20000)),
            ("/model/nominal",),
        ),
        (
            "truth-bad-geometry",
            edit_run(replace_dataset("sim/truth", GOOD_GEO.replace("L0 = 0.52", "L0 = 0"))),
            ("/sim/truth",),
        ),
        ("truth-as-int", edit_run(replace_dataset("sim/truth", 3)), ("/sim/truth",)),
        *(
            (f"{name}-deleted", edit_run(delete(p + name)), (name,))
            for name in ("pose_cmd", "joints", "lvdt", "alpha", "beta", "phi", "valid")
        ),
        ("joints-as-group", edit_run(_joints_group), ("joints",)),
        (
            "declares-20-million-rows",
            edit_run(
                replace_dataset(p + "joints", shape=(20_000_000, 6), dtype="f8", chunks=(1024, 6))
            ),
            ("joints",),
        ),
        (
            "external-link-to-a-FIFO",
            both(fifo("pipe.h5"), edit_run(_external_link("pipe.h5"))),
            ("run.h5",),
        ),
        (
            "external-link-to-a-missing-file",
            edit_run(_external_link("nothere.h5")),
            ("joints",),
        ),
        (
            "external-link-to-a-text-file",
            edit_run(_external_link("geo.toml")),
            ("joints",),
        ),
        ("soft-link-loop", edit_run(_soft_loop), ("joints",)),
        ("raw-data-in-a-missing-file", edit_run(_external_raw("nothere.bin")), ("run.h5",)),
        (
            "raw-data-in-a-FIFO",
            both(fifo("raw.bin"), edit_run(_external_raw("raw.bin"))),
            ("run.h5",),
        ),
        *(
            (f"truncated-to-{int(f * 100)}%", truncate_run(f), ("run.h5",))
            for f in (0.99, 0.9, 0.6, 0.3)
        ),
        ("truncated-to-4096-bytes", truncate_run(size=4096), ("run.h5",)),
        ("truncated-to-100-bytes", truncate_run(size=100), ("run.h5",)),
        ("magic-only", truncate_run(size=8), ("run.h5",)),
        ("zeros-2KB-in-the-middle", zeros_in_run(0.5), ("run.h5",)),
        ("zeros-2KB-over-the-nominal-text", zeros_in_run("text:[mechanism]"), ("run.h5",)),
        *(
            (f"zeros-2KB-from-the-{name}", zeros_in_run(where), ("run.h5",))
            for name, where in (
                ("superblock", "superblock"),
                ("root-group-header", "header:/"),
                ("postures-group-header", "header:postures"),
                ("joints-header", "header:postures/joints"),
                ("joints-data", "data:postures/joints"),
                ("valid-data", "data:postures/valid"),
                ("truth-text", "last-text:[mechanism]"),
            )
        ),
        ("superblock-scribbled", scribble_run(8, 40), ("run.h5",)),
        ("random-bytes-after-magic", _random_hdf5, ("run.h5",)),
        ("a-TOML-file", copy_of("geo.toml", "run.h5"), ("run.h5", "HDF5")),
        ("empty-file", write("run.h5", b""), ("run.h5",)),
        ("empty-hdf5-file", _empty_hdf5, ("run.h5", "format")),
    ]
    return m


def _as_dataset(key: str) -> Callable[[h5py.File], None]:
    def fn(f: h5py.File) -> None:
        del f[key]
        f[key] = np.zeros(3)

    return fn


def _nominal_group(f: h5py.File) -> None:
    del f["model/nominal"]
    f.create_group("model/nominal")


def _joints_group(f: h5py.File) -> None:
    del f["postures/joints"]
    f.create_group("postures/joints")


def _external_link(target: str) -> Callable[[h5py.File], None]:
    def fn(f: h5py.File) -> None:
        del f["postures/joints"]
        f["postures/joints"] = h5py.ExternalLink(target, "/postures/joints")

    return fn


def _soft_loop(f: h5py.File) -> None:
    del f["postures/joints"]
    f["postures/joints"] = h5py.SoftLink("/postures/joints")


def _external_raw(target: str) -> Callable[[h5py.File], None]:
    def fn(f: h5py.File) -> None:
        del f["postures/lvdt"]
        f.create_dataset("postures/lvdt", shape=(N,), dtype="f8", external=[(target, 0, N * 8)])

    return fn


def _left_open_by_a_writer(d: Path) -> None:
    """The run file as a SWMR writer that died leaves it: consistency flags set."""
    pid = os.fork()
    if pid == 0:
        try:
            f = h5py.File(d / "run.h5", "a", libver=("v110", "v114"))
            f.swmr_mode = True
            f.flush()
        finally:
            os._exit(0)
    os.waitpid(pid, 0)


def _random_hdf5(d: Path) -> None:
    (d / "run.h5").write_bytes(b"\x89HDF\r\n\x1a\n" + np.random.default_rng(3).bytes(4096))


def _empty_hdf5(d: Path) -> None:
    os.unlink(d / "run.h5")
    h5py.File(d / "run.h5", "w").close()


# where `daq inspect` has nothing to refuse: the file is sound, only its postures are useless
# (or, left open by a writer, it is readable but cannot be extended)
_INSPECT_READS = {"all-invalid", "all-lvdt-nan", "one-posture", "left-open-by-a-writer"}


def _unusable_runs() -> list[tuple[str, Setup, tuple[str, ...]]]:
    p = "postures/"
    return [
        (
            "all-invalid",
            edit_run(replace_dataset(p + "valid", np.zeros(N, bool))),
            ("/postures",),
        ),
        (
            "all-lvdt-nan",
            edit_run(replace_dataset(p + "lvdt", np.full(N, np.nan))),
            ("/postures",),
        ),
        ("one-posture", edit_run(_keep_rows(1)), ("/postures",)),
        ("left-open-by-a-writer", _left_open_by_a_writer, ("--save", "open for writing")),
    ]


def _keep_rows(n: int) -> Callable[[h5py.File], None]:
    def fn(f: h5py.File) -> None:
        for name in list(f["postures"].keys()):
            data = f["postures"][name][:n]
            attrs = dict(f["postures"][name].attrs)
            del f["postures"][name]
            ds = f["postures"].create_dataset(name, data=data)
            ds.attrs.update(attrs)

    return fn


def run_file_cases() -> list[Case]:
    cases = []
    for name, setup, says in _run_mutations() + _unusable_runs():
        env = tuple(FAST_HDF5_DEADLINE.items())
        cases.append(
            Case(
                name,
                "identify",
                "run file",
                ("identify", "run.h5", "--json", "s.json", "--out-model", "m.toml", "--save"),
                setup,
                says=says,
                env=env,
            )
        )
        if name in _INSPECT_READS:
            cases.append(Case(name, "inspect", "run file", ("inspect", "run.h5"), setup, 0))
        else:
            cases.append(
                Case(name, "inspect", "run file", ("inspect", "run.h5"), setup, says=says, env=env)
            )
    return cases


# `daq report` reads what identify reads (a sample of the damage above) and the optional parts
# of a run of daq run (acquisition columns, /events, /campaign), planted here in the synthetic run
_REPORT_SAMPLE = (
    "joints-as-strings",
    "valid-as-floats",
    "phi-7-rows",
    "format-deleted",
    "format_version=2",
    "calibration-as-dataset",
    "postures-deleted",
    "nominal-not-TOML",
    "truth-bad-geometry",
    "declares-20-million-rows",
    "soft-link-loop",
    "truncated-to-60%",
    "a-TOML-file",
    "empty-hdf5-file",
)


def _events(**columns: Any) -> Callable[[h5py.File], None]:
    """An /events group of daq run's columns (two rows), with `columns` replacing some (None
    leaves one out)."""
    good: dict[str, Any] = {
        "t_clock": np.array([0.0, 1.0]),
        "t_host": np.array([0.0, 1.0]),
        "kind": np.array([b"start", b"stop"]),
        "source": np.array([b"runtime", b"runtime"]),
        "posture": np.array([-1, 0]),
        "detail": np.array([b"", b"completed"]),
    }

    def fn(f: h5py.File) -> None:
        g = f.create_group("events")
        for name, data in {**good, **columns}.items():
            if data is not None:
                g.create_dataset(name, data=data)

    return fn


def _campaign(text: str) -> Callable[[h5py.File], None]:
    return replace_dataset("campaign", text)


_REPORT_EXTRAS: list[tuple[str, Setup, tuple[str, ...]]] = [
    (
        "settle_s-as-strings",
        edit_run(replace_dataset("postures/settle_s", np.array([b"0.1"] * N))),
        ("/postures/settle_s", "numbers"),
    ),
    (
        "settle_s-7-rows",
        edit_run(replace_dataset("postures/settle_s", np.zeros(7))),
        ("/postures/settle_s", "7 rows"),
    ),
    (
        "std_joints-Nx5",
        edit_run(replace_dataset("postures/std_joints", np.zeros((N, 5)))),
        ("/postures/std_joints", "(30, 6)"),
    ),
    (
        "std_lvdt-as-group",
        edit_run(lambda f: f.create_group("postures/std_lvdt")),
        ("/postures/std_lvdt", "group"),
    ),
    (
        "quality-as-floats",
        edit_run(replace_dataset("postures/quality", np.zeros(N))),
        ("/postures/quality", "strings"),
    ),
    ("events-as-dataset", edit_run(replace_dataset("events", np.zeros(3))), ("/events",)),
    ("events-kind-missing", edit_run(_events(kind=None)), ("/events/kind", "missing")),
    (
        "events-t_clock-as-strings",
        edit_run(_events(t_clock=np.array([b"0", b"1"]))),
        ("/events/t_clock", "numbers"),
    ),
    ("campaign-not-TOML", edit_run(_campaign("[[[")), ("/campaign", "TOML")),
    (
        "campaign-holdout-2",
        edit_run(_campaign("[identify]\nholdout = 2.0\n")),
        ("/campaign identify.holdout",),
    ),
    (
        "campaign-seed-negative",
        edit_run(_campaign("[campaign]\nseed = -1\n")),
        ("/campaign campaign.seed",),
    ),
    (
        "campaign-identify-a-number",
        edit_run(_campaign("identify = 3\n")),
        ("/campaign identify", "table"),
    ),
    ("campaign-as-group", edit_run(lambda f: f.create_group("campaign")), ("/campaign",)),
    (
        "campaign-fixes-an-unknown-parameter",
        edit_run(_campaign('[identify]\nfix = ["chain9.l"]\n')),
        ("/campaign identify.fix", "chain9.l"),
    ),
]


def report_cases() -> list[Case]:
    sample = [m for m in _run_mutations() if m[0] in _REPORT_SAMPLE]
    assert len(sample) == len(_REPORT_SAMPLE)
    return [
        Case(
            name,
            "report",
            "run file",
            ("report", "run.h5", "--out", "rep"),
            setup,
            says=says,
            env=tuple(FAST_HDF5_DEADLINE.items()),
        )
        for name, setup, says in [*sample, *_REPORT_EXTRAS]
    ]


# -- endpoints JSON (probe --endpoints) ---------------------------------------------------------

_EP_GOOD = {"can": {"interface": "virtual", "channel": "x"}, "serial": "tty"}


def _ep(doc: Any) -> Setup:
    return write("ep.json", json.dumps(doc))


ENDPOINT_CASES: list[tuple[str, Setup, tuple[str, ...]]] = [
    ("missing", lambda d: None, ("no such file",)),
    ("FIFO", fifo("ep.json"), ("FIFO",)),
    ("directory", lambda d: (d / "ep.json").mkdir(), ("directory",)),
    ("binary", write("ep.json", bytes(range(256))), ("UTF-8",)),
    ("latin-1", write("ep.json", '{"serial": "pé"}'.encode("latin-1")), ("UTF-8",)),
    ("empty", write("ep.json", b""), ("JSON",)),
    ("not-JSON", write("ep.json", b"can = 1"), ("JSON",)),
    ("a-list", _ep([1, 2]), ("object",)),
    ("no-can", _ep({"serial": "tty"}), ("can",)),
    ("no-serial", _ep({"can": _EP_GOOD["can"]}), ("serial",)),
    ("can-is-text", _ep({**_EP_GOOD, "can": "vcan0"}), ("can",)),
    ("serial-is-a-number", _ep({**_EP_GOOD, "serial": 7}), ("serial",)),
    ("serial-missing-port", _ep({**_EP_GOOD, "serial": "nothere"}), ("serial",)),
    ("serial-a-regular-file", _ep({**_EP_GOOD, "serial": "geo.toml"}), ("serial",)),
    ("serial-a-FIFO", both(fifo("tty"), _ep(_EP_GOOD)), ("serial",)),
    ("can-port-is-text", _ep({**_EP_GOOD, "can": {"interface": "socketcand", "port": "x"}}), ()),
    ("can-interface-missing", _ep({**_EP_GOOD, "can": {"channel": "x"}}), ("interface",)),
    ("deep-nesting", write("ep.json", "[" * 100000 + "]" * 100000), ("ep.json",)),
    ("NaN", write("ep.json", '{"can": NaN, "serial": "tty"}'), ("NaN",)),
    ("utf-16", write("ep.json", json.dumps(_EP_GOOD).encode("utf-16")), ("UTF-8",)),
    ("larger-than-1-MiB", sparse("ep.json", 2 * 1024 * 1024), ("ep.json",)),
]


def endpoint_cases() -> list[Case]:
    return [
        Case(
            name,
            "probe",
            "endpoints JSON",
            ("probe", "rig.toml", "--endpoints", "ep.json", "--seconds", "0.05"),
            setup,
            says=("ep.json", *says),
        )
        for name, setup, says in ENDPOINT_CASES
    ]


CASES: list[Case] = [
    *geometry_cases(),
    *rig_cases(),
    *rig_text_cases(),
    *run_file_cases(),
    *report_cases(),
    *endpoint_cases(),
]


@pytest.mark.parametrize("case", params(CASES))
def test_hostile_input(case: Case, tmp_path: Path) -> None:
    check_case(case, tmp_path)


# -- generated by hypothesis --------------------------------------------------------------------

GEO_EXAMPLES = 40
RUN_EXAMPLES = 30
# cases of the tests below, which are not in CASES: the hypothesis examples, the two hardware rigs
SEPARATE_TESTS: dict[tuple[str, str], int] = {
    ("synth", "geometry TOML"): GEO_EXAMPLES,
    ("identify", "run file"): RUN_EXAMPLES,
    ("probe", "rig TOML"): 2,
}

_GEO_LEAVES: list[tuple[str | int, ...]] = [
    *(("mechanism", "chain", i, k) for i in range(6) for k in ("B", "A0", "a", "l", "stroke")),
    ("mechanism", "name"),
    ("device", "L0"),
    ("device", "gamma_deg"),
]

hostile_scalars = st.one_of(
    st.sampled_from([NAN, INF, -INF, 0, -1, 0.0, -0.0, 1e308, True, False, "", "0.5", 2**64]),
    st.floats(allow_nan=True, allow_infinity=True),
    st.integers(min_value=-(2**70), max_value=2**70),
    st.text(max_size=8),
)
hostile_values = st.one_of(
    hostile_scalars,
    st.lists(hostile_scalars, max_size=5),
    st.dictionaries(st.sampled_from(["x", "l", "B"]), hostile_scalars, max_size=2),
)

_HYPOTHESIS = settings(
    derandomize=True,
    database=None,
    deadline=None,
    print_blob=False,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture],
)


def _is_finite_number(v: Any) -> bool:
    return (
        isinstance(v, int | float)
        and not isinstance(v, bool)
        and abs(v) < 1e300
        and math.isfinite(v)
    )


def _plainly_wrong(path: tuple[str | int, ...], value: Any) -> bool:
    """True when the value cannot be what the key asks for, whatever the rest of the file."""
    leaf = path[-1]
    if leaf == "name":
        return not isinstance(value, str)
    if leaf in ("B", "A0", "a"):
        return not (
            isinstance(value, list) and len(value) == 3 and all(map(_is_finite_number, value))
        )
    if leaf == "stroke":
        return not (
            isinstance(value, list) and len(value) == 2 and all(map(_is_finite_number, value))
        )
    return not _is_finite_number(value)


def test_geometry_mutated_by_key(tmp_path: Path) -> None:
    """synth with one geometry value replaced by a drawn one: either a complete run file, or
    exit 2 naming the file (and the key when the value cannot be right), nothing written."""
    ran = []

    @settings(_HYPOTHESIS, max_examples=GEO_EXAMPLES)
    @given(st.sampled_from(_GEO_LEAVES), hostile_values)
    def one(path: tuple[str | int, ...], value: Any) -> None:
        ran.append(1)
        d = Path(tempfile.mkdtemp(dir=tmp_path))
        case = Case("generated", "synth", "geometry TOML", ())
        prepare(case, d)
        (d / "g.toml").write_text(toml_dumps(mutated(GEO_DOC, path, value)))
        before = snapshot(d)
        r = run_in_process(["synth", "out.h5", "--model", "g.toml", "--postures", "3"], d)
        device_nodes_intact()
        if r.status == 0:
            assert r.err == "" and not _plainly_wrong(path, value), r
            assert tree_diff(before, snapshot(d)) == ["changed '.'", "created 'out.h5'"]
            assert h5py.is_hdf5(d / "out.h5")
        else:
            assert r.status == 2, r
            says = ["g.toml"] + ([key_name(path)] if _plainly_wrong(path, value) else [])
            check_error_line(r, says)
            assert tree_diff(before, snapshot(d)) == []

    one()
    assert len(ran) == GEO_EXAMPLES


_POSTURE_DATASETS = ("pose_cmd", "joints", "lvdt", "alpha", "beta", "phi", "valid")
_DTYPES = ("f8", "f4", "i4", "u1", "?", "S4", "c16", "vlen-str", "compound")
_SHAPES = ((), (N,), (N, 6), (N, 2), (0,), (0, 6), (N, 6, 1), (N + 1,), (N + 1, 6), (3, 3))


def _dataset(dtype: str, shape: tuple[int, ...]) -> tuple[np.ndarray, Any]:
    if dtype == "vlen-str":
        return np.full(shape, "1", dtype=object), h5py.string_dtype()
    if dtype == "compound":
        return np.zeros(shape, dtype=[("a", "f8"), ("b", "i4")]), None
    if dtype == "S4":
        return np.full(shape, b"1.0"), None
    return np.ones(shape, dtype=dtype), None


def _fits(name: str, dtype: str, shape: tuple[int, ...]) -> bool:
    want = (N,) if name not in ("pose_cmd", "joints") else (N, 6)
    kind_ok = dtype == "?" if name == "valid" else dtype in ("f8", "f4", "i4", "u1")
    return kind_ok and shape == want


def test_run_dataset_mutated(tmp_path: Path) -> None:
    """identify with one posture dataset replaced by a drawn dtype and shape: a dataset of the
    right kind and shape is read (exit 0), anything else is exit 2 naming the dataset."""
    ran = []

    @settings(_HYPOTHESIS, max_examples=RUN_EXAMPLES)
    @given(st.sampled_from(_POSTURE_DATASETS), st.sampled_from(_DTYPES), st.sampled_from(_SHAPES))
    def one(name: str, dtype: str, shape: tuple[int, ...]) -> None:
        ran.append(1)
        d = Path(tempfile.mkdtemp(dir=tmp_path))
        case = Case("generated", "identify", "run file", ())
        prepare(case, d)
        data, h5type = _dataset(dtype, shape)
        edit_run(replace_dataset(f"postures/{name}", data, dtype=h5type))(d)
        before = snapshot(d)
        r = run_in_process(["identify", "run.h5", "-q", "--json", "s.json"], d)
        device_nodes_intact()
        if _fits(name, dtype, shape):
            # numbers of the right shape: read; identify may still find no usable posture
            assert r.status in (0, 2), r
            if r.status == 2:
                check_error_line(r, ["run.h5"])
                assert tree_diff(before, snapshot(d)) == []
        else:
            assert r.status == 2, r
            check_error_line(r, ["run.h5", "/postures/"])
            assert tree_diff(before, snapshot(d)) == []

    one()
    assert len(ran) == RUN_EXAMPLES


# -- a hardware rig that cannot be reached ------------------------------------------------------


def _hardware_rig(d: Path, port: int) -> None:
    prepare(Case("hardware", "probe", "rig TOML", ()), d)
    doc = rig_with(backend="hardware", transports__can__port=port)
    (d / "hw.toml").write_text(toml_dumps(doc))


def test_a_socketcand_port_where_nothing_listens_is_told_within_5_s(tmp_path: Path) -> None:
    """The retries log one warning each (a handful), the last line names the rig file and the
    transport, and all of it within 5 s."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]  # closed again: nothing listens there
    _hardware_rig(tmp_path, port)
    before = snapshot(tmp_path)
    t0 = time.monotonic()
    r = run_in_process(["probe", "hw.toml", "--seconds", "0.1"], tmp_path)
    elapsed = time.monotonic() - t0
    assert r.status == 2, r
    *warnings, last = r.err.splitlines()
    assert len(warnings) <= 4 and all(w.startswith("WARNING ") for w in warnings), r.err
    check_error_line(Outcome(2, "", last + "\n"), ["hw.toml", "transports.can", "refused"])
    assert elapsed < 5.0, elapsed
    assert tree_diff(before, snapshot(tmp_path)) == []


def test_a_silent_tcp_peer_is_abandoned_after_its_timeout(tmp_path: Path) -> None:
    """A port that accepts the connection and never says a word: one line, exit 2, soon after
    the greeting timeout the message states."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen(4)  # the kernel completes the handshake; nobody ever answers
        _hardware_rig(tmp_path, s.getsockname()[1])
        before = snapshot(tmp_path)
        t0 = time.monotonic()
        r = run_in_process(["probe", "hw.toml", "--seconds", "0.1"], tmp_path)
        elapsed = time.monotonic() - t0
    assert r.status == 2, r
    line = check_error_line(r, ["hw.toml", "transports.can", "no socketcand greeting"])
    stated = float(re.search(r"within ([0-9.]+) s", line).group(1))  # type: ignore[union-attr]
    assert stated <= elapsed < stated + 2.0, (elapsed, line)
    assert tree_diff(before, snapshot(tmp_path)) == []
