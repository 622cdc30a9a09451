"""Hostile paths, arguments and pipes for every command: inputs and outputs that are FIFOs, device
nodes, directories, missing, too long, with control characters or not UTF-8, outputs that are one
of the command's inputs (the same path, via `./`, a symlink or a hard link) or each other,
existing files without --force, bad numbers and seeds, stdout on a closed pipe or a full device.

No command may replace a device node, a FIFO or one of its own inputs: every output check here
runs against a FIFO made in the case directory, /dev/null and /dev/full, which the writer refuses
before any work (`daq.safe_write.check_output`: a target that exists and is not a regular file is
refused whatever `--force` says); after each case /dev/null and /dev/full are checked to still be
character devices (`tests.test_hostile_kit.device_nodes_intact`).
"""

from __future__ import annotations

import json
import os
import stat
from collections.abc import Callable
from pathlib import Path

import pytest

from tests.test_hostile_kit import (  # hostile_base: the autouse fixture of the known files
    Case,
    check_case,
    hostile_base,  # noqa: F401
    params,
)

Setup = Callable[[Path], None]
LONG = "a" * 300
LIVE_PID = os.getppid()  # a process that outlives the test run and is not the command's own


def fifo(name: str) -> Setup:
    return lambda d: os.mkfifo(d / name)


def mkdir(name: str) -> Setup:
    return lambda d: (d / name).mkdir()


def symlink(name: str, target: str) -> Setup:
    return lambda d: os.symlink(target, d / name)


def hardlink(name: str, target: str) -> Setup:
    return lambda d: os.link(d / target, d / name)


def text(name: str, data: str) -> Setup:
    return lambda d: (d / name).write_text(data)


def both(*setups: Setup) -> Setup:
    def setup(d: Path) -> None:
        for s in setups:
            s(d)

    return setup


# -- inputs -------------------------------------------------------------------------------------

INPUT_SLOTS: dict[str, tuple[str, tuple[str, ...]]] = {
    # name: (command, argv with X where the hostile path goes)
    "model": ("synth", ("synth", "out.h5", "--model", "X")),
    "run": ("identify", ("identify", "X", "--json", "s.json", "--save")),
    "nominal": ("identify", ("identify", "run.h5", "--model", "X", "--out-model", "m.toml")),
    "inspected-run": ("inspect", ("inspect", "X")),
    "reported-run": ("report", ("report", "X", "--out", "rep")),
    "rig": ("probe", ("probe", "X", "--seconds", "0.05")),
    "served-rig": ("sim serve", ("sim", "serve", "X", "--endpoints", "ep.json")),
}

HOSTILE_INPUTS: list[tuple[str, str, Setup | None, tuple[str, ...]]] = [
    # name, path, setup, words of the message
    ("FIFO", "x", fifo("x"), ("FIFO",)),
    ("/dev/null", "/dev/null", None, ("device node",)),
    ("/dev/full", "/dev/full", None, ("device node",)),
    ("directory", "sub", mkdir("sub"), ("directory",)),
    ("missing", "nothere", None, ("no such file",)),
    ("missing-parent", "nodir/x", None, ("no such file",)),
    ("parent-is-a-file", "geo.toml/x", None, ("geo.toml/x",)),
    ("dangling-symlink", "x", symlink("x", "nothere"), ("no such file",)),
    ("symlink-loop", "x", symlink("x", "x"), ("x",)),
    ("symlink-to-a-FIFO", "x", both(fifo("f"), symlink("x", "f")), ("FIFO",)),
    ("newline-in-name", "a\nb", None, ("a\\nb",)),
    ("300-character-name", LONG, None, (LONG[:50],)),
    ("empty-name", "", None, ("empty",)),
]


def input_cases() -> list[Case]:
    cases = []
    for slot, (cmd, argv) in INPUT_SLOTS.items():
        for name, path, setup, says in HOSTILE_INPUTS:
            cases.append(
                Case(
                    f"{slot}-{name}",
                    cmd,
                    "path",
                    tuple(path if a == "X" else a for a in argv),
                    setup,
                    says=says,
                )
            )
    return cases


