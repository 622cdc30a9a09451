"""The run file (HDF5): the project's data contract with other tools.

Root attributes `format = "hexdaq-run"`, `format_version = 1`. Required: `/model/nominal` (scalar
string, the nominal geometry TOML) and `/postures/` with datasets of equal length N: pose_cmd
(N, 6), joints (N, 6), lvdt, alpha, beta, phi (N,), each with a `units` attribute, and valid (N,)
bool. Simulated runs add `/sim/truth` (the true geometry TOML). Identification results go under
`/calibration/NNN/` (see `save_calibration`).

Array datasets written here (`write_run`, `save_calibration`) carry a Fletcher-32 checksum
(HDF5's own), and the file format's metadata carries checksums too, so damage inside them is told
when read; files without data checksums are read as before. What no checksum covers
is the global heap holding variable-length strings (`/model/nominal`, `/sim/truth`): damage there
can hang the HDF5 library, which is why every read runs with a deadline (`daq.hdf5_guard`).
A file whose consistency flags say a writer has it open is read as a SWMR reader, and only then
(a SWMR reader skips HDF5's check of a truncated file).

A killed writer can leave the chunk it was writing at the end of a growing table torn (part old,
part new bytes): the recorder writes a posture row as a chunk of its own, and the other growing
tables in chunks of rows. A required posture column whose last row fails its checksum holds the
posture being written, which never completed: it is left out, as a posture missing from some
columns is (`posture_count`, which every reader uses). The readers of the other tables take the
rows before a torn tail (`table_extent`) and say how many they left out. A failing chunk before
the last readable one is damage, and refused (`read_rows`).
"""

from __future__ import annotations

import dataclasses
import datetime as dt
import json
from collections.abc import Mapping, Sequence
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
    # the file's consistency flags say a writer has it open (or stopped without closing it): it
    # could be read only as a SWMR reader, and cannot be extended (`--save`) as it stands
    open_for_writing: bool = False


# what h5py raises for a damaged file or an object it cannot open or read
H5_ERRORS = (OSError, RuntimeError, KeyError, ValueError, TypeError)


def h5_reason(exc: BaseException) -> str:
    """The HDF5 library's reason in `exc`, without Python's quoting or exception name."""
    text = exc.args[0] if exc.args and isinstance(exc.args[0], str) else str(exc)
    return text.replace("synchronously ", "").strip() or type(exc).__name__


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
            ds = _checked_dataset(grp, name, np.asarray(data[name], dtype=float))
            ds.attrs["units"] = units
        _checked_dataset(grp, "valid", np.asarray(valid, dtype=bool))
        if truth is not None:
            f.create_dataset("sim/truth", data=truth.dumps())
        for name, arr in (extra or {}).items():
            _checked_dataset(f, name, np.asarray(arr))


def _checked_dataset(parent: h5py.Group, name: str, data: np.ndarray) -> h5py.Dataset:
    """A dataset with a Fletcher-32 checksum on its data where HDF5 allows one (not on scalars
    or empty arrays), so that damaged posture data is told when read, not used."""
    if data.ndim == 0 or data.size == 0:
        return parent.create_dataset(name, data=data)
    return parent.create_dataset(name, data=data, fletcher32=True)


def _get(parent: h5py.Group, name: str, path: Path, key: str) -> Any:
    """`parent[name]`, or None if there is no such link; a link that cannot be followed (an
    external file that is missing, a loop of soft links) is told naming `key`."""
    try:
        if name not in parent:
            return None
        return parent[name]
    except H5_ERRORS as exc:
        raise InputError(str(path), key, f"cannot be opened ({h5_reason(exc)})") from None


def _string(f: h5py.File, key: str, path: Path) -> str:
    ds = _get(f, key, path, "/" + key)
    if ds is None:
        raise InputError(str(path), "/" + key, "missing")
    if (
        not isinstance(ds, h5py.Dataset)
        or ds.shape != ()
        or h5py.check_string_dtype(ds.dtype) is None
    ):
        raise InputError(str(path), "/" + key, "must be a scalar string dataset")
    try:
        value = ds[()]
    except H5_ERRORS as exc:
        raise InputError(str(path), "/" + key, f"cannot be read ({h5_reason(exc)})") from None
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


def is_checksum_failure(exc: BaseException) -> bool:
    """Whether an HDF5 read failed because a chunk's data fail their checksum."""
    return isinstance(exc, OSError) and "filter returned failure" in str(exc)


def damaged(ds: h5py.Dataset, exc: BaseException) -> str | None:
    """What to say of a read of `ds` that failed with `exc` when its data fail their checksum
    (None for any other failure)."""
    if ds.fletcher32 and "filter" in h5_reason(exc):
        return "its data fail their checksum: the file is damaged"
    return None


