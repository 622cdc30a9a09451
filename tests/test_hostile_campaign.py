"""Hostile inputs of `daq check` and `daq run`: campaign files mutated by key, broken posture
files, malformed `--set`, hostile `--plan-out`, `--out` and `--resume` paths.

Every case starts from the quick example campaign (`camp.toml`, with `quick-rig.toml` and
`hexaslide.toml` beside it) and must be refused during validation, planning or the output
checks: `daq run` never reaches the point of connecting to a rig here (`execute` is replaced
by one that fails the case). The `--resume` cases on a file of `daq run` share one finished
two-posture run, made once by a real `daq run` (`daq_run_file`), copied and tampered with.
"""

from __future__ import annotations

import atexit
import functools
import math
import os
import shutil
import subprocess
import tempfile
import tomllib
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
import tomli_w

from tests.conftest import ROOT
from tests.test_hostile_kit import (  # hostile_base: the autouse fixture of the known files
    FAST_HDF5_DEADLINE,
    Case,
    check_case,
    daq_command,
    hostile_base,  # noqa: F401
    params,
    run_in_process,
    subprocess_env,
)

Setup = Callable[[Path], None]
EXAMPLES = ROOT / "examples"
CAMP = "camp.toml"
DELETE = object()
LONG = "a" * 300
POSE = "8.350222,-17.709812,514.917332,-2.38202236,-1.85355975,5.16018382"
HEADER = "x_mm,y_mm,z_mm,psi_deg,theta_deg,phi_deg"


def quick_doc() -> dict[str, Any]:
    return tomllib.loads((EXAMPLES / "quick-campaign.toml").read_text())


def base(d: Path, doc: dict[str, Any] | None = None) -> None:
    """The quick campaign as camp.toml, its rig and geometry beside it."""
    shutil.copyfile(EXAMPLES / "quick-rig.toml", d / "quick-rig.toml")
    shutil.copyfile(EXAMPLES / "hexaslide.toml", d / "hexaslide.toml")
    (d / CAMP).write_text(tomli_w.dumps(doc if doc is not None else quick_doc()))


def set_key(doc: dict[str, Any], key: str, value: Any) -> dict[str, Any]:
    *parts, last = key.split(".")
    node = doc
    for p in parts:
        node = node.setdefault(p, {})
    if value is DELETE:
        del node[last]
    else:
        node[last] = value
    return doc


def mutated(*pairs: tuple[str, Any]) -> Setup:
    def setup(d: Path) -> None:
        doc = quick_doc()
        for key, value in pairs:
            set_key(doc, key, value)
        base(d, doc)

    return setup


def raw(data: bytes, name: str = CAMP) -> Setup:
    def setup(d: Path) -> None:
        base(d)
        (d / name).write_bytes(data)

    return setup


@functools.cache
def planned_rows() -> str:
    """The 20 postures the quick campaign plans, one CSV row each (x_mm .. phi_deg): a posture
    file of them alone is a good one, so that a case's planted fault is its only fault."""
    from daq.campaign import load_campaign
    from daq.plan_report import check_campaign, plan_table

    table = plan_table(check_campaign(load_campaign(EXAMPLES / "quick-campaign.toml")))
    rows = [",".join(line.split(",")[:6]) for line in table.splitlines()[1:] if line.strip()]
    assert len(rows) == 20, rows
    return "\n".join(rows) + "\n"


def good(*lines: str) -> str:
    """A posture file: the header, the 20 planned rows, then `lines`."""
    return "\n".join([HEADER, planned_rows().rstrip(), *lines]) + "\n"


def with_postures(csv: str | bytes | Callable[[], str | bytes]) -> Setup:
    """The quick campaign with strategy "file" reading postures.csv (`csv`, or what it makes)."""

    def setup(d: Path) -> None:
        doc = quick_doc()
        set_key(doc, "postures.strategy", "file")
        set_key(doc, "postures.file", "postures.csv")
        del doc["postures"]["count"]
        base(d, doc)
        made = csv() if callable(csv) else csv
        data = made.encode() if isinstance(made, str) else made
        (d / "postures.csv").write_bytes(data)

    return setup


def also(first: Setup, then: Callable[[Path], object]) -> Setup:
    def setup(d: Path) -> None:
        first(d)
        then(d)

    return setup


def fifo(name: str) -> Callable[[Path], None]:
    return lambda d: os.mkfifo(d / name)


def mkdir(name: str) -> Callable[[Path], None]:
    return lambda d: (d / name).mkdir()


# -- the campaign file mutated by key -----------------------------------------------------------

