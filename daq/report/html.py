"""The report's page: one static HTML file that shows the figures and tables of one run.

No script, no external resource (fonts, styles and icon are inline or none), so the page opens
from a file or any web server, offline, and shows the same. The figures are PNG files beside it,
referred to by name (`Picture.name`). Sections, in order: the run (and, for a replay, the run it
replays), how the identification was made (or why there is none), the cost per iteration
(Fig. 4), Table I on the identification and hold-out sets, the per-posture errors (Figs. 5 and
6, and y, z), the parameters with their standard deviations and strong correlations, the
singular values and weakest combinations, the postures in the device's shell, noise per channel,
settle times, the timeline of events, the run file's attributes. A section whose data the run
file does not hold says so instead.
"""

from __future__ import annotations

import dataclasses
import datetime as dt

import numpy as np

from daq.report import html_tables as tables
from daq.report.content import Content
from daq.report.html_tables import text

STYLE = """
body { font-family: sans-serif; max-width: 60em; margin: 1em auto; padding: 0 1em;
       color: #222; line-height: 1.4; }
h1 { font-size: 1.5em; } h2 { font-size: 1.2em; border-bottom: 1px solid #ccc; margin-top: 2em; }
table { border-collapse: collapse; margin: 0.5em 0 1em 0; font-size: 0.9em; }
th, td { border: 1px solid #ccc; padding: 0.15em 0.5em; text-align: left; }
td.num { text-align: right; font-variant-numeric: tabular-nums; }
caption { text-align: left; font-weight: bold; padding: 0.3em 0; }
figure { margin: 1em 0; } figure img { max-width: 100%; height: auto; border: 1px solid #eee; }
figcaption { font-size: 0.9em; color: #444; }
.note { background: #fff6e0; border-left: 4px solid #e0a000; padding: 0.4em 0.8em; }
.replay { background: #e8f0ff; border-left: 4px solid #4060c0; padding: 0.4em 0.8em; }
code { background: #f4f4f4; padding: 0 0.2em; }
table.compact { font-size: 0.8em; }
"""


@dataclasses.dataclass(frozen=True)
class Picture:
    """One figure: its file name beside the page, its size in pixels, alternative text and
    caption."""

    name: str
    width: int
    height: int
    alt: str
    caption: str


def _figure(p: Picture | None) -> str:
    if p is None:
        return ""
    return (
        f'<figure><img src="{text(p.name)}" width="{p.width}" height="{p.height}" '
        f'alt="{text(p.alt)}"><figcaption>{text(p.caption)}</figcaption></figure>'
    )


def _note(message: str) -> str:
    return f'<p class="note">{text(message)}</p>'


def _run_section(c: Content) -> str:
    a = c.run.attrs
    n = len(c.run.valid)
    parts = [
        f"<p>Run file <code>{text(c.run_name)}</code>: {text(a.get('source', 'unknown source'))}"
        f", created {text(a.get('created', '?'))}; {n} postures, {int(np.sum(c.run.valid))} valid"
    ]
    if "campaign_name" in a:
        parts.append(f"; campaign {text(a['campaign_name'])}, state {text(a.get('state', '?'))}")
    if "backend" in a:
        parts.append(f", rig backend {text(a['backend'])}")
    parts.append(
        f". Nominal geometry {text(c.run.nominal.name)}; true geometry stored: "
        f"{'yes (a simulated run)' if c.run.truth is not None else 'no'}.</p>"
    )
    out = "".join(parts)
    if c.replay_of is not None:
        out += (
            f'<p class="replay" id="replay-of">This run is a replay of '
            f"<code>{text(c.replay_of)}</code>.</p>"
        )
    return out


def _saved_calibrations(c: Content) -> str:
    saved = c.extras.calibrations
    if not saved:
        return (
            "<p>The run file holds no saved calibration (<code>/calibration</code>): it was not "
            "identified by <code>daq run</code> or <code>daq identify --save</code>.</p>"
        )
    rows = [
        f"<li><code>/calibration/{text(s.name)}</code>: method {text(s.method or '?')}, "
        f"{s.n_postures if s.n_postures is not None else '?'} postures, created "
        f"{text(s.created or '?')}"
        + (" (latest)" if s.name == c.extras.latest_calibration else "")
        + ("" if s.summary is not None else "; its summary cannot be read")
        + "</li>"
        for s in saved
    ]
    agrees = c.latest_saved_agrees()
    verdict = ""
    if agrees is True:
        verdict = "<p>The latest saved calibration's Table I is the same as this page's.</p>"
    elif agrees is False:
        verdict = _note(
            "The latest saved calibration's Table I differs from this page's: it was made with "
            "other options, other postures or another version of the identifier."
        )
    return "<p>Saved calibrations in the run file:</p><ul>" + "".join(rows) + "</ul>" + verdict


def _identification_section(c: Content) -> str:
    s = c.settings
    how = (
        f"<p>The identification on this page was made by <code>daq report</code> itself, with "
        f"the identifier of <code>daq identify</code> and {text(s.source)}: method "
        f"{text(s.method)}, hold-out fraction {s.holdout:g} (seed {s.seed}), fixed "
        f"{text(', '.join(s.fixed) or 'none')}, loss {text(s.loss)}. The same numbers come "
        f'from <code id="identify-command">{text(s.command_line(c.run_name))}</code>.</p>'
    )
    if c.identification is None:
        return (
            _note(f"No calibration: {c.why_not}. The page shows what the run file holds.")
            + how
            + _saved_calibrations(c)
        )
    r = c.identification.result
    report = c.identification
    counts = (
        f"<p>{r.n_used} postures identified ({report.n_invalid} not valid, {r.n_nonfinite} "
        f"non-finite, {r.n_unassemblable} unassemblable left out), {report.n_holdout} held out. "
        f"Solver: {text(r.message)} after {r.n_iterations} iterations, {r.nfev} function "
        f"evaluations; residual over assumed noise "
        f"{text(' '.join(f'{v:.2f}' for v in r.residual_ratio))}.</p>"
    )
    return how + counts + _saved_calibrations(c)