def readable_rows(ds: h5py.Dataset, n: int) -> int:
    """Of the first `n` rows of a growing table's column, those before its torn tail: `n` when
    the chunk that holds row n - 1 passes its checksum, else the start of the run of chunks up
    to it that fail theirs. A killed writer can leave the chunk it was writing at the end torn
    (part old, part new bytes: the kernel stops a multi-page write at a page); a failing chunk
    before the last readable one is damage, for the full read to refuse. Only the last chunks
    are read."""
    step = ds.chunks[0] if ds.chunks else None
    end = n
    while end > 0:
        start = (end - 1) // step * step if step else 0
        try:
            ds[start:end]
        except OSError as exc:
            if not is_checksum_failure(exc):
                raise
            end = start
            continue
        break
    return end


def table_extent(columns: Mapping[str, h5py.Dataset]) -> tuple[int, int]:
    """The rows every column of a growing table has, before a torn tail in any of them
    (`readable_rows`); and how many of the rows every column has were left out for that (a
    writer killed between two columns' writes leaves the later columns shorter: those rows are
    not counted as left out)."""
    n = min((int(ds.shape[0]) for ds in columns.values()), default=0)
    m = min((readable_rows(ds, n) for ds in columns.values()), default=0)
    return m, n - m


def growing_columns(g: h5py.Group) -> dict[str, h5py.Dataset]:
    """The columns of a growing table: the datasets of its group with rows."""
    return {k: v for k, v in g.items() if isinstance(v, h5py.Dataset) and v.ndim >= 1}


def group_extent(g: h5py.Group, path: Path) -> tuple[int, int]:
    """`table_extent` over every column of the growing table `g`; an HDF5 error is told as an
    InputError at the group."""
    try:
        return table_extent(growing_columns(g))
    except H5_ERRORS as exc:
        raise InputError(str(path), g.name, f"cannot be read ({h5_reason(exc)})") from None


def posture_count(grp: h5py.Group, path: Path, names: Sequence[str] | None = None) -> int:
    """The completed postures of `/postures`: the rows every required column has (a posture
    a killed writer was writing is in some columns only, or its row is torn in one: a row is a
    chunk of its own), InputError for a failing chunk anywhere else (damage)."""
    names = names if names is not None else [*POSTURE_FIELDS, "valid"]
    try:
        columns = {k: grp[k] for k in names if k in grp and isinstance(grp[k], h5py.Dataset)}
        n, lost = table_extent(columns)
    except H5_ERRORS as exc:
        raise InputError(str(path), "/postures", f"cannot be read ({h5_reason(exc)})") from None
    if lost > 1 or (
        lost and any(ds.chunks is None or ds.chunks[0] != 1 for ds in columns.values())
    ):
        torn = next(k for k, ds in columns.items() if readable_rows(ds, n + lost) < n + lost)
        raise InputError(
            str(path), f"/postures/{torn}", "its data fail their checksum: the file is damaged"
        )
    return n


def torn_text(table: str, rows: int) -> str:
    """What was left out of a table for its torn tail (`table_extent`), as a clause."""
    if rows == 1:
        said = f"the last row of /{table} fails its checksum"
    else:
        said = f"the last {rows} rows of /{table} fail their checksum"
    return said + " (a chunk torn when its writer was killed)"


def open_run_file(path: Path) -> h5py.File:
    """An HDF5 run file opened for reading (as a SWMR reader when its writer still has it open
    or was killed); InputError for anything else."""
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
        except OSError as exc:
            if "consistency flags" not in str(exc):
                raise
            # a file being written, or left by a writer that stopped, opens only as a SWMR
            # reader (which skips HDF5's check of a truncated file: that is why only then)
            return h5py.File(path, "r", swmr=True, libver=LIBVER)
    except H5_ERRORS as exc:
        text = h5_reason(exc)
        reason = text.rsplit("(", 1)[-1].rstrip(")") if "(" in text else text
        raise InputError(str(path), "", f"not a readable HDF5 file ({reason})") from None


def _is_open_for_writing(f: h5py.File) -> bool:
    return bool(f.swmr_mode)


def _text_attr(value: Any) -> Any:
    if isinstance(value, bytes):
        return value.decode("utf-8", "replace")
    if isinstance(value, np.generic):
        return value.item()
    return value


def _shown(value: Any) -> str:
    """An attribute's value in the user's terms: no numpy reprs, bounded length."""
    if value is None:
        return "nothing (the attribute is missing)"
    if isinstance(value, np.ndarray):
        return f"an array of {value.size} values"
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


def _attr(f: h5py.File, name: str, path: Path) -> Any:
    try:
        return _text_attr(f.attrs.get(name))
    except H5_ERRORS as exc:
        raise InputError(str(path), name, f"cannot be read ({h5_reason(exc)})") from None


def _check_header(f: h5py.File, path: Path) -> None:
    fmt = _attr(f, "format", path)
    if not isinstance(fmt, str):
        raise InputError(
            str(path),
            "format",
            f"expected the root attribute format = {FORMAT!r}, got {_shown(fmt)}",
        )
    if fmt != FORMAT:
        raise InputError(str(path), "format", f"expected {FORMAT!r}, got {_shown(fmt)}")
    version = _attr(f, "format_version", path)
    if isinstance(version, bool) or not isinstance(version, int):
        raise InputError(
            str(path),
            "format_version",
            f"must be the integer {FORMAT_VERSION}, got {_shown(version)}",
        )
    if version != FORMAT_VERSION:
        raise InputError(
            str(path),
            "format_version",
            f"unsupported version {version} (this version of hexdaq reads {FORMAT_VERSION})",
        )


