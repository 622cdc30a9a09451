"""The transports' raw traffic on its way to the run file: `/raw/can/<t>` and `/raw/serial/<t>`.

The taps hand every frame and chunk of bytes over through a deque (safe to append to from a
reader thread); `RawDrain.drain` moves what is waiting into the recorder's row buffers, in the
order it arrived. Runs of consecutive records of one CAN transport become one block of columns
(one numpy array per column for the whole run): a live bus at 1 kHz per board hands over about
9,000 frames a second one by one, and a row dictionary per frame, encoded at the flush, held
the loop for about 15 ms a second. A replay's blocks of frames (`FrameBlock`) are columns
already. `limit` bounds the records taken in one call, so that a task can drain in slices and let
the loop turn in between.

What this does not do: write the file (the recorder does, at its flushes), or look at what the
records mean.
"""

from __future__ import annotations

import collections
import math
from collections.abc import Iterable, Sequence
from typing import Any

import numpy as np

from daq.recorder import Recorder
from drivers.tap import FrameBlock, RawRecord

SERIAL_ROW = 64  # bytes a row of /raw/serial holds


class RawDrain:
    """The deque the taps append to, and its drain into a recorder."""

    def __init__(self) -> None:
        self.records: collections.deque[RawRecord | FrameBlock] = collections.deque()
        self.append = self.records.append  # the taps' callback (deque.append is thread-safe)

    def __len__(self) -> int:
        return len(self.records)

    def drain(self, rec: Recorder, limit: int | None = None) -> bool:
        """Move waiting records (at most about `limit`; a run of one transport's frames is taken
        whole up to it) into `rec`'s buffers, in order; True if some are left."""
        q, taken = self.records, 0
        cap = limit if limit is not None else math.inf
        while q and taken < cap:
            r = q.popleft()
            taken += 1
            table = f"raw/{r.kind}/{r.transport}"
            if table not in rec.tables:
                continue
            if isinstance(r, FrameBlock):
                blocks = [r]  # with the blocks of the same transport that follow it
                while q and isinstance(q[0], FrameBlock) and q[0].transport == r.transport:
                    blocks.append(q.popleft())  # type: ignore[arg-type]
                    taken += 1
                rec.add_block(table, frame_block_columns(blocks))
            elif r.kind == "can":
                run = [r]  # with the single frames of the same transport that follow it
                while (
                    q
                    and taken < cap
                    and type(q[0]) is RawRecord
                    and q[0].kind == "can"
                    and q[0].transport == r.transport
                ):
                    run.append(q.popleft())  # type: ignore[arg-type]
                    taken += 1
                rec.add_block(table, frame_record_columns(run))
            else:
                rec.add_block(table, serial_columns(r))
        return bool(q)


def frame_block_columns(blocks: Sequence[FrameBlock]) -> dict[str, np.ndarray]:
    """The rows of `/raw/can/<transport>` of received blocks of frames, in order."""

    def joined(parts: list[np.ndarray]) -> np.ndarray:
        return parts[0] if len(parts) == 1 else np.concatenate(parts)

    def each(name: str) -> np.ndarray:
        return joined([getattr(b, name) for b in blocks])

    return {
        "t_clock": joined([b.clock_column() for b in blocks]),
        "t_host": joined([b.host_column() for b in blocks]),
        "stamp": each("stamps"),
        "id": each("ids"),
        "flags": each("extended").astype(np.uint8),
        "dlc": each("dlc"),
        "data": each("payload"),
    }


def frame_record_columns(run: Sequence[RawRecord]) -> dict[str, np.ndarray]:
    """The rows of `/raw/can/<transport>` of single frames (received or sent), in order: flags
    bit 0 the extended id, bit 1 sent by the runtime; data zero past the frame's length."""
    n = len(run)

    def column(values: Iterable[Any], dtype: Any) -> np.ndarray:
        return np.fromiter(values, dtype=dtype, count=n)

    payload = b"".join(r.data[:8].ljust(8, b"\0") for r in run)
    return {
        "t_clock": column((r.t_clock for r in run), np.float64),
        "t_host": column((r.t_host for r in run), np.float64),
        "stamp": column((r.stamp for r in run), np.float64),
        "id": column((r.can_id for r in run), np.uint32),
        "flags": column(
            ((2 if r.direction == "tx" else 0) | int(r.extended) for r in run), np.uint8
        ),
        "dlc": column((len(r.data) for r in run), np.uint8),
        "data": np.frombuffer(payload, dtype=np.uint8).reshape(n, 8),
    }


def serial_columns(r: RawRecord) -> dict[str, np.ndarray]:
    """The rows of `/raw/serial/<transport>` of one chunk of bytes: SERIAL_ROW bytes a row (one
    row of length 0 for an empty chunk)."""
    starts = range(0, max(len(r.data), 1), SERIAL_ROW)
    n = len(starts)
    data = np.zeros((n, SERIAL_ROW), dtype=np.uint8)
    lengths = np.zeros(n, dtype=np.uint8)
    for i, k in enumerate(starts):
        chunk = r.data[k : k + SERIAL_ROW]
        data[i, : len(chunk)] = np.frombuffer(chunk, dtype=np.uint8)
        lengths[i] = len(chunk)
    return {
        "t_clock": np.full(n, r.t_clock),
        "t_host": np.full(n, r.t_host),
        "flags": np.full(n, 2 if r.direction == "tx" else 0, dtype=np.uint8),
        "length": lengths,
        "data": data,
    }