MUTATIONS: list[tuple[str, tuple[tuple[str, Any], ...]]] = [
    ("postures.count=0", (("postures.count", 0),)),
    ("postures.count=-5", (("postures.count", -5),)),
    ("postures.count=huge", (("postures.count", 10**9),)),
    ("postures.count=2^70", (("postures.count", 2**63 - 1),)),
    ("postures.count-string", (("postures.count", "20"),)),
    ("postures.count-float", (("postures.count", 20.5),)),
    ("postures.count-bool", (("postures.count", True),)),
    ("postures.count-list", (("postures.count", [20]),)),
    ("postures.strategy-misspelled", (("postures.strategy", "randon"),)),
    ("postures.strategy-upper", (("postures.strategy", "RANDOM"),)),
    ("postures.strategy-int", (("postures.strategy", 1),)),
    ("postures.strategy-file-without-file", (("postures.strategy", "file"),)),
    ("postures.file-missing", (("postures.strategy", "file"), ("postures.file", "no.csv"))),
    ("postures.order-misspelled", (("postures.order", "shortes"),)),
    ("postures.min_separation-negative", (("postures.min_separation", -0.001),)),
    ("postures.min_separation-nan", (("postures.min_separation", math.nan),)),
    ("postures.min_separation-inf", (("postures.min_separation", math.inf),)),
    ("postures.candidates=0", (("postures.candidates", 0),)),
    ("postures.criterion-misspelled", (("postures.criterion", "e"),)),
    ("postures.seed-negative", (("postures.seed", -1),)),
    ("postures.unknown-key", (("postures.cuont", 20),)),
    ("postures.grid.lvdt_levels=0", (("postures.grid.lvdt_levels", 0),)),
    ("postures-not-a-table", (("postures", 20),)),
    ("campaign.seed-negative", (("campaign.seed", -1),)),
    ("campaign.seed-string", (("campaign.seed", "one"),)),
    ("campaign.name-int", (("campaign.name", 7),)),
    ("campaign.output-list", (("campaign.output", ["a.h5"]),)),
    ("campaign.unknown-key", (("campaign.outptu", "x.h5"),)),
    ("unknown-top-table", (("campain", {"name": "x"}),)),
    ("unknown-top-key", (("rigg", "quick-rig.toml"),)),
    ("rig-missing", (("rig", DELETE),)),
    ("rig-int", (("rig", 5),)),
    ("rig-list", (("rig", ["quick-rig.toml"]),)),
    ("rig-empty-string", (("rig", ""),)),
    ("rig-file-missing", (("rig", "no-rig.toml"),)),
    ("rig-is-directory", (("rig", "."),)),
    ("rig-is-/dev/null", (("rig", "/dev/null"),)),
    ("rig-is-the-campaign", (("rig", CAMP),)),
    ("rig-is-the-geometry", (("rig", "hexaslide.toml"),)),
    ("rig-inline-empty", (("rig", {}),)),
    ("rig-inline-no-geometry", (("rig", {"name": "x", "backend": "sim"}),)),
    ("rig-inline-bad-backend", (("rig", {"geometry": "hexaslide.toml", "backend": "warp"}),)),
    ("geometry-missing-file", (("geometry", "no-geo.toml"),)),
    ("geometry-int", (("geometry", 3),)),
    ("geometry-is-the-rig", (("geometry", "quick-rig.toml"),)),
    ("geometry-is-the-campaign", (("geometry", CAMP),)),
    ("workspace.tilt_limit_deg=0", (("workspace.tilt_limit_deg", 0.0),)),
    ("workspace.tilt_limit_deg=90", (("workspace.tilt_limit_deg", 90.0),)),
    ("workspace.phi_limit_deg-nan", (("workspace.phi_limit_deg", math.nan),)),
    ("workspace.max_condition-negative", (("workspace.max_condition", -1.0),)),
    ("workspace.unknown-key", (("workspace.tilt", 5.0),)),
    ("motion.slider_speed=0", (("motion.slider_speed", 0.0),)),
    ("motion.slider_speed-negative", (("motion.slider_speed", -0.05),)),
    ("motion.slider_speed-inf", (("motion.slider_speed", math.inf),)),
    ("motion.slider_acceleration-nan", (("motion.slider_acceleration", math.nan),)),
    ("motion.setpoint_rate=0", (("motion.setpoint_rate", 0.0),)),
    ("motion.setpoint_rate-string", (("motion.setpoint_rate", "fast"),)),
    ("settle.window-negative", (("settle.window", -0.2),)),
    ("settle.window-inf", (("settle.window", math.inf),)),
    ("acquire.duration=0", (("acquire.duration", 0.0),)),
    ("acquire.duration-nan", (("acquire.duration", math.nan),)),
    ("acquire.unknown-key", (("acquire.durration", 0.2),)),
    ("identify.holdout=1", (("identify.holdout", 1.0),)),
    ("identify.holdout-negative", (("identify.holdout", -0.1),)),
    ("identify.method-misspelled", (("identify.method", "fkk"),)),
    ("identify.loss-misspelled", (("identify.loss", "huberr"),)),
    ("identify.fix-unknown-parameter", (("identify.fix", ["no_such_parameter"]),)),
    ("identify.fix-string", (("identify.fix", "l1"),)),
    ("identify.enabled-string", (("identify.enabled", "yes"),)),
    ("faults-unknown-key", (("faults.meltdown", "abort"),)),
    ("telemetry.mqtt.qos=3", (("telemetry.mqtt.qos", 3),)),
    ("telemetry.mqtt.qos-bool", (("telemetry.mqtt.qos", True),)),
    ("telemetry.mqtt.port=0", (("telemetry.mqtt.port", 0),)),
    ("telemetry.mqtt.port-string", (("telemetry.mqtt.port", "1883"),)),
    ("telemetry.mqtt.host-empty", (("telemetry.mqtt.host", ""),)),
    ("telemetry.mqtt.prefix-wildcard", (("telemetry.mqtt.prefix", "lab/#"),)),
    ("telemetry.mqtt.prefix-empty-level", (("telemetry.mqtt.prefix", "lab//rig"),)),
    ("telemetry.mqtt.ca_file-without-tls", (("telemetry.mqtt.ca_file", "ca.pem"),)),
    (
        "telemetry.mqtt.ca_file-missing",
        (("telemetry.mqtt.tls", True), ("telemetry.mqtt.ca_file", "no.pem")),
    ),
    (
        "telemetry.mqtt.password_env-not-a-name",
        (("telemetry.mqtt.user", "daq"), ("telemetry.mqtt.password_env", "hunter2 !")),
    ),
    ("telemetry.mqtt.password_env-without-user", (("telemetry.mqtt.password_env", "PW"),)),
    ("telemetry.mqtt.queue=0", (("telemetry.mqtt.queue", 0),)),
    ("telemetry.mqtt.timeout-inf", (("telemetry.mqtt.timeout", math.inf),)),
    ("telemetry.mqtt.unknown-key", (("telemetry.mqtt.passwd", "x"),)),
    ("telemetry-not-a-table", (("telemetry", 5),)),
]