# -- outputs ------------------------------------------------------------------------------------

OUTPUT_SLOTS: dict[str, tuple[str, tuple[str, ...]]] = {
    "synth-OUT": ("synth", ("synth", "X", "--model", "geo.toml", "--postures", "3")),
    "out-model": ("identify", ("identify", "run.h5", "--out-model", "X")),
    "json": ("identify", ("identify", "run.h5", "--json", "X")),
    "endpoints": ("sim serve", ("sim", "serve", "rig.toml", "--endpoints", "X")),
}

HOSTILE_OUTPUTS: list[tuple[str, str, Setup | None, tuple[str, ...], bool]] = [
    # name, path, setup, words, also with --force
    ("FIFO", "x", fifo("x"), ("FIFO",), True),
    ("/dev/null", "/dev/null", None, ("device node",), True),
    ("/dev/full", "/dev/full", None, ("device node",), True),
    ("symlink-to-/dev/null", "x", symlink("x", "/dev/null"), ("device node",), True),
    ("symlink-to-a-FIFO", "x", both(fifo("f"), symlink("x", "f")), ("FIFO",), True),
    ("directory", "sub", mkdir("sub"), ("directory",), True),
    ("dot", ".", None, ("directory",), False),
    ("trailing-slash", "new/", None, ("directory",), False),
    ("missing-parent", "nodir/x", None, ("nodir",), False),
    ("parent-is-a-file", "geo.toml/x", None, ("geo.toml",), False),
    ("300-character-name", LONG, None, ("longer than",), False),
    ("newline-in-name", "a\nb", None, ("a\\nb", "control character"), False),
    ("existing-file-without-force", "old", text("old", "precious\n"), ("--force",), False),
]


def output_cases() -> list[Case]:
    cases = []
    for slot, (cmd, argv) in OUTPUT_SLOTS.items():
        for name, path, setup, says, with_force in HOSTILE_OUTPUTS:
            full = tuple(path if a == "X" else a for a in argv)
            cases.append(Case(f"{slot}-{name}", cmd, "path", full, setup, says=says))
            if with_force:
                cases.append(
                    Case(f"{slot}-{name}-with-force", cmd, "path", (*full, "--force"), setup)
                )
    return cases


# `daq report --out DIR`: a directory, so its own table (an existing directory is no error with
# --force); (name, DIR, setup, words, which: "both" without and with --force, "plain" without,
# "force" with it only)
REPORT_OUTPUTS: list[tuple[str, str, Setup | None, tuple[str, ...], str]] = [
    ("FIFO", "x", fifo("x"), ("FIFO", "expected a directory"), "both"),
    ("/dev/null", "/dev/null", None, ("device node",), "both"),
    ("/dev/full", "/dev/full", None, ("device node",), "both"),
    ("symlink-to-/dev/null", "x", symlink("x", "/dev/null"), ("device node",), "both"),
    ("symlink-to-a-FIFO", "x", both(fifo("f"), symlink("x", "f")), ("FIFO",), "both"),
    ("dangling-symlink", "x", symlink("x", "nothere"), ("symbolic link",), "both"),
    ("regular-file", "old", text("old", "precious\n"), ("regular file",), "both"),
    ("directory-without-force", "sub", mkdir("sub"), ("--force",), "plain"),
    ("dot-without-force", ".", None, ("--force",), "plain"),
    ("missing-parent", "nodir/x", None, ("nodir",), "plain"),
    ("parent-is-a-file", "geo.toml/x", None, ("geo.toml",), "plain"),
    ("300-character-name", LONG, None, ("longer than",), "plain"),
    ("newline-in-name", "a\nb", None, ("a\\nb", "control character"), "plain"),
    ("empty-name", "", None, ("empty",), "plain"),
    (
        "index.html-is-a-FIFO",
        "sub",
        both(mkdir("sub"), fifo("sub/index.html")),
        ("index.html", "FIFO"),
        "force",
    ),
    (
        "a-figure-is-a-directory",
        "sub",
        both(mkdir("sub"), mkdir("sub/cost.png")),
        ("cost.png", "directory"),
        "force",
    ),
    (
        "index.html-is-the-run-via-symlink",
        "sub",
        both(mkdir("sub"), symlink("sub/index.html", "../run.h5")),
        ("input",),
        "force",
    ),
    ("DIR-is-the-run", "run.h5", None, ("input",), "both"),
]


