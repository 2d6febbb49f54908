"""A subscriber that never reads cannot stall the setup (issue 19, item 2).

The red team's attack: a holder of the monitor credential (or, under mutual TLS, the monitor
certificate) subscribes to the whole prefix with a 2 KiB socket receive buffer and a callback
that never returns; its keep-alives go on, so its session lives. With q and y published BLOCK
the hub waited on its full link: nothing was routed for 5-12 s after some 20 s, and the slave
hovered and landed (bench/bench_slow_subscriber.py). Here it attacks real processes on
loopback, with the project's authentication and access control, while a recorded operator
flies the paper's task; the attacker is a process of its own, killed at the end (its callback
never returns, so it could not close its session).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from channel.control import MasterStatus, SlaveStatus, record_decoder
from channel.keys import Keys
from channel.security import Role, Security, create_credentials
from channel.transport import TransportConfig, open_session, subscribe_latest
from core.modes import Failsafe
from tests.test_realtime import free_port

pytestmark = pytest.mark.realtime  # a tier: `make test-fast` leaves it out

QT = [sys.executable, "-m", "quadteleop"]
ENV = {**os.environ, "PYTHONUNBUFFERED": "1", "MPLBACKEND": "Agg"}
PREFIX = "quadteleop/default"
KEYS = Keys(PREFIX)

NEVER_READS = r"""
import sys, threading
from channel.security import Role, Security
from channel.transport import TransportConfig, open_session
ep, auth, ca, cert, key = sys.argv[1:6]
tls = {} if ca == "-" else {"tls_root_ca": ca, "tls_cert": cert, "tls_key": key}
cfg = TransportConfig(connect=(ep + "#so_rcvbuf=2048",),
                      security=Security(Role.MONITOR, credentials=None if auth == "-" else auth),
                      **tls)
never = threading.Event()
s = open_session(cfg)
s.declare_subscriber("quadteleop/default/**", lambda sample: never.wait())
print("subscribed", flush=True)
never.wait()
"""


def _never_reader(endpoint: str, auth: Path | None, certs: dict[str, Path] | None):
    args = [sys.executable, "-c", NEVER_READS, endpoint, str(auth or "-")]
    if certs is None:
        args += ["-", "-", "-"]
    else:
        args += [str(certs["ca"]), str(certs["monitor"]), str(certs["monitor-key"])]
    p = subprocess.Popen(args, env=ENV, stdout=subprocess.PIPE, text=True)
    assert p.stdout is not None and p.stdout.readline().strip() == "subscribed"
    return p


def _record_paper_task(tmp: Path) -> tuple[Path, dict]:
    rec = tmp / "task.csv"
    vt = subprocess.run(
        [*QT, "sim", "teleop", "--channel", "paper-35ms", "--record", str(rec), "--json"],
        capture_output=True,
        text=True,
        timeout=120,
        env=ENV,
    )
    assert vt.returncode == 0, vt.stderr
    return rec, json.loads(vt.stdout)


class Gaps:
    """The longest silence between arrivals on a key after `start()`, s."""

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.last: float | None = None
        self.longest = 0.0
        self.count = 0

    def start(self) -> None:
        with self.lock:
            self.last, self.longest, self.count = time.monotonic(), 0.0, 0

    def __call__(self, sample: object) -> None:
        now = time.monotonic()
        with self.lock:
            if self.last is not None:
                self.longest = max(self.longest, now - self.last)
                self.last = now
                self.count += 1

    def until_now(self) -> float:
        with self.lock:
            assert self.last is not None
            return max(self.longest, time.monotonic() - self.last)


def test_a_never_reading_monitor_leaves_the_paper_task_flying(tmp_path: Path) -> None:
    """`run --headless --replay` of the whole paper task (about 38 s: the stall came after
    some 20 s) with the attacker on the hub from the first seconds: no failsafe, all five
    goals, and relay/q never silent for a hover's time at an honest monitor."""
    rec, virtual = _record_paper_task(tmp_path)
    auth = create_credentials(tmp_path / "auth")
    zport = free_port()
    endpoint = f"tcp/127.0.0.1:{zport}"
    run = subprocess.Popen(
        [*QT, "run", "--headless", "--replay", str(rec), "--zenoh-port", str(zport),
         "--auth", str(auth), "--recordings", str(tmp_path / "rec")],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=ENV,
    )  # fmt: skip
    attacker = None
    modes: set[Failsafe] = set()
    try:
        mon = TransportConfig(
            connect=(endpoint,), prefix=PREFIX, security=Security(Role.MONITOR, credentials=auth)
        )
        with open_session(mon) as s:
            mst = subscribe_latest(s, KEYS.master_status, record_decoder((MasterStatus,)))
            sst = subscribe_latest(s, KEYS.slave_status, record_decoder((SlaveStatus,)))
            q = Gaps()
            sub = s.declare_subscriber(KEYS.relay_q, q)
            assert mst.wait_for(lambda m: m.body.receptions > 10, timeout_s=30.0)
            attacker = _never_reader(endpoint, auth, None)
            q.start()
            while run.poll() is None:
                st = sst.get()
                if st is not None:
                    modes.add(st.body.failsafe)
                if mst.wait_for(lambda m: m.body.final, timeout_s=0.25):
                    break
            longest_q = q.until_now() if q.count else float("inf")
            sub.undeclare()
            stuck_to_the_end = attacker.poll() is None  # still connected, still stuck
            attacker.kill()  # before the hub closes: it would wait on the stuck link
            out, err = run.communicate(timeout=120)
        assert stuck_to_the_end
    finally:
        if attacker is not None:
            attacker.kill()
            attacker.wait()
        if run.poll() is None:
            run.kill()
    # 3: the master's loop fell behind (skipped over 5 % of its ticks), which a shared,
    # loaded machine does with or without an attacker; the run's figures are still judged.
    assert run.returncode == 0 or (run.returncode == 3 and "fell behind" in err), err[-2000:]
    real = json.loads(out)
    assert real["task_completed"], (real, err[-2000:])
    assert real["goals_reached"] == virtual["goals_reached"] == 5
    assert real["failsafe_land_s"] is None, real  # (a hover before the master's first q is not)
    assert modes == {Failsafe.NOMINAL}, modes
    assert longest_q < 1.0, longest_q  # the slave hovers after 1.5 s without q
    print(
        f"\nnever-reading monitor on the hub: task {real['task_time_s']:.2f} s (virtual "
        f"{virtual['task_time_s']:.2f} s), longest relay/q silence {longest_q * 1e3:.0f} ms"
    )