# what the error line names where it is not the mutated key itself
MUTATION_SAYS = {
    "postures.file-missing": ("no.csv", "postures.file", "no such file"),
    "postures.strategy-file-without-file": ("postures.file", "missing"),
    "rig-is-the-campaign": (CAMP, "geometry", "missing"),
    "rig-is-the-geometry": ("hexaslide.toml", "geometry", "missing"),
    "rig-inline-empty": ("rig.geometry", "missing"),
    "rig-inline-no-geometry": ("rig.geometry", "missing"),
    "rig-inline-bad-backend": ("rig.backend", "warp"),
    "rig-empty-string": ("rig", "directory"),
    "rig-is-directory": ("rig", "directory"),
    "rig-is-/dev/null": ("rig", "device node"),
    "rig-file-missing": ("no-rig.toml", "no such file"),
    "telemetry.mqtt.ca_file-missing": ("no.pem", "telemetry.mqtt.ca_file", "no such file"),
}


def mutation_says(name: str, pairs: tuple[tuple[str, Any], ...]) -> tuple[str, ...]:
    return MUTATION_SAYS.get(name, (pairs[-1][0],))


CHECK_MUTATIONS = [
    Case(
        name,
        "check",
        "campaign TOML",
        ("check", CAMP),
        setup=mutated(*pairs),
        says=mutation_says(name, pairs),
    )
    for name, pairs in MUTATIONS
]

RUN_MUTATION_NAMES = (
    "postures.count=0",
    "postures.count=huge",
    "postures.strategy-misspelled",
    "rig-missing",
    "rig-file-missing",
    "rig-inline-bad-backend",
    "geometry-missing-file",
    "motion.slider_speed-inf",
    "acquire.duration-nan",
    "identify.method-misspelled",
    "identify.fix-unknown-parameter",
    "unknown-top-table",
    "telemetry.mqtt.qos=3",
    "telemetry.mqtt.ca_file-missing",
)

