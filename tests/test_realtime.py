"""The real-time processes over real zenoh sessions on loopback (no mocks).

Each test starts the relay (the setup's hub), slave and master as child processes on a free
port, drives or observes them through its own zenoh client session, and stops them with
SIGINT; it waits on events (statuses, samples) with timeouts, never on fixed sleeps.
"""

from __future__ import annotations

import json
import math
import os
import re
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from channel.control import MasterState, MasterStatus, SlaveStatus, record_decoder
from channel.messages import LatestReceiver
from channel.security import Role, Security, create_credentials
from channel.transport import (
    StreamPublisher,
    TransportConfig,
    declare_teleop_publisher,
    open_session,
    subscribe_latest,
    subscribe_samples,
    wait_for_subscribers,
)
from channel.wire import Kind, decode_vehicle_state
from core.modes import Failsafe, Feedback

pytestmark = pytest.mark.realtime  # a tier: `make test-fast` leaves it out

QT = [sys.executable, "-m", "quadteleop"]
PROGRESS = re.compile(r"quadteleop: replay: [0-9]+ s of ")  # the progress, not the verdict


def assert_ran(rt: subprocess.CompletedProcess[str]) -> None:
    """`run` finished: 0, or 3 when a loaded machine's master fell behind (skipped over 5 % of
    its ticks; the run's figures are still judged by the caller)."""
    ok = rt.returncode == 0 or (rt.returncode == 3 and "fell behind" in rt.stderr)
    assert ok, rt.stderr


ENV = {**os.environ, "PYTHONUNBUFFERED": "1", "MPLBACKEND": "Agg"}


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def free_ports(n: int) -> list[int]:
    """`n` distinct free ports (each held while the next is drawn: never the same twice)."""
    held = []
    try:
        for _ in range(n):
            s = socket.socket()
            s.bind(("127.0.0.1", 0))
            held.append(s)
        return [s.getsockname()[1] for s in held]
    finally:
        for s in held:
            s.close()


class Stack:
    """Child processes of one setup; stopped with SIGINT, killed only if they hang."""

    def __init__(self, tmp: Path) -> None:
        self.port = free_port()
        self.endpoint = f"tcp/127.0.0.1:{self.port}"
        self.procs: dict[str, subprocess.Popen] = {}
        self.tmp = tmp

    def start(self, name: str, *args: str) -> subprocess.Popen:
        err = open(self.tmp / f"{name}.err", "w")
        p = subprocess.Popen([*QT, *args], env=ENV, stdout=subprocess.PIPE, stderr=err, text=True)
        self.procs[name] = p
        return p

    def relay(self, profile: str = "none", *extra: str) -> None:
        self.start("channel", "channel", "--channel", profile, "--listen", self.endpoint, *extra)

    def slave(self, *extra: str) -> None:
        self.start("slave", "slave", "--connect", self.endpoint, *extra)

    def master(self, *extra: str) -> None:
        self.start("master", "master", "--connect", self.endpoint, *extra)

    def stderr(self, name: str) -> str:
        return (self.tmp / f"{name}.err").read_text()

    def stop(self, timeout: float = 5.0) -> dict[str, float]:
        """SIGINT to all; the time each took to exit."""
        t0 = time.monotonic()
        for p in self.procs.values():
            if p.poll() is None:
                p.send_signal(signal.SIGINT)
        took = {}
        for name, p in self.procs.items():
            try:
                p.wait(timeout=max(0.1, timeout - (time.monotonic() - t0)))
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
                took[name] = math.inf
                continue
            took[name] = time.monotonic() - t0
        return took

    def client(self) -> TransportConfig:
        return TransportConfig(connect=(self.endpoint,))


@pytest.fixture
def stack(tmp_path):
    s = Stack(tmp_path)
    yield s
    s.stop()