def report_output_cases() -> list[Case]:
    cases = []
    for name, path, setup, says, which in REPORT_OUTPUTS:
        argv = ("report", "run.h5", "--out", path, "--no-identify")
        if which in ("both", "plain"):
            cases.append(Case(f"out-{name}", "report", "path", argv, setup, says=says))
        if which in ("both", "force"):
            full = (*argv, "--force")
            cases.append(Case(f"out-{name}-with-force", "report", "path", full, setup, says=says))
    return cases


# an output that is one of the command's inputs: (name, command, argv, setup, words)
SAME_FILE: list[tuple[str, str, tuple[str, ...], Setup | None, tuple[str, ...]]] = [
    ("OUT-is-the-model", "synth", ("synth", "geo.toml", "--model", "geo.toml"), None, ()),
    (
        "OUT-is-the-model-with-force",
        "synth",
        ("synth", "geo.toml", "--model", "geo.toml", "--force"),
        None,
        ("input",),
    ),
    (
        "OUT-is-the-model-via-dot-slash",
        "synth",
        ("synth", "./geo.toml", "--model", "geo.toml", "--force"),
        None,
        ("input",),
    ),
    (
        "OUT-is-the-model-via-symlink",
        "synth",
        ("synth", "link.h5", "--model", "geo.toml", "--force"),
        symlink("link.h5", "geo.toml"),
        ("input",),
    ),
    (
        "OUT-is-the-model-via-hard-link",
        "synth",
        ("synth", "hard.h5", "--model", "geo.toml", "--force"),
        hardlink("hard.h5", "geo.toml"),
        ("input",),
    ),
    (
        "OUT-is-the-model-via-dot-dot",
        "synth",
        ("synth", "sub/../geo.toml", "--model", "geo.toml", "--force"),
        mkdir("sub"),
        ("input",),
    ),
    (
        "OUT-exists-a-previous-run",
        "synth",
        ("synth", "run.h5", "--model", "geo.toml"),
        None,
        ("--force",),
    ),
    (
        "out-model-is-the-run",
        "identify",
        ("identify", "run.h5", "--out-model", "run.h5"),
        None,
        (),
    ),
    (
        "out-model-is-the-run-with-force",
        "identify",
        ("identify", "run.h5", "--out-model", "run.h5", "--force"),
        None,
        ("input",),
    ),
    (
        "json-is-the-run-with-force",
        "identify",
        ("identify", "run.h5", "--json", "./run.h5", "--force", "--save"),
        None,
        ("input",),
    ),
    (
        "json-is-the-run-via-symlink",
        "identify",
        ("identify", "run.h5", "--json", "link.json", "--force"),
        symlink("link.json", "run.h5"),
        ("input",),
    ),
    (
        "out-model-is-the-nominal",
        "identify",
        ("identify", "run.h5", "--model", "geo.toml", "--out-model", "geo.toml"),
        None,
        ("input",),
    ),
    (
        "out-model-is-the-nominal-via-hard-link",
        "identify",
        ("identify", "run.h5", "--model", "geo.toml", "--out-model", "h.toml", "--force"),
        hardlink("h.toml", "geo.toml"),
        ("input",),
    ),
    (
        "json-and-out-model-the-same-new-file",
        "identify",
        ("identify", "run.h5", "--json", "x", "--out-model", "x"),
        None,
        ("same file",),
    ),
    (
        "json-and-out-model-the-same-via-symlink",
        "identify",
        ("identify", "run.h5", "--json", "x", "--out-model", "link"),
        symlink("link", "x"),
        ("same file",),
    ),
    (
        "json-and-out-model-the-same-existing-file",
        "identify",
        ("identify", "run.h5", "--json", "old", "--out-model", "./old", "--force"),
        text("old", "{}"),
        ("same file",),
    ),
    (
        "out-model-exists-not-a-geometry",
        "identify",
        ("identify", "run.h5", "--out-model", "notes.toml"),
        text("notes.toml", "# my notes\n"),
        ("--force",),
    ),
    (
        "json-exists-not-a-summary",
        "identify",
        ("identify", "run.h5", "--json", "data.json"),
        text("data.json", '{"precious": true}'),
        ("--force",),
    ),
    (
        "endpoints-is-the-rig-file",
        "sim serve",
        ("sim", "serve", "rig.toml", "--endpoints", "rig.toml"),
        None,
        (),
    ),
    (
        "endpoints-is-the-rig-file-with-force",
        "sim serve",
        ("sim", "serve", "rig.toml", "--endpoints", "./rig.toml", "--force"),
        None,
        ("input",),
    ),
    (
        "endpoints-is-the-rig-file-via-symlink",
        "sim serve",
        ("sim", "serve", "rig.toml", "--endpoints", "ep.json", "--force"),
        symlink("ep.json", "rig.toml"),
        ("input",),
    ),
    (
        "endpoints-is-the-rigs-geometry-with-force",
        "sim serve",
        ("sim", "serve", "rig.toml", "--endpoints", "geo.toml", "--force"),
        None,
        ("input",),
    ),
    (
        "endpoints-of-a-live-server",
        "sim serve",
        ("sim", "serve", "rig.toml", "--endpoints", "ep.json"),
        text(
            "ep.json",
            json.dumps({"can": {}, "serial": "x", "pid": LIVE_PID}),
        ),
        ("in use", str(LIVE_PID)),
    ),
    (
        "endpoints-of-a-live-server-with-force",
        "sim serve",
        ("sim", "serve", "rig.toml", "--endpoints", "ep.json", "--force"),
        text(
            "ep.json",
            json.dumps({"can": {}, "serial": "x", "pid": LIVE_PID}),
        ),
        ("in use",),
    ),
    (
        "pty-link-path-is-a-regular-file",
        "sim serve",
        ("sim", "serve", "rig.toml", "--endpoints", "ep.json"),
        text("ep.lvdt.pty", "precious\n"),
        ("ep.lvdt.pty",),
    ),
    (
        "pty-link-path-is-a-directory",
        "sim serve",
        ("sim", "serve", "rig.toml", "--endpoints", "ep.json", "--force"),
        mkdir("ep.lvdt.pty"),
        ("ep.lvdt.pty",),
    ),
    (
        "pty-link-path-is-a-FIFO",
        "sim serve",
        ("sim", "serve", "rig.toml", "--endpoints", "ep.json"),
        fifo("ep.lvdt.pty"),
        ("ep.lvdt.pty",),
    ),
    (
        "pty-link-path-is-the-rig-file",
        "sim serve",
        ("sim", "serve", "rig.toml", "--endpoints", "rig.json"),
        None,
        ("rig.lvdt.pty",),
    ),
]