RUN_MUTATIONS = [
    Case(
        name,
        "run",
        "campaign TOML",
        ("run", CAMP, "--out", "r.h5"),
        setup=mutated(*pairs),
        says=mutation_says(name, pairs),
    )
    for name, pairs in MUTATIONS
    if name in RUN_MUTATION_NAMES
]

# -- the campaign file itself hostile -----------------------------------------------------------

HOSTILE_CAMPAIGNS: list[tuple[str, Setup, str]] = [
    # name, setup, the campaign argument
    ("empty-file", raw(b""), CAMP),
    ("not-TOML", raw(b"rig = = 1\n"), CAMP),
    ("binary", raw(bytes(range(256)) * 4), CAMP),
    (
        "latin-1",
        raw('rig = "quick-rig.toml"\n[campaign]\nname = "caf\xe9"\n'.encode("latin-1")),
        CAMP,
    ),
    ("NUL-bytes", raw(b'rig = "quick-rig.toml"\n\x00\x00\n'), CAMP),
    ("HDF5-run-as-campaign", base, "run.h5"),
    ("geometry-as-campaign", base, "hexaslide.toml"),
    ("rig-as-campaign", base, "quick-rig.toml"),
    ("FIFO", also(base, fifo("c.toml")), "c.toml"),
    ("directory", also(base, mkdir("c.toml")), "c.toml"),
    ("/dev/null", base, "/dev/null"),
    ("missing", base, "nope.toml"),
]

CAMPAIGN_FILE_CASES = [
    Case(f"{cmd}-{name}", cmd, "campaign TOML", (cmd, arg, *extra), setup=setup, says=(arg,))
    for cmd, extra in (("check", ()), ("run", ("--out", "r.h5")))
    for name, setup, arg in HOSTILE_CAMPAIGNS
]

# -- posture files ------------------------------------------------------------------------------

POSTURE_FILES: list[tuple[str, str | bytes | Callable[[], str | bytes]]] = [
    ("empty", ""),
    ("blank-lines-only", "\n\n  \n"),
    ("header-only", HEADER + "\n"),
    ("no-header", planned_rows),
    ("header-misspelled", lambda: good().replace("x_mm", "x_m", 1)),
    ("header-twice-a-column", lambda: good().replace("y_mm", "x_mm", 1)),
    ("row-too-few-columns", lambda: good("1,2,3")),
    ("row-too-many-columns", lambda: good(POSE + ",7,8")),
    ("not-a-number", lambda: good(POSE.replace("8.350222", "eight"))),
    ("nan", lambda: good(POSE.replace("8.350222", "nan"))),
    ("inf", lambda: good(POSE.replace("8.350222", "-inf"))),
    ("empty-cell", lambda: good(POSE.replace("8.350222", ""))),
    ("hex-number", lambda: good(POSE.replace("8.350222", "0x10"))),
    ("outside-the-subspace-high", lambda: good(POSE.replace("514.917332", "900"))),
    ("outside-the-subspace-low", lambda: good(POSE.replace("514.917332", "-500"))),
    ("far-tilt", lambda: good(POSE.replace("-2.38202236", "40"))),
    ("far-phi", lambda: good(POSE.replace("5.16018382", "170"))),
    ("too-few-rows", HEADER + "\n" + POSE + "\n"),
    ("binary", bytes(range(256)) * 4),
    ("latin-1", (HEADER + "\n" + "caf\xe9," + POSE + "\n").encode("latin-1")),
]

ROW_FAULTS = ("not-a-number", "outside-the-subspace-high", "far-tilt")
PLANNED_ROW_FAULTS = ("outside-the-subspace-high", "far-tilt")  # found by the planner

POSTURE_CASES = (
    [
        Case(
            name,
            "check",
            "posture CSV",
            ("check", CAMP),
            setup=with_postures(csv),
            says=("postures.count", "at least 15") if name == "too-few-rows" else ("postures.csv",),
        )
        for name, csv in POSTURE_FILES
    ]
    + [
        Case(
            name,
            "run",
            "posture CSV",
            ("run", CAMP, "--out", "r.h5"),
            setup=with_postures(csv),
            says=("postures.csv", "row 21 (line 22)")
            if name in ROW_FAULTS
            else ("postures.csv", "postures.file"),
            xfail=None,
        )
        for name, csv in POSTURE_FILES
        if name in ("empty", "not-a-number", "outside-the-subspace-high", "far-tilt", "binary")
    ]
    + [
        Case(
            "file-is-FIFO",
            "check",
            "posture CSV",
            ("check", CAMP),
            says=("postures.csv", "postures.file"),
            setup=also(
                with_postures(""),
                lambda d: ((d / "postures.csv").unlink(), os.mkfifo(d / "postures.csv")),
            ),
        ),
        Case(
            "file-is-directory",
            "check",
            "posture CSV",
            ("check", CAMP),
            says=("postures.csv", "postures.file"),
            setup=also(
                with_postures(""),
                lambda d: ((d / "postures.csv").unlink(), (d / "postures.csv").mkdir()),
            ),
        ),
    ]
)

