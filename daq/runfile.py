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
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from calib import Geometry, GeometryError, InputError, Measurements
from calib.files import check_regular_input
from daq.hdf5_guard import call_with_deadline
from daq.safe_write import atomic_output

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


MAX_POSTURES = 10_000_000  # a run file declaring more rows than this is refused before reading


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
    """Write a complete run file through the safe writer (checked by the caller first)."""
    m = measurements
    pose_cmd = m.pose_cmd if m.pose_cmd is not None else np.full((len(m), 6), np.nan)
    with atomic_output(path) as tmp, h5py.File(tmp, "w", libver=LIBVER) as f:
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


def _string(f: h5py.File, key: str, path: Path) -> str:
    if key not in f:
        raise InputError(str(path), "/" + key, "missing")
    ds = f[key]
    if (
        not isinstance(ds, h5py.Dataset)
        or ds.shape != ()
        or h5py.check_string_dtype(ds.dtype) is None
    ):
        raise InputError(str(path), "/" + key, "must be a scalar string dataset")
    value = ds[()]
    try:
        return value.decode("utf-8") if isinstance(value, bytes) else str(value)
    except UnicodeDecodeError:
        raise InputError(str(path), "/" + key, "is not UTF-8 text") from None


def _geometry(f: h5py.File, key: str, path: Path) -> Geometry:
    text = _string(f, key, path)
    try:
        return Geometry.loads(text, source=f"{path}:/{key}")
    except GeometryError as exc:
        where = f"/{key}" + (f" {exc.key}" if exc.key else "")
        raise InputError(str(path), where, exc.message) from None


def _open(path: Path) -> h5py.File:
    check_regular_input(path)
    try:
        with path.open("rb") as fh:
            magic = fh.read(8)
    except OSError as exc:
        raise InputError(str(path), "", f"cannot read: {exc.strerror or exc}") from None
    if magic != b"\x89HDF\r\n\x1a\n":
        raise InputError(str(path), "", "not an HDF5 file (expected a hexdaq run file)")
    try:
        try:
            return h5py.File(path, "r")
        except OSError:
            # a file a crashed writer left in SWMR mode only opens as a SWMR reader
            return h5py.File(path, "r", swmr=True, libver=LIBVER)
    except OSError as exc:
        reason = str(exc).rsplit("(", 1)[-1].rstrip(")") if "(" in str(exc) else str(exc)
        raise InputError(str(path), "", f"not a readable HDF5 file ({reason})") from None


def _text_attr(value: Any) -> Any:
    if isinstance(value, bytes):
        return value.decode("utf-8", "replace")
    if isinstance(value, np.generic):
        return value.item()
    return value


def _check_header(f: h5py.File, path: Path) -> None:
    fmt = _text_attr(f.attrs.get("format"))
    if not isinstance(fmt, str):
        raise InputError(
            str(path), "format", f"expected the root attribute format = {FORMAT!r}, got {fmt!r}"
        )
    if fmt != FORMAT:
        raise InputError(str(path), "format", f"expected {FORMAT!r}, got {fmt!r}")
    version = _text_attr(f.attrs.get("format_version"))
    if isinstance(version, bool) or not isinstance(version, int):
        raise InputError(
            str(path), "format_version", f"must be the integer {FORMAT_VERSION}, got {version!r}"
        )
    if version != FORMAT_VERSION:
        raise InputError(
            str(path),
            "format_version",
            f"unsupported version {version} (this version of hexdaq reads {FORMAT_VERSION})",
        )


def _posture_array(grp: h5py.Group, name: str, cols: int | None, path: Path) -> np.ndarray:
    key = f"/postures/{name}"
    if name not in grp:
        raise InputError(str(path), key, "missing dataset")
    ds = grp[name]
    if not isinstance(ds, h5py.Dataset):
        raise InputError(str(path), key, "must be a dataset, found a group")
    want_ndim = 1 if cols is None else 2
    if len(ds.shape) != want_ndim or (cols is not None and ds.shape[1] != cols):
        want = "(N,)" if cols is None else f"(N, {cols})"
        raise InputError(str(path), key, f"has shape {ds.shape}, expected {want}")
    if ds.shape[0] > MAX_POSTURES:
        raise InputError(
            str(path), key, f"declares {ds.shape[0]} rows, more than {MAX_POSTURES} postures"
        )
    if name == "valid":
        if ds.dtype != np.bool_:
            raise InputError(str(path), key, f"must be boolean, found {_dtype_name(ds.dtype)}")
    elif ds.dtype.kind not in "fiu":
        raise InputError(str(path), key, f"must be numbers, found {_dtype_name(ds.dtype)}")
    return np.asarray(ds[()])


