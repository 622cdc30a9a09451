"""The run file (HDF5): the project's data contract with other tools.

Root attributes `format = "hexdaq-run"`, `format_version = 1`. Required: `/model/nominal` (scalar
string, the nominal geometry TOML) and `/postures/` with datasets of equal length N: pose_cmd
(N, 6), joints (N, 6), lvdt, alpha, beta, phi (N,), each with a `units` attribute, and valid (N,)
bool. Simulated runs add `/sim/truth` (the true geometry TOML). Identification results go under
`/calibration/NNN/` (see `save_calibration`).
"""

from __future__ import annotations

import dataclasses
import datetime as dt
import json
import os
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from calib import Geometry, GeometryError, InputError, Measurements

FORMAT = "hexdaq-run"
FORMAT_VERSION = 1
LIBVER = ("v110", "v114")  # readable by HDF5 1.10+ (h5py's "latest" is unreadable by 1.14)

POSTURE_FIELDS: dict[str, tuple[int | None, str]] = {
    "pose_cmd": (6, "m,m,m,rad,rad,rad"),
    "joints": (6, "m"),
    "lvdt": (None, "m"),
    "alpha": (None, "rad"),
    "beta": (None, "rad"),
    "phi": (None, "rad"),
}


@dataclasses.dataclass(frozen=True, eq=False)
class RunData:
    """What a run file holds that the identifier needs."""

    path: Path
    nominal: Geometry
    measurements: Measurements
    valid: np.ndarray
    truth: Geometry | None
    attrs: dict[str, Any]
    calibrations: tuple[str, ...]


def _now() -> str:
    return dt.datetime.now(dt.UTC).isoformat(timespec="seconds")