# -- --set --------------------------------------------------------------------------------------

SETS: list[tuple[str, str]] = [
    ("no-equals", "postures.count"),
    ("empty", ""),
    ("empty-key", "=20"),
    ("key-with-space", "postures count=20"),
    ("key-double-dot", "postures..count=20"),
    ("unknown-key", "postures.cuont=20"),
    ("unknown-table", "nosuch.key=1"),
    ("count-zero", "postures.count=0"),
    ("count-text", "postures.count=twenty"),
    ("count-nan", "postures.count=nan"),
    ("speed-inf", "motion.slider_speed=inf"),
    ("speed-negative", "motion.slider_speed=-1"),
    ("strategy-misspelled", "postures.strategy=optimall"),
    ("into-a-value", "postures.count.x=1"),
    ("rig-missing-file", "rig=nowhere.toml"),
    ("holdout-one", "identify.holdout=1.0"),
    ("bool-for-count", "postures.count=true"),
    ("text-for-flag", "identify.enabled=yes"),
]

MALFORMED = ("no-equals", "empty", "empty-key", "key-with-space", "key-double-dot", "into-a-value")

SET_CASES = [
    Case(
        f"--set-{name}",
        cmd,
        "argument",
        (cmd, CAMP, "--set", text, *extra),
        setup=base,
        says=("--set",) if name in MALFORMED else (text.partition("=")[0],),
    )
    for cmd, extra in (("check", ()), ("run", ("--out", "r.h5")))
    for name, text in SETS
    if cmd == "check"
    or name in ("no-equals", "unknown-key", "count-zero", "speed-inf", "into-a-value")
]

OTHER_ARGUMENTS = [
    Case(
        "no-campaign", "run", "argument", ("run", "--out", "r.h5"), setup=base, says=("--resume",)
    ),
    Case(
        "campaign-and-resume",
        "run",
        "argument",
        ("run", CAMP, "--resume", "run.h5"),
        setup=base,
        says=("--resume",),
    ),
    Case(
        "resume-and-set",
        "run",
        "argument",
        ("run", "--resume", "run.h5", "--set", "postures.count=3"),
        setup=base,
        says=("--resume",),
    ),
    Case(
        "resume-and-out",
        "run",
        "argument",
        ("run", "--resume", "run.h5", "--out", "r.h5"),
        setup=base,
        says=("--resume",),
    ),
    Case(
        "unknown-option",
        "check",
        "argument",
        ("check", CAMP, "--plan-output", "p.csv"),
        setup=base,
        says=("--plan-output",),
    ),
    Case("no-campaign", "check", "argument", ("check",), setup=base, says=("CAMPAIGN.toml",)),
]

# -- outputs: --plan-out and --out ---------------------------------------------------------------

OUTPUTS: list[tuple[str, str, Callable[[Path], object] | None]] = [
    # name, path, extra setup
    ("existing-file", "exists.out", lambda d: (d / "exists.out").write_text("keep\n")),
    ("FIFO", "f.out", fifo("f.out")),
    ("/dev/null", "/dev/null", None),
    ("/dev/full", "/dev/full", None),
    ("directory", "sub", mkdir("sub")),
    ("missing-parent", "no/such/dir/x.out", None),
    ("the-campaign", CAMP, None),
    ("the-campaign-via-./", "./" + CAMP, None),
    ("the-rig", "quick-rig.toml", None),
    ("the-geometry", "hexaslide.toml", None),
    ("the-rig-via-symlink", "link.out", lambda d: os.symlink("quick-rig.toml", d / "link.out")),
    ("name-with-newline", "a\nb.out", None),
    ("300-chars", LONG + ".out", None),
]