def _pty_link_is_rig(d: Path) -> None:
    os.replace(d / "rig.toml", d / "rig.lvdt.pty")
    os.symlink("rig.lvdt.pty", d / "rig.toml")


def same_file_cases() -> list[Case]:
    cases = []
    for name, cmd, argv, setup, says in SAME_FILE:
        if name == "pty-link-path-is-the-rig-file":
            setup = _pty_link_is_rig
        cases.append(Case(name, cmd, "path", argv, setup, says=says))
    return cases


# -- file names that are not UTF-8 (a subprocess: argv as bytes) -------------------------------

BYTES_CASES = [
    Case(
        "run-name-not-UTF-8",
        "inspect",
        "path",
        ("inspect", b"r\xffn.h5"),
        says=("r\\udcffn.h5", "no such file"),
    ),
    Case(
        "run-name-not-UTF-8-with-newline",
        "identify",
        "path",
        ("identify", b"r\xff\nn.h5"),
        says=("r\\udcff\\nn.h5",),
    ),
    Case(
        "OUT-name-not-UTF-8",
        "synth",
        "path",
        ("synth", b"out\xff.h5", "--model", "geo.toml", "--postures", "3", "-q"),
        status=0,
        creates=(os.fsdecode(b"out\xff.h5"),),
    ),
    Case(
        "json-name-not-UTF-8",
        "identify",
        "path",
        ("identify", "run.h5", "--json", b"s\xff.json", "-q"),
        status=0,
        creates=(os.fsdecode(b"s\xff.json"),),
    ),
]


