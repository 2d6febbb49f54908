"""A read-only credential against the setup: a subscriber that never reads, and a healthy link.

Attack (issue 19, item 2, the red team's PoC): relay (the hub, per-run credentials and access
control, as `quadteleop run`), slave and master (the virtual stylus, idle hand) run; after
`--settle` s an attacker joins with the monitor credential (or, `--tls`, the monitor
certificate, the slave then being the hub as across machines), subscribes to `PREFIX/**`
with a 2 KiB socket receive buffer and a callback that never returns. Its keep-alives go on.
For `--seconds` an honest observer (monitor role too) records the arrival of every relay/q,
relay/y and status message; the final statuses of slave and master say whether the slave
entered its failsafe and whether the master's feedback went stale, and the slave's loop
timing says whether it froze. Printed per run: each key's longest gap and seconds with
nothing routed, failsafe and stale times, the slave loop's longest stall. (The loops' own
statuses have gaps of seconds on a loaded machine with or without an attacker: the loops
publish them on ticks k % n, which a stall skips; channel/stats, on a timer, has none.)

    .venv/bin/python bench/bench_slow_subscriber.py attack [--seconds 40] [--repeats 1] [--tls]

Healthy link: a hub and two clients built by the project's own `channel.transport` (a
master sending MASTER_Q at `--hz` with `declare_teleop_publisher`, a slave counting sequence
gaps), `--samples` per run, runs alternating between the congestion controls; prints lost /
sent and the latency percentiles for each. `--legacy` runs the old setting (BLOCK, zenoh's
default queues) against the project's current one.

    .venv/bin/python bench/bench_slow_subscriber.py healthy [--hz 500] [--samples 10000]

Flood (item 6): `--connections` idle TCP connections to a mutual-TLS hub (the project's
configuration, the slave's certificate; `--tcp`: tcp/ and credentials) for `--seconds`,
then closed; a master (its own
certificate) tries to join every 0.5 s: how long after the flood it gets in, and the hub's
CLOSE-WAIT sockets meanwhile (`ss`). `--legacy` also runs zenoh's default admission.

    .venv/bin/python bench/bench_slow_subscriber.py flood [--connections 3000] [--legacy] [--tcp]
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

from bench_realtime import stop_children

from channel.control import MasterStatus, SlaveStatus, record_decoder
from channel.security import Role, Security, create_credentials
from channel.transport import TransportConfig, open_session, subscribe_latest

QT = [sys.executable, "-m", "quadteleop"]
ENV = {**os.environ, "PYTHONUNBUFFERED": "1"}
PREFIX = "quadteleop/default"
ROLE_OF = {"channel": "relay"}  # process -> its certificate's role
# The keys whose arrivals the honest observer times (q and y after the relay, the statuses).
STREAMS = ("relay/q", "relay/y", "slave/status", "master/status", "channel/stats")

ATTACKER = r"""
import sys, threading, zenoh
from channel.security import Role, Security
from channel.transport import TransportConfig, open_session
ep, auth, ca, cert, key = sys.argv[1:6]
tls = {} if ca == "-" else {"tls_root_ca": ca, "tls_cert": cert, "tls_key": key}
cfg = TransportConfig(
    connect=(ep + "#so_rcvbuf=2048",),
    security=Security(Role.MONITOR, credentials=None if auth == "-" else auth),
    **tls,
)
never = threading.Event()
s = open_session(cfg)
s.declare_subscriber("quadteleop/default/**", lambda sample: never.wait())
print("subscribed", flush=True)
never.wait()
"""


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class Arrivals:
    """Arrival times of one key's samples (monotonic s)."""

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.times: list[float] = []

    def __call__(self, sample: Any) -> None:
        t = time.monotonic()
        with self.lock:
            self.times.append(t)

    def gaps(self, t0: float, t1: float) -> tuple[float, float]:
        """(longest gap between arrivals in [t0, t1], seconds of [t0, t1] with none), s."""
        with self.lock:
            ts = [t0, *(t for t in self.times if t0 <= t <= t1), t1]
        longest = max(b - a for a, b in zip(ts, ts[1:], strict=False))
        busy = {int(t - t0) for t in ts[1:-1]}
        silent = sum(1 for s in range(int(t1 - t0)) if s not in busy)
        return longest, float(silent)