def _dtype_name(dtype: np.dtype) -> str:
    if h5py.check_string_dtype(dtype) is not None or dtype.kind in "SUO":
        return "strings"
    if dtype.names:
        return "a compound type"
    return {"f": "floating-point numbers", "i": "integers", "u": "integers", "b": "booleans"}.get(
        dtype.kind, str(dtype)
    )


def _read_run(path: Path) -> RunData:
    with _open(path) as f:
        _check_header(f, path)
        nominal = _geometry(f, "model/nominal", path)
        if "postures" not in f or not isinstance(f["postures"], h5py.Group):
            raise InputError(str(path), "/postures", "missing group")
        grp = f["postures"]
        arrays: dict[str, np.ndarray] = {}
        n: int | None = None
        for name, (cols, _) in {**POSTURE_FIELDS, "valid": (None, "")}.items():
            arr = _posture_array(grp, name, cols, path)
            if n is None:
                n = arr.shape[0]
            elif arr.shape[0] != n:
                raise InputError(
                    str(path), f"/postures/{name}", f"has {arr.shape[0]} rows, expected {n}"
                )
            arrays[name] = arr
        truth = _geometry(f, "sim/truth", path) if "sim/truth" in f else None
        attrs = {k: _text_attr(v) for k, v in f.attrs.items()}
        calibrations: tuple[str, ...] = ()
        if "calibration" in f:
            if not isinstance(f["calibration"], h5py.Group):
                raise InputError(str(path), "/calibration", "must be a group")
            calibrations = tuple(sorted(f["calibration"].keys()))
    m = Measurements(
        arrays["joints"].astype(float),
        arrays["lvdt"].astype(float),
        arrays["alpha"].astype(float),
        arrays["beta"].astype(float),
        arrays["phi"].astype(float),
        arrays["pose_cmd"].astype(float),
    )
    return RunData(path, nominal, m, arrays["valid"].astype(bool), truth, attrs, calibrations)


def read_run(path: str | Path) -> RunData:
    """Read and validate a run file; problems raise InputError naming the file and the key.

    Only a regular file is opened, every dataset's type and shape is checked before it is read,
    and the read runs with a deadline (see `daq.hdf5_guard`), so a corrupt file
    is told, not hung on.
    """
    return call_with_deadline(_read_run, Path(path))


@dataclasses.dataclass(frozen=True)
class DatasetInfo:
    """One dataset of a run file, for `daq inspect`."""

    name: str
    shape: tuple[int, ...]
    dtype: str
    units: str


def _list_datasets(path: Path) -> list[DatasetInfo]:
    found: list[DatasetInfo] = []
    with _open(path) as f:

        def visit(name: str, obj: object) -> None:
            if isinstance(obj, h5py.Dataset):
                units = _text_attr(obj.attrs.get("units", ""))
                found.append(DatasetInfo(name, tuple(obj.shape), str(obj.dtype), str(units)))

        try:
            f.visititems(visit)
        except (OSError, RuntimeError, KeyError) as exc:
            raise InputError(
                str(path), found[-1].name if found else "", f"damaged after this point ({exc})"
            ) from None
    return found


def list_datasets(path: str | Path) -> list[DatasetInfo]:
    """Every dataset of the file with its shape, type and units (read with a deadline)."""
    return call_with_deadline(_list_datasets, Path(path))


def save_calibration(path: str | Path, summary: dict[str, Any], identified: Geometry) -> str:
    """Append an identification result under /calibration/NNN; returns the group's name.

    All or nothing: the run file is copied beside itself, the copy extended, fsynced and renamed
    over the original, so a crash at any point leaves either the old file or the new one, each
    readable with every posture. The group holds `geometry` (the identified geometry TOML),
    `summary` (the JSON document of `daq identify --json`), and the parameter table as datasets
    names, nominal, identified, std, free, plus cost_history. The group's attributes give
    created, method and n_postures.
    """
    path = Path(path)
    with atomic_output(path, copy_from=path) as tmp:
        try:
            f = h5py.File(tmp, "r+")
        except OSError as exc:
            raise InputError(
                str(path), "", f"cannot be extended (left open by a writer that stopped?): {exc}"
            ) from None
        with f:
            name = _append_calibration(f, summary, identified)
    return name


def _append_calibration(f: h5py.File, summary: dict[str, Any], identified: Geometry) -> str:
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
        values = [np.nan if params[n][key] is None else params[n][key] for n in names]
        g.create_dataset(key, data=np.array(values, dtype=float))
    g.create_dataset("free", data=np.array([params[n]["free"] for n in names], dtype=bool))
    g.create_dataset("cost_history", data=np.asarray(summary["cost_history"], dtype=float))
    top.attrs["latest"] = name
    return name