def test_processes_start_exchange_and_stop_without_hanging(stack):
    stack.relay("none")
    stack.slave()
    stack.master("--device", "stylus")
    cfg = stack.client()
    with open_session(cfg) as session:
        k = cfg.keys
        state = subscribe_latest(session, k.slave_state, decode_vehicle_state)
        mstat = subscribe_latest(session, k.master_status, record_decoder((MasterStatus,)))
        hand = StreamPublisher(declare_teleop_publisher(session, k.master_hand))
        assert mstat.wait_for(lambda m: m.body.receptions > 50, timeout_s=20.0), stack.stderr(
            "master"
        ) + stack.stderr("slave")
        assert state.wait(timeout_s=10.0)
        x0 = state.get().body.p_world_m
        # Push the stylus north for 1.5 s of hand targets at 100 Hz: the vehicle must follow.
        for _ in range(150):
            hand.put_vec3(Kind.HAND_TARGET, (0.05, 0.0, 0.0))
            time.sleep(0.01)
        assert state.wait_for(lambda m: m.body.p_world_m[0] > x0[0] + 0.2, timeout_s=5.0)
        status = mstat.get().body
        assert status.y_received > 100 and status.q_sent > 100
        assert status.round_trip.count > 100
    took = stack.stop()
    assert all(t < 2.0 for t in took.values()), took
    assert all(p.returncode == 0 for p in stack.procs.values())


def test_relay_realises_the_profile_delay_and_loss(stack):
    stack.relay("paper-35ms")
    cfg = stack.client()
    with open_session(cfg) as session:
        k = cfg.keys
        rx = LatestReceiver()
        out = subscribe_samples(session, k.relay_q, Kind.MASTER_Q, rx)
        pub = declare_teleop_publisher(session, k.master_q)
        assert wait_for_subscribers(pub, 20.0), stack.stderr("channel")
        sp = StreamPublisher(pub)
        n = 2500
        t_next = time.monotonic()
        for _ in range(n):  # 500 Hz for 5 s
            sp.put_vec3(Kind.MASTER_Q, (0.01, 0.0, 0.0))
            t_next += 0.002
            time.sleep(max(0.0, t_next - time.monotonic()))
        out.wait_received(int(0.35 * n), timeout_s=5.0)
        time.sleep(0.1)  # the last deliveries are at most 50 ms behind
        d = rx.delay_stats()
        # Loopback adds ~0.1-2 ms and the timer a few hundred microseconds; this shared
        # machine stalls now and then, so neither the maximum nor a tight std is asserted.
        assert 33.0 < 1e3 * d.mean_s < 40.0
        assert 19.5 < 1e3 * d.min_s
        assert 5.0 < 1e3 * d.std_s < 11.0
        loss = 1.0 - out.received / n
        assert loss == pytest.approx(0.5962, abs=0.04)


def _hop_scenario(tmp: Path) -> Path:
    path = tmp / "hop.toml"
    path.write_text(
        'name = "hop"\nduration_max_s = 40.0\nstart = [0.0, 0.0, -1.0]\n'
        'channel = "paper-35ms"\n[[pads]]\nname = "pad"\ncentre = [0.8, 0.0]\n'
    )
    return path