OUTPUT_CASES = (
    [
        Case(
            f"--plan-out-{name}{'-force' if force else ''}",
            "check",
            "path",
            ("check", CAMP, "--plan-out", p, *force),
            setup=also(base, extra) if extra else base,
            says=("--plan-out",),
        )
        for name, p, extra in OUTPUTS
        for force in ((), ("--force",))
        if not (
            force and name in ("existing-file", "missing-parent", "name-with-newline", "300-chars")
        )
    ]
    + [
        Case(
            f"--out-{name}{'-force' if force else ''}",
            "run",
            "path",
            ("run", CAMP, "--out", p, *force),
            setup=also(base, extra) if extra else base,
            says=("--out",),
        )
        for name, p, extra in OUTPUTS
        for force in ((), ("--force",))
        if not (
            force and name in ("existing-file", "missing-parent", "name-with-newline", "300-chars")
        )
    ]
    + [
        Case(
            "campaign.output-existing",
            "run",
            "path",
            ("run", CAMP),
            setup=mutated(("campaign.output", "run.h5")),
            says=("run.h5", "--force"),
        ),
        Case(
            "campaign.output-is-the-campaign",
            "run",
            "path",
            ("run", CAMP),
            setup=mutated(("campaign.output", CAMP)),
            says=(CAMP, "inputs"),
        ),
        Case(
            "campaign.output-directory",
            "run",
            "path",
            ("run", CAMP),
            setup=mutated(("campaign.output", ".")),
            says=("directory",),
        ),
    ]
)

# -- --resume -----------------------------------------------------------------------------------


def truncated(frac: float) -> Callable[[Path], None]:
    def setup(d: Path) -> None:
        data = (d / "run.h5").read_bytes()
        (d / "bad.h5").write_bytes(data[: int(len(data) * frac)])

    return setup


def zeroed(d: Path) -> None:
    (d / "bad.h5").write_bytes(bytes((d / "run.h5").stat().st_size))


RESUMES: list[
    tuple[str, str, str, Callable[[Path], object] | None, tuple[tuple[str, str], ...]]
] = [
    # name, kind, path, setup, env
    ("FIFO", "path", "bad.h5", fifo("bad.h5"), ()),
    ("/dev/null", "path", "/dev/null", None, ()),
    ("/dev/full", "path", "/dev/full", None, ()),
    ("directory", "path", "bad.h5", mkdir("bad.h5"), ()),
    ("missing", "path", "bad.h5", None, ()),
    ("300-chars", "path", LONG + ".h5", None, ()),
    ("the-campaign", "run file", CAMP, None, ()),
    ("text-file", "run file", "bad.h5", lambda d: (d / "bad.h5").write_text("not a run\n"), ()),
    ("empty-file", "run file", "bad.h5", lambda d: (d / "bad.h5").write_bytes(b""), ()),
    ("synth-run", "run file", "run.h5", None, ()),
    ("truncated-to-50%", "run file", "bad.h5", truncated(0.5), ()),
    ("truncated-to-5%", "run file", "bad.h5", truncated(0.05), ()),
    ("zeroed", "run file", "bad.h5", zeroed, tuple(FAST_HDF5_DEADLINE.items())),
]

RESUME_CASES = [
    Case(
        f"--resume-{name}",
        "run",
        kind,
        ("run", "--resume", p),
        env=env,
        setup=also(base, extra) if extra else base,
        says=(p,),
    )
    for name, kind, p, extra, env in RESUMES
]

# -- more: the rig inline, the geometry, faults, plans that cannot be made ----------------------


def inline_rig(*pairs: tuple[str, Any]) -> Setup:
    """The quick campaign with its rig inline (`quick-rig.toml`'s tables), then mutated."""

    def setup(d: Path) -> None:
        doc = quick_doc()
        doc["rig"] = tomllib.loads((EXAMPLES / "quick-rig.toml").read_text())
        for key, value in pairs:
            set_key(doc, key, value)
        base(d, doc)

    return setup


def geometry_file(data: bytes) -> Setup:
    def setup(d: Path) -> None:
        doc = quick_doc()
        doc["geometry"] = "bad-geo.toml"
        base(d, doc)
        (d / "bad-geo.toml").write_bytes(data)

    return setup


