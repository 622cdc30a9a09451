"""Live telemetry of `daq run` on an MQTT broker (`[telemetry.mqtt]` of the campaign, aiomqtt).

Modules, one job each: `config` (the settings, the password from its variable, the TLS
context), `payloads` (the JSON documents), `outbox` (the bounded queue and the retained
messages), `walltime` (real-time waits on any loop, the stepped clock's too), `link` (the
connection task: publish, receive commands, reconnect with backoff), `observer` (the run's
events and postures as messages), `session` (what `daq run` calls, start to end). The README's
"Telemetry" section lists the topics and payloads.

The campaign never waits for the broker: everything the run hands over goes into a bounded queue
that drops its oldest message when full, and the drops are recorded in the run's /events.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any


def for_campaign(campaign: Any, out: Path, total: int) -> Any:
    """The `session.Telemetry` of a resolved campaign's run into `out` (`total` postures), or
    None when the campaign has no enabled `[telemetry.mqtt]`. Bad input (the password's variable
    unset, a CA file that holds no certificate) raises InputError before anything is connected."""
    from daq.telemetry.config import mqtt_settings

    settings = mqtt_settings(campaign)
    if settings is None:
        return None
    from daq.telemetry.session import Telemetry

    return Telemetry(settings, campaign=campaign.spec.campaign.name, run_file=str(out), total=total)