# -- arguments ----------------------------------------------------------------------------------

ARGUMENTS: list[tuple[str, str, tuple[str, ...], tuple[str, ...]]] = [
    ("no-arguments", "daq", (), ("COMMAND",)),
    ("unknown-command", "daq", ("bogus",), ("bogus",)),
    ("unknown-option", "daq", ("--bogus", "inspect", "run.h5"), ("--bogus",)),
    ("verbose-only", "daq", ("-v",), ("COMMAND",)),
    ("command-misspelt", "daq", ("identfy", "run.h5"), ("identfy",)),
    *(
        (f"--postures-{v}", "synth", ("synth", "o.h5", "--model", "geo.toml", "--postures", v), ())
        for v in ("0", "-1", str(10**9), "100001", "abc", "1.5", "")
    ),
    *(
        (f"--seed-{v}", "synth", ("synth", "o.h5", "--model", "geo.toml", "--seed", v), ("seed",))
        for v in ("-1", str(2**63), str(10**30), "abc", "1e3")
    ),
    ("--errors-bogus", "synth", ("synth", "o.h5", "--model", "geo.toml", "--errors", "x"), ()),
    ("no-model", "synth", ("synth", "o.h5"), ("--model",)),
    ("no-OUT", "synth", ("synth", "--model", "geo.toml"), ("OUT",)),
    ("unknown-option", "synth", ("synth", "o.h5", "--model", "geo.toml", "--bogus"), ()),
    *(
        (f"--holdout-{v}", "identify", ("identify", "run.h5", "--holdout", v), ("--holdout",))
        for v in ("nan", "inf", "-inf", "-0.1", "1", "abc", "1e400")
    ),
    *(
        (f"--seed-{v}", "identify", ("identify", "run.h5", "--seed", v), ("seed",))
        for v in ("-1", str(2**64), "abc")
    ),
    ("--method-bogus", "identify", ("identify", "run.h5", "--method", "x"), ("--method",)),
    ("--fix-unknown", "identify", ("identify", "run.h5", "--fix", "chain9.l"), ("chain9.l",)),
    ("--fix-no-match", "identify", ("identify", "run.h5", "--fix", "*.zz"), ("*.zz",)),
    ("--fix-everything", "identify", ("identify", "run.h5", "--fix", "*"), ()),
    ("--loss-bogus", "identify", ("identify", "run.h5", "--loss", "x"), ("--loss",)),
    ("--holdout-0.99", "identify", ("identify", "run.h5", "--holdout", "0.99"), ()),
    ("unknown-option", "identify", ("identify", "run.h5", "--bogus"), ("--bogus",)),
    ("no-run", "identify", ("identify",), ("RUN",)),
    ("no-run", "report", ("report", "--out", "rep"), ("RUN",)),
    ("no-out", "report", ("report", "run.h5"), ("--out",)),
    ("--holdout-nan", "report", ("report", "run.h5", "--out", "r", "--holdout", "nan"), ()),
    ("--seed-abc", "report", ("report", "run.h5", "--out", "r", "--seed", "abc"), ("seed",)),
    ("--method-bogus", "report", ("report", "run.h5", "--out", "r", "--method", "x"), ()),
    ("--fix-unknown", "report", ("report", "run.h5", "--out", "r", "--fix", "x.l"), ("x.l",)),
    ("--fix-everything", "report", ("report", "run.h5", "--out", "r", "--fix", "*"), ("*",)),
    ("--loss-bogus", "report", ("report", "run.h5", "--out", "r", "--loss", "x"), ("--loss",)),
    ("unknown-option", "report", ("report", "run.h5", "--out", "r", "--json"), ("--json",)),
    ("no-run", "inspect", ("inspect",), ("RUN",)),
    ("two-runs", "inspect", ("inspect", "run.h5", "run.h5"), ()),
    ("unknown-option", "inspect", ("inspect", "run.h5", "--json"), ("--json",)),
    *(
        (f"--seconds-{v}", "probe", ("probe", "rig.toml", "--seconds", v), ("--seconds",))
        for v in ("inf", "nan", "0", "-1", "3601", "abc", "1e-400")
    ),
    ("unknown-option", "probe", ("probe", "rig.toml", "--bogus"), ("--bogus",)),
    ("no-endpoints", "sim serve", ("sim", "serve", "rig.toml"), ("--endpoints",)),
    ("no-subcommand", "sim serve", ("sim",), ()),
    ("unknown-subcommand", "sim serve", ("sim", "bogus"), ("bogus",)),
]