def write_run(
    path: str | Path,
    nominal: Geometry,
    measurements: Measurements,
    valid: np.ndarray,
    *,
    truth: Geometry | None = None,
    extra: dict[str, np.ndarray] | None = None,
    attrs: dict[str, Any] | None = None,
) -> None:
    """Write a complete run file atomically (a temporary file renamed into place)."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    m = measurements
    pose_cmd = m.pose_cmd if m.pose_cmd is not None else np.full((len(m), 6), np.nan)
    try:
        with h5py.File(tmp, "w", libver=LIBVER) as f:
            f.attrs["format"] = FORMAT
            f.attrs["format_version"] = FORMAT_VERSION
            f.attrs["created"] = _now()
            for k, v in (attrs or {}).items():
                f.attrs[k] = v
            f.create_dataset("model/nominal", data=nominal.dumps())
            grp = f.create_group("postures")
            data = {
                "pose_cmd": pose_cmd,
                "joints": m.joints,
                "lvdt": m.lvdt,
                "alpha": m.alpha,
                "beta": m.beta,
                "phi": m.phi,
            }
            for name, (_, units) in POSTURE_FIELDS.items():
                ds = grp.create_dataset(name, data=np.asarray(data[name], dtype=float))
                ds.attrs["units"] = units
            grp.create_dataset("valid", data=np.asarray(valid, dtype=bool))
            if truth is not None:
                f.create_dataset("sim/truth", data=truth.dumps())
            for name, arr in (extra or {}).items():
                f.create_dataset(name, data=arr)
            f.flush()
            os.fsync(f.id.get_vfd_handle())
        tmp.replace(path)
    finally:
        if tmp.exists():
            tmp.unlink()


def _string(f: h5py.File, key: str, path: Path) -> str:
    if key not in f:
        raise InputError(str(path), "/" + key, "missing")
    ds = f[key]
    if not isinstance(ds, h5py.Dataset) or ds.shape != ():
        raise InputError(str(path), "/" + key, "must be a scalar string dataset")
    value = ds[()]
    return value.decode("utf-8") if isinstance(value, bytes) else str(value)


def _geometry(f: h5py.File, key: str, path: Path) -> Geometry:
    text = _string(f, key, path)
    try:
        return Geometry.loads(text, source=f"{path}:/{key}")
    except GeometryError as exc:
        raise InputError(str(path), f"/{key}", f"{exc.key}: {exc.message}") from None


def _open(path: Path, mode: str = "r") -> h5py.File:
    if not path.exists():
        raise InputError(str(path), "", "no such file")
    try:
        if mode == "r":
            try:
                return h5py.File(path, "r")
            except OSError:
                # a file a crashed writer left in SWMR mode only opens as a SWMR reader
                return h5py.File(path, "r", swmr=True, libver=LIBVER)
        return h5py.File(path, mode)
    except OSError as exc:
        raise InputError(str(path), "", f"not a readable HDF5 file ({exc})") from None


def read_run(path: str | Path) -> RunData:
    """Read and validate a run file; problems raise InputError naming the file and the key."""
    path = Path(path)
    with _open(path) as f:
        fmt = f.attrs.get("format")
        if isinstance(fmt, bytes):
            fmt = fmt.decode()
        if fmt != FORMAT:
            raise InputError(
                str(path), "format", f"expected root attribute format = {FORMAT!r}, got {fmt!r}"
            )
        version = int(f.attrs.get("format_version", -1))
        if version != FORMAT_VERSION:
            raise InputError(
                str(path),
                "format_version",
                f"unsupported version {version} (this reads {FORMAT_VERSION})",
            )
        nominal = _geometry(f, "model/nominal", path)
        if "postures" not in f or not isinstance(f["postures"], h5py.Group):
            raise InputError(str(path), "/postures", "missing group")
        grp = f["postures"]
        arrays: dict[str, np.ndarray] = {}
        n: int | None = None
        for name, (cols, _) in {**POSTURE_FIELDS, "valid": (None, "")}.items():
            if name not in grp:
                raise InputError(str(path), f"/postures/{name}", "missing dataset")
            arr = np.asarray(grp[name][()])
            want = (arr.shape[0],) if cols is None else (arr.shape[0], cols)
            if arr.ndim == 0 or arr.shape != want:
                raise InputError(str(path), f"/postures/{name}", f"bad shape {arr.shape}")
            if n is None:
                n = arr.shape[0]
            elif arr.shape[0] != n:
                raise InputError(
                    str(path), f"/postures/{name}", f"has {arr.shape[0]} rows, expected {n}"
                )
            arrays[name] = arr
        truth = _geometry(f, "sim/truth", path) if "sim/truth" in f else None
        attrs = {k: (v.decode() if isinstance(v, bytes) else v) for k, v in f.attrs.items()}
        calibrations = tuple(sorted(f["calibration"].keys())) if "calibration" in f else ()
    m = Measurements(
        arrays["joints"].astype(float),
        arrays["lvdt"].astype(float),
        arrays["alpha"].astype(float),
        arrays["beta"].astype(float),
        arrays["phi"].astype(float),
        arrays["pose_cmd"].astype(float),
    )
    return RunData(path, nominal, m, arrays["valid"].astype(bool), truth, attrs, calibrations)


def save_calibration(path: str | Path, summary: dict[str, Any], identified: Geometry) -> str:
    """Append an identification result under /calibration/NNN; returns the group's name.

    The group holds `geometry` (the identified geometry TOML), `summary` (the JSON document of
    `daq identify --json`), and the parameter table as datasets names, nominal, identified, std,
    free, plus cost_history. The group's attributes give created, method and n_postures.
    """
    path = Path(path)
    with _open(path, "r+") as f:
        top = f.require_group("calibration")
        name = f"{len(top.keys()) + 1:03d}"
        while name in top:
            name = f"{int(name) + 1:03d}"
        g = top.create_group(name)
        g.attrs["created"] = _now()
        g.attrs["method"] = summary.get("method", "")
        g.attrs["n_postures"] = summary.get("n_postures", 0)
        g.create_dataset("geometry", data=identified.dumps())
        g.create_dataset("summary", data=json.dumps(summary, indent=1))
        params = summary["parameters"]
        names = list(params)
        g.create_dataset("names", data=np.array(names, dtype=h5py.string_dtype()))
        for key in ("nominal", "identified", "std"):
            g.create_dataset(key, data=np.array([params[n][key] for n in names], dtype=float))
        g.create_dataset("free", data=np.array([params[n]["free"] for n in names], dtype=bool))
        g.create_dataset("cost_history", data=np.asarray(summary["cost_history"], dtype=float))
        top.attrs["latest"] = name
        f.flush()
    return name
