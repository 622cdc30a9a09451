"""The telemetry's settings: `[telemetry.mqtt]` of a resolved campaign, with what it only names.

`mqtt_settings` reads the password from the environment variable the campaign names
(`password_env`) and the CA file (`ca_file`, already checked to be a regular file when the
campaign was resolved) into an `ssl.SSLContext`; both are refused as bad input (exit 2) before
anything is connected or written. The password lives only in `MqttSettings.password`, which is
left out of its repr: the campaign, the run file and every message name the variable, never its
value.

Not done here: connecting (daq.telemetry.link), any check that the broker is there.
"""

from __future__ import annotations

import dataclasses
import os
import ssl
from collections.abc import Mapping
from typing import Any

from calib import InputError
from calib.files import read_text

TOPICS = ("state", "progress", "posture", "fault", "event", "result", "cmd")


@dataclasses.dataclass(frozen=True)
class MqttSettings:
    """Where and how to publish; every field is a key of `[telemetry.mqtt]` (README)."""

    host: str
    port: int
    prefix: str
    qos: int
    user: str | None
    password: str | None = dataclasses.field(repr=False)
    password_env: str | None
    tls: ssl.SSLContext | None = dataclasses.field(repr=False)
    commands: bool
    queue: int
    keepalive: int
    timeout: float

    def topic(self, name: str) -> str:
        """`<prefix>/<name>` for one of `TOPICS`."""
        assert name in TOPICS, name
        return f"{self.prefix}/{name}"

    @property
    def where(self) -> str:
        return f"{self.host}:{self.port}" + (" (TLS)" if self.tls is not None else "")


def mqtt_settings(campaign: Any, environ: Mapping[str, str] | None = None) -> MqttSettings | None:
    """The settings of a resolved campaign's `[telemetry.mqtt]`; None when it has none or says
    `enabled = false`. `environ` (default `os.environ`) holds the password's variable."""
    telemetry = campaign.spec.telemetry
    m = telemetry.mqtt if telemetry is not None else None
    if m is None or not m.enabled:
        return None
    environ = os.environ if environ is None else environ
    source = str(campaign.path)
    password = None
    if m.password_env is not None:
        password = environ.get(m.password_env)
        if password is None:
            raise InputError(
                source,
                "telemetry.mqtt.password_env",
                f"{m.password_env} is not set in the environment (it must hold the password)",
            )
    context = None
    if m.tls:
        context = _tls_context(m.ca_file)
    assert m.port is not None  # resolved with the campaign
    return MqttSettings(
        host=m.host,
        port=m.port,
        prefix=m.prefix,
        qos=m.qos,
        user=m.user,
        password=password,
        password_env=m.password_env,
        tls=context,
        commands=m.commands,
        queue=m.queue,
        keepalive=m.keepalive,
        timeout=m.timeout,
    )


def _tls_context(ca_file: str | None) -> ssl.SSLContext:
    """A client context that verifies the broker's certificate and host name: against the CA
    file, or the system's trusted CAs without one."""
    key = "telemetry.mqtt.ca_file"
    if ca_file is None:
        return ssl.create_default_context()
    text = read_text(ca_file, key, limit=1024 * 1024)
    context = ssl.SSLContext(ssl.PROTOCOL_TLS_CLIENT)  # verifies certificate and host name
    try:
        context.load_verify_locations(cadata=text)
    except (ssl.SSLError, ValueError) as exc:
        reason = getattr(exc, "reason", None) or str(exc)
        raise InputError(
            ca_file, key, f"is not a PEM CA certificate ({reason}); expected the broker's CA"
        ) from None
    return context