def _tls_args(certs: dict[str, Path] | None, role: str) -> list[str]:
    if certs is None:
        return []
    return ["--tls-cert", str(certs[role]), "--tls-key", str(certs[f"{role}-key"]),
            "--tls-root-ca", str(certs["ca"])]  # fmt: skip


def attack_once(seconds: float, settle: float, attack: bool, tls: bool, tmp: Path) -> dict:
    port = free_port()
    certs = None
    if tls:
        from quadteleop.certs import make_certs

        certs = make_certs(tmp / f"tls-{time.monotonic_ns()}", ["127.0.0.1"])
        ep = f"tls/127.0.0.1:{port}"
        auth = None
        hub, others = "slave", ("channel", "master")
    else:
        auth = create_credentials(tmp / f"auth-{time.monotonic_ns()}")
        ep = f"tcp/127.0.0.1:{port}"
        hub, others = "channel", ("slave", "master")
    common = [] if auth is None else ["--auth", str(auth)]
    args = {
        "channel": ["channel", "--channel", "none"],
        "slave": ["slave"],
        "master": ["master", "--device", "stylus", "--recordings", str(tmp / "rec")],
    }
    procs = []
    logs = {}
    for name in (hub, *others):
        where = ["--listen", ep] if name == hub else ["--connect", ep]
        logs[name] = tmp / f"{name}-{port}.err"
        procs.append(
            subprocess.Popen(
                [*QT, *args[name], *where, *common, *_tls_args(certs, ROLE_OF.get(name, name))],
                env=ENV,
                stdout=subprocess.DEVNULL,
                stderr=open(logs[name], "w"),
            )
        )
        if name == hub:
            time.sleep(1.0)
    tls_cfg: dict[str, str] = {}
    if certs is not None:
        tls_cfg = {"tls_root_ca": str(certs["ca"]), "tls_cert": str(certs["monitor"]),
                   "tls_key": str(certs["monitor-key"])}  # fmt: skip
    mon = TransportConfig(
        connect=(ep,),
        security=Security(Role.MONITOR, credentials=auth),
        **tls_cfg,  # type: ignore[arg-type]
    )
    attacker = None
    out: dict[str, Any] = {"attack": attack, "tls": tls}
    try:
        with open_session(mon) as s:
            streams = {k: Arrivals() for k in STREAMS}
            subs = [s.declare_subscriber(f"{PREFIX}/{k}", a) for k, a in streams.items()]
            mst = subscribe_latest(s, mon.keys.master_status, record_decoder((MasterStatus,)))
            sst = subscribe_latest(s, mon.keys.slave_status, record_decoder((SlaveStatus,)))
            assert mst.wait_for(lambda m: m.body.receptions > 10, 30.0), logs
            time.sleep(settle)
            t0 = time.monotonic()
            if attack:
                a = [sys.executable, "-c", ATTACKER, ep, str(auth or "-")]
                keys = ("ca", "monitor", "monitor-key")
                a += [str(certs[k]) for k in keys] if certs else ["-"] * 3
                attacker = subprocess.Popen(a, env=ENV, stdout=subprocess.PIPE, text=True)
                assert attacker.stdout is not None
                assert attacker.stdout.readline().strip() == "subscribed"
            time.sleep(seconds)
            t1 = time.monotonic()
            out["status_age_s"] = round(time.monotonic() - sst.get_stamped()[1] * 1e-9, 2)
            for name, arr in streams.items():
                longest, silent = arr.gaps(t0, t1)
                out[f"{name}_longest_gap_s"] = round(longest, 3)
                out[f"{name}_silent_s"] = silent
            m, sl = mst.get(), sst.get()
            out["slave_hover_s"] = sl.body.failsafe_hover_s if sl else None
            out["slave_land_s"] = sl.body.failsafe_land_s if sl else None
            out["master_stale_s"] = m.body.feedback_stale_s if m else None
            out["slave_loop_max_ms"] = round(sl.body.timing.max_us * 1e-3, 1) if sl else None
            out["slave_t_s"] = sl.body.t_s if sl else None
            for sub in subs:
                sub.undeclare()
    finally:
        if attacker is not None:
            attacker.kill()
            attacker.wait()
        stop_children(procs)
    return out


