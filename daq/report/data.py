"""What the report reads from a run file beyond what the identifier needs (`daq.runfile.RunData`).

The acquisition columns of `daq run` (`/postures/settle_s`, `retries`, `quality`, `t_clock`,
`std_<channel>` for joints, lvdt, alpha, beta, phi), its `/events` table, its recorded campaign
(`/campaign`, for the identification's options), and the saved calibrations (`/calibration/NNN`:
attributes and summary JSON). Every one of them is optional: a synthetic run of `daq synth` has
none, and the report says so instead of showing it. One that is there but is not what `daq run`
writes (a group for a dataset, a wrong shape, strings for numbers, more or fewer rows than the
postures) is bad input, told naming the file and the key.

Read in a forked child with the deadline of `daq.hdf5_guard`, like every run-file read. At most
`MAX_EVENTS` events are read (a count of the rest is kept). What this does not read: `/raw`,
`/trajectory` and `/plan` (the report shows none of them).
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from calib import InputError
from daq.hdf5_guard import call_with_deadline
from daq.runfile import H5_ERRORS, damaged, group_extent, h5_reason, open_run_file

MAX_EVENTS = 100_000
CHANNELS = ("joints", "lvdt", "alpha", "beta", "phi")
# numeric per-posture columns of daq run: name -> trailing shape
POSTURE_COLUMNS: dict[str, tuple[int, ...]] = {
    "settle_s": (),
    "retries": (),
    "t_clock": (),
    **{f"std_{c}": ((6,) if c == "joints" else ()) for c in CHANNELS},
}
EVENT_TEXT = ("kind", "source", "detail")
EVENT_NUMBERS = ("t_clock", "posture")


@dataclasses.dataclass(frozen=True)
class Events:
    """Rows of `/events` (the first `len(kind)` of `total`; `torn` of them at the end left out,
    from the first chunk that fails its checksum on: torn when the writer was killed)."""

    t_clock: np.ndarray
    kind: tuple[str, ...]
    source: tuple[str, ...]
    posture: np.ndarray
    detail: tuple[str, ...]
    total: int
    torn: int = 0


@dataclasses.dataclass(frozen=True)
class SavedCalibration:
    """One `/calibration/NNN` group: its name, attributes and summary (None when unreadable as
    a JSON object)."""

    name: str
    created: str
    method: str
    n_postures: int | None
    summary: dict[str, Any] | None


@dataclasses.dataclass(frozen=True)
class RunExtras:
    """The optional parts of a run file that the report shows (None or empty where absent)."""

    columns: dict[str, np.ndarray]
    quality: tuple[str, ...] | None
    events: Events | None
    campaign_text: str | None
    calibrations: tuple[SavedCalibration, ...]
    latest_calibration: str | None


def _member(parent: h5py.Group, name: str, path: Path, key: str) -> Any:
    try:
        return parent.get(name)
    except H5_ERRORS as exc:
        raise InputError(str(path), key, f"cannot be opened ({h5_reason(exc)})") from None


def _read(ds: h5py.Dataset, path: Path, key: str, limit: int | None = None) -> np.ndarray:
    try:
        return np.asarray(ds[:limit] if limit is not None else ds[()])
    except H5_ERRORS as exc:
        reason = damaged(ds, exc) or f"cannot be read ({h5_reason(exc)})"
        raise InputError(str(path), key, reason) from None


def _numbers(
    parent: h5py.Group,
    name: str,
    path: Path,
    key: str,
    rows: int | None,
    tail: tuple[int, ...],
    limit: int | None = None,
    spare: int = 0,
) -> np.ndarray | None:
    """A numeric dataset of `rows` rows (any count when None; up to `spare` more, left out) and
    trailing shape `tail`, as floats; None when absent."""
    ds = _member(parent, name, path, key)
    if ds is None:
        return None
    if not isinstance(ds, h5py.Dataset):
        raise InputError(str(path), key, "must be a dataset, found a group")
    want = f"({'N' if rows is None else rows}{''.join(f', {n}' for n in tail)})"
    if len(ds.shape) != 1 + len(tail) or tuple(ds.shape[1:]) != tail:
        raise InputError(str(path), key, f"has shape {ds.shape}, expected {want}")
    if rows is not None and not rows <= ds.shape[0] <= rows + spare:
        raise InputError(str(path), key, f"has {ds.shape[0]} rows, expected {rows}")
    if ds.dtype.kind not in "fiu":
        raise InputError(str(path), key, "must be numbers")
    return _read(ds, path, key, rows if spare else limit).astype(float)


def _strings(
    parent: h5py.Group,
    name: str,
    path: Path,
    key: str,
    rows: int | None,
    limit: int | None = None,
    spare: int = 0,
) -> tuple[str, ...] | None:
    """A 1-D dataset of fixed-length byte strings (what daq run writes), decoded as UTF-8; of
    `rows` rows (up to `spare` more, left out) when given."""
    ds = _member(parent, name, path, key)
    if ds is None:
        return None
    if not isinstance(ds, h5py.Dataset) or len(ds.shape) != 1 or ds.dtype.kind != "S":
        raise InputError(str(path), key, "must be a 1-D dataset of fixed-length strings")
    if rows is not None and not rows <= ds.shape[0] <= rows + spare:
        raise InputError(str(path), key, f"has {ds.shape[0]} rows, expected {rows}")
    return tuple(
        b.decode("utf-8", "replace") for b in _read(ds, path, key, rows if spare else limit)
    )


def _events(f: h5py.File, path: Path) -> Events | None:
    grp = _member(f, "events", path, "/events")
    if grp is None:
        return None
    if not isinstance(grp, h5py.Group):
        raise InputError(str(path), "/events", "must be a group, found a dataset")
    for name in (*EVENT_NUMBERS, *EVENT_TEXT):
        ds = _member(grp, name, path, f"/events/{name}")
        if ds is None:
            raise InputError(str(path), f"/events/{name}", "missing dataset")
        if not isinstance(ds, h5py.Dataset) or len(ds.shape) != 1:
            raise InputError(str(path), f"/events/{name}", "must be a 1-D dataset")
    # the rows every column has (a writer killed between two columns' writes, a column per turn
    # of its loop, leaves the later ones shorter) before a torn tail of any column (the chunk a
    # killed writer was writing): `group_extent`, over every column as `daq inspect` counts
    total, torn = group_extent(grp, path)
    n = min(total, MAX_EVENTS)
    cols = {k: _numbers(grp, k, path, f"/events/{k}", None, (), n) for k in EVENT_NUMBERS}
    text = {k: _strings(grp, k, path, f"/events/{k}", None, n) for k in EVENT_TEXT}
    return Events(
        cols["t_clock"],  # type: ignore[arg-type]
        text["kind"],  # type: ignore[arg-type]
        text["source"],  # type: ignore[arg-type]
        cols["posture"],  # type: ignore[arg-type]
        text["detail"],  # type: ignore[arg-type]
        total,
        torn,
    )


def _scalar_text(f: h5py.File, name: str, path: Path) -> str | None:
    ds = _member(f, name, path, f"/{name}")
    if ds is None:
        return None
    if (
        not isinstance(ds, h5py.Dataset)
        or ds.shape != ()
        or h5py.check_string_dtype(ds.dtype) is None
    ):
        raise InputError(str(path), f"/{name}", "must be a scalar string dataset")
    value = _read(ds, path, f"/{name}")[()]
    try:
        return value.decode("utf-8") if isinstance(value, bytes) else str(value)
    except UnicodeDecodeError:
        raise InputError(str(path), f"/{name}", "is not UTF-8 text") from None


def _attr_text(obj: Any, name: str) -> str:
    try:
        v = obj.attrs.get(name, "")
    except H5_ERRORS:
        return ""
    if isinstance(v, bytes):
        return v.decode("utf-8", "replace")
    return str(v.item() if isinstance(v, np.generic) else v)


def _calibrations(f: h5py.File, path: Path) -> tuple[tuple[SavedCalibration, ...], str | None]:
    top = _member(f, "calibration", path, "/calibration")
    if not isinstance(top, h5py.Group):  # read_run has refused a dataset there
        return (), None
    out = []
    for name in sorted(top.keys()):
        g = _member(top, name, path, f"/calibration/{name}")
        if not isinstance(g, h5py.Group):
            continue
        summary: dict[str, Any] | None = None
        try:
            text = _scalar_text(g, "summary", path)
            doc = json.loads(text) if text is not None else None
            summary = doc if isinstance(doc, dict) else None
        except (InputError, ValueError):
            summary = None  # shown as unreadable; the report's own identification is unaffected
        n = _attr_text(g, "n_postures")
        out.append(
            SavedCalibration(
                name,
                _attr_text(g, "created"),
                _attr_text(g, "method"),
                int(n) if n.isdigit() else None,
                summary,
            )
        )
    latest = _attr_text(top, "latest") or None
    return tuple(out), latest


def _read_extras(path: Path, n_postures: int) -> RunExtras:
    with open_run_file(path) as f:
        grp = f["postures"]  # read_run has checked it is a group with N rows
        columns: dict[str, np.ndarray] = {}
        # a posture whose write was cut short is in these columns, written before the required
        # ones, and not in read_run's: one spare row is left out
        for name, tail in POSTURE_COLUMNS.items():
            arr = _numbers(grp, name, path, f"/postures/{name}", n_postures, tail, spare=1)
            if arr is not None:
                columns[name] = arr
        quality = _strings(grp, "quality", path, "/postures/quality", n_postures, spare=1)
        events = _events(f, path)
        campaign = _scalar_text(f, "campaign", path)
        calibrations, latest = _calibrations(f, path)
    return RunExtras(columns, quality, events, campaign, calibrations, latest)


def read_extras(path: str | Path, n_postures: int) -> RunExtras:
    """The optional parts of the run file at `path` with `n_postures` posture rows (see the
    module's docstring), read with the deadline of `daq.hdf5_guard`."""
    return call_with_deadline(_read_extras, Path(path), n_postures)
