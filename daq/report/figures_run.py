"""The run's figures: the postures in the device's shell, per-channel noise, settle times and the
timeline of faults and retries.

Drawn from what the run file records: the device readings and commanded poses
(`daq.runfile.RunData`), the acquisition columns and `/events` of `daq run`
(`daq.report.data.RunExtras`). The noise, settle and events figures exist only for runs that
record those (a synthetic run of `daq synth` does not); the page says so in their place. What
these figures do not show: the identification (`daq.report.figures_calibration`).
"""

from __future__ import annotations

import numpy as np
from matplotlib.figure import Figure

from calib import device_position
from daq.report.data import Events
from daq.report.render import AFTER, BEFORE, HOLDOUT, MUTED, note, render
from daq.runfile import RunData

FAULT_KINDS = ("fault", "retry", "pause", "resume", "GuardStop")  # the runtime's own decisions


def shell_figure(run: RunData) -> bytes:
    """Where the postures lie in the device's reachable shell: the LVDT reading against the
    link's tilt from vertical, with the LVDT's range; the positions seen from above (x, y); and
    from the side (horizontal distance from O against z) between the shell's inner and outer
    spheres. Valid postures at the position the device measured (eq. 3 with the nominal L0 and
    gamma), the others at their commanded position."""
    g, m = run.nominal, run.measurements
    measured = device_position(g, m.lvdt, m.alpha, m.beta)
    commanded = m.pose_cmd[:, :3] if m.pose_cmd is not None else np.full_like(measured, np.nan)
    ok = run.valid & np.all(np.isfinite(measured), axis=1)
    pos = np.where(ok[:, None], measured, commanded)
    dist = np.linalg.norm(pos, axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        tilt = np.degrees(np.arccos(np.clip(pos[:, 2] / dist, -1.0, 1.0)))
    lvdt = dist - g.L0
    inner, outer = g.L0 - g.lvdt_range, g.L0 + g.lvdt_range

    def draw(fig: Figure) -> None:
        a, b, c = fig.subplots(1, 3)
        for mask, colour, label in ((ok, BEFORE, "valid"), (~ok, AFTER, "not valid")):
            if not mask.any():
                continue
            a.plot(tilt[mask], lvdt[mask] * 1e3, "o", ms=3.5, color=colour, label=label)
            b.plot(pos[mask, 0] * 1e3, pos[mask, 1] * 1e3, "o", ms=3.5, color=colour)
            c.plot(np.hypot(pos[mask, 0], pos[mask, 1]) * 1e3, pos[mask, 2] * 1e3, "o", ms=3.5,
                   color=colour)  # fmt: skip
        for v in (-g.lvdt_range, g.lvdt_range):
            a.axhline(v * 1e3, color=MUTED, linestyle="--", linewidth=0.8)
        a.set_xlabel("link tilt from vertical (deg)")
        a.set_ylabel("LVDT reading Lm (mm)")
        a.set_title("LVDT against tilt (dashed: its range)")
        a.legend(loc="best")
        b.set_aspect("equal", adjustable="datalim")
        b.set_xlabel("x (mm)")
        b.set_ylabel("y (mm)")
        b.set_title("positions from above")
        top = np.nanmax(tilt) if np.isfinite(tilt).any() else 10.0
        t = np.radians(np.linspace(0.0, min(90.0, top * 1.15 + 1.0), 100))
        for r in (inner, outer):
            c.plot(r * np.sin(t) * 1e3, r * np.cos(t) * 1e3, color=MUTED, linewidth=0.8)
        c.set_xlabel("horizontal distance from O (mm)")
        c.set_ylabel("z (mm, down)")
        c.invert_yaxis()
        c.set_title(f"the shell {inner * 1e3:.1f} to {outer * 1e3:.1f} mm from O")

    return render(3.6, draw, wspace=0.35)


# channel family: (columns, label, unit, factor)
NOISE_PANELS = (
    (("std_joints",), "sliders 1-6", "um", 1e6),
    (("std_lvdt",), "LVDT", "um", 1e6),
    (("std_alpha", "std_beta"), "alpha, beta", "urad", 1e6),
    (("std_phi",), "phi", "urad", 1e6),
)


def noise_figure(columns: dict[str, np.ndarray]) -> bytes:
    """The standard deviation of every channel's samples over each posture's acquisition window
    (`/postures/std_<channel>`), one point a posture, with each channel's median as a bar."""

    def draw(fig: Figure) -> None:
        axes = fig.subplots(1, len(NOISE_PANELS), width_ratios=(6, 1, 2, 1))
        for ax, (names, label, unit, factor) in zip(axes, NOISE_PANELS, strict=True):
            series: list[tuple[str, np.ndarray]] = []
            for name in names:
                if name not in columns:
                    continue
                v = columns[name] * factor
                if v.ndim == 2:
                    series += [(f"{j + 1}", v[:, j]) for j in range(v.shape[1])]
                else:
                    series.append((name.removeprefix("std_"), v))
            if not series:
                note(ax, "not recorded")
                ax.set_title(label)
                continue
            for i, (_, v) in enumerate(series):
                jitter = (np.arange(len(v)) % 7 - 3) * 0.04
                ax.plot(i + jitter, v, "o", ms=2.5, color=BEFORE, alpha=0.6)
                if np.isfinite(v).any():
                    med = float(np.nanmedian(v))
                    ax.plot([i - 0.3, i + 0.3], [med, med], color=AFTER, linewidth=1.5)
            ax.set_xticks(range(len(series)), [n for n, _ in series])
            ax.set_xlim(-0.6, len(series) - 0.4)
            ax.set_ylim(bottom=0.0)
            ax.set_title(label)
            ax.set_ylabel(f"std over the window ({unit})")

    return render(3.2, draw, wspace=0.45)


def settle_figure(
    settle_s: np.ndarray, retries: np.ndarray | None, valid: np.ndarray, quality: tuple[str, ...]
) -> bytes:
    """Each posture's settle time (`/postures/settle_s`: from in-position to settled), retried
    postures marked with their retry count, postures recorded as not valid in red."""
    n = len(settle_s)
    idx = np.arange(1, n + 1)
    retried = retries if retries is not None else np.zeros(n)

    def draw(fig: Figure) -> None:
        ax = fig.subplots()
        colours = np.where(valid, BEFORE, AFTER)
        ax.bar(idx, settle_s, color=colours, width=0.8)
        for i in np.flatnonzero(retried > 0):
            ax.annotate(
                f"{int(retried[i])} retr{'y' if retried[i] == 1 else 'ies'}",
                (idx[i], settle_s[i]),
                textcoords="offset points",
                xytext=(0, 3),
                ha="center",
                color=HOLDOUT,
                fontsize=8,
            )
        ax.set_xlabel("posture (row of the run file)")
        ax.set_ylabel("settle time (s of clock time)")
        finite = settle_s[np.isfinite(settle_s)]
        stats = (
            f"median {np.median(finite):.3g} s, max {np.max(finite):.3g} s" if finite.size else ""
        )
        bad = int(np.sum(~valid))
        ax.set_title(
            f"Settle times: {stats}; postures retried: {int(np.sum(retried > 0))}, "
            f"not valid (red): {bad}"
            + (f"; qualities: {', '.join(sorted(set(quality)))}" if quality else "")
        )

    return render(3.2, draw)


def events_figure(events: Events, t_postures: np.ndarray | None) -> bytes:
    """The timeline of `/events` in clock time: one row per event kind (the runtime's fault,
    retry and pause decisions in red, driver health events in blue, start and stop in grey) and
    a bottom row with the time each posture was recorded."""
    kinds = sorted(set(events.kind), key=lambda k: (k not in FAULT_KINDS, k))
    row = {k: i for i, k in enumerate(kinds)}
    t = events.t_clock

    def colour(kind: str) -> str:
        if kind in FAULT_KINDS:
            return AFTER
        if kind in ("start", "stop"):
            return MUTED
        return BEFORE

    def draw(fig: Figure) -> None:
        ax = fig.subplots()
        for k in kinds:
            sel = np.array([e == k for e in events.kind], dtype=bool)
            ax.plot(t[sel], np.full(int(sel.sum()), row[k]), "|", ms=12, mew=1.5, color=colour(k))
        labels = [f"{k} ({sum(1 for e in events.kind if e == k)})" for k in kinds]
        if t_postures is not None and len(t_postures):
            y = len(kinds)
            ax.plot(t_postures, np.full(len(t_postures), y), "|", ms=12, color=HOLDOUT)
            labels.append(f"posture recorded ({len(t_postures)})")
        ax.set_yticks(range(len(labels)), labels)
        ax.set_ylim(-0.7, len(labels) - 0.3)
        ax.invert_yaxis()
        ax.set_xlabel("clock time (s)")
        cut = "" if events.total == len(t) else f" (the first {len(t)} of {events.total})"
        ax.set_title(f"Timeline of {len(t)} events{cut}")

    height = max(2.4, 0.8 + 0.28 * (len(kinds) + 1))
    return render(min(height, 8.0), draw, left_in=1.9)
