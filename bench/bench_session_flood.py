"""Session exhaustion with a read-only credential: sessions taken, who is locked out, how long.

The hub is the relay as `quadteleop run` starts it (`quadteleop channel --channel none
--listen tcp/127.0.0.1:PORT --auth CREDENTIALS`, a fresh credentials file, access control,
the admission limits of `channel.security`; `--tls`: the listener `tls/` with the relay's
certificate and mutual TLS, certificates from `quadteleop.certs.make_certs`, no password).
An attacker process holding only the monitor's credential (or certificate) opens sessions
with the project's own `channel.transport.open_session` (one attempt each, no retry) in a
loop, up to `--sessions`, keeping them open, until the hub refuses `--give-up` in a row.
Meanwhile a master (its own credential or certificate, `open_session`, no retry) tries to
join every `--period` s for `--during` s. Then the attacker either closes its sessions
(`close`), is killed with SIGKILL (`kill`), or, `--stop`, is frozen with SIGSTOP (its
sockets stay open, its keep-alives stop: a host that vanished); from that moment a master
tries every `--period` s until it joins (at most `--max-wait` s): the recovery.

zenoh 1.10: `transport/unicast/max_sessions` (default 1000) bounds the hub's transports, all
clients together; `transport/link/tx/lease` 10 s, `keep_alive` 4 (a keep-alive every 2.5 s);
`channel.security.apply_security` sets neither (it sets accept_timeout 2 s, accept_pending
1000). Printed: one JSON line per run, then the medians.

    .venv/bin/python bench/bench_session_flood.py [--sessions 1200] [--repeats 1] [--tls] [--stop]
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from bench_slow_subscriber import hub_sockets  # this folder: the script's own path

from channel.security import Role, Security, create_credentials
from channel.transport import TransportConfig, open_session

QT = [sys.executable, "-m", "quadteleop"]
ENV = {**os.environ, "PYTHONUNBUFFERED": "1"}
READY_ENV = "QUADTELEOP_READY_FILE"  # quadteleop.launcher.READY_ENV: the hub listens

# The attacker: opens sessions until `n` or `give_up` refusals in a row, prints one JSON
# line, then waits for "close" on stdin (closes every session, prints how long it took).
ATTACKER = r"""
import json, sys, time
from channel.security import Role, Security
from channel.transport import TransportConfig, open_session, close_session
ep, auth, ca, cert, key, n, give_up = sys.argv[1:8]
n, give_up = int(n), int(give_up)
tls = {} if ca == "-" else {"tls_root_ca": ca, "tls_cert": cert, "tls_key": key}
cfg = TransportConfig(connect=(ep,), connect_wait_s=0.0,
                      security=Security(Role.MONITOR, credentials=None if auth == "-" else auth),
                      **tls)
sessions, refused, first_refusal, error = [], 0, None, None
t0 = time.monotonic()
t_last = t0
while len(sessions) < n and refused < give_up:
    try:
        sessions.append(open_session(cfg))
        refused = 0
        t_last = time.monotonic()
    except Exception as e:
        refused += 1
        if first_refusal is None:
            first_refusal, error = time.monotonic() - t0, " ".join(str(e).split())[:300]
print(json.dumps({"opened": len(sessions), "open_s": round(t_last - t0, 2),
                  "first_refusal_s": None if first_refusal is None else round(first_refusal, 2),
                  "error": error}), flush=True)
sys.stdin.readline()
t = time.monotonic()
for s in sessions:
    close_session(s)
