"""The telemetry's JSON documents, one function a topic (the README's table lists them).

Units are SI like the run file: m, rad, s; `t_clock` is the rig's clock (s from the run's
start), `t_host` the host's wall time (s since the epoch). NaN and infinities (a channel with
no sample in a skipped posture's window) are written as null: JSON has neither. Every document
is a JSON object encoded as UTF-8 (`encode`).

Not done here: deciding when to publish (daq.telemetry.observer), topics (config.MqttSettings).
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from typing import Any

import numpy as np

MEASURED = ("lvdt", "alpha", "beta", "phi")

# the runtime's event kinds that are faults (with every driver health event, whose source is
# "<device>.<channel>"); the others (start, stop, retry, pause, resume, ...) go to `event`
RUNTIME_FAULTS = frozenset({"fault", "GuardStop", "InPositionTimeout"})


def _plain(value: Any) -> Any:
    """`value` with numpy scalars and arrays as Python numbers and lists, non-finite as None."""
    if isinstance(value, Mapping):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, list | tuple | np.ndarray):
        return [_plain(v) for v in value]
    if isinstance(value, bytes):
        return value.decode("utf-8", "replace")
    if isinstance(value, bool | np.bool_):
        return bool(value)
    if isinstance(value, int | np.integer):
        return int(value)
    if isinstance(value, float | np.floating):
        v = float(value)
        return v if math.isfinite(v) else None
    return value


def encode(doc: Mapping[str, Any]) -> bytes:
    """One document as compact UTF-8 JSON (never NaN)."""
    return json.dumps(_plain(doc), allow_nan=False, separators=(",", ":")).encode("utf-8")


def state(
    name: str,
    *,
    campaign: str,
    run_file: str,
    done: int,
    total: int,
    t_host: float,
    reason: str = "",
    exit_status: int | None = None,
) -> dict[str, Any]:
    """`<prefix>/state` (retained): running, paused, stopped, complete, failed."""
    return {
        "state": name,
        "campaign": campaign,
        "run_file": run_file,
        "posture": done,
        "of": total,
        "t_host": t_host,
        "reason": reason,
        "exit_status": exit_status,
    }


def progress(
    p: Any, *, t_clock: float, t_host: float, eta_s: float, eta_clock_s: float, dropped: int
) -> dict[str, Any]:
    """`<prefix>/progress` after each posture: `p` is the runtime's Progress."""
    return {
        "posture": p.done,
        "of": p.total,
        "valid": p.valid,
        "retried": p.retried,
        "faults": dict(p.faults),
        "eta_s": eta_s,
        "eta_clock_s": eta_clock_s,
        "t_clock": t_clock,
        "t_host": t_host,
        "dropped": dropped,
    }


def posture(row: Mapping[str, Any], number: int) -> dict[str, Any]:
    """`<prefix>/posture`: one posture row as recorded in /postures (`number`: its count in the
    run, from 1)."""
    quality = row["quality"]
    return {
        "index": row["plan_index"],
        "number": number,
        "valid": row["valid"],
        "quality": quality.decode() if isinstance(quality, bytes) else quality,
        "retries": row["retries"],
        "settle_s": row["settle_s"],
        "t_clock": row["t_clock"],
        "t_host": row["t_host"],
        "mean": {"joints": row["joints"], **{m: row[m] for m in MEASURED}},
        "std": {"joints": row["std_joints"], **{m: row[f"std_{m}"] for m in MEASURED}},
    }


def is_fault(event: Mapping[str, Any]) -> bool:
    """Whether an /events row goes to `fault` (else to `event`)."""
    return event["kind"] in RUNTIME_FAULTS or "." in str(event["source"])


def event(row: Mapping[str, Any]) -> dict[str, Any]:
    """`<prefix>/fault` and `<prefix>/event`: one /events row."""
    return {k: row[k] for k in ("kind", "source", "posture", "detail", "t_clock", "t_host")}


RESULT_KEYS = tuple(
    f"{stat}_{tag}" for tag in ("before", "after") for stat in ("rms", "mean", "ci95")
)


def result(summary: Mapping[str, Any], calibration: str, run_file: str) -> dict[str, Any]:
    """`<prefix>/result` (retained): Table I of the identification at the end of the run, from
    its JSON summary (daq.identification_report.IdentifyReport.summary, as `daq identify
    --json`): x, y, z in m, phi in rad; `ci95` as [low, high]; `holdout` null without one."""
    table = {k: summary[k] for k in RESULT_KEYS}
    holdout = None
    if summary.get("n_holdout"):
        holdout = {k: summary[f"holdout_{k}"] for k in RESULT_KEYS}
    return {
        "run_file": run_file,
        "calibration": calibration,
        "method": summary["method"],
        "success": summary["success"],
        "n_postures": summary["n_postures"],
        "n_invalid": summary["n_invalid"],
        "n_holdout": summary["n_holdout"],
        "identification": table,
        "holdout": holdout,
    }