HEALTHY_HUB = r"""
import sys, threading
from channel.security import Role, Security
from channel.transport import TransportConfig, open_session, zenoh_config
import zenoh, json
ep, auth, legacy = sys.argv[1], sys.argv[2], sys.argv[3] == "1"
cfg = TransportConfig(listen=(ep,), security=Security(Role.RELAY, credentials=auth))
c = zenoh_config(cfg)
if legacy:
    c.insert_json5("qos/network", "[]")
    default = zenoh.Config().get_json("transport/link/tx/queue")
    c.insert_json5("transport/link/tx/queue", default)
s = zenoh.open(c)
print("up", flush=True)
sys.stdin.read()
s.close()
"""

HEALTHY_RX = r"""
import sys, threading, time, json
from channel.messages import LatestReceiver
from channel.security import Role, Security
from channel.transport import TransportConfig, open_session, subscribe_samples
from channel.wire import Kind
import zenoh
ep, auth, n = sys.argv[1], sys.argv[2], int(sys.argv[3])
seqs, lat = set(), []
lock = threading.Lock()
done = threading.Event()
from channel.wire import decode_sample, Rejects
rj = Rejects()
def cb(sample):
    now = time.monotonic_ns()
    m = decode_sample(sample.payload.to_bytes(), Kind.MASTER_Q, rj)
    if m is None:
        return
    with lock:
        seqs.add(m.seq)
        lat.append(now - round(m.send_time_s * 1e9))
    if m.seq == n - 1:
        done.set()
cfg = TransportConfig(connect=(ep,), security=Security(Role.SLAVE, credentials=auth))
with open_session(cfg) as s:
    s.declare_subscriber("quadteleop/default/master/q", cb)
    print("up", flush=True)
    done.wait(n / 100 + 30)
    time.sleep(0.5)
    with lock:
        lat.sort()
        print(json.dumps({"received": len(seqs), "p50_ms": lat[len(lat)//2] * 1e-6,
            "p99_ms": lat[int(len(lat)*0.99)] * 1e-6, "p999_ms": lat[int(len(lat)*0.999)] * 1e-6}))
"""

HEALTHY_TX = r"""
import sys, time
from channel.security import Role, Security
from channel.transport import (TransportConfig, open_session, declare_teleop_publisher,
    wait_for_subscribers, StreamPublisher)
from channel.wire import Kind
import zenoh
ep, auth, n, hz = sys.argv[1], sys.argv[2], int(sys.argv[3]), float(sys.argv[4])
legacy = sys.argv[5] == "1"
cfg = TransportConfig(connect=(ep,), security=Security(Role.MASTER, credentials=auth))
with open_session(cfg) as s:
    kw = {"congestion_control": zenoh.CongestionControl.BLOCK} if legacy else {}
    pub = declare_teleop_publisher(s, "quadteleop/default/master/q", **kw)
    assert wait_for_subscribers(pub, 10.0)
    sp = StreamPublisher(pub)
    period = 1.0 / hz
    t = time.monotonic()
    for i in range(n):
        t += period
        ahead = t - time.monotonic() - 3e-4  # as the loops do: sleep, then spin 0.3 ms
        if ahead > 0:
            time.sleep(ahead)
        while time.monotonic() < t:
            pass
        sp.put_vec3(Kind.MASTER_Q, (0.0, 0.0, 0.0))
    time.sleep(1.0)
"""


