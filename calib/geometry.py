"""The geometric model of a PRRS parallel manipulator with a U-P-S measurement device.

A `Geometry` holds, for each of the six chains, the S-joint centre B (platform frame P), the rail
start A0 and unit rail direction a (base frame O) and the link length l, plus the device's link
offset L0 and the angle gamma between the inclinometer axes. It loads and saves the geometry TOML
of the project's file contract (SI units; angles in degrees only where a key ends in `_deg`).

It does not model joint clearances, link elasticity, thermal drift or encoder scale errors.
"""

from __future__ import annotations

import dataclasses
import difflib
import json
import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from calib.errors import GeometryError, InputError
from calib.files import parse_toml, read_text

N_CHAINS = 6
DEFAULT_LVDT_RANGE = 0.0127  # half range of a +/-0.5 in LVDT, m

_TOP_KEYS = {"mechanism": True, "device": True}
_MECHANISM_KEYS = {"name": False, "chain": True}
_CHAIN_KEYS = {"B": True, "A0": True, "a": True, "l": True, "stroke": False}
_DEVICE_KEYS = {"L0": True, "gamma_deg": True, "lvdt_range": False}


def _frozen(a: np.ndarray) -> np.ndarray:
    a = np.array(a, dtype=float)
    a.setflags(write=False)
    return a


