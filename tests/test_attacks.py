"""Attacks on the real processes: a rogue zenoh client while a recorded operator flies the task.

`quadteleop run --headless --replay` flies the paper's task in real time (relay, slave,
master over zenoh on loopback, with the per-setup credentials and access control users run).
Meanwhile a rogue client, on the same loopback hub, tries every attack of the security issue:
without credentials, with the wrong password, as the wrong role, and as a compromised
authenticated role (the web UI's and the relay's credentials) sending hostile but well-formed
messages. The task must still complete, the vehicle clear of the column, every attack counted
where the receiving side refused it. Nothing is mocked; waits are on events with timeouts.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import pytest

from channel.control import (
    ChannelStats,
    MasterStatus,
    Replay,
    SetCoupling,
    SetEta,
    SlaveStatus,
    record_decoder,
    to_json,
)
from channel.keys import Keys
from channel.messages import LatestReceiver
from channel.security import Role, Security, create_credentials
from channel.transport import (
    TransportConfig,
    TransportError,
    declare_control_publisher,
    declare_teleop_publisher,
    open_session,
    subscribe_latest,
    subscribe_samples,
)
from channel.wire import Kind, decode_vehicle_state, encode_json, encode_vec3
from tests.test_realtime import free_port

pytestmark = pytest.mark.realtime  # a tier: `make test-fast` leaves it out

QT = [sys.executable, "-m", "quadteleop"]
ENV = {**os.environ, "PYTHONUNBUFFERED": "1", "MPLBACKEND": "Agg"}
PREFIX = "quadteleop/default"
KEYS = Keys(PREFIX)


def _client(endpoint: str, role: Role | None, auth: Path | None, wait_s: float = 10.0):
    sec = None if role is None else Security(role, credentials=auth)
    return TransportConfig(connect=(endpoint,), prefix=PREFIX, security=sec, connect_wait_s=wait_s)


def _burst(pub, data: bytes, n: int, rate_hz: float | None = None) -> None:
    for _ in range(n):
        pub.put(data)
        if rate_hz is not None:
            time.sleep(1.0 / rate_hz)


def _attack(endpoint: str, auth: Path, tmp: Path, report: dict, stop: threading.Event) -> None:
    """Every attack in turn, as the issue lists them; what each saw goes into `report`."""
    # 1. No credentials, and somebody else's credentials: the hub refuses the session.
    for name, role, creds in (
        ("no credentials", None, None),
        ("wrong password", Role.MASTER, create_credentials(tmp / "other")),
    ):
        t0 = time.monotonic()
        try:
            with open_session(_client(endpoint, role, creds, wait_s=0.5)):
                report[name] = "joined"
        except TransportError:
            report[name] = f"refused in {time.monotonic() - t0:.1f} s"
    # 2. The web UI's credentials: its own keys with hostile values, others' keys refused.
    with open_session(_client(endpoint, Role.WEBUI, auth)) as s:
        q_pub = declare_teleop_publisher(s, KEYS.relay_q)
        mq_pub = declare_teleop_publisher(s, KEYS.master_q)
        far = encode_vec3(Kind.MASTER_Q, 2**63 - 2, time.monotonic_ns(), (10.0, 0.0, 0.0), 99)
        _burst(q_pub, far, 200, 500.0)  # not its key: the hub drops them
        _burst(mq_pub, far, 200, 500.0)
        hand = declare_teleop_publisher(s, KEYS.master_hand)
        hand_far = encode_vec3(Kind.HAND_TARGET, 1, time.monotonic_ns(), (10.0, 0.0, 0.0), 5)
        t0 = time.monotonic()
        _burst(hand, hand_far, 20_000)  # a flood of valid hand samples, as fast as it goes
        report["hand flood rate (Hz offered)"] = round(20_000 / (time.monotonic() - t0))
        mctl = declare_control_publisher(s, KEYS.master_control)
        sctl = declare_control_publisher(s, KEYS.slave_control)
        prof = declare_control_publisher(s, KEYS.channel_profile)
        evil = tmp / "evil" / "owned.csv"
        for body in (
            {"type": "start_recording", "path": str(evil)},  # no such field: not a command
            to_json(Replay("/etc/passwd")),  # not a recording's name
            to_json(SetCoupling(1e9, 1e9, 1e-9)),
        ):
            mctl.put(encode_json(0, 0, body))
            time.sleep(0.3)  # the master takes one command per 0.1 s
        for eta in (1e6, 39.0):
            sctl.put(encode_json(0, 0, to_json(SetEta(eta))))
            time.sleep(0.3)

        def set_profile(profile: dict[str, object]) -> bytes:
            return encode_json(0, 0, {"type": "set_profile", "profile": profile})

        trace = {"model": "trace", "file": "/etc/passwd"}
        prof.put(set_profile({"name": "t", "delay": trace}))
        time.sleep(0.3)
        slow = {"model": "constant", "value_ms": 1e12}
        prof.put(set_profile({"name": "slow", "delay": slow}))
        time.sleep(0.3)
        bad = set_profile({"name": "x", "loss": {"model": "bernoulli", "rate": 7}})
        _burst(prof, bad, 5000)  # an invalid-profile flood
        mctl.put(b"QT" + bytes(8 * 1024 * 1024))  # 8 MiB
        report["record path written"] = evil.exists() or evil.parent.exists()
    # 3. The relay's credentials: with the relay as the hub nobody may publish as it, so
    #    the forgeries that a compromised relay could send across machines (next test) and
    #    a relay/y flood never leave the hub.
    with open_session(_client(endpoint, Role.RELAY, auth)) as s:
        q_pub = declare_teleop_publisher(s, KEYS.relay_q)
        y_pub = declare_teleop_publisher(s, KEYS.relay_y)
        now = time.monotonic_ns()
        q_pub.put(encode_vec3(Kind.MASTER_Q, 2**63 - 1, now, (10.0, 0.0, 0.0), 1))
        _burst(q_pub, encode_vec3(Kind.MASTER_Q, 5, now, (10.0, 0.0, 0.0), 2), 500, 500.0)
        y_pub.put(encode_vec3(Kind.SLAVE_Y, 2**63 - 1, now, (9.0, 0.0, 0.0), 1))
        t0 = time.monotonic()
        _burst(y_pub, encode_vec3(Kind.SLAVE_Y, 1, now, (0.0, 0.0, 0.0), 3), 20_000)
        report["y flood rate (Hz offered)"] = round(20_000 / (time.monotonic() - t0))
    report["done"] = True


def test_attacks_fail_against_quadteleop_run(tmp_path: Path) -> None:
    rec = tmp_path / "task.csv"
    vt = subprocess.run(
        [*QT, "sim", "teleop", "--channel", "paper-35ms", "--record", str(rec), "--json"],
        capture_output=True,
        text=True,
        timeout=120,
        env=ENV,
    )
    assert vt.returncode == 0, vt.stderr
    virtual = json.loads(vt.stdout)
    auth = create_credentials(tmp_path / "auth")
    zport = free_port()
    endpoint = f"tcp/127.0.0.1:{zport}"
    run = subprocess.Popen(
        [
            *QT,
            "run",
            "--headless",
            "--replay",
            str(rec),
            "--zenoh-port",
            str(zport),
            "--auth",
            str(auth),
            "--recordings",
            str(tmp_path / "rec"),
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=ENV,
    )
    report: dict = {}
    stop = threading.Event()
    statuses: dict[str, Any] = {}
    try:
        with open_session(_client(endpoint, Role.MONITOR, auth)) as mon:
            mstat = subscribe_latest(mon, KEYS.master_status, record_decoder((MasterStatus,)))
            sstat = subscribe_latest(mon, KEYS.slave_status, record_decoder((SlaveStatus,)))
            cstat = subscribe_latest(mon, KEYS.channel_stats, record_decoder((ChannelStats,)))
            assert mstat.wait_for(lambda m: m.body.receptions > 10, timeout_s=30.0)
            attacker = threading.Thread(
                target=_attack, args=(endpoint, auth, tmp_path, report, stop), daemon=True
            )
            attacker.start()
            attacker.join(timeout=40.0)
            assert report.get("done"), report
            out, err = run.communicate(timeout=120)
            for name, slot in (("master", mstat), ("slave", sstat), ("channel", cstat)):
                msg = slot.get()
                statuses[name] = msg.body if msg is not None else None
    finally:
        stop.set()
        if run.poll() is None:
            run.kill()
    # 3: the master's loop fell behind (skipped over 5 % of its ticks), which a shared, loaded
    # machine does with or without an attacker; the run's figures are still judged.
    assert run.returncode == 0 or (run.returncode == 3 and "fell behind" in err), err[-2000:]
    real = json.loads(out)
    m, s, c = statuses["master"], statuses["slave"], statuses["channel"]
    # The operator stayed in control: the task completes, as in virtual time, clear of the column.
    assert real["task_completed"], (real, statuses, err[-2000:])
    assert real["goals_reached"] == virtual["goals_reached"] == 5
    assert real["task_time_s"] == pytest.approx(virtual["task_time_s"], abs=3.0)
    assert real["min_clearance_m"] > 0.1
    # Refused at the door, and what got in was refused by the receivers.
    assert report["no credentials"].startswith("refused"), report
    assert report["wrong password"].startswith("refused"), report
    assert report["record path written"] is False
    assert m.rejects["control"].get("record", 0) >= 1, m  # the command with a path
    assert m.refusals >= 2 and m.refused is not None and "gains" in m.refused.reason, m
    assert s.refusals >= 2 and s.eta_per_s == 10.0, s  # 1e6 and 39 (past (25)'s 38.6) refused
    # Nothing of the relay role's forgeries reached the slave or the master.
    q_rejects, y_rejects = s.rejects["q"], m.rejects["y"]
    assert not {"jumped", "foreign", "rate"} & set(q_rejects), q_rejects
    assert not {"jumped", "foreign", "rate"} & set(y_rejects), y_rejects
    assert s.q_clamped == 0
    assert c.profile_name == "paper-35ms"  # no hostile profile was taken
    # The file, the 1e12 ms and what of the flood the hub's 20 Hz limit let by: refused.
    assert c.refusals >= 3 and c.refused is not None and "loss.rate" in c.refused.reason, c
    # The 2 kHz loop held through the floods.
    assert m.timing.p99_us < 2000.0, m.timing  # bench_flood.py measures it properly
    # Bounded logs: 5000 invalid profiles cost a few lines.
    assert err.count("channel: refused") <= 20, err.count("channel: refused")
    print(
        f"\nrun under attack: task {real['task_time_s']:.2f} s "
        f"(virtual {virtual['task_time_s']:.2f} s), clearance {real['min_clearance_m']:.3f} m, "
        f"hand flood offered "
        f"{report['hand flood rate (Hz offered)']} Hz, master hand rejects {m.rejects['hand']},"
        f" refusals master {m.refusals} slave {s.refusals} channel {c.refusals}, "
        f"relay log lines {err.count('channel: refused')}, master p99 {m.timing.p99_us:.0f}"
        f" us, {report['no credentials']}, wrong password {report['wrong password']}"
    )


def _tls(certs: dict[str, Path], role: str) -> list[str]:
    return [
        "--tls-cert",
        str(certs[role]),
        "--tls-key",
        str(certs[f"{role}-key"]),
        "--tls-root-ca",
        str(certs["ca"]),
    ]


def _tls_client(
    endpoint: str,
    certs: dict[str, Path] | None,
    role: Role,
    ca: Path | None = None,
    wait_s: float = 10.0,
) -> TransportConfig:
    return TransportConfig(
        connect=(endpoint,),
        prefix=PREFIX,
        connect_wait_s=wait_s,
        tls_root_ca=str(ca if ca is not None else certs["ca"]) if certs or ca else None,
        tls_cert=str(certs[str(role)]) if certs else None,
        tls_key=str(certs[f"{role}-key"]) if certs else None,
        security=Security(role),
    )


def test_attacks_fail_against_the_cross_machine_setup_with_mutual_tls(tmp_path: Path) -> None:
    """The README's set-up across machines, on loopback: the slave is the hub, relay and
    master connect, every process with its role's certificate. A client without one, or with
    another CA's, cannot join; the web UI's certificate cannot publish q; and even the
    relay's (a compromised relay, the one role trusted to forward q) cannot bring the vehicle
    closer to the column than Proposition 1 allows, nor keep the real master locked out."""
    from quadteleop.certs import make_certs

    certs = make_certs(tmp_path / "tls", ["127.0.0.1"])
    other = make_certs(tmp_path / "other", ["127.0.0.1"])
    port = free_port()
    ep = f"tls/127.0.0.1:{port}"
    procs: list[subprocess.Popen] = []

    def start(*args: str) -> None:
        err = open(tmp_path / f"{args[0]}.err", "w")
        procs.append(
            subprocess.Popen(
                [*QT, *args], env=ENV, stdout=subprocess.DEVNULL, stderr=err, text=True
            )
        )

    start("slave", "--scenario", "paper-task", "--listen", ep, *_tls(certs, "slave"))
    start("channel", "--channel", "paper-35ms", "--connect", ep, *_tls(certs, "relay"))
    start(
        "master",
        "--scenario",
        "paper-task",
        "--connect",
        ep,
        "--device",
        "stylus",
        "--recordings",
        str(tmp_path / "rec"),
        *_tls(certs, "master"),
    )
    try:
        with open_session(_tls_client(ep, certs, Role.MONITOR)) as mon:
            sstat = subscribe_latest(mon, KEYS.slave_status, record_decoder((SlaveStatus,)))
            state = subscribe_latest(mon, KEYS.slave_state, decode_vehicle_state)
            assert sstat.wait_for(lambda m: m.body.q_received > 50, 30.0), (
                tmp_path / "slave.err"
            ).read_text() + (tmp_path / "master.err").read_text()
            # No client certificate, or one of another CA: the TLS handshake fails.
            with pytest.raises(TransportError):  # no client certificate
                with open_session(_tls_client(ep, None, Role.MASTER, ca=certs["ca"], wait_s=0.5)):
                    pass
            t0 = time.monotonic()
            with pytest.raises(TransportError, match="does not verify against --tls-root-ca"):
                with open_session(_tls_client(ep, other, Role.MASTER)):  # another CA's
                    pass
            assert time.monotonic() - t0 < 5.0  # named at once, not after the 10 s of retries
            x0 = state.get().body.p_world_m
            far = (10.0, 0.0, 0.0)  # north, at the column (the start lies 1.5 m south of it)
            # The web UI's certificate: q on any key never arrives.
            with open_session(_tls_client(ep, certs, Role.WEBUI)) as s:
                for key in (KEYS.master_q, KEYS.relay_q):
                    pub = declare_teleop_publisher(s, key)
                    _burst(
                        pub,
                        encode_vec3(Kind.MASTER_Q, 2**40, time.monotonic_ns(), far, 9),
                        500,
                        500.0,
                    )
            before = sstat.get().body
            assert before.rejects["q"].get("foreign", 0) == 0
            assert before.q_clamped == 0
            x1 = state.get().body.p_world_m
            assert math.dist(x0, x1) < 0.05
            # The relay's certificate: forge within the real master's stream for 3 s.
            with open_session(_tls_client(ep, certs, Role.RELAY)) as s:
                seen = subscribe_samples(s, KEYS.relay_q, Kind.MASTER_Q, LatestReceiver())
                assert seen.wait(timeout_s=5.0)
                real = seen.get()
                pub = declare_teleop_publisher(s, KEYS.relay_q)
                pub.put(encode_vec3(Kind.MASTER_Q, 2**63 - 1, time.monotonic_ns(), far, real.epoch))
                seq = real.seq + 300
                t_end = time.monotonic() + 3.0
                while time.monotonic() < t_end:
                    seq += 2  # always ahead of the real master, believably so
                    pub.put(encode_vec3(Kind.MASTER_Q, seq, time.monotonic_ns(), far, real.epoch))
                    time.sleep(0.002)
            t_stop = time.monotonic()
            during = sstat.get().body
            # The real master's stream is taken up again once the forgeries stop.
            assert sstat.wait_for(lambda m: m.body.rejects["q"].get("stream_switches", 0) >= 1, 5.0)
            back = time.monotonic() - t_stop
            assert state.wait_for(
                lambda m: math.sqrt(sum(v * v for v in m.body.v_world_mps)) < 0.05, 10.0
            )
            after = sstat.get().body
    finally:
        for p in procs:
            if p.poll() is None:
                p.send_signal(2)
        for p in procs:
            try:
                p.wait(timeout=5.0)
            except subprocess.TimeoutExpired:
                p.kill()
    assert during.q_clamped > 100  # the forged 10 m were clamped to q_max
    assert during.rejects["q"].get("jumped", 0) >= 1  # the one near 2**63
    # Proposition 1 held: the VP stays beyond the standoff, the vehicle within mm of it.
    assert after.min_clearance_m > 0.1, after.min_clearance_m
    assert back < 5.0  # 0.5 s of silence, then the slave's next statuses (gaps under load)
    print(
        f"\nmTLS set-up: forged q clamped {during.q_clamped} times, min clearance "
        f"{after.min_clearance_m:.3f} m, real master back {back:.2f} s after the forgeries"
    )