MORE: list[tuple[str, Setup, tuple[str, ...]]] = [
    # name, setup, words of the message
    ("rig-inline-sim.speed=0", inline_rig(("rig.sim.speed", 0.0)), ("rig.sim.speed",)),
    ("rig-inline-unknown-key", inline_rig(("rig.colour", "red")), ("rig.colour",)),
    ("rig-inline-geometry-missing", inline_rig(("rig.geometry", "no.toml")), ("no.toml",)),
    (
        "rig-inline-device-driver-unknown",
        inline_rig(("rig.devices.lvdt.driver", "no-such-driver")),
        ("rig.devices.lvdt.driver",),
    ),
    (
        "rig-inline-transport-unknown",
        inline_rig(("rig.devices.lvdt.transport", "nowhere")),
        ("nowhere",),
    ),
    ("rig-inline-devices-not-a-table", inline_rig(("rig.devices", 3)), ("rig.devices",)),
    (
        "rig-symlink-loop",
        also(mutated(("rig", "loop.toml")), lambda d: os.symlink("loop.toml", d / "loop.toml")),
        ("loop.toml",),
    ),
    ("geometry-not-TOML", geometry_file(b"[mechanism\n"), ("bad-geo.toml",)),
    ("geometry-empty", geometry_file(b""), ("bad-geo.toml",)),
    ("geometry-binary", geometry_file(bytes(range(256))), ("bad-geo.toml",)),
    ("faults.stale-bad-action", mutated(("faults.stale", "explode")), ("faults.stale",)),
    (
        "faults.stale.retries-negative",
        mutated(("faults.stale", {"retries": -1})),
        ("faults.stale.retries",),
    ),
    ("faults.pause_timeout=0", mutated(("faults.pause_timeout", 0.0)), ("faults.pause_timeout",)),
    ("postures.adapt.count=0", mutated(("postures.adapt.count", 0)), ("postures.adapt.count",)),
    ("min_separation-too-large", mutated(("postures.min_separation", 1.0)), ("postures",)),
    ("max_condition=1", mutated(("workspace.max_condition", 1.0)), ("workspace",)),
    ("lvdt_margin-huge", mutated(("workspace.lvdt_margin", 1.0)), ("workspace.lvdt_margin",)),
    (
        "stroke_margin-huge",
        mutated(("workspace.stroke_margin", 5.0)),
        ("workspace", "stroke less the margin"),
    ),
    ("identify.fix-everything", mutated(("identify.fix", ["*"])), ("identify.fix",)),
    ("campaign.output-newline", mutated(("campaign.output", "a\nb.h5")), ("--out",)),
    ("campaign.output-/dev/null", mutated(("campaign.output", "/dev/null")), ("--out",)),
    (
        "adaptive-no-second-stage",
        mutated(
            ("postures.adapt.enabled", True), ("postures.adapt.count", 30), ("postures.count", 30)
        ),
        ("postures.adapt.count", "leaves no posture for the second stage"),
    ),
    (
        "telemetry.mqtt.ca_file-FIFO",
        also(
            mutated(("telemetry.mqtt.tls", True), ("telemetry.mqtt.ca_file", "ca.pem")),
            fifo("ca.pem"),
        ),
        ("ca.pem", "telemetry.mqtt.ca_file", "FIFO"),
    ),
    (
        "telemetry.mqtt.ca_file-not-PEM",
        also(
            mutated(("telemetry.mqtt.tls", True), ("telemetry.mqtt.ca_file", "ca.pem")),
            lambda d: (d / "ca.pem").write_text("not a certificate\n"),
        ),
        ("ca.pem", "telemetry.mqtt.ca_file", "PEM"),
    ),
    (
        "telemetry.mqtt.password_env-unset",
        mutated(
            ("telemetry.mqtt.user", "daq"), ("telemetry.mqtt.password_env", "HEXDAQ_HOSTILE_UNSET")
        ),
        ("telemetry.mqtt.password_env", "HEXDAQ_HOSTILE_UNSET is not set"),
    ),
]

RUN_ONLY = (
    "campaign.output-newline",
    "campaign.output-/dev/null",
    "adaptive-no-second-stage",
    "telemetry.mqtt.ca_file-not-PEM",  # daq check does not read the CA, nor the environment
    "telemetry.mqtt.password_env-unset",
)

MORE_CASES = [
    Case(name, cmd, "campaign TOML", (cmd, CAMP, *extra), setup=setup, says=says)
    for name, setup, says in MORE
    for cmd, extra in (("check", ()), ("run", ("--out", "r.h5")))
    if name not in RUN_ONLY
] + [
    Case(name, "run", "campaign TOML", ("run", CAMP), setup=setup, says=says)
    for name, setup, says in MORE
    if name in RUN_ONLY
]

# -- --resume of a run file of daq run, finished or tampered with ------------------------------


