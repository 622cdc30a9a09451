"""`[telemetry.mqtt]`: `daq run` published live on a real mosquitto broker that each test starts on
a free 127.0.0.1 port (its config in tmp_path, no system service), with an aiomqtt subscriber
that subscribes before the run starts. Runs are the quick campaign on the stepped clock.

Skipped, with the reason, only when the `mosquitto` binary is not installed; the TLS broker test
also needs `openssl` to make its certificates.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import aiomqtt
import h5py
import pytest

from tests.conftest import ROOT

MOSQUITTO = shutil.which("mosquitto") or shutil.which("mosquitto", path="/usr/sbin:/sbin")
OPENSSL = shutil.which("openssl")
PASSWD = shutil.which("mosquitto_passwd")
needs_broker = pytest.mark.skipif(
    MOSQUITTO is None, reason="mosquitto is not installed (apt-get install mosquitto)"
)

QUICK = ROOT / "examples" / "quick-campaign.toml"
PREFIX = "lab/hexa"
PASSWORD = "Zq7-telemetry-secret-91"
USER = "daq"


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class Broker:
    """A mosquitto on 127.0.0.1:`port`; `lines` are more of its configuration."""

    def __init__(self, d: Path, *, lines: tuple[str, ...] = (), port: int | None = None) -> None:
        self.d, self.port = d, port or free_port()
        self.conf = d / f"mosquitto-{self.port}.conf"
        self.conf.write_text(
            "\n".join(
                (
                    f"listener {self.port} 127.0.0.1",
                    "persistence false",
                    "max_queued_messages 100000",
                    "user root" if os.geteuid() == 0 else "",
                    *lines,
                    "" if any("allow_anonymous" in x for x in lines) else "allow_anonymous true",
                )
            )
            + "\n"
        )
        self.proc: subprocess.Popen[bytes] | None = None

    def start(self) -> Broker:
        assert MOSQUITTO is not None
        log = open(self.d / f"mosquitto-{self.port}.log", "ab")  # noqa: SIM115
        self.proc = subprocess.Popen([MOSQUITTO, "-c", str(self.conf)], stdout=log, stderr=log)
        log.close()
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                raise RuntimeError((self.d / f"mosquitto-{self.port}.log").read_text())
            with (
                contextlib.suppress(OSError),
                socket.create_connection(("127.0.0.1", self.port), timeout=0.2),
            ):
                return self
            time.sleep(0.02)
        raise RuntimeError("mosquitto did not listen")

    def kill(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.send_signal(signal.SIGKILL)
            self.proc.wait(5)
        self.proc = None


@pytest.fixture
def brokers(tmp_path: Path) -> Any:
    made: list[Broker] = []

    def make(**kw: Any) -> Broker:
        b = Broker(tmp_path, **kw)
        made.append(b)
        return b

    yield make
    for b in made:
        b.kill()


class Subscriber:
    """Every message on PREFIX/# (topic, JSON payload or None, retain flag, monotonic time),
    reconnecting when the broker goes away."""

    def __init__(self, port: int, **client: Any) -> None:
        self.port, self.client = port, client
        self.messages: list[tuple[str, Any, bool, float]] = []
        self.connects = 0
        self._task: asyncio.Task[None] | None = None

    async def __aenter__(self) -> Subscriber:
        self._task = asyncio.create_task(self._run())
        await self.until(lambda: self.connects > 0, 10)
        return self

    async def __aexit__(self, *exc: object) -> None:
        assert self._task is not None
        self._task.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await self._task

    async def _run(self) -> None:
        while True:
            try:
                async with aiomqtt.Client("127.0.0.1", self.port, **self.client) as c:
                    await c.subscribe(f"{PREFIX}/#", qos=1)
                    self.connects += 1
                    async for m in c.messages:
                        if str(m.topic).endswith("/cmd"):
                            continue  # the test's own commands
                        raw = bytes(m.payload)
                        doc = json.loads(raw) if raw else None
                        self.messages.append((str(m.topic), doc, m.retain, time.monotonic()))
            except aiomqtt.MqttError:
                await asyncio.sleep(0.05)

    def docs(self, name: str) -> list[Any]:
        return [doc for topic, doc, _, _ in self.messages if topic == f"{PREFIX}/{name}"]

    def states(self) -> list[str]:
        return [d["state"] for d in self.docs("state") if d]

    async def until(self, cond: Callable[[], bool], limit: float) -> None:
        deadline = time.monotonic() + limit
        while not cond():
            assert time.monotonic() < deadline, "waited in vain"
            await asyncio.sleep(0.02)


class Run:
    """`daq run` of the quick campaign on the stepped clock, its stderr read line by line."""

    def __init__(self, tmp_path: Path, port: int, count: int, *sets: str, **env: str) -> None:
        self.out = tmp_path / "r.h5"
        self.args = [
            sys.executable,
            "-m",
            "daq.cli",
            "run",
            str(QUICK),
            "--out",
            str(self.out),
            "--set",
            "rig.sim.speed=max",
            "--set",
            f"postures.count={count}",
            *[
                a
                for kv in (
                    "telemetry.mqtt.host=127.0.0.1",
                    f"telemetry.mqtt.port={port}",
                    f'telemetry.mqtt.prefix="{PREFIX}"',
                    *sets,
                )
                for a in ("--set", kv)
            ],
        ]
        self.env = {**os.environ, **env}
        self.cwd = tmp_path
        self.stderr: list[str] = []
        self.stdout = ""

    async def __aenter__(self) -> Run:
        self.proc = await asyncio.create_subprocess_exec(
            *self.args,
            cwd=self.cwd,
            env=self.env,
            stdout=asyncio.subprocess.PIPE,
            stderr=asyncio.subprocess.PIPE,
        )
        self._err = asyncio.create_task(self._read_stderr())
        return self

    async def _read_stderr(self) -> None:
        assert self.proc.stderr is not None
        async for line in self.proc.stderr:
            self.stderr.append(line.decode())

    async def posture_line(self, n: int, limit: float = 120) -> None:
        """Wait for the progress line of posture n on stderr."""
        deadline = time.monotonic() + limit
        while not any(line.startswith(f"posture {n} of ") for line in self.stderr):
            assert self.proc.returncode is None, self.stderr
            assert time.monotonic() < deadline, "waited in vain"
            await asyncio.sleep(0.02)

    async def end(self, limit: float = 240) -> int:
        assert self.proc.stdout is not None
        out = await asyncio.wait_for(self.proc.stdout.read(), limit)
        await asyncio.wait_for(self._err, limit)
        self.stdout = out.decode()
        return await self.proc.wait()

    async def __aexit__(self, *exc: object) -> None:
        if self.proc.returncode is None:
            self.proc.kill()
            await self.proc.wait()

    def events(self) -> list[tuple[str, str, str]]:
        with h5py.File(self.out, "r") as f:
            e = f["events"]
            return [
                (k.decode(), s.decode(), d.decode())
                for k, s, d in zip(e["kind"][()], e["source"][()], e["detail"][()], strict=True)
            ]


def password_file(d: Path) -> str:
    assert PASSWD is not None
    path = d / "passwords"
    subprocess.run([PASSWD, "-c", "-b", str(path), USER, PASSWORD], check=True)
    return f"password_file {path}"


def assert_no_password(run: Run) -> None:
    secret = PASSWORD.encode()
    assert secret not in run.out.read_bytes()
    assert PASSWORD not in run.stdout and PASSWORD not in "".join(run.stderr)
    with h5py.File(run.out, "r") as f:
        campaign = f["campaign"][()].decode()
    assert 'password_env = "HEXDAQ_TEST_MQTT_PASSWORD"' in campaign


def test_the_outbox_drops_the_oldest_and_never_the_state() -> None:
    """A full queue drops its oldest message (not the one on its way) and counts it; retained
    messages are kept apart, the latest of a topic only, due again after a connection; a
    deletion (empty retained) is sent once; messages leave in the order they were put."""
    from daq.telemetry.link import parse_command
    from daq.telemetry.outbox import Outbox

    box = Outbox(2)
    box.put("s", b"running", retain=True)
    for i in range(4):
        box.put("p", str(i).encode())
    box.put("r", b"", retain=True)
    assert (box.dropped, box.take_dropped(), box.take_dropped()) == (2, 2, 0)
    sent = []
    while (m := box.next()) is not None:
        sent.append(m.payload)
        box.sent(m)
    assert sent == [b"running", b"2", b"3", b""]
    box.connected()  # the state is due again, the deletion is not
    m = box.next()
    assert m is not None and m.payload == b"running"
    box.sent(m)
    assert box.next() is None
    box.put("p", b"4")
    box.put("p", b"5")
    box.inflight = box._queue[0]
    box.put("p", b"6")  # full: "5" goes, not "4" on its way
    assert [m.payload for m in box._queue] == [b"4", b"6"] and box.dropped == 3
    assert [parse_command(p) for p in (b"pause", b' {"command": "Resume"}', b"ABORT\n")] == [
        "pause",
        "resume",
        "abort",
    ]
    assert [parse_command(p) for p in (b"reboot", b"\xff", b"[1]", b'{"command": 1}')] == [None] * 4


@needs_broker
async def test_a_run_publishes_state_postures_progress_faults_and_table_i(
    tmp_path: Path, brokers: Any
) -> None:
    """The retained state from running to complete, one summary and one progress per posture
    with the run file's values, the start and stop events, Table I as saved in the run file;
    a command on <prefix>/cmd is ignored (commands off); the password is nowhere."""
    broker = brokers(lines=("allow_anonymous false", password_file(tmp_path))).start()
    auth = {"username": USER, "password": PASSWORD}
    n = 16
    async with Subscriber(broker.port, **auth) as sub:
        run = Run(
            tmp_path,
            broker.port,
            n,
            f'telemetry.mqtt.user="{USER}"',
            'telemetry.mqtt.password_env="HEXDAQ_TEST_MQTT_PASSWORD"',
            HEXDAQ_TEST_MQTT_PASSWORD=PASSWORD,
        )
        async with run:
            await sub.until(lambda: len(sub.docs("posture")) >= 1, 120)
            async with aiomqtt.Client("127.0.0.1", broker.port, **auth) as pub:
                await pub.publish(f"{PREFIX}/cmd", b"pause", qos=1)
                await pub.publish(f"{PREFIX}/cmd", b"abort", qos=1)
            status = await run.end()
        assert status == 0, run.stderr
        await sub.until(lambda: "complete" in sub.states(), 10)
    # a subscriber after the run gets the retained state and result
    async with Subscriber(broker.port, **auth) as late:
        await late.until(lambda: len(late.docs("result")) == 1 and late.docs("state"), 10)
    assert [r for _, _, r, _ in late.messages] == [True, True]

    states = sub.states()
    assert states[0] == "running" and states[-1] == "complete" and "paused" not in states
    final = sub.docs("state")[-1]
    assert (final["posture"], final["of"], final["exit_status"]) == (n, n, 0)
    assert late.docs("state") == [final]

    postures = sub.docs("posture")
    assert [p["number"] for p in postures] == list(range(1, n + 1))
    with h5py.File(run.out, "r") as f:
        rows = {k: f["postures"][k][()] for k in ("plan_index", "lvdt", "phi", "valid")}
        saved = json.loads(f["calibration/001/summary"][()])
    assert [p["index"] for p in postures] == rows["plan_index"].tolist()
    assert [p["mean"]["lvdt"] for p in postures] == rows["lvdt"].tolist()
    assert [p["mean"]["phi"] for p in postures] == rows["phi"].tolist()
    assert [p["valid"] for p in postures] == rows["valid"].tolist()
    assert all(p["quality"] == "ok" and len(p["mean"]["joints"]) == 6 for p in postures)

    progress = sub.docs("progress")
    assert [p["posture"] for p in progress] == list(range(1, n + 1))
    assert all(p["of"] == n and p["dropped"] == 0 for p in progress)
    assert progress[0]["eta_s"] > 0 and progress[-1]["eta_s"] == 0

    kinds = [e["kind"] for e in sub.docs("event")]
    assert kinds[0] == "start" and kinds[-1] == "stop"
    assert sub.docs("fault") == []  # this run had none; the run file agrees:
    assert not [e for e in run.events() if "." in e[1] or e[0] == "fault"]

    result = late.docs("result")[0]
    assert result["calibration"] == "001" and result["n_postures"] == n
    for key in ("rms_before", "rms_after", "mean_after", "ci95_after"):
        assert result["identification"][key] == saved[key]
    assert result["holdout"] is None

    # commands are off: the pause and abort published above did nothing
    assert not [e for e in run.events() if e[1] == "remote" or "command" in e[2]]
    assert_no_password(run)


@needs_broker
async def test_a_broker_killed_mid_run_costs_messages_not_the_run(
    tmp_path: Path, brokers: Any
) -> None:
    """The broker SIGKILLed after posture 2 and restarted on the same port after posture 5: the
    run completes with every posture, the messages the 3-message queue could not hold are counted
    in telemetry events of the run file, and postures after the restart are published live."""
    broker = brokers().start()
    # 15 postures after the restart: longer than the client's backoff (0.5, 1, 2, 4 s) can make
    # it wait after a few seconds down, however fast the stepped clock runs
    n = 20
    async with Subscriber(broker.port) as sub:
        run = Run(tmp_path, broker.port, n, "telemetry.mqtt.queue=3", "identify.enabled=false")
        async with run:
            await run.posture_line(2)
            broker.kill()
            await run.posture_line(5)
            broker.start()
            restarted = time.monotonic()
            status = await run.end()
        assert status == 0, "".join(run.stderr)
        await sub.until(lambda: "complete" in sub.states(), 15)
    with h5py.File(run.out, "r") as f:
        assert f["postures/valid"][()].tolist() == [True] * n
    drops = [d for k, s, d in run.events() if (k, s) == ("telemetry", "mqtt")]
    counts = [
        re.fullmatch(r"(\d+) messages dropped \(queue of 3 full\), (\d+) in all", d) for d in drops
    ]
    assert drops and all(counts), drops
    total = sum(int(m.group(1)) for m in counts if m)
    assert total == int(counts[-1].group(2)) > 0  # type: ignore[union-attr]
    live = [
        (doc["number"], t)
        for topic, doc, _, t in sub.messages
        if topic.endswith("/posture") and t > restarted
    ]
    assert live and max(k for k, _ in live) == n
    warnings = [line for line in run.stderr if line.startswith("WARNING daq.telemetry")]
    assert any("lost the connection" in w for w in warnings), run.stderr
    print(
        f"dropped {total}; first posture message {live[0][1] - restarted:.2f} s after the "
        f"restart (posture {live[0][0]}); posture messages received {len(sub.docs('posture'))}"
    )


def tls_files(d: Path) -> tuple[Path, Path, Path]:
    """A self-signed CA and a server certificate for 127.0.0.1 signed by it."""
    assert OPENSSL is not None

    def ssl(*args: str) -> None:
        subprocess.run([OPENSSL, *args], check=True, capture_output=True, cwd=d)

    ssl(
        "req",
        "-x509",
        "-newkey",
        "rsa:2048",
        "-nodes",
        "-keyout",
        "ca.key",
        "-out",
        "ca.pem",
        "-days",
        "2",
        "-subj",
        "/CN=hexdaq test CA",
    )
    ssl(
        "req",
        "-newkey",
        "rsa:2048",
        "-nodes",
        "-keyout",
        "server.key",
        "-out",
        "server.csr",
        "-subj",
        "/CN=127.0.0.1",
    )
    (d / "ext.cnf").write_text("subjectAltName=IP:127.0.0.1\n")
    ssl(
        "x509",
        "-req",
        "-in",
        "server.csr",
        "-CA",
        "ca.pem",
        "-CAkey",
        "ca.key",
        "-CAcreateserial",
        "-out",
        "server.pem",
        "-days",
        "2",
        "-extfile",
        "ext.cnf",
    )
    return d / "ca.pem", d / "server.pem", d / "server.key"


@needs_broker
@pytest.mark.skipif(OPENSSL is None, reason="openssl is not installed (for the certificates)")
async def test_remote_pause_resume_abort_over_tls(tmp_path: Path, brokers: Any) -> None:
    """Over a TLS listener with a self-signed CA, commands enabled: `pause` holds the run
    (state paused, no posture published while held), `resume` lets it go on, `abort` stops it
    with exit 3 and one error line, the run file stopped, its events telling each command."""
    import ssl as ssl_module

    ca, cert, key = tls_files(tmp_path)
    broker = brokers(lines=(f"cafile {ca}", f"certfile {cert}", f"keyfile {key}")).start()
    tls = ssl_module.create_default_context(cafile=str(ca))
    async with Subscriber(broker.port, tls_context=tls) as sub:
        run = Run(
            tmp_path,
            broker.port,
            12,
            "telemetry.mqtt.tls=true",
            f'telemetry.mqtt.ca_file="{ca}"',
            "telemetry.mqtt.commands=true",
            "identify.enabled=false",
        )
        async with run, aiomqtt.Client("127.0.0.1", broker.port, tls_context=tls) as pub:
            await sub.until(lambda: len(sub.docs("posture")) >= 1, 120)
            await pub.publish(f"{PREFIX}/cmd", b"pause", qos=1)
            await sub.until(lambda: sub.states()[-1] == "paused", 60)
            held = len(sub.docs("posture"))
            await asyncio.sleep(1.0)
            assert len(sub.docs("posture")) == held
            await pub.publish(f"{PREFIX}/cmd", json.dumps({"command": "resume"}).encode(), qos=1)
            await sub.until(lambda: len(sub.docs("posture")) > held, 60)
            await pub.publish(f"{PREFIX}/cmd", b"abort", qos=1)
            status = await run.end()
        await sub.until(lambda: sub.states()[-1] == "stopped", 10)
    assert status == 3
    errors = [line for line in run.stderr if line.startswith("daq: error:")]
    assert len(errors) == 1 and "remote command" in errors[0]
    assert sub.docs("state")[-1]["exit_status"] == 3
    assert sub.states()[-3:] == ["paused", "running", "stopped"]
    events = run.events()
    remote = [(k, d) for k, s, d in events if s == "remote"]
    assert [k for k, _ in remote] == ["pause", "resume", "abort"]
    notes = [d for k, s, d in events if (k, s) == ("telemetry", "mqtt")]
    assert notes == [f"remote command {w} received" for w in ("pause", "resume", "abort")]
    with h5py.File(run.out, "r") as f:
        assert f.attrs["state"] == "stopped"
        assert held < len(f["postures/valid"]) == len(sub.docs("posture")) < 12


@needs_broker
async def test_a_wrong_password_is_one_warning_and_the_run_completes(
    tmp_path: Path, brokers: Any
) -> None:
    """The broker refuses the credentials: one warning line, the campaign completes, the (wrong)
    password nowhere in the output or the run file."""
    broker = brokers(lines=("allow_anonymous false", password_file(tmp_path))).start()
    wrong = "not-" + PASSWORD[::-1]
    run = Run(
        tmp_path,
        broker.port,
        3,
        f'telemetry.mqtt.user="{USER}"',
        'telemetry.mqtt.password_env="HEXDAQ_TEST_MQTT_PASSWORD"',
        "identify.enabled=false",
        HEXDAQ_TEST_MQTT_PASSWORD=wrong,
    )
    async with run:
        status = await run.end()
    assert status == 0, run.stderr
    warnings = [line for line in run.stderr if "WARNING" in line]
    assert len(warnings) == 1 and "cannot connect" in warnings[0], run.stderr
    with h5py.File(run.out, "r") as f:
        assert f.attrs["state"] == "complete" and len(f["postures/valid"]) == 3
    blob = run.out.read_bytes()
    assert wrong.encode() not in blob and wrong not in run.stdout + "".join(run.stderr)


def test_tls_config_with_a_ca_file_and_refusals(tmp_path: Path) -> None:
    """A CA file (relative to the campaign) gives a verifying TLS context; a missing CA file, a
    file that is no certificate and an unset password variable are refused by `daq run` with
    exit 2, one line naming the key, and no run file."""
    import ssl

    from daq.campaign import load_campaign
    from daq.overrides import parse_override
    from daq.telemetry.config import mqtt_settings
    from tests.test_hostile_kit import run_in_process

    shutil.copy(ROOT / "examples" / "quick-rig.toml", tmp_path)
    shutil.copy(ROOT / "examples" / "hexaslide.toml", tmp_path)
    camp = tmp_path / "camp.toml"
    camp.write_text(QUICK.read_text() + '\n[telemetry.mqtt]\nhost = "127.0.0.1"\ntls = true\n')
    pem = Path(ssl.get_default_verify_paths().cafile or "")
    if not pem.is_file() and OPENSSL is not None:
        (tmp_path / "certs").mkdir()
        pem = tls_files(tmp_path / "certs")[0]
    if not pem.is_file():
        pytest.skip("no CA certificate to try (no system CA bundle, no openssl)")
    shutil.copy(pem, tmp_path / "ca.pem")
    c = load_campaign(camp, [parse_override('telemetry.mqtt.ca_file="ca.pem"')])
    settings = mqtt_settings(c, {})
    assert settings is not None and settings.port == 8883
    assert settings.tls is not None and settings.tls.check_hostname
    assert settings.tls.get_ca_certs()  # the CA file's certificates were loaded

    def refused(*sets: str) -> str:
        args = [a for kv in sets for a in ("--set", kv)]
        r = run_in_process(["run", "camp.toml", "--out", "r.h5", *args], tmp_path)
        assert r.status == 2 and r.out == "", r
        lines = r.err.splitlines()
        assert len(lines) == 1 and lines[0].startswith("daq: error: "), r.err
        assert not (tmp_path / "r.h5").exists()
        return lines[0]

    line = refused('telemetry.mqtt.ca_file="missing.pem"')
    assert "missing.pem: telemetry.mqtt.ca_file: no such file" in line
    line = refused('telemetry.mqtt.ca_file="camp.toml"')
    assert "telemetry.mqtt.ca_file: is not a PEM CA certificate" in line
    line = refused('telemetry.mqtt.user="u"', 'telemetry.mqtt.password_env="HEXDAQ_UNSET"')
    assert "telemetry.mqtt.password_env: HEXDAQ_UNSET is not set in the environment" in line
