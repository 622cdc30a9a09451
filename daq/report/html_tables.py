"""The report's tables as HTML: Table I, the parameters, the strong correlations, the weakest
combinations, the cost history, the noise per channel, the events, the run file's attributes.

Numbers come from the identification's own objects (the `ErrorStats` and `IdentificationResult`
that `daq identify` prints and writes as JSON) and are shown in mm and degrees with the digits of
`daq.tables`. Every cell of Table I also carries its SI value exactly as the identify JSON holds
it (`data-key`, `data-component`, `data-si`, or `data-low`/`data-high` for an interval), so the
page can be checked against `daq identify --json` number by number. Every text from the run file
is escaped. What these tables do not show: figures (`daq.report.figures_*`).
"""

from __future__ import annotations

import math
from collections import Counter
from html import escape
from typing import Any

import numpy as np

from calib.parameters import units_of
from calib.statistics import COMPONENTS, ErrorStats
from daq.identification_report import IdentifyReport
from daq.report.data import CHANNELS, Events
from daq.runfile import torn_text
from daq.tables import TABLE_DIGITS, TO_HUMAN

MAX_EVENT_ROWS = 500


def text(value: object) -> str:
    """`value` as HTML text: escaped, control characters shown as escapes."""
    from daq.boundary import one_line

    return escape(one_line(str(value)), quote=True)


def fmt(v: float, digits: int = 4) -> str:
    return "-" if not math.isfinite(v) else f"{v:.{digits}f}"


def si(v: float) -> str:
    """A float exactly as JSON writes it (`repr`), or `null` for NaN and inf."""
    return repr(float(v)) if math.isfinite(v) else "null"


def _row(cells: list[str], head: bool = False) -> str:
    tag = "th" if head else "td"
    return (
        "<tr>"
        + "".join(c if c.startswith("<t") else f"<{tag}>{c}</{tag}>" for c in cells)
        + "</tr>"
    )


def table_one(
    before: ErrorStats, after: ErrorStats, prefix: str, table_id: str, caption: str
) -> str:
    """The paper's Table I: RMS, mean and 95 % interval of the mean, nominal and calibrated.
    `prefix` is that of the identify JSON's keys ("" or "holdout_")."""
    rows = [_row(["", "", "x (mm)", "y (mm)", "z (mm)", "phi (deg)"], head=True)]
    for label, stat in (("RMS", "rms"), ("MEAN", "mean")):
        for i, (name, when, s) in enumerate(
            (("Nominal", "before", before), ("Calibrated", "after", after))
        ):
            values = getattr(s, stat)
            cells = [f"<th>{label if i == 0 else ''}</th>", f"<th>{name}</th>"]
            for c, v, factor, d in zip(COMPONENTS, values, TO_HUMAN, TABLE_DIGITS, strict=True):
                cells.append(
                    f'<td class="num" data-key="{prefix}{stat}_{when}" data-component="{c}" '
                    f'data-si="{si(v)}">{fmt(v * factor, d)}</td>'
                )
            rows.append(_row(cells))
    for i, (name, when, s) in enumerate(
        (("Nominal", "before", before), ("Calibrated", "after", after))
    ):
        cells = [f"<th>{'95 % INTERVAL' if i == 0 else ''}</th>", f"<th>{name}</th>"]
        for c, lo, hi, factor, d in zip(
            COMPONENTS, s.ci_low, s.ci_high, TO_HUMAN, TABLE_DIGITS, strict=True
        ):
            cells.append(
                f'<td class="num" data-key="{prefix}ci95_{when}" data-component="{c}" '
                f'data-low="{si(lo)}" data-high="{si(hi)}">'
                f"{fmt(lo * factor, d)} to {fmt(hi * factor, d)}</td>"
            )
        rows.append(_row(cells))
    return (
        f'<table id="{table_id}" class="table-one"><caption>{text(caption)}</caption>'
        + "".join(rows)
        + "</table>"
    )


def _human(name: str, value: float) -> tuple[float, str]:
    if units_of(name) == "rad":
        return math.degrees(value), "deg"
    return value * 1e3, "mm"


def parameter_table(report: IdentifyReport) -> str:
    """Nominal, identified, change and standard deviation of every parameter (mm, deg); for a
    simulated run also the identified minus the true value in standard deviations."""
    r = report.result
    truth = report.true_vector()
    heads = ["parameter", "unit", "nominal", "identified", "change", "std"]
    if truth is not None:
        heads.append("(identified - true) / std")
    rows = [_row(heads, head=True)]
    for i, name in enumerate(r.names):
        h0, unit = _human(name, r.p_nominal[i])
        h1, _ = _human(name, r.p_identified[i])
        if not r.free[i]:
            std = "fixed"
        elif not r.identifiable[i]:
            std = "unidentifiable"
        else:
            std = fmt(_human(name, r.std[i])[0])
        cells = [
            f"<th>{text(name)}</th>",
            unit,
            f'<td class="num">{fmt(h0)}</td>',
            f'<td class="num" data-si="{si(r.p_identified[i])}">{fmt(h1)}</td>',
            f'<td class="num">{fmt(h1 - h0)}</td>',
            f'<td class="num" data-si="{si(r.std[i])}">{std}</td>',
        ]
        if truth is not None:
            z = (r.p_identified[i] - truth[i]) / r.std[i] if r.identifiable[i] else math.nan
            cells.append(f'<td class="num">{fmt(z, 2)}</td>')
        rows.append(_row(cells))
    return '<table id="parameters">' + "".join(rows) + "</table>"


