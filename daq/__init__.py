"""hexdaq runtime: campaign execution, run files, replay, telemetry, reports and the `daq` CLI."""

__version__ = "0.1.0"
