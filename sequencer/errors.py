"""The one exception of the sequencer: a plan that cannot be made from the campaign as given."""

from __future__ import annotations


class PlanError(ValueError):
    """The campaign asks for a plan that cannot be made; `key` names the campaign key at fault
    (`postures.count`, `motion`), `row` the posture row (counted from 1) when one is to blame."""

    def __init__(self, key: str, message: str, row: int | None = None) -> None:
        self.key, self.message, self.row = key, message, row
        super().__init__(f"{key}: {message}")