@dataclasses.dataclass(frozen=True, eq=False)
class Geometry:
    """Geometric parameters of the manipulator and the measurement device (SI units, radians).

    Arrays are per chain, in chain order: B (6, 3) in P, A0 (6, 3) and a (6, 3, unit) in O, l (6,),
    stroke (6, 2) slider limits in m (NaN where the file gives none). `source` names where the
    geometry came from (the file, for one read by `load`), for error messages about it; it is
    not a parameter and takes no part in comparisons or in the TOML.
    """

    B: np.ndarray
    A0: np.ndarray
    a: np.ndarray
    l: np.ndarray
    L0: float
    gamma: float
    stroke: np.ndarray | None = None
    name: str = "HexaSlide"
    lvdt_range: float = DEFAULT_LVDT_RANGE
    source: str = dataclasses.field(default="<geometry>", compare=False, repr=False)

    def __post_init__(self) -> None:
        src = self.source
        B = np.asarray(self.B, dtype=float)
        A0 = np.asarray(self.A0, dtype=float)
        a = np.asarray(self.a, dtype=float)
        l = np.asarray(self.l, dtype=float)
        for key, arr, shape in (
            ("B", B, (6, 3)),
            ("A0", A0, (6, 3)),
            ("a", a, (6, 3)),
            ("l", l, (6,)),
        ):
            if arr.shape != shape:
                raise GeometryError(src, key, f"expected shape {shape}, got {arr.shape}")
            if not np.all(np.isfinite(arr)):
                raise GeometryError(src, key, "values must be finite")
        norms = np.linalg.norm(a, axis=1)
        if np.any(norms < 1e-9):
            i = int(np.argmin(norms))
            raise GeometryError(src, f"chain{i + 1}.a", "rail direction is zero")
        if np.any(l <= 0):
            i = int(np.argmin(l))
            raise GeometryError(src, f"chain{i + 1}.l", "link length must be positive")
        stroke = np.full((6, 2), np.nan) if self.stroke is None else np.asarray(self.stroke, float)
        if stroke.shape != (6, 2):
            raise GeometryError(src, "stroke", f"expected shape (6, 2), got {stroke.shape}")
        if not (math.isfinite(self.L0) and self.L0 > 0):
            raise GeometryError(src, "device.L0", "link offset must be positive")
        if not (0.0 < self.gamma < math.pi):
            raise GeometryError(src, "device.gamma", "must lie strictly between 0 and 180 deg")
        if not (math.isfinite(self.lvdt_range) and self.lvdt_range > 0):
            raise GeometryError(src, "device.lvdt_range", "must be positive")
        object.__setattr__(self, "B", _frozen(B))
        object.__setattr__(self, "A0", _frozen(A0))
        object.__setattr__(self, "a", _frozen(a / norms[:, None]))
        object.__setattr__(self, "l", _frozen(l))
        object.__setattr__(self, "stroke", _frozen(stroke))
        object.__setattr__(self, "L0", float(self.L0))
        object.__setattr__(self, "gamma", float(self.gamma))
        object.__setattr__(self, "lvdt_range", float(self.lvdt_range))

    # -- construction ---------------------------------------------------------------------------
    def replace(self, **changes: Any) -> Geometry:
        """A copy with some fields changed (rail directions are normalised again)."""
        return dataclasses.replace(self, **changes)

    @classmethod
    def load(cls, path: str | Path) -> Geometry:
        """Read and validate a geometry TOML file; errors name the file and the key."""
        try:
            text = read_text(path)
        except InputError as exc:
            raise GeometryError(exc.source, exc.key, exc.message) from None
        return cls.loads(text, source=str(path))

    @classmethod
    def loads(cls, text: str, source: str = "<string>") -> Geometry:
        """Parse and validate geometry TOML text; `source` names it in error messages."""
        try:
            doc = parse_toml(text, source)
        except InputError as exc:
            raise GeometryError(exc.source, exc.key, exc.message) from None
        return cls.from_dict(doc, source=source)

    @classmethod
    def from_dict(cls, doc: Mapping[str, Any], source: str = "<dict>") -> Geometry:
        """Build from the parsed TOML document, validating every key.

        Besides each value, the mechanism as a whole is checked: no two chains may coincide
        (same S joint, same rail line, same link length: they impose one constraint twice) and
        the six S joints may not lie on one line (the platform could turn about it). Either
        makes the mechanism singular at every posture. Whether any posture is reachable depends
        on the workspace too, and is checked where postures are sought (`calib.workspace`).
        """
        _check_keys(doc, _TOP_KEYS, "", source)
        mech = doc["mechanism"]
        if not isinstance(mech, Mapping):
            raise GeometryError(source, "mechanism", "must be a table")
        _check_keys(mech, _MECHANISM_KEYS, "mechanism.", source)
        name = mech.get("name", "HexaSlide")
        if not isinstance(name, str):
            raise GeometryError(source, "mechanism.name", "must be a string")
        chains = mech["chain"]
        if not isinstance(chains, list) or not all(isinstance(c, Mapping) for c in chains):
            raise GeometryError(
                source, "mechanism.chain", "must be an array of tables [[mechanism.chain]]"
            )
        if len(chains) != N_CHAINS:
            raise GeometryError(
                source, "mechanism.chain", f"expected {N_CHAINS} chains, found {len(chains)}"
            )
        B, A0, a, l, stroke = [], [], [], [], []
        for i, ch in enumerate(chains):
            pre = f"mechanism.chain[{i + 1}]."
            _check_keys(ch, _CHAIN_KEYS, pre, source)
            B.append(_vector(ch["B"], pre + "B", source))
            A0.append(_vector(ch["A0"], pre + "A0", source))
            ai = _vector(ch["a"], pre + "a", source)
            if np.linalg.norm(ai) < 1e-9:
                raise GeometryError(source, pre + "a", "rail direction is zero")
            a.append(ai)
            li = _number(ch["l"], pre + "l", source)
            if li <= 0:
                raise GeometryError(source, pre + "l", f"link length must be positive, got {li}")
            l.append(li)
            if "stroke" in ch:
                s = _vector(ch["stroke"], pre + "stroke", source, n=2)
                if not s[0] < s[1]:
                    raise GeometryError(
                        source, pre + "stroke", "must be [low, high] with low < high"
                    )
                stroke.append(s)
            else:
                stroke.append(np.array([np.nan, np.nan]))
        dev = doc["device"]
        if not isinstance(dev, Mapping):
            raise GeometryError(source, "device", "must be a table")
        _check_keys(dev, _DEVICE_KEYS, "device.", source)
        L0 = _number(dev["L0"], "device.L0", source)
        if L0 <= 0:
            raise GeometryError(source, "device.L0", f"link offset must be positive, got {L0}")
        gamma_deg = _number(dev["gamma_deg"], "device.gamma_deg", source)
        if not 0 < gamma_deg < 180:
            raise GeometryError(source, "device.gamma_deg", "must lie strictly between 0 and 180")
        lvdt_range = _number(dev.get("lvdt_range", DEFAULT_LVDT_RANGE), "device.lvdt_range", source)
        if lvdt_range <= 0:
            raise GeometryError(source, "device.lvdt_range", "must be positive")
        a_unit = np.array(a) / np.linalg.norm(a, axis=1)[:, None]
        _check_mechanism(np.array(B), np.array(A0), a_unit, np.array(l), source)
        return cls(
            B=np.array(B),
            A0=np.array(A0),
            a=np.array(a),
            l=np.array(l),
            L0=L0,
            gamma=math.radians(gamma_deg),
            stroke=np.array(stroke),
            name=name,
            lvdt_range=lvdt_range,
            source=source,
        )

    # -- output ---------------------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        """The TOML document as nested dicts (full float precision)."""
        chains = []
        for i in range(N_CHAINS):
            ch: dict[str, Any] = {
                "B": [float(v) for v in self.B[i]],
                "A0": [float(v) for v in self.A0[i]],
                "a": [float(v) for v in self.a[i]],
                "l": float(self.l[i]),
            }
            if np.all(np.isfinite(self.stroke[i])):
                ch["stroke"] = [float(v) for v in self.stroke[i]]
            chains.append(ch)
        device: dict[str, Any] = {"L0": self.L0, "gamma_deg": math.degrees(self.gamma)}
        if self.lvdt_range != DEFAULT_LVDT_RANGE:
            device["lvdt_range"] = self.lvdt_range
        return {"mechanism": {"name": self.name, "chain": chains}, "device": device}

    def dumps(self, header: str = "") -> str:
        """Geometry TOML text that `loads` reads back to the same values (shortest exact floats).

        `header` lines are written first as TOML comments.
        """
        doc = self.to_dict()
        out = [f"# {line}".rstrip() for line in header.splitlines()]
        out += ["[mechanism]", f"name = {json.dumps(doc['mechanism']['name'])}", ""]
        for i, ch in enumerate(doc["mechanism"]["chain"]):
            out.append(f"[[mechanism.chain]]  # chain {i + 1}")
            out += [f"{k} = {_toml_value(v)}" for k, v in ch.items()]
            out.append("")
        out.append("[device]")
        out += [f"{k} = {_toml_value(v)}" for k, v in doc["device"].items()]
        return "\n".join(out) + "\n"

    def allclose(self, other: Geometry, atol: float = 1e-12) -> bool:
        """True when every parameter of the two geometries agrees within atol."""
        return bool(
            np.allclose(self.B, other.B, atol=atol)
            and np.allclose(self.A0, other.A0, atol=atol)
            and np.allclose(self.a, other.a, atol=atol)
            and np.allclose(self.l, other.l, atol=atol)
            and abs(self.L0 - other.L0) <= atol
            and abs(self.gamma - other.gamma) <= atol
        )


