"""The crash-safe recorder: a run file written while a campaign runs, readable at every moment.

The file is the run file of DESIGN.md section 5, grown row by row:

- `/postures/*`: the required datasets plus any further per-posture columns the runtime declares;
  one row per completed posture, flushed and fsynced at each posture boundary (`add_posture`);
- tables of the runtime's streams (`/events`, `/trajectory`, `/raw/can/<t>`, `/raw/serial/<t>`):
  rows buffered in memory and written at least every `flush_interval_s` of host time, and at every
  posture boundary;
- scalar strings given at creation (`/model/nominal`, `/campaign`, `/rig`, `/sim/truth`, ...) and
  fixed arrays (`/plan/*`).

HDF5's SWMR mode needs every dataset to exist before it is switched on, so the layout is declared
up front (`Layout`) and the file is created under a temporary name, laid out, switched to SWMR,
and only then renamed to its final path (the safe writer's rules apply to that path: a new path,
or `--force`). A reader can open it at any time with `h5py.File(path, "r", swmr=True)`; after a
SIGKILL every posture whose `add_posture` returned is intact (h5py's flush is not fsync: the
fsync at each posture boundary is what survives a power cut as well).

Every growing dataset is chunked with HDF5's Fletcher-32 checksum, so a damaged chunk is reported
when read, never used. Strings in growing tables are fixed-length (UTF-8, truncated to their
declared width): HDF5's variable-length strings live in the global heap, which SWMR does not
make safe for readers.
What this does not do: compress. A resumed campaign continues a file with `Recorder.reopen`,
which checks the layout and rebuilds the file (see there).
"""

from __future__ import annotations

import asyncio
import dataclasses
import logging
import os
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from calib import InputError
from daq.runfile import (
    FORMAT,
    FORMAT_VERSION,
    LIBVER,
    POSTURE_FIELDS,
    posture_count,
    read_rows,
    table_extent,
    torn_text,
)
from daq.safe_write import OutputError, temp_path_for
from drivers.stepped import stepped_loop

log = logging.getLogger(__name__)

CHUNK_ROWS = 1024
# A posture's row is a chunk of its own, written once and never again: a chunk that is rewritten
# as rows are appended to it (every later posture's write) can be torn by a SIGKILL in the
# middle of that write (the kernel stops a multi-page write at a page when the process is
# killed), and then fails its checksum with every completed posture in it.
POSTURE_CHUNK_ROWS = 1
# HDF5's chunk cache per dataset, set explicitly: the tables are only appended to, so one chunk
# of the widest column (1024 rows of 64 serial bytes: 64 KiB) is all it needs. Left unset (h5py
# then leaves the file access defaults alone), resident memory grew without bound, about 40 B
# per raw CAN row written (measured with this h5py and HDF5; any explicit size kept it flat).
CHUNK_CACHE_BYTES = 128 * 1024


@dataclasses.dataclass(frozen=True)
class Column:
    """One column of a growing table: its name, numpy dtype, trailing shape and units."""

    name: str
    dtype: str
    shape: tuple[int, ...] = ()
    units: str = ""

    def h5dtype(self) -> Any:
        return np.dtype(self.dtype)


@dataclasses.dataclass(frozen=True)
class Layout:
    """Everything the file will hold, known before it is created (SWMR's rule)."""

    strings: Mapping[str, str]  # path -> text, e.g. {"model/nominal": "...", "campaign": "..."}
    arrays: Mapping[str, np.ndarray] = dataclasses.field(default_factory=dict)  # fixed, e.g. plan
    posture_columns: Sequence[Column] = ()  # beyond the required ones of the run file
    tables: Mapping[str, Sequence[Column]] = dataclasses.field(default_factory=dict)
    attrs: Mapping[str, Any] = dataclasses.field(default_factory=dict)


def required_posture_columns() -> list[Column]:
    """The run file's required posture datasets as columns."""
    cols = [
        Column(name, "f8", (n,) if n else (), units) for name, (n, units) in POSTURE_FIELDS.items()
    ]
    return [*cols, Column("valid", "bool")]


def _fixed_string(width: int) -> np.dtype:
    return np.dtype(f"S{width}")


def _encode(values: Sequence[Any], dtype: np.dtype) -> np.ndarray:
    if dtype.kind == "S":
        width = dtype.itemsize
        return np.array(
            [str(v).encode("utf-8")[:width] for v in values], dtype=dtype
        )  # truncation is documented
    return np.asarray(values, dtype=dtype)