def _calibration_sections(c: Content, pics: dict[str, Picture]) -> str:
    if c.identification is None:
        return _note(
            "Without a calibration there is no cost history, Table I, parameter table or "
            "singular-value spectrum to show."
        )
    rep = c.identification
    out = ['<h2 id="cost">Cost per iteration (Fig. 4)</h2>', _figure(pics.get("cost.png"))]
    out.append(tables.cost_table(rep.result.cost_history))
    out.append('<h2 id="table-i">Table I: errors before and after calibration</h2>')
    out.append(
        tables.table_one(
            rep.train.before,
            rep.train.after,
            "",
            "table-one",
            f"TABLE I  identification set (N = {rep.train.after.n})",
        )
    )
    out.append('<h3 id="holdout">Hold-out set</h3>')
    if rep.holdout is not None:
        out.append(
            "<p>Postures left out of the fit, under the nominal and the identified geometry: "
            "how well the calibration predicts postures it has not seen.</p>"
        )
        out.append(
            tables.table_one(
                rep.holdout.before,
                rep.holdout.after,
                "holdout_",
                "table-one-holdout",
                f"TABLE I  hold-out set (N = {rep.holdout.after.n})",
            )
        )
    else:
        out.append(
            "<p>No postures were held out (hold-out fraction 0): nothing to show. "
            "<code>daq report --holdout F</code> holds a fraction out.</p>"
        )
    out.append('<h2 id="errors">Errors per posture (Figs. 5 and 6)</h2>')
    out.append(
        "<p>Measured minus computed pose, each posture: dots before calibration (nominal "
        "parameters), crosses after; the hold-out postures, when there are some, on the shaded "
        "band. Below each, the errors after calibration on their own scale.</p>"
    )
    for comp in ("x", "y", "z", "phi"):
        out.append(_figure(pics.get(f"errors_{comp}.png")))
    out.append('<h2 id="parameters-section">Parameters</h2>')
    out.append(
        "<p>Lengths in mm, angles in degrees (a rail direction's u, v: chart coordinates "
        "close to angles). Standard deviations from the covariance scaled by the fit's own "
        "variance factor.</p>"
    )
    out.append(tables.parameter_table(rep))
    out.append('<h3 id="correlations-section">Correlations beyond 0.95</h3>')
    out.append(tables.correlation_table(rep))
    out.append('<h2 id="identifiability">Singular values and weakest combinations</h2>')
    out.append(_figure(pics.get("singular_values.png")))
    out.append(tables.weak_table(rep))
    return "".join(out)


def _run_sections(c: Content, pics: dict[str, Picture]) -> str:
    ex = c.extras
    out = ['<h2 id="shell">Postures in the device\'s shell</h2>', _figure(pics.get("shell.png"))]
    out.append('<h2 id="noise-section">Noise per channel</h2>')
    if "noise.png" in pics:
        out += [_figure(pics["noise.png"]), tables.noise_table(ex.columns)]
    else:
        out.append(_note("The run file records no per-posture noise (/postures/std_*)."))
    out.append('<h2 id="settle">Settle times</h2>')
    out.append(
        _figure(pics["settle.png"])
        if "settle.png" in pics
        else _note("The run file records no settle times (/postures/settle_s).")
    )
    out.append('<h2 id="events-section">Faults and retries</h2>')
    if ex.events is None:
        out.append(_note("The run file records no events (/events)."))
    else:
        out.append(_figure(pics.get("events.png")))
        out.append(tables.events_table(ex.events))
    out.append('<h2 id="attributes-section">Run file attributes</h2>')
    out.append(tables.attribute_table(c.run.attrs))
    return "".join(out)


def _contents(c: Content) -> str:
    sections = [("identification", "Identification")]
    if c.identification is not None:
        sections += [
            ("cost", "Cost per iteration (Fig. 4)"),
            ("table-i", "Table I"),
            ("holdout", "Hold-out set"),
            ("errors", "Errors per posture (Figs. 5 and 6)"),
            ("parameters-section", "Parameters and correlations"),
            ("identifiability", "Singular values and weakest combinations"),
        ]
    sections += [
        ("shell", "Postures in the device's shell"),
        ("noise-section", "Noise per channel"),
        ("settle", "Settle times"),
        ("events-section", "Faults and retries"),
        ("attributes-section", "Run file attributes"),
    ]
    items = "".join(f'<li><a href="#{a}">{text(t)}</a></li>' for a, t in sections)
    return f"<nav><ul>{items}</ul></nav>"


def page(c: Content, pictures: list[Picture], software: str) -> str:
    """The whole page (UTF-8 text)."""
    pics = {p.name: p for p in pictures}
    made = dt.datetime.now(dt.UTC).isoformat(timespec="seconds")
    title = f"hexdaq report: {c.run_name}"
    body = [
        f"<h1>{text(title)}</h1>",
        f"<p>Made by {text(software)} on {made}.</p>",
        _contents(c),
        _run_section(c),
        '<h2 id="identification">Identification</h2>',
        _identification_section(c),
        _calibration_sections(c, pics),
        _run_sections(c, pics),
    ]
    return (
        '<!DOCTYPE html>\n<html lang="en"><head><meta charset="utf-8">'
        '<meta name="viewport" content="width=device-width, initial-scale=1">'
        '<link rel="icon" href="data:,">'
        f"<title>{text(title)}</title><style>{STYLE}</style></head><body>"
        + "\n".join(body)
        + "</body></html>\n"
    )