def argument_cases() -> list[Case]:
    return [Case(n, cmd, "argument", argv, says=says) for n, cmd, argv, says in ARGUMENTS]


# -- pipes and stdout -----------------------------------------------------------------------------

PIPE_CASES = [
    Case("head-1", "identify", "pipe", ("identify", "run.h5"), status=0, stdout="head"),
    Case("reader-gone", "identify", "pipe", ("identify", "run.h5"), status=0, stdout="closed"),
    Case(
        "stdout-on-/dev/full",
        "identify",
        "pipe",
        ("identify", "run.h5"),
        stdout="devfull",
        says=("standard output", "No space left on device"),
    ),
    Case("head-1", "inspect", "pipe", ("inspect", "run.h5"), status=0, stdout="head"),
    Case("reader-gone", "inspect", "pipe", ("inspect", "run.h5"), status=0, stdout="closed"),
    Case(
        "stdout-on-/dev/full",
        "inspect",
        "pipe",
        ("inspect", "run.h5"),
        stdout="devfull",
        says=("standard output",),
    ),
    Case(
        "reader-gone",
        "synth",
        "pipe",
        ("synth", "out.h5", "--model", "geo.toml", "--postures", "3"),
        status=0,
        stdout="closed",
        creates=("out.h5",),
    ),
    Case(
        "stdout-on-/dev/full",
        "probe",
        "pipe",
        ("probe", "rig.toml", "--json", "--seconds", "0.05"),
        stdout="devfull",
        says=("standard output",),
    ),
]

CASES: list[Case] = [
    *input_cases(),
    *output_cases(),
    *report_output_cases(),
    *same_file_cases(),
    *BYTES_CASES,
    *argument_cases(),
    *PIPE_CASES,
]


@pytest.mark.parametrize("case", params(CASES))
def test_hostile_path_argument_or_pipe(case: Case, tmp_path: Path) -> None:
    check_case(case, tmp_path)


def test_every_writing_command_faces_every_node_and_its_inputs() -> None:
    """The output checks above cover each output of each command against a FIFO, /dev/null,
    /dev/full (with and without --force) and against the command's own inputs."""
    ids = {c.id for c in CASES}
    for slot, (cmd, _) in OUTPUT_SLOTS.items():
        for node in ("FIFO", "/dev/null", "/dev/full", "symlink-to-/dev/null"):
            for suffix in ("", "-with-force"):
                assert f"{cmd}/path/{slot}-{node}{suffix}".replace(" ", "-") in ids
    for node in ("FIFO", "/dev/null", "/dev/full", "symlink-to-/dev/null"):
        for suffix in ("", "-with-force"):
            assert f"report/path/out-{node}{suffix}" in ids
    for cmd in ("synth", "identify", "sim serve", "report"):
        assert any(c.command == cmd and "input" in c.says and "--force" in c.argv for c in CASES), (
            cmd
        )


def test_device_nodes_are_character_devices_before_the_corpus() -> None:
    for node in ("/dev/null", "/dev/full"):
        assert stat.S_ISCHR(os.stat(node).st_mode)