def healthy_once(hz: float, n: int, legacy: bool, tmp: Path) -> dict:
    auth = create_credentials(tmp / f"auth-{time.monotonic_ns()}")
    ep = f"tcp/127.0.0.1:{free_port()}"
    flag = "1" if legacy else "0"
    hub = subprocess.Popen([sys.executable, "-c", HEALTHY_HUB, ep, str(auth), flag], env=ENV,
                           stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)  # fmt: skip
    assert hub.stdout is not None and hub.stdout.readline().strip() == "up"
    rx = subprocess.Popen([sys.executable, "-c", HEALTHY_RX, ep, str(auth), str(n)], env=ENV,
                          stdout=subprocess.PIPE, text=True)  # fmt: skip
    assert rx.stdout is not None and rx.stdout.readline().strip() == "up"
    tx = subprocess.run([sys.executable, "-c", HEALTHY_TX, ep, str(auth), str(n), str(hz), flag],
                        env=ENV, timeout=n / hz + 60)  # fmt: skip
    out = json.loads(rx.communicate(timeout=n / 100 + 60)[0])
    hub.communicate("", timeout=10)
    assert tx.returncode == 0
    return {"legacy": legacy, "hz": hz, "sent": n, "lost": n - out.pop("received"), **out}


FLOOD_HUB = r"""
import sys, json
from channel.security import Role, Security
from channel.transport import TransportConfig, zenoh_config
import zenoh
ep, ca, cert, key, auth, legacy = sys.argv[1:7]
tls = {} if ca == "-" else {"tls_root_ca": ca, "tls_cert": cert, "tls_key": key}
cfg = TransportConfig(listen=(ep,), security=Security(Role.SLAVE, credentials=None if auth == "-"
                      else auth), **tls)
c = zenoh_config(cfg)
if legacy == "1":  # zenoh's defaults: a 10 s accept timeout, 100 pending
    c.insert_json5("transport/unicast/accept_timeout", "10000")
    c.insert_json5("transport/unicast/accept_pending", "100")
s = zenoh.open(c)
print("up", flush=True)
sys.stdin.read()
s.close()
"""


def hub_sockets(port: int, state: str = "established") -> int:
    """TCP connections in `state` on the hub's side of `port` (ss's state names)."""
    out = subprocess.run(
        ["ss", "-Htn", "state", state, f"( sport = :{port} )"],
        capture_output=True, text=True, check=False,
    ).stdout  # fmt: skip
    return len(out.splitlines())