print(json.dumps({"closed_s": round(time.monotonic() - t, 2)}), flush=True)
"""


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def rss_mb(pid: int) -> float | None:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return round(int(line.split()[1]) / 1024, 1)
    except OSError:
        pass
    return None


class Setup:
    """Credentials or certificates, and the hub as `quadteleop run` starts it."""

    def __init__(self, tmp: Path, tls: bool) -> None:
        self.tls = tls
        self.port = free_port()
        tag = time.monotonic_ns()
        self.certs: dict[str, Path] | None = None
        self.auth: Path | None = None
        if tls:
            from quadteleop.certs import make_certs

            self.certs = make_certs(tmp / f"tls-{tag}", ["127.0.0.1"])
            self.ep = f"tls/127.0.0.1:{self.port}"
            c = self.certs
            extra = ["--tls-cert", str(c["relay"]), "--tls-key", str(c["relay-key"]),
                     "--tls-root-ca", str(c["ca"])]  # fmt: skip
        else:
            self.auth = create_credentials(tmp / f"auth-{tag}")
            self.ep = f"tcp/127.0.0.1:{self.port}"
            extra = ["--auth", str(self.auth)]
        ready = tmp / f"ready-{tag}"
        self.hub_log = tmp / f"hub-{tag}.err"
        self.hub = subprocess.Popen(
            [*QT, "channel", "--channel", "none", "--listen", self.ep, *extra],
            env={**ENV, READY_ENV: str(ready)},
            stdout=subprocess.DEVNULL,
            stderr=open(self.hub_log, "w"),
        )
        deadline = time.monotonic() + 30.0
        while not ready.exists():
            if self.hub.poll() is not None or time.monotonic() > deadline:
                raise RuntimeError(f"hub did not listen: {self.hub_log.read_text()[-500:]}")
            time.sleep(0.05)
        self.master = self._cfg(Role.MASTER)

    def _cfg(self, role: Role) -> TransportConfig:
        tls: dict[str, str] = {}
        if self.certs is not None:
            tls = {"tls_root_ca": str(self.certs["ca"]), "tls_cert": str(self.certs[str(role)]),
                   "tls_key": str(self.certs[f"{role}-key"])}  # fmt: skip
        return TransportConfig(
            connect=(self.ep,), connect_wait_s=0.0,
            security=Security(role, credentials=self.auth), **tls,  # type: ignore[arg-type]
        )  # fmt: skip

    def attacker_argv(self, n: int, give_up: int) -> list[str]:
        files = ["-"] * 3
        if self.certs is not None:
            files = [str(self.certs[k]) for k in ("ca", "monitor", "monitor-key")]
        return [sys.executable, "-c", ATTACKER, self.ep, str(self.auth or "-"), *files,
                str(n), str(give_up)]  # fmt: skip

    def master_joins(self) -> tuple[bool, float]:
        """(joined, seconds the attempt took): one `open_session`, no retry, then closed."""
        t = time.monotonic()
        try:
            with open_session(self.master):
                return True, time.monotonic() - t
        except Exception:
            return False, time.monotonic() - t

    def close(self) -> None:
        if self.hub.poll() is None:
            self.hub.send_signal(signal.SIGINT)
            try:
                self.hub.wait(timeout=30)
            except subprocess.TimeoutExpired:
                self.hub.kill()
                self.hub.wait()


def run_once(how: str, args: argparse.Namespace, tmp: Path) -> dict[str, Any]:
    setup = Setup(tmp, args.tls)
    out: dict[str, Any] = {"case": how, "tls": args.tls, "asked": args.sessions}
    attacker = None
    try:
        ok, took = setup.master_joins()
        assert ok, f"a master cannot join before the flood: {setup.hub_log.read_text()[-500:]}"
        out["before_master_join_s"] = round(took, 3)
        out["hub_rss_before_mb"] = rss_mb(setup.hub.pid)
        attacker = subprocess.Popen(
            setup.attacker_argv(args.sessions, args.give_up),
            env=ENV, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True,
        )  # fmt: skip
        assert attacker.stdout is not None and attacker.stdin is not None
        line = attacker.stdout.readline()
        if not line:
            raise RuntimeError(f"attacker died (rc {attacker.wait()})")
        out.update(json.loads(line))
        out["hub_sockets_during"] = hub_sockets(setup.port)
        out["hub_rss_during_mb"] = rss_mb(setup.hub.pid)
        # While the sessions are open: a master every `period` s for `during` s.
        tries = joins = 0
        t_end = time.monotonic() + args.during
        while time.monotonic() < t_end:
            t = time.monotonic()
            ok, _ = setup.master_joins()
            tries, joins = tries + 1, joins + ok
            time.sleep(max(0.0, args.period - (time.monotonic() - t)))
        out["during_master_joins"] = f"{joins}/{tries}"
        # Release: close, SIGKILL or SIGSTOP; a master every `period` s until it joins.
        t0 = time.monotonic()
        if how == "close":
            attacker.stdin.write("close\n")
            attacker.stdin.flush()
        elif how == "kill":
            attacker.kill()
        else:
            attacker.send_signal(signal.SIGSTOP)
        refused = 0
        joined_at = None
        last_ok_start = None
        while time.monotonic() - t0 < args.max_wait:
            t = time.monotonic()
            ok, _ = setup.master_joins()
            if ok:
                joined_at, last_ok_start = time.monotonic() - t0, t - t0
                break
            refused += 1
            time.sleep(max(0.0, args.period - (time.monotonic() - t)))
        out["after_refused_tries"] = refused
        out["recovery_s"] = None if joined_at is None else round(joined_at, 2)
        out["recovery_try_started_s"] = None if last_ok_start is None else round(last_ok_start, 2)
        if how == "close":
            line = attacker.stdout.readline()
            out.update(json.loads(line) if line else {"closed_s": None})
        out["hub_sockets_after"] = hub_sockets(setup.port)
        out["hub_alive"] = setup.hub.poll() is None
    finally:
        if attacker is not None and attacker.poll() is None:
            attacker.kill()  # SIGKILL works on a stopped process too
            attacker.wait()
        setup.close()
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sessions", type=int, default=1200, help="sessions the attacker asks for")
    ap.add_argument("--give-up", type=int, default=3, help="refusals in a row that stop it")
    ap.add_argument("--during", type=float, default=10.0, help="s of master tries in the flood")
    ap.add_argument("--period", type=float, default=0.5, help="s between a master's tries")
    ap.add_argument("--max-wait", type=float, default=120.0, help="s of tries after release")
    ap.add_argument("--repeats", type=int, default=1)
    ap.add_argument("--tls", action="store_true", help="mutual TLS (the monitor certificate)")
    ap.add_argument("--stop", action="store_true", help="also SIGSTOP the attacker (frozen)")
    ap.add_argument("--cases", default="close,kill", help="comma-separated: close, kill, stop")
    args = ap.parse_args()
    cases = [c for c in args.cases.split(",") if c]
    if args.stop and "stop" not in cases:
        cases.append("stop")
    assert set(cases) <= {"close", "kill", "stop"}, cases
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for _ in range(args.repeats):
            for how in cases:
                rows.append(run_once(how, args, Path(tmp)))
                print(json.dumps(rows[-1]), flush=True)
    link = "mutual TLS, monitor certificate" if args.tls else "tcp/, monitor credential"
    for how in cases:
        sel = [r for r in rows if r["case"] == how]

        def med(k: str, sel: list[dict[str, Any]] = sel) -> Any:
            xs = [r[k] for r in sel if r.get(k) is not None]
            return statistics.median(xs) if xs else None

        during = ", ".join(r["during_master_joins"] for r in sel)
        print(f"{link}, {how}, {len(sel)} run(s), medians:")
        print(f"  attacker sessions opened {med('opened')} of {args.sessions} in "
              f"{med('open_s')} s; first refusal at {med('first_refusal_s')} s")  # fmt: skip
        print(f"  master before the flood: joins in {med('before_master_join_s')} s")
        print(f"  master during the flood: joined {during} tries")
        print(f"  master after {how}: joins {med('recovery_s')} s later "
              f"(refused {med('after_refused_tries')} tries first)")  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