def _tls(certs: dict[str, Path], role: str) -> list[str]:
    return ["--tls-cert", str(certs[role]), "--tls-key", str(certs[f"{role}-key"]),
            "--tls-root-ca", str(certs["ca"])]  # fmt: skip


def _tls_monitor(endpoint: str, certs: dict[str, Path]) -> TransportConfig:
    return TransportConfig(
        connect=(endpoint,), prefix=PREFIX, tls_root_ca=str(certs["ca"]),
        tls_cert=str(certs["monitor"]), tls_key=str(certs["monitor-key"]),
        security=Security(Role.MONITOR),
    )  # fmt: skip


def _stop(procs: list[subprocess.Popen]) -> None:
    for p in procs:
        if p.poll() is None:
            p.send_signal(2)
    for p in procs:
        try:
            p.wait(timeout=5.0)
        except subprocess.TimeoutExpired:
            p.kill()


def test_a_never_reading_monitor_certificate_under_mutual_tls(tmp_path: Path) -> None:
    """The cross-machine set-up on loopback (the slave is the hub, where its own 1 kHz loop
    froze for 10 s), the master replaying the paper task, the monitor's certificate stuck on
    the hub for 30 s: the slave's loop never stalls for long, no failsafe, q flows."""
    from quadteleop.certs import make_certs

    rec, _ = _record_paper_task(tmp_path)
    certs = make_certs(tmp_path / "tls", ["127.0.0.1"])
    ep = f"tls/127.0.0.1:{free_port()}"
    procs: list[subprocess.Popen] = []

    def start(name: str, *args: str) -> None:
        err = open(tmp_path / f"{name}.err", "w")
        procs.append(subprocess.Popen([*QT, *args], env=ENV, stdout=subprocess.DEVNULL,
                                      stderr=err, text=True))  # fmt: skip

    start("slave", "slave", "--scenario", "paper-task", "--listen", ep, *_tls(certs, "slave"))
    start("channel", "channel", "--channel", "paper-35ms", "--connect", ep, *_tls(certs, "relay"))
    attacker = None
    try:
        with open_session(_tls_monitor(ep, certs)) as s:
            sst = subscribe_latest(s, KEYS.slave_status, record_decoder((SlaveStatus,)))
            q = Gaps()
            sub = s.declare_subscriber(KEYS.relay_q, q)
            start("master", "master", "--scenario", "paper-task", "--connect", ep,
                  "--replay", str(rec), "--recordings", str(tmp_path / "rec"),
                  *_tls(certs, "master"))  # fmt: skip
            assert sst.wait_for(lambda m: m.body.q_received > 50, 30.0), (
                tmp_path / "master.err"
            ).read_text()
            t_attack = sst.get().body.t_s
            attacker = _never_reader(ep, None, certs)
            q.start()
            t_end = time.monotonic() + 30.0
            modes: set[Failsafe] = set()
            while time.monotonic() < t_end:
                if sst.wait(0.25, sst.version):
                    modes.add(sst.get().body.failsafe)
            longest_q = q.until_now()
            after = sst.get().body
            sub.undeclare()
        assert attacker.poll() is None
    finally:
        if attacker is not None:
            attacker.kill()
            attacker.wait()
        _stop(procs)
    assert longest_q < 1.0, longest_q
    assert modes == {Failsafe.NOMINAL}, modes
    # The slave hovered only before the master's first q (it starts first, as the hub).
    hover = after.failsafe_hover_s
    assert hover is None or hover < t_attack, (hover, t_attack)
    assert after.timing.max_us is not None and after.timing.max_us < 1e6, after.timing
    assert after.t_s > t_attack + 25.0  # the status kept coming, its clock with it
    print(
        f"\nmTLS, never-reading monitor certificate on the slave hub: longest relay/q silence "
        f"{longest_q * 1e3:.0f} ms, slave loop longest lateness {after.timing.max_us / 1e3:.1f} ms"
    )