def correlation_table(report: IdentifyReport, threshold: float = 0.95) -> str:
    """Every pair of free parameters whose |correlation| exceeds `threshold`, strongest first."""
    pairs = report.result.strongly_correlated(threshold)
    if not pairs:
        return f"<p>No pair of parameters is correlated beyond {threshold}.</p>"
    rows = [_row(["parameter", "parameter", "correlation"], head=True)]
    rows += [_row([text(a), text(b), f'<td class="num">{c:+.4f}</td>']) for a, b, c in pairs]
    return (
        f"<p>{len(pairs)} pairs with |correlation| &gt; {threshold}:</p>"
        '<table id="correlations">' + "".join(rows) + "</table>"
    )


def _combination(loadings: tuple[tuple[str, float], ...], limit: int = 8) -> str:
    shown = " ".join(f"{v:+.2f}&middot;{text(n)}" for n, v in loadings[:limit])
    more = f" and {len(loadings) - limit} more" if len(loadings) > limit else ""
    return shown + more


def weak_table(report: IdentifyReport) -> str:
    """The weakest parameter combinations (the smallest singular values' right singular
    vectors by their largest loadings) and, when some exist, the combinations the data do not
    see at all (the null space) with the parameters that are therefore unidentifiable."""
    ident = report.result.identifiability
    rows = [_row(["singular value", "combination (largest loadings)"], head=True)]
    rows += [
        _row([f'<td class="num">{w.singular_value:.4g}</td>', _combination(w.loadings)])
        for w in ident.weak
    ]
    out = '<table id="weakest">' + "".join(rows) + "</table>"
    if ident.unidentifiable:
        out += (
            f"<p>Not identifiable from these postures ({len(ident.unidentifiable)}, standard "
            f"deviation unbounded): {text(', '.join(ident.unidentifiable))}.</p>"
        )
        rows = [_row(["singular value", "unseen combination"], head=True)]
        rows += [
            _row([f'<td class="num">{w.singular_value:.3g}</td>', _combination(w.loadings)])
            for w in ident.null_directions
        ]
        out += '<table id="null-directions">' + "".join(rows) + "</table>"
    return out


def cost_table(cost: tuple[float, ...]) -> str:
    """The cost at every iterate, as the identify JSON's `cost_history` holds it."""
    rows = [_row(["iterate", "cost"], head=True)]
    rows += [
        _row([str(i), f'<td class="num" data-si="{si(c)}">{c:.6g}</td>'])
        for i, c in enumerate(cost)
    ]
    return '<table id="cost-history" class="compact">' + "".join(rows) + "</table>"


# channel: (column, unit, factor)
NOISE_UNITS = {"joints": ("um", 1e6), "lvdt": ("um", 1e6), "alpha": ("urad", 1e6),
               "beta": ("urad", 1e6), "phi": ("urad", 1e6)}  # fmt: skip


def noise_table(columns: dict[str, np.ndarray]) -> str:
    """Median and largest standard deviation of each channel over the postures' windows."""
    rows = [_row(["channel", "unit", "median std", "largest std", "postures"], head=True)]
    for ch in CHANNELS:
        v = columns.get(f"std_{ch}")
        if v is None:
            continue
        unit, factor = NOISE_UNITS[ch]
        series = (
            [(f"{ch} {j + 1}", v[:, j]) for j in range(v.shape[1])] if v.ndim == 2 else [(ch, v)]
        )
        for name, s in series:
            s = s[np.isfinite(s)] * factor
            med = f"{np.median(s):.3g}" if s.size else "-"
            top = f"{np.max(s):.3g}" if s.size else "-"
            rows.append(_row([text(name), unit, f'<td class="num">{med}</td>',
                              f'<td class="num">{top}</td>', str(s.size)]))  # fmt: skip
    return '<table id="noise" class="compact">' + "".join(rows) + "</table>"


def events_table(events: Events) -> str:
    """The events by kind (counts), and the events themselves (the first MAX_EVENT_ROWS)."""
    counts = Counter(events.kind)
    rows = [_row(["kind", "events"], head=True)]
    rows += [_row([text(k), f'<td class="num">{n}</td>']) for k, n in sorted(counts.items())]
    out = '<table id="event-counts" class="compact">' + "".join(rows) + "</table>"
    n = min(len(events.kind), MAX_EVENT_ROWS)
    rows = [_row(["clock time (s)", "kind", "source", "posture", "detail"], head=True)]
    for i in range(n):
        p = events.posture[i]
        rows.append(
            _row(
                [
                    f'<td class="num">{events.t_clock[i]:.3f}</td>',
                    text(events.kind[i]),
                    text(events.source[i]),
                    str(int(p)) if math.isfinite(p) and p >= 0 else "",
                    text(events.detail[i]),
                ]
            )
        )
    more = events.total - n
    tail = f"<p>and {more} more events not listed.</p>" if more > 0 else ""
    if events.torn:
        said = torn_text("events", events.torn)
        tail += f"<p>{text(said[0].upper() + said[1:])}: left out.</p>"
    return out + '<table id="events" class="compact">' + "".join(rows) + "</table>" + tail


def attribute_table(attrs: dict[str, Any]) -> str:
    """The run file's root attributes (long values cut)."""
    rows = [_row(["attribute", "value"], head=True)]
    for k in sorted(attrs):
        v = attrs[k]
        shown = f"an array of {v.size} values" if isinstance(v, np.ndarray) else str(v)
        if len(shown) > 300:
            shown = shown[:297] + "..."
        rows.append(_row([text(k), text(shown)]))
    return '<table id="attributes" class="compact">' + "".join(rows) + "</table>"