def test_a_recorded_operator_completes_the_task_in_real_time(tmp_path):
    scn = _hop_scenario(tmp_path)
    rec = tmp_path / "hop.csv"
    vt = subprocess.run(
        [*QT, "sim", "teleop", "--scenario", str(scn), "--record", str(rec), "--json"],
        capture_output=True,
        text=True,
        timeout=600,
        env=ENV,
    )
    assert vt.returncode == 0, vt.stderr
    virtual = json.loads(vt.stdout)
    assert virtual["task_completed"]
    session = tmp_path / "hop.mcap"
    rt = subprocess.run(
        [
            *QT,
            "run",
            "--headless",
            "--replay",
            str(rec),
            "--zenoh-port",
            str(free_port()),
            "--record-mcap",
            str(session),
        ],  # fmt: skip
        capture_output=True,
        text=True,
        timeout=600,
        env=ENV,
    )
    assert_ran(rt)
    # a headless replay says how far it is, every 5 s
    progress = [line for line in rt.stderr.splitlines() if PROGRESS.search(line)]
    assert len(progress) >= 2 and " of 13 s, " in progress[-1], rt.stderr  # a 13 s hop
    real = json.loads(rt.stdout)
    assert real["task_completed"], real
    assert real["goals_reached"] == virtual["goals_reached"]
    assert real["task_time_s"] == pytest.approx(virtual["task_time_s"], abs=1.5)
    assert real["channel"] == "paper-35ms"
    assert real["loss_rate"] == pytest.approx(0.5962, abs=0.06)
    assert real["reservoir_min_J"] >= 0.0
    assert real["rms_tracking_error_m"] < 0.02
    _check_the_session_recording(session, virtual, tmp_path)