def test_a_master_with_another_roles_certificate_says_its_q_reach_nobody(
    tmp_path: Path,
) -> None:
    """The hub drops everything a master holding the web UI's certificate publishes, while
    it hears y(k): one line on its stderr within its watchdog (1.5 s) says so."""
    from quadteleop.certs import make_certs

    certs = make_certs(tmp_path / "tls", ["127.0.0.1"])
    ep = f"tls/127.0.0.1:{free_port()}"
    procs: list[subprocess.Popen] = []
    logs = {n: tmp_path / f"{n}.err" for n in ("slave", "channel", "master")}

    def start(name: str, *args: str) -> None:
        procs.append(subprocess.Popen([*QT, *args], env=ENV, stdout=subprocess.DEVNULL,
                                      stderr=open(logs[name], "w"), text=True))  # fmt: skip

    start("slave", "slave", "--listen", ep, *_tls(certs, "slave"))
    start("channel", "channel", "--connect", ep, *_tls(certs, "relay"))
    try:
        with open_session(_tls_monitor(ep, certs)) as s:
            mst = subscribe_latest(s, KEYS.master_status, record_decoder((MasterStatus,)))
            start("master", "master", "--connect", ep, "--device", "stylus",
                  "--recordings", str(tmp_path / "rec"), *_tls(certs, "webui"))  # fmt: skip
            # The master's status never passes the hub either: wait on its log.
            t0 = time.monotonic()
            line = ""
            while time.monotonic() - t0 < 20.0 and not line:
                lines = [x for x in logs["master"].read_text().splitlines() if "q(k)" in x]
                line = lines[0] if lines else ""
                time.sleep(0.1)
            assert mst.get() is None  # nothing it publishes gets through
    finally:
        _stop(procs)
    assert "none of this master's q(k) has reached the slave" in line, logs["master"].read_text()
    assert "master role" in line
    silent_s = float(line.split(" for ")[1].split(" s")[0])
    assert 1.5 <= silent_s < 3.5, line  # the watchdog's 1.5 s, checked at 10 Hz, on a busy machine


