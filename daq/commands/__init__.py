"""One module per `daq` command. Each has `register(sub, common)`, which adds its subparser and
sets `func`, the function that runs it inside the error boundary and returns the exit status."""

# the order of `daq --help`
COMMANDS = (
    "run",
    "check",
    "synth",
    "identify",
    "inspect",
    "probe",
    "sim_serve",
    "replay",
    "report",
    "study",
    # further commands register here
)