@functools.cache
def daq_run_file() -> Path:
    """A finished two-posture run of the quick campaign (no identification), made once by
    `python -m daq.cli run` in a directory of its own (about 10 s)."""
    d = Path(tempfile.mkdtemp(prefix="hostile-daq-run-"))
    atexit.register(shutil.rmtree, d, True)
    base(d)
    argv = [CAMP, "--out", "done.h5", "--set", "postures.count=2"]
    argv += ["--set", "identify.enabled=false", "-q"]
    r = subprocess.run(
        daq_command(["run", *argv]),
        cwd=d,
        env=subprocess_env(),
        capture_output=True,
        timeout=120,
        stdin=subprocess.DEVNULL,
    )
    assert r.returncode == 0, r.stderr.decode(errors="replace")
    return d / "done.h5"


def daq_run(edit: Callable[[Any], None] | None = None) -> Setup:
    """The quick campaign's files and `done.h5`, a copy of the daq run file, edited by `edit`
    (given the open h5py file)."""

    def setup(d: Path) -> None:
        import h5py

        base(d)
        shutil.copyfile(daq_run_file(), d / "done.h5")
        if edit is not None:
            with h5py.File(d / "done.h5", "r+") as f:
                edit(f)

    return setup


def replace_text(key: str, text: str) -> Callable[[Any], None]:
    def edit(f: Any) -> None:
        del f[key]
        f[key] = text

    return edit


def recount(f: Any) -> None:
    text = f["campaign"][()].decode()
    doc = tomllib.loads(text)
    doc["postures"]["count"] = 3
    replace_text("campaign", tomli_w.dumps(doc))(f)


def cut(frac: float) -> Setup:
    def setup(d: Path) -> None:
        daq_run()(d)
        data = (d / "done.h5").read_bytes()
        (d / "done.h5").write_bytes(data[: int(len(data) * frac)])

    return setup


DAQ_RUNS: list[tuple[str, Setup, tuple[str, ...], str | None]] = [
    # name, setup, words of the message, known cause of a failure
    ("finished", daq_run(), ("done.h5", "finished"), None),
    (
        "campaign-removed",
        daq_run(lambda f: f.__delitem__("campaign")),
        ("done.h5", "/campaign"),
        None,
    ),
    (
        "campaign-not-TOML",
        daq_run(replace_text("campaign", "rig = = 1")),
        ("done.h5", "TOML"),
        None,
    ),
    ("campaign-gives-another-plan", daq_run(recount), ("done.h5", "/plan"), None),
    (
        "campaign-unknown-key",
        daq_run(replace_text("campaign", 'rig = "x"\nzzz = 1')),
        ("done.h5", "zzz"),
        None,
    ),
    (
        "source-not-daq-run",
        daq_run(lambda f: f.attrs.__setitem__("source", "x")),
        ("done.h5", "source"),
        None,
    ),
    (
        "plan-removed",
        daq_run(lambda f: f.__delitem__("plan")),
        ("done.h5", "/plan: missing: not a run file of daq run"),
        None,
    ),
    ("truncated-to-50%", cut(0.5), ("done.h5", "not a readable HDF5 file"), None),
]

DAQ_RUN_CASES = [
    Case(
        f"--resume-daq-run-{name}",
        "run",
        "run file",
        ("run", "--resume", "done.h5"),
        setup=s,
        says=says,
        env=tuple(FAST_HDF5_DEADLINE.items()),
        xfail=why,
    )
    for name, s, says, why in DAQ_RUNS
]

CASES: list[Case] = [
    *CHECK_MUTATIONS,
    *RUN_MUTATIONS,
    *CAMPAIGN_FILE_CASES,
    *POSTURE_CASES,
    *SET_CASES,
    *OTHER_ARGUMENTS,
    *OUTPUT_CASES,
    *RESUME_CASES,
    *MORE_CASES,
    *DAQ_RUN_CASES,
]


class ReachedTheRig(BaseException):
    """`daq run` got past validation, planning and the output checks."""


@pytest.mark.parametrize("case", params(CASES))
def test_hostile_campaign(case: Case, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """The case is refused, and `daq run` never gets as far as running the campaign."""
    import daq.campaign_run

    def execute(*args: object, **kw: object) -> None:
        raise ReachedTheRig(case.id)

    monkeypatch.setattr(daq.campaign_run, "execute", execute)
    check_case(case, tmp_path)


def test_a_good_quick_campaign_would_reach_the_rig(tmp_path: Path) -> None:
    """The guard above can fail: the unmutated base campaign gets to `execute`."""
    import daq.campaign_run

    def execute(*args: object, **kw: object) -> None:
        raise ReachedTheRig("base")

    base(tmp_path)
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(daq.campaign_run, "execute", execute)
        with pytest.raises(ReachedTheRig):
            run_in_process(["run", CAMP, "--out", "r.h5"], tmp_path)
    assert not (tmp_path / "r.h5").exists()