@pytest.mark.parametrize("role", ["master"])
def test_a_master_with_its_own_certificate_never_says_so(tmp_path: Path, role: str) -> None:
    """The same set-up with the master's own certificate: its q reach the slave, no line."""
    from quadteleop.certs import make_certs

    certs = make_certs(tmp_path / "tls", ["127.0.0.1"])
    ep = f"tls/127.0.0.1:{free_port()}"
    procs: list[subprocess.Popen] = []
    log = tmp_path / "master.err"
    for args, err in (
        (["slave", "--listen", ep, *_tls(certs, "slave")], subprocess.DEVNULL),
        (["channel", "--connect", ep, *_tls(certs, "relay")], subprocess.DEVNULL),
        (["master", "--connect", ep, "--device", "stylus", "--recordings",
          str(tmp_path / "rec"), *_tls(certs, role)], open(log, "w")),
    ):  # fmt: skip
        procs.append(subprocess.Popen([*QT, *args], env=ENV, stdout=subprocess.DEVNULL,
                                      stderr=err, text=True))  # fmt: skip
    try:
        with open_session(_tls_monitor(ep, certs)) as s:
            mst = subscribe_latest(s, KEYS.master_status, record_decoder((MasterStatus,)))
            assert mst.wait_for(lambda m: m.body.round_trip.count > 100 and m.body.t_s > 4.0, 30.0)
    finally:
        _stop(procs)
    assert "reached the slave" not in log.read_text(), log.read_text()


def test_a_hub_that_stops_routing_is_seen_within_the_watchdogs(tmp_path: Path) -> None:
    """The hub (the relay, as `quadteleop run` sets it up) stopped for 3 s (SIGSTOP): the
    slave hovers and the master's feedback goes stale within their 1.5 s, and neither loop
    waits on the silent hub (they publish DROP), so both carry on and resume."""
    auth = create_credentials(tmp_path / "auth")
    ep = f"tcp/127.0.0.1:{free_port()}"
    common = ["--auth", str(auth)]
    procs: list[subprocess.Popen] = []
    for args in (
        ["channel", "--channel", "none", "--listen", ep, *common],
        ["slave", "--connect", ep, *common],
        ["master", "--connect", ep, "--device", "stylus", "--recordings",
         str(tmp_path / "rec"), *common],
    ):  # fmt: skip
        procs.append(subprocess.Popen([*QT, *args], env=ENV, stdout=subprocess.DEVNULL,
                                      stderr=subprocess.DEVNULL))  # fmt: skip
    relay = procs[0]
    try:
        mon = TransportConfig(
            connect=(ep,), prefix=PREFIX, security=Security(Role.MONITOR, credentials=auth)
        )
        with open_session(mon) as s:
            mst = subscribe_latest(s, KEYS.master_status, record_decoder((MasterStatus,)))
            sst = subscribe_latest(s, KEYS.slave_status, record_decoder((SlaveStatus,)))
            assert mst.wait_for(lambda m: m.body.receptions > 10, 30.0)
            assert sst.wait_for(lambda m: m.body.q_received > 10, 30.0)
            slave_t0, master_t0 = sst.get().body.t_s, mst.get().body.t_s  # at most 0.5 s old
            relay.send_signal(19)  # SIGSTOP: nothing is routed
            time.sleep(3.0)  # the outage itself, longer than the watchdogs' 1.5 s
            relay.send_signal(18)  # SIGCONT
            # (a hover before the master's first q, at start-up, is an earlier entry)
            assert sst.wait_for(lambda m: (m.body.failsafe_hover_s or 0.0) > slave_t0
                                and (m.body.failsafe_resume_s or 0.0) > m.body.failsafe_hover_s,
                                15.0), sst.get()  # fmt: skip
            assert mst.wait_for(lambda m: (m.body.feedback_stale_s or 0.0) > master_t0
                                and (m.body.feedback_resume_s or 0.0) > m.body.feedback_stale_s,
                                15.0), mst.get()  # fmt: skip
            slave, master = sst.get().body, mst.get().body
    finally:
        if relay.poll() is None:
            relay.send_signal(18)
        _stop(procs)
    hover, stale = slave.failsafe_hover_s, master.feedback_stale_s
    assert hover is not None and 1.0 < hover - slave_t0 < 3.5, (hover, slave_t0)
    assert stale is not None and 1.0 < stale - master_t0 < 3.5, (stale, master_t0)
    assert slave.failsafe_land_s is None  # back before the 6 s of the landing
    assert slave.timing.max_us is not None and slave.timing.max_us < 1e6, slave.timing
    print(
        f"\nhub stopped 3 s: slave hovered {hover - slave_t0:.2f} s and the master's feedback "
        f"went stale {stale - master_t0:.2f} s after the last status before the stop"
    )
