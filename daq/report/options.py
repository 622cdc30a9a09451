"""Which identification the report makes: the options of `daq identify`, from one place.

A run of `daq run` records its resolved campaign in `/campaign`; its `[identify]` table (method,
hold-out fraction, fixed parameters, loss) and `campaign.seed` (which seeds the hold-out split)
are what `daq run` identified with, so the report identifies with them too. Any other run file
(`daq synth`, a file made by another tool) gets the defaults of `daq identify` (method fk, no
hold-out, seed 0, nothing fixed, linear loss). An option given to `daq report` replaces either.

`IdentifySettings.command_line` is the `daq identify` command that gives the same numbers: the
page prints it, so that anyone can check the page's Table I against `daq identify --json`.

What this does not do: read a `/calibration/NNN` group's options (a group records its summary,
not the options it was made with).
"""

from __future__ import annotations

import dataclasses
import shlex
from typing import Any

from calib import IdentifyOptions, InputError
from calib.files import parse_toml
from calib.parameters import match_names

DEFAULTS_SOURCE = "the defaults of daq identify"
CAMPAIGN_SOURCE = "the campaign's [identify] recorded in /campaign"


@dataclasses.dataclass(frozen=True)
class IdentifySettings:
    """The options of one identification and where they came from (`source`, for the page).
    `enabled` is False where the recorded campaign turned identification off."""

    method: str = "fk"
    fixed: tuple[str, ...] = ()
    loss: str = "linear"
    holdout: float = 0.0
    seed: int = 0
    source: str = DEFAULTS_SOURCE
    enabled: bool = True

    def options(self) -> IdentifyOptions:
        return IdentifyOptions(method=self.method, fixed=self.fixed, loss=self.loss)

    def command_line(self, run: str) -> str:
        """`daq identify RUN ...` with every option that differs from its defaults."""
        words = ["daq", "identify", run]
        if self.holdout:
            words += ["--holdout", repr(self.holdout)]
        if self.seed:
            words += ["--seed", str(self.seed)]
        if self.method != "fk":
            words += ["--method", self.method]
        if self.fixed:
            words += ["--fix", ",".join(self.fixed)]
        if self.loss != "linear":
            words += ["--loss", self.loss]
        return shlex.join(words) + " --json OUT.json"


def recorded_settings(campaign_text: str | None, where: str) -> IdentifySettings:
    """The settings of a run: its recorded campaign's `[identify]` and seed (`campaign_text`, the
    TOML of `/campaign`), or daq identify's defaults when the run records no campaign.

    A recorded campaign whose `[identify]` or `[campaign]` table does not validate is bad input,
    told naming `where` (the run file) and the key.
    """
    if campaign_text is None:
        return IdentifySettings()
    from pydantic import ValidationError

    from daq.campaign import CampaignMeta, IdentifySpec
    from daq.schema import input_error

    doc = parse_toml(campaign_text, where, "/campaign")
    tables: dict[str, Any] = {}
    for key in ("identify", "campaign"):
        value = doc.get(key, {})
        if not isinstance(value, dict):
            raise InputError(where, f"/campaign {key}", "must be a table")
        tables[key] = value
    specs: dict[str, Any] = {}
    for key, model in (("identify", IdentifySpec), ("campaign", CampaignMeta)):
        try:
            specs[key] = model.model_validate(tables[key])
        except ValidationError as exc:
            err = input_error(exc, where, prefix=key)
            raise InputError(where, f"/campaign {err.key}", err.message) from None
    ident, meta = specs["identify"], specs["campaign"]
    try:
        match_names(ident.fix)
    except InputError as exc:
        raise InputError(where, "/campaign identify.fix", f"{exc.key!r} {exc.message}") from None
    return IdentifySettings(
        method=ident.method,
        fixed=tuple(ident.fix),
        loss=ident.loss,
        holdout=ident.holdout,
        seed=meta.seed,
        source=CAMPAIGN_SOURCE,
        enabled=ident.enabled,
    )


def with_overrides(settings: IdentifySettings, **given: Any) -> IdentifySettings:
    """`settings` with the options given on the command line (None: not given) replacing its
    own; the source then says so."""
    changes = {k: v for k, v in given.items() if v is not None}
    if not changes:
        return settings
    names = ", ".join(f"--{k.replace('fixed', 'fix')}" for k in sorted(changes))
    return dataclasses.replace(
        settings, **changes, source=f"{settings.source}, with {names} from the command line"
    )