def _posture_column(grp: h5py.Group, name: str, cols: int | None, path: Path) -> h5py.Dataset:
    """A required posture column, checked (type and shape) but not read."""
    key = f"/postures/{name}"
    ds = _get(grp, name, path, key)
    if ds is None:
        raise InputError(str(path), key, "missing dataset")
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
    return ds


def read_rows(ds: h5py.Dataset, n: int, path: Path) -> np.ndarray:
    """The first `n` rows of a dataset; InputError naming it when they cannot be read (a chunk
    that fails its checksum: damage)."""
    try:
        return np.asarray(ds[:n])
    except H5_ERRORS as exc:
        reason = damaged(ds, exc) or f"cannot be read ({h5_reason(exc)})"
        raise InputError(str(path), ds.name, reason) from None


def _dtype_name(dtype: np.dtype) -> str:
    if h5py.check_string_dtype(dtype) is not None or dtype.kind in "SUO":
        return "strings"
    if dtype.names:
        return "a compound type"
    return {"f": "floating-point numbers", "i": "integers", "u": "integers", "b": "booleans"}.get(
        dtype.kind, str(dtype)
    )


def _read_run(path: Path) -> RunData:
    with open_run_file(path) as f:
        _check_header(f, path)
        nominal = _geometry(f, "model/nominal", path)
        grp = _get(f, "postures", path, "/postures")
        if grp is None:
            raise InputError(str(path), "/postures", "missing group")
        if not isinstance(grp, h5py.Group):
            raise InputError(str(path), "/postures", "must be a group, found a dataset")
        columns = {
            name: _posture_column(grp, name, cols, path)
            for name, (cols, _) in {**POSTURE_FIELDS, "valid": (None, "")}.items()
        }
        # a writer stopped while it wrote a posture (a column at a time) leaves that row in some
        # columns only, or torn in one: it was not completed and is left out (`posture_count`);
        # any other difference is refused
        lengths = {name: ds.shape[0] for name, ds in columns.items()}
        if max(lengths.values()) > min(lengths.values()) + 1:
            first = next(iter(lengths.values()))
            name, rows = next((k, r) for k, r in lengths.items() if r != first)
            raise InputError(str(path), f"/postures/{name}", f"has {rows} rows, expected {first}")
        n = posture_count(grp, path, list(columns))
        arrays = {name: read_rows(ds, n, path) for name, ds in columns.items()}
        sim = _get(f, "sim", path, "/sim")
        truth = None
        if isinstance(sim, h5py.Group) and _get(sim, "truth", path, "/sim/truth") is not None:
            truth = _geometry(f, "sim/truth", path)
        try:
            attrs = {k: _text_attr(v) for k, v in f.attrs.items()}
        except H5_ERRORS as exc:
            reason = h5_reason(exc)
            raise InputError(str(path), "", f"attributes cannot be read ({reason})") from None
        calibrations: tuple[str, ...] = ()
        cal = _get(f, "calibration", path, "/calibration")
        if cal is not None:
            if not isinstance(cal, h5py.Group):
                raise InputError(str(path), "/calibration", "must be a group, found a dataset")
            calibrations = tuple(sorted(cal.keys()))
        open_for_writing = _is_open_for_writing(f)
    m = Measurements(
        arrays["joints"].astype(float),
        arrays["lvdt"].astype(float),
        arrays["alpha"].astype(float),
        arrays["beta"].astype(float),
        arrays["phi"].astype(float),
        arrays["pose_cmd"].astype(float),
    )
    return RunData(
        path,
        nominal,
        m,
        arrays["valid"].astype(bool),
        truth,
        attrs,
        calibrations,
        open_for_writing,
    )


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
    with open_run_file(path) as f:

        def visit(name: str, obj: object) -> None:
            if isinstance(obj, h5py.Dataset):
                units = _text_attr(obj.attrs.get("units", ""))
                found.append(DatasetInfo(name, tuple(obj.shape), str(obj.dtype), str(units)))

        try:
            f.visititems(visit)
        except H5_ERRORS as exc:
            where = f"/{found[-1].name}" if found else ""
            raise InputError(
                str(path), where, f"damaged after this point ({h5_reason(exc)})"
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
                str(path),
                "",
                f"cannot be extended ({h5_reason(exc)}): left open by a writer that stopped?",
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
        _checked_dataset(g, key, np.array(values, dtype=float))
    _checked_dataset(g, "free", np.array([params[n]["free"] for n in names], dtype=bool))
    _checked_dataset(g, "cost_history", np.asarray(summary["cost_history"], dtype=float))
    top.attrs["latest"] = name
    return name