def flood_once(n: int, seconds: float, legacy: bool, tls: bool, tmp: Path) -> dict:
    """`n` idle TCP connections to a hub (mutual TLS, or tcp/ with credentials) for
    `seconds`, then closed: how long until a master's session opens, and how the hub's
    CLOSE-WAIT sockets drain."""
    from quadteleop.certs import make_certs

    certs = make_certs(tmp / f"tls-{time.monotonic_ns()}", ["127.0.0.1"])
    auth = None if tls else create_credentials(tmp / f"auth-{time.monotonic_ns()}")
    port = free_port()
    ep = f"{'tls' if tls else 'tcp'}/127.0.0.1:{port}"
    files = [str(certs[k]) for k in ("ca", "slave", "slave-key")] if tls else ["-"] * 3
    cmd = [sys.executable, "-c", FLOOD_HUB, ep, *files, str(auth or "-"), "1" if legacy else "0"]
    hub = subprocess.Popen(cmd, env=ENV, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    assert hub.stdout is not None and hub.stdout.readline().strip() == "up"
    tls_files = {"tls_root_ca": str(certs["ca"]), "tls_cert": str(certs["master"]),
                 "tls_key": str(certs["master-key"])} if tls else {}  # fmt: skip
    master = TransportConfig(
        connect=(ep,), security=Security(Role.MASTER, credentials=auth), connect_wait_s=0.0,
        **tls_files,  # type: ignore[arg-type]
    )  # fmt: skip

    def can_join() -> bool:
        try:
            with open_session(master):
                return True
        except Exception:
            return False

    out: dict[str, Any] = {"legacy": legacy, "tls": tls, "connections": n, "flood_s": seconds}
    try:
        assert can_join(), "the hub refuses a master before any flood"
        socks = []
        for _ in range(n):
            c = socket.socket()
            c.connect(("127.0.0.1", port))
            socks.append(c)
        time.sleep(seconds)
        out["during_refused"] = not can_join()
        for c in socks:
            c.close()
        t_end = time.monotonic()
        out["close_wait_at_end"] = hub_sockets(port, "close-wait")
        joined = None
        trace = []
        while time.monotonic() - t_end < 600.0:
            ok = can_join()
            trace.append((round(time.monotonic() - t_end, 1), hub_sockets(port, "close-wait")))
            if ok:
                joined = time.monotonic() - t_end
                break
            time.sleep(0.5)
        out["master_joins_after_s"] = None if joined is None else round(joined, 2)
        out["close_wait_trace"] = trace[:: max(1, len(trace) // 8)]
    finally:
        hub.communicate("", timeout=20)
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="what", required=True)
    a = sub.add_parser("attack")
    a.add_argument("--seconds", type=float, default=40.0)
    a.add_argument("--settle", type=float, default=2.0)
    a.add_argument("--repeats", type=int, default=1)
    a.add_argument("--tls", action="store_true", help="mutual TLS, the slave as the hub")
    a.add_argument("--quiet-too", action="store_true", help="also runs without the attacker")
    h = sub.add_parser("healthy")
    h.add_argument("--hz", type=float, default=500.0)
    h.add_argument("--samples", type=int, default=10000)
    h.add_argument("--repeats", type=int, default=3)
    h.add_argument("--legacy", action="store_true", help="also the old BLOCK setting")
    f = sub.add_parser("flood")
    f.add_argument("--connections", type=int, default=3000)
    f.add_argument("--seconds", type=float, default=15.0)
    f.add_argument("--repeats", type=int, default=1)
    f.add_argument("--legacy", action="store_true", help="also zenoh's default admission")
    f.add_argument("--tcp", action="store_true", help="tcp/ with credentials, not mutual TLS")
    args = ap.parse_args()
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for _ in range(args.repeats):
            if args.what == "attack":
                for attack in (False, True) if args.quiet_too else (True,):
                    rows.append(attack_once(args.seconds, args.settle, attack, args.tls, Path(tmp)))
                    print(json.dumps(rows[-1]), flush=True)
            elif args.what == "flood":
                for legacy in (True, False) if args.legacy else (False,):
                    rows.append(
                        flood_once(args.connections, args.seconds, legacy, not args.tcp, Path(tmp))
                    )
                    print(json.dumps(rows[-1]), flush=True)
            else:
                for legacy in (True, False) if args.legacy else (False,):
                    rows.append(healthy_once(args.hz, args.samples, legacy, Path(tmp)))
                    print(json.dumps(rows[-1]), flush=True)
    if args.what == "attack":
        sel = [r for r in rows if r["attack"]]
        for k in [f"{s}_{what}" for s in STREAMS for what in ("longest_gap_s", "silent_s")]:
            print(f"attacked, median of {len(sel)}: {k} {statistics.median(r[k] for r in sel)}")
    elif args.what == "flood":
        for legacy in (True, False):
            sel = [r["master_joins_after_s"] for r in rows if r["legacy"] == legacy]
            if sel:
                name = "zenoh's defaults" if legacy else "current"
                print(f"{name}: a master joins {sel} s after the flood (each run)")
    else:
        for legacy in (True, False):
            sel = [r for r in rows if r["legacy"] == legacy]
            if sel:
                lost = sum(r["lost"] for r in sel)
                sent = sum(r["sent"] for r in sel)
                p99 = statistics.median(r["p99_ms"] for r in sel)
                name = "legacy (BLOCK)" if legacy else "current"
                print(f"{name}: lost {lost}/{sent}, p99 median {p99:.2f} ms")
    return 0


if __name__ == "__main__":
    sys.exit(main())