class _Table:
    """A group of equally long, growing datasets with a row buffer."""

    def __init__(self, group: h5py.Group, columns: Sequence[Column]) -> None:
        self.columns = list(columns)
        self.ds = {c.name: group[c.name] for c in self.columns}
        self.n = int(self.ds[self.columns[0].name].shape[0]) if self.columns else 0
        self.pending: list[Mapping[str, Any]] = []
        self.parts: list[dict[str, np.ndarray]] = []  # encoded columns, in the order added
        self._open: _Take | None = None  # the take whose columns are being written

    @staticmethod
    def create(group: h5py.Group, columns: Sequence[Column], chunk_rows: int = CHUNK_ROWS) -> None:
        for c in columns:
            ds = group.create_dataset(
                c.name,
                shape=(0, *c.shape),
                maxshape=(None, *c.shape),
                dtype=c.h5dtype(),
                chunks=(chunk_rows, *c.shape),
                fletcher32=True,
            )
            if c.units:
                ds.attrs["units"] = c.units

    def add(self, row: Mapping[str, Any]) -> None:
        missing = [c.name for c in self.columns if c.name not in row]
        if missing:
            raise ValueError(f"row lacks columns {missing}")
        self.pending.append(row)

    def add_block(self, block: Mapping[str, Any]) -> None:
        """Buffer many rows at once, a column each (arrays of one length, or scalars repeated),
        after the rows buffered so far."""
        missing = [c.name for c in self.columns if c.name not in block]
        if missing:
            raise ValueError(f"block lacks columns {missing}")
        self._encode_pending()
        m = max((np.shape(v)[0] for v in block.values() if np.ndim(v)), default=1)
        part = {}
        for c in self.columns:
            a = np.asarray(block[c.name], dtype=c.h5dtype())
            part[c.name] = np.broadcast_to(a, (m, *c.shape)) if a.ndim == len(c.shape) else a
        self.parts.append(part)

    def _encode_pending(self) -> None:
        rows, self.pending = self.pending, []
        if rows:
            self.parts.append(
                {c.name: _encode([r[c.name] for r in rows], c.h5dtype()) for c in self.columns}
            )

    def _take(self) -> _Take | None:
        """The buffered rows as columns, their rows reserved at the table's end, after a take
        still under way is finished (so that one take at most is ever part-written, and it is
        the table's last rows); None when nothing is buffered."""
        self.finish()
        self._encode_pending()
        parts, self.parts = self.parts, []
        if not parts:
            return None
        columns = {}
        for c in self.columns:
            chunks = [p[c.name] for p in parts]
            columns[c.name] = chunks[0] if len(chunks) == 1 else np.concatenate(chunks)
        take = _Take(self.n, columns, [c.name for c in self.columns])
        self.n += len(columns[self.columns[0].name])
        self._open = take
        return take

    def _put(self, take: _Take) -> None:
        """Write the take's next column."""
        name = take.owed[0]
        data = take.columns[name]
        ds = self.ds[name]
        end = take.start + len(data)
        if ds.shape[0] < end:
            ds.resize((end, *ds.shape[1:]))
        ds[take.start : end] = data
        take.owed.pop(0)  # (after the write: a column that failed is still owed)
        if not take.owed and self._open is take:
            self._open = None

    def finish(self) -> None:
        """Write the columns a take under way still owes (one whose writer was paused, cut short
        by a cancellation, or failed part-way)."""
        take = self._open
        while take is not None and take.owed:
            self._put(take)

    def write(self) -> int:
        """Write the buffered rows (and what a take under way owes); returns how many rows were
        taken."""
        take = self._take()
        if take is None:
            return 0
        while take.owed:
            self._put(take)
        return self.n - take.start

    def write_steps(self) -> Iterator[None]:
        """`write` a column at a time, pausing after each (a generator: the caller turns the
        loop in between). Whatever writes this table meanwhile finishes the columns this take
        still owes first (`finish`); so does the next write when this one is abandoned. A
        reader may meanwhile see the table's columns at different lengths, as after a crash:
        readers take the rows every column has, all of them written."""
        take = self._take()
        if take is None:
            return
        while take.owed:
            self._put(take)
            yield


@dataclasses.dataclass
class _Take:
    """Rows taken from a table's buffer, reserved from row `start`, and the columns still owed."""

    start: int
    columns: dict[str, np.ndarray]
    owed: list[str]