COINCIDENCE_TOL = 1e-9  # m (and the sine of an angle): chains this close are the same chain


def _coincide(B: np.ndarray, A0: np.ndarray, a: np.ndarray, l: np.ndarray, i: int, j: int) -> bool:
    """Chains i and j impose the same constraint: the same S joint, rails on the same line
    pointing the same way (A0 may differ along it: a slider offset), the same link length."""
    if np.linalg.norm(B[i] - B[j]) > COINCIDENCE_TOL or abs(l[i] - l[j]) > COINCIDENCE_TOL:
        return False
    if np.linalg.norm(np.cross(a[i], a[j])) > COINCIDENCE_TOL or a[i] @ a[j] < 0:
        return False
    return bool(np.linalg.norm(np.cross(A0[j] - A0[i], a[i])) <= COINCIDENCE_TOL)


def _check_mechanism(
    B: np.ndarray, A0: np.ndarray, a: np.ndarray, l: np.ndarray, source: str
) -> None:
    """Refuse the mechanisms that are singular at every posture (see `Geometry.from_dict`)."""
    groups: list[list[int]] = []
    for i in range(N_CHAINS):
        for group in groups:
            if _coincide(B, A0, a, l, group[0], i):
                group.append(i)
                break
        else:
            groups.append([i])
    for group in groups:
        if len(group) > 1:
            names = ", ".join(str(k + 1) for k in group)
            raise GeometryError(
                source,
                "mechanism.chain",
                f"chains {names} coincide (the same S joint B, rail line A0 + t a and link "
                "length l): they impose one constraint, so the mechanism is singular at every "
                "posture",
            )
    spread = np.linalg.svd(B - B.mean(axis=0), compute_uv=False)
    if spread[1] <= COINCIDENCE_TOL:
        where = "coincide" if spread[0] <= COINCIDENCE_TOL else "lie on one line"
        raise GeometryError(
            source,
            "mechanism.chain",
            f"the S joints B of the six chains {where}: the platform could turn about it with "
            "no slider moving, so the mechanism is singular at every posture",
        )


def _toml_value(v: float | list[float]) -> str:
    if isinstance(v, list):
        return "[" + ", ".join(repr(float(x)) for x in v) + "]"
    return repr(float(v))


def _check_keys(table: Mapping[str, Any], spec: dict[str, bool], prefix: str, source: str) -> None:
    for key in table:
        if key not in spec:
            hint = (
                difflib.get_close_matches(key, list(spec), n=1, cutoff=0.6)
                or [
                    k
                    for k in spec
                    if key.lower().startswith(k.lower()) or k.lower().startswith(key.lower())
                ][:1]
            )
            more = f" (did you mean '{hint[0]}'?)" if hint else f" (expected one of {sorted(spec)})"
            raise GeometryError(source, prefix + key, "unknown key" + more)
    for key, required in spec.items():
        if required and key not in table:
            raise GeometryError(source, prefix + key, "missing")


def _number(v: Any, key: str, source: str) -> float:
    if isinstance(v, bool) or not isinstance(v, int | float):
        raise GeometryError(source, key, f"must be a finite number, got {v!r}")
    if isinstance(v, int) and abs(v) > 2**1023:  # beyond any float: float(v) would overflow
        digits = int(v.bit_length() * math.log10(2)) + 1
        raise GeometryError(
            source, key, f"must be a finite number, got an integer of about {digits} digits"
        )
    if not math.isfinite(v):
        raise GeometryError(source, key, f"must be a finite number, got {v!r}")
    return float(v)


def _vector(v: Any, key: str, source: str, n: int = 3) -> np.ndarray:
    if not isinstance(v, list) or len(v) != n:
        raise GeometryError(source, key, f"must be a list of {n} numbers, got {v!r}")
    return np.array([_number(x, key, source) for x in v])
