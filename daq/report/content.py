"""What one report holds, as data: the run file's contents and the identification made from it.

The identification is made here, by the report itself, with `daq identify`'s own function
(`daq.identification_report.run_identification`) and the options of `daq.report.options` (the
campaign's `[identify]` and seed for a run of `daq run`, else `daq identify`'s defaults), so that
the page's numbers are those of `daq identify --json` with the same options, from one source.
Saved calibrations (`/calibration/NNN`) are listed and the latest one's Table I compared with the
report's, not used in its place.

When no identification can be made (too few usable postures, a nominal that reaches none of
them, identification turned off by the campaign or by `--no-identify`), `identification` is None
and `why_not` says why, in the user's terms; everything else is still there.
"""

from __future__ import annotations

import dataclasses
import logging
from pathlib import Path
from typing import Any

from calib import GeometryError, IdentificationError
from daq.identification_report import IdentifyReport, run_identification
from daq.report.data import RunExtras, read_extras
from daq.report.options import IdentifySettings
from daq.runfile import RunData, read_run

log = logging.getLogger(__name__)

# the keys of the identify JSON that hold Table I (for the identification and hold-out sets)
TABLE_ONE_KEYS = tuple(
    f"{prefix}{stat}_{when}"
    for prefix in ("", "holdout_")
    for stat in ("rms", "mean", "ci95")
    for when in ("before", "after")
)


@dataclasses.dataclass(frozen=True, eq=False)
class Content:
    """Everything the page shows. `summary` is the identify JSON of `identification`."""

    run_name: str
    run: RunData
    extras: RunExtras
    settings: IdentifySettings
    identification: IdentifyReport | None
    summary: dict[str, Any] | None
    why_not: str | None

    @property
    def replay_of(self) -> str | None:
        """The original run a replay was made from (root attribute `replay_of`), if any."""
        value = self.run.attrs.get("replay_of")
        return None if value is None or value == "" else str(value)

    def latest_saved_agrees(self) -> bool | None:
        """Whether the latest saved calibration's Table I equals the report's (None when there
        is nothing to compare)."""
        if self.summary is None or self.extras.latest_calibration is None:
            return None
        saved = {c.name: c for c in self.extras.calibrations}.get(self.extras.latest_calibration)
        if saved is None or saved.summary is None:
            return None
        return all(saved.summary.get(k) == self.summary.get(k) for k in TABLE_ONE_KEYS)


def read_content(path: Path) -> tuple[RunData, RunExtras]:
    """The run file's contents (both reads with the HDF5 deadline); bad input raises."""
    run = read_run(path)
    extras = read_extras(path, len(run.valid))
    return run, extras


def assemble(
    run_name: str,
    run: RunData,
    extras: RunExtras,
    settings: IdentifySettings,
    *,
    identify: bool = True,
) -> Content:
    """The report's content: `run` identified with `settings` unless `identify` is False or the
    campaign turned identification off."""
    why_not: str | None = None
    ident: IdentifyReport | None = None
    if not identify:
        why_not = "not asked for (daq report --no-identify)"
    elif not settings.enabled:
        why_not = "turned off by the campaign recorded in /campaign ([identify] enabled = false)"
    else:
        try:
            ident = run_identification(
                run,
                None,
                holdout=settings.holdout,
                seed=settings.seed,
                options=settings.options(),
            )
        except IdentificationError as exc:
            why_not = str(exc)
        except GeometryError as exc:
            why_not = exc.message
        if why_not is not None:
            log.info("no identification of %s: %s", run_name, why_not)
    summary = ident.summary() if ident is not None else None
    return Content(run_name, run, extras, settings, ident, summary, why_not)