class Recorder:
    """Writes one run file during a campaign; see the module docstring for the guarantees."""

    def __init__(self, path: Path, f: h5py.File, layout: Layout, flush_interval_s: float) -> None:
        self.path = path
        self.f = f
        self.layout = layout
        self.flush_interval_s = flush_interval_s
        # the run file's required columns written last: a posture whose write was cut short
        # lacks a row in one of them, so that every reader leaves it out (`add_posture_on_loop`)
        self.postures = _Table(
            f["postures"], [*layout.posture_columns, *required_posture_columns()]
        )
        self.tables = {name: _Table(f[name], cols) for name, cols in layout.tables.items()}
        self._last_flush = time.monotonic()
        self._fsync_thread: ThreadPoolExecutor | None = None  # at the first posture in real time

    # -- creation ---------------------------------------------------------------------------------
    @classmethod
    def create(
        cls,
        path: str | Path,
        layout: Layout,
        *,
        flush_interval_s: float = 1.0,
        fill: Callable[[Recorder], None] | None = None,
    ) -> Recorder:
        """Lay out a new run file under a temporary name, switch it to SWMR, rename it into place.

        `fill`, when given, writes into the recorder before the rename (a resumed file's rows),
        so that the file appears at `path` only complete. The caller has checked `path` with the
        safe writer's `check_outputs`.
        """
        target = Path(os.path.realpath(path))
        tmp = temp_path_for(target)
        f = h5py.File(tmp, "w", libver=LIBVER, rdcc_nbytes=CHUNK_CACHE_BYTES)
        try:
            f.attrs["format"] = FORMAT
            f.attrs["format_version"] = FORMAT_VERSION
            for k, v in layout.attrs.items():
                f.attrs[k] = v
            for key, text in layout.strings.items():
                f.create_dataset(key, data=text, dtype=h5py.string_dtype())
            for key, arr in layout.arrays.items():
                f.create_dataset(key, data=arr)
            _Table.create(
                f.require_group("postures"),
                [*required_posture_columns(), *layout.posture_columns],
                POSTURE_CHUNK_ROWS,
            )
            for name, cols in layout.tables.items():
                _Table.create(f.require_group(name), cols)
            f.swmr_mode = True
            rec = cls(target, f, layout, flush_interval_s)
            if fill is not None:
                fill(rec)
            f.flush()
            os.fsync(f.id.get_vfd_handle())
            os.replace(tmp, target)
            dirfd = os.open(target.parent, os.O_RDONLY | os.O_DIRECTORY)
            try:
                os.fsync(dirfd)
            finally:
                os.close(dirfd)
        except BaseException:
            f.close()
            tmp.unlink(missing_ok=True)
            raise
        return rec

    @classmethod
    def reopen(cls, path: str | Path, layout: Layout, *, flush_interval_s: float = 1.0) -> Recorder:
        """Continue an existing run file (a resumed campaign).

        A file whose writer was killed keeps HDF5's "open for SWMR write" flag and cannot be
        opened for writing again, so the file is rebuilt instead: a new file with the same layout
        is laid out under a temporary name, every row, string and attribute of the old one copied
        into it (read as a SWMR reader), and it replaces the old file only when complete. A crash
        while resuming leaves the old file as it was. The old file must hold every table of
        `layout`; its strings and attributes win over `layout`'s.
        """
        path = Path(path)
        try:
            old = h5py.File(path, "r", swmr=True, libver=LIBVER)
        except OSError as exc:
            raise InputError(str(path), "", f"cannot be read to resume: {exc}") from None
        with old:
            tables = {
                "postures": [*required_posture_columns(), *layout.posture_columns],
                **layout.tables,
            }
            for name, cols in tables.items():
                for c in cols:
                    key = f"{name}/{c.name}"
                    if key not in old or old[key].maxshape[0] is not None:
                        raise InputError(str(path), "/" + key, "missing or not growable")
            strings = {}
            for key in layout.strings:
                if key in old:
                    value = old[key][()]
                    strings[key] = value.decode("utf-8") if isinstance(value, bytes) else value
                else:
                    strings[key] = layout.strings[key]
            attrs = {**layout.attrs, **{k: old.attrs[k] for k in old.attrs}}
            copied = Layout(strings, layout.arrays, layout.posture_columns, layout.tables, attrs)

            def copy_rows(rec: Recorder) -> None:
                for name, cols in tables.items():
                    columns = {c.name: old[f"{name}/{c.name}"] for c in cols}
                    if name == "postures":  # the completed postures (as `read_run` counts)
                        n = posture_count(old["postures"], path)
                    else:
                        # the rows every column has (a writer killed between two columns' writes
                        # leaves the later columns shorter), before a torn tail
                        n, torn = table_extent(columns)
                        if torn:
                            log.warning("%s: %s: left out", path, torn_text(name, torn))
                    for c in cols:
                        ds = rec.f[f"{name}/{c.name}"]
                        ds.resize((n, *c.shape))
                        if n:
                            ds[:n] = read_rows(columns[c.name], n, path)
                    (rec.postures if name == "postures" else rec.tables[name]).n = n

            return cls.create(path, copied, flush_interval_s=flush_interval_s, fill=copy_rows)

    # -- writing ----------------------------------------------------------------------------------
    @property
    def n_postures(self) -> int:
        return self.postures.n

    def add(self, table: str, row: Mapping[str, Any]) -> None:
        """Buffer one row of a stream table; written at the next flush."""
        self.tables[table].add(row)

    def add_block(self, table: str, block: Mapping[str, Any]) -> None:
        """Buffer many rows of a stream table at once (a column each); written at the next
        flush, in order with the rows added one by one."""
        self.tables[table].add_block(block)

    def add_posture(self, row: Mapping[str, Any]) -> None:
        """Append one completed posture and make it durable (flush and fsync) with every stream."""
        self.postures.add(row)
        self._flush(fsync=True)

    async def add_posture_on_loop(self, row: Mapping[str, Any]) -> None:
        """`add_posture` for a task on the event loop, holding it as little as it can: the
        stream tables are written a column per turn of the loop first, and on a real-time loop
        the fsync (milliseconds of waiting for the disk) runs in the recorder's own thread while
        the loop goes on. On a stepped loop it stays on the loop: a wait for a thread would let
        simulated time jump. Durable when it returns, as `add_posture`. The posture's row is
        written a column per turn of the loop too: until its last column is written, a reader
        (`daq.runfile.read_run`) does not count it."""
        await self.write_streams()
        self.postures.add(row)
        await self._write_stepwise(self.postures)
        if stepped_loop() is not None:
            self._flush(fsync=True)
            return
        self._flush(fsync=False)
        if self._fsync_thread is None:
            self._fsync_thread = ThreadPoolExecutor(1, thread_name_prefix="recorder-fsync")
        fd = self.f.id.get_vfd_handle()
        try:
            await asyncio.get_running_loop().run_in_executor(self._fsync_thread, os.fsync, fd)
        except OSError as exc:
            raise OutputError(str(self.path), "", f"cannot write: {exc}") from None

    def maybe_flush(self) -> None:
        """Flush the buffered stream rows if `flush_interval_s` of host time has passed."""
        if time.monotonic() - self._last_flush >= self.flush_interval_s:
            self._flush(fsync=False)

    async def write_streams(self) -> None:
        """Write every stream table's buffered rows, a column per turn of the loop (all at once
        held the loop for up to 30 ms at 1 kHz per board). Rows buffered meanwhile keep their
        order (`_Table.write_steps`)."""
        for t in self.tables.values():
            await self._write_stepwise(t)

    async def _write_stepwise(self, table: _Table) -> None:
        steps = table.write_steps()
        while True:
            try:
                next(steps)
            except StopIteration:
                return
            except OSError as exc:
                raise OutputError(str(self.path), "", f"cannot write: {exc}") from None
            await asyncio.sleep(0)

    async def flush_when_due(self) -> None:
        """`maybe_flush` with the stream tables written in steps (`write_streams`)."""
        if time.monotonic() - self._last_flush >= self.flush_interval_s:
            await self.write_streams()
            self._flush(fsync=False)

    def _flush(self, *, fsync: bool) -> None:
        try:
            self.postures.write()
            for t in self.tables.values():
                t.write()
            self.f.flush()
            if fsync:
                os.fsync(self.f.id.get_vfd_handle())
        except OSError as exc:
            raise OutputError(str(self.path), "", f"cannot write: {exc}") from None
        self._last_flush = time.monotonic()

    def set_attr(self, key: str, value: Any) -> None:
        """Set a root attribute (allowed in SWMR mode for existing attributes only: declare it in
        `Layout.attrs` first)."""
        self.f.attrs[key] = value

    def close(self) -> None:
        """Write what is buffered, make it durable, close the file."""
        if self._fsync_thread is not None:
            self._fsync_thread.shutdown(wait=True)  # an fsync under way ends first
            self._fsync_thread = None
        if not self.f.id.valid:
            return
        try:
            self._flush(fsync=True)
        finally:
            self.f.close()

    def __enter__(self) -> Recorder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def can_columns() -> list[Column]:
    """Columns of `/raw/can/<transport>`: every frame received and sent."""
    return [
        Column("t_clock", "f8", (), "s"),
        Column("t_host", "f8", (), "s"),
        Column("stamp", "f8", (), "s"),  # the frame's own timestamp (source wall time; 0: none)
        Column("id", "u4"),
        Column("flags", "u1"),  # bit 0 extended id, bit 1 sent by us, bit 2 error frame
        Column("dlc", "u1"),
        Column("data", "u1", (8,)),
    ]


def serial_columns() -> list[Column]:
    """Columns of `/raw/serial/<transport>`: every chunk of bytes, up to 64 bytes a row."""
    return [
        Column("t_clock", "f8", (), "s"),
        Column("t_host", "f8", (), "s"),
        Column("flags", "u1"),  # bit 1 sent by us
        Column("length", "u1"),
        Column("data", "u1", (64,)),
    ]


def event_columns() -> list[Column]:
    """Columns of `/events`: health events of the drivers and events of the runtime."""
    return [
        Column("t_clock", "f8", (), "s"),
        Column("t_host", "f8", (), "s"),
        Column("kind", "S24"),
        Column("source", "S48"),
        Column("posture", "i8"),
        Column("detail", "S200"),
    ]