def _check_the_session_recording(session: Path, virtual: dict, tmp: Path) -> None:
    """The run's MCAP recording: every stream, read by the `mcap` reader; its operator
    replays to the same goals; its report gives the channel's delay as the q stage."""
    from jsonschema import Draft202012Validator
    from mcap.reader import make_reader

    with open(session, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        # what Foxglove needs to plot it: json messages valid against their jsonschema
        validators: dict[int, Draft202012Validator] = {}
        for schema, channel, message in reader.iter_messages():
            assert schema is not None and schema.encoding == "jsonschema"
            assert channel.message_encoding == "json"
            if schema.id not in validators:
                doc = json.loads(schema.data)
                Draft202012Validator.check_schema(doc)
                validators[schema.id] = Draft202012Validator(doc)
            validators[schema.id].validate(json.loads(message.data))
    assert summary is not None and summary.statistics is not None
    counts = {
        summary.channels[cid].topic: n
        for cid, n in summary.statistics.channel_message_counts.items()
    }
    for topic in ("master/q", "relay/q", "slave/y", "relay/y", "slave/state", "master/state",
                  "master/status", "slave/status", "channel/stats", "slave/echo"):  # fmt: skip
        assert counts.get(f"/{topic}", 0) > 0, (topic, counts)
    assert counts["/master/q"] > 400 * 12  # q at 500 Hz for the 13 s hop
    replay = subprocess.run(
        [*QT, "replay", str(session), "--json"], capture_output=True, text=True, timeout=600
    )
    assert replay.returncode == 0, replay.stderr
    again = json.loads(replay.stdout)
    assert again["goals_reached"] == virtual["goals_reached"] and again["task_completed"]
    assert again["channel"] == "paper-35ms"
    report = subprocess.run(
        [*QT, "report", str(session), "--out", str(tmp / "report"), "--json"],
        capture_output=True, text=True, timeout=600,
    )  # fmt: skip
    assert report.returncode == 0, report.stderr
    got = json.loads(report.stdout)
    assert got["goals_reached"] == virtual["goals_reached"]
    assert got["motions_from"] == "q"  # the master replayed: no hand targets, q's motions
    q_stage = got["latency_ms"]["q to slave"]
    # the channel's 20-50 ms (and the next sample through, when the first was lost)
    assert 25.0 <= q_stage["median_ms"] <= 60.0 and q_stage["p10_ms"] >= 20.0, q_stage
    assert len(list((tmp / "report").glob("*.png"))) == 4
    # Replayed in real time, the session known by its MCAP magic alone (no suffix): the master
    # gets the operator as `run` read it, not a file it cannot parse.
    bare = tmp / "hop-session"
    bare.write_bytes(session.read_bytes())
    rt = subprocess.run(
        [*QT, "run", "--headless", "--replay", str(bare), "--zenoh-port", str(free_port())],
        capture_output=True, text=True, timeout=600, env=ENV,
    )  # fmt: skip
    assert_ran(rt)
    progress = [line for line in rt.stderr.splitlines() if PROGRESS.search(line)]
    assert progress and " of 13 s, " in progress[-1], rt.stderr
    assert json.loads(rt.stdout)["goals_reached"] == virtual["goals_reached"]


def test_a_killed_master_leaves_the_slave_hovering_then_landing(stack):
    stack.relay("none")
    stack.slave("--hover-after", "0.5", "--land-after", "2.5")
    stack.master("--device", "stylus")
    cfg = stack.client()
    with open_session(cfg) as session:
        k = cfg.keys
        state = subscribe_latest(session, k.slave_state, decode_vehicle_state)
        sstat = subscribe_latest(session, k.slave_status, record_decoder((SlaveStatus,)))
        hand = StreamPublisher(declare_teleop_publisher(session, k.master_hand))
        assert sstat.wait_for(lambda m: m.body.q_received > 50, timeout_s=20.0)
        for _ in range(100):  # fly east at about 0.4 m/s
            hand.put_vec3(Kind.HAND_TARGET, (0.0, 0.05, 0.0))
            time.sleep(0.01)
        assert state.wait_for(lambda m: m.body.v_world_mps[1] > 0.2, timeout_s=5.0)
        stack.procs["master"].send_signal(signal.SIGKILL)
        t_kill = time.monotonic()
        # It must not fly away on the last sample held: hover ...
        assert state.wait_for(lambda m: m.body.failsafe == Failsafe.HOVER, timeout_s=3.0)
        assert time.monotonic() - t_kill > 0.4
        assert state.wait_for(
            lambda m: (
                m.body.failsafe == Failsafe.HOVER and math.hypot(*m.body.v_world_mps[:2]) < 0.05
            ),
            timeout_s=3.0,
        )
        # ... then land.
        assert state.wait_for(lambda m: m.body.failsafe == Failsafe.LAND, timeout_s=5.0)
        assert state.wait_for(lambda m: m.body.p_world_m[2] > -0.02, timeout_s=10.0)
        # A fresh master: the slave resumes.
        stack.master("--device", "stylus")
        assert state.wait_for(lambda m: m.body.failsafe == Failsafe.NOMINAL, timeout_s=20.0)


def test_bad_endpoint_and_missing_device_are_one_line_errors(tmp_path):
    for args, needle in (
        (["master", "--connect", "tcp/127.0.0.1:notaport"], "notaport"),
        (["slave", "--connect", "carrier-pigeon/x"], "carrier-pigeon"),
        (["channel", "--channel", "nope", "--listen", "tcp/127.0.0.1:1"], "nope"),
    ):
        r = subprocess.run([*QT, *args], capture_output=True, text=True, timeout=60, env=ENV)
        assert r.returncode == 2, (args, r.stderr)
        assert "Traceback" not in r.stderr
        assert needle in r.stderr.strip().splitlines()[-1]
    # The device is opened once the network is up (issue 9): give the master its hub.
    port = free_port()
    with open_session(TransportConfig(listen=(f"tcp/127.0.0.1:{port}",))):
        args = ["master", "--device", "omega3", "--connect", f"tcp/127.0.0.1:{port}"]
        r = subprocess.run([*QT, *args], capture_output=True, text=True, timeout=60, env=ENV)
        needle = "omega3"
        assert r.returncode == 2, (args, r.stderr)
        assert "Traceback" not in r.stderr
        assert needle in r.stderr.strip().splitlines()[-1]


def _wait_http(url: str, timeout_s: float) -> bool:
    import urllib.error
    import urllib.request

    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        try:
            with urllib.request.urlopen(url, timeout=1.0) as r:
                if r.status == 200:
                    return True
        except urllib.error.HTTPError as e:
            if e.code == 403:  # serving, and refusing a request without the UI's token
                return True
            time.sleep(0.2)
        except OSError:
            time.sleep(0.2)
    return False


def _children_of(pid: int) -> list[int]:
    out = subprocess.run(
        ["ps", "-o", "pid=", "--ppid", str(pid)], capture_output=True, text=True
    ).stdout
    return [int(p) for p in out.split()]


def test_quadteleop_run_serves_the_ui_and_stops_everything_on_ctrl_c(tmp_path):
    zport, uport = free_ports(2)
    auth = create_credentials(tmp_path / "auth")
    launcher = subprocess.Popen(
        [
            *QT,
            "run",
            "--zenoh-port",
            str(zport),
            "--port",
            str(uport),
            "--auth",
            str(auth),
            "--recordings",
            str(tmp_path / "rec"),
        ],
        env=ENV,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        assert _wait_http(f"http://127.0.0.1:{uport}/", 40.0)
        kids = _children_of(launcher.pid)
        assert len(kids) == 4
        cfg = TransportConfig(
            connect=(f"tcp/127.0.0.1:{zport}",),
            security=Security(Role.MONITOR, credentials=auth),
        )
        with open_session(cfg) as session:
            st = subscribe_latest(session, cfg.keys.master_status, record_decoder((MasterStatus,)))
            assert st.wait_for(lambda m: m.body.receptions > 10, timeout_s=20.0)
        t0 = time.monotonic()
        launcher.send_signal(signal.SIGINT)
        launcher.wait(timeout=10.0)
        took = time.monotonic() - t0
        assert took < 2.5, took
        for pid in kids:
            assert (
                not Path(f"/proc/{pid}").exists()
                or "zombie" in Path(f"/proc/{pid}/status").read_text().lower()
            )
        assert f"http://127.0.0.1:{uport}" in launcher.stderr.read()
    finally:
        if launcher.poll() is None:
            launcher.kill()


def test_quadteleop_run_reports_a_child_that_dies(tmp_path):
    zport, uport = free_ports(2)
    launcher = subprocess.Popen(
        [*QT, "run", "--zenoh-port", str(zport), "--port", str(uport)],
        env=ENV,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        assert _wait_http(f"http://127.0.0.1:{uport}/", 40.0)
        kids = _children_of(launcher.pid)
        slave = next(p for p in kids if "slave" in Path(f"/proc/{p}/cmdline").read_text())
        os.kill(slave, signal.SIGKILL)
        assert launcher.wait(timeout=10.0) != 0
        assert "slave exited with code -9" in launcher.stderr.read()
    finally:
        if launcher.poll() is None:
            launcher.kill()


def test_a_killed_slave_makes_the_master_report_stale_feedback_until_a_new_one(stack):
    """The master's watchdog: hold ybar, say "stale", and take up a restarted slave's stream."""
    stack.relay("none")
    stack.slave()
    stack.master("--device", "stylus", "--feedback-stale-after", "0.5")
    cfg = stack.client()
    with open_session(cfg) as session:
        mstat = subscribe_latest(session, cfg.keys.master_status, record_decoder((MasterStatus,)))
        mstate = subscribe_latest(session, cfg.keys.master_state, record_decoder((MasterState,)))
        assert mstat.wait_for(lambda m: m.body.feedback == Feedback.FRESH, timeout_s=20.0)
        stack.procs["slave"].send_signal(signal.SIGKILL)
        t_kill = time.monotonic()
        assert mstat.wait_for(lambda m: m.body.feedback == Feedback.STALE, timeout_s=5.0)
        assert time.monotonic() - t_kill > 0.4
        held = mstate.get().body.ybar_m
        assert mstate.wait(timeout_s=2.0, newer_than=mstate.version)
        assert mstate.get().body.ybar_m == held  # ybar held while nothing arrives
        assert "feedback fresh -> stale" in stack.stderr("master")
        stack.slave()  # a new slave: a new epoch, numbering from 0
        assert mstat.wait_for(lambda m: m.body.feedback == Feedback.FRESH, timeout_s=20.0)
        assert mstat.wait_for(
            lambda m: m.body.rejects["y"].get("stream_switches", 0) >= 1, timeout_s=5.0
        )
