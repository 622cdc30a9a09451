"""What the runtime does when a posture's window saw a fault: the campaign's `[faults]` policy.

Kinds are the drivers' health events (Stale, SequenceGap, DuplicateFrame, StuckValue,
NoiseBurst, ParseError, DeviceFault, TransportDown) and the runtime's own (GuardStop: the live
guard stopped a move near a limit; InPositionTimeout; SettleTimeout). Actions: `retry` the
posture up to `retries` times (then `then`: skip or abort), `skip` it (recorded as not valid),
`pause` (hold the motion until every channel is healthy again, at most `pause_timeout_s`, then
retry; pauses count against `retries` like retries do), `abort` the campaign (exit status 3,
data kept, resumable; the aborted posture is not recorded, so a resumed run measures it).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterable, Mapping
from typing import Literal

Action = Literal["retry", "skip", "pause", "abort"]

FAULT_KINDS = (
    "Stale",
    "SequenceGap",
    "DuplicateFrame",
    "StuckValue",
    "NoiseBurst",
    "ParseError",
    "DeviceFault",
    "TransportDown",
    "GuardStop",
    "InPositionTimeout",
    "SettleTimeout",
)


@dataclasses.dataclass(frozen=True)
class Rule:
    """The action for one fault kind."""

    action: Action = "retry"
    retries: int = 2
    then: Literal["skip", "abort"] = "skip"


@dataclasses.dataclass(frozen=True)
class FaultPolicy:
    """Rules by fault kind; kinds not named follow `default`."""

    rules: Mapping[str, Rule] = dataclasses.field(default_factory=dict)
    default: Rule = Rule()
    pause_timeout_s: float = 30.0

    def rule(self, kind: str) -> Rule:
        return self.rules.get(kind, self.default)

    def decide(self, kinds: Iterable[str], attempt: int) -> Action:
        """The action for a window that saw `kinds`, on its `attempt`-th try (0 first).

        The most severe rule wins: abort over pause over retry over skip.
        """
        order = {"abort": 3, "pause": 2, "retry": 1, "skip": 0}
        worst: Action = "skip"
        for kind in kinds:
            r = self.rule(kind)
            action: Action = r.action
            if action in ("retry", "pause") and attempt >= r.retries:
                action = r.then  # a pause retries too, and is bounded the same way
            if order[action] > order[worst]:
                worst = action
        return worst


DEFAULT_POLICY = FaultPolicy(
    rules={
        "DeviceFault": Rule("abort"),
        "GuardStop": Rule("skip"),
        "TransportDown": Rule("pause"),
    }
)
