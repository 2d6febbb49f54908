"""What a flood costs the 2 kHz master loop: the stack with and without a hostile client.

Starts relay (the hub, with per-run credentials and access control), slave and master (the
virtual stylus, idle hand) for `--seconds`, and in the flooded runs an attacker process
holding the web UI's credentials that puts valid hand targets on `master/hand` as fast as it
can for the whole run (the issue's 128 kHz attack), plus one that tries `relay/y` with the
relay's credentials (refused by the hub). Runs alternate, quiet and flooded, `--repeats`
times; the master's own statistics are read from its final status:
  - period error p50 / p99 / p99.9 and ticks late by more than 1 ms (per 10^4);
  - hand samples offered by the attacker, and what reached the master (accepted + rejected).

    .venv/bin/python bench/bench_flood.py [--seconds 20] [--repeats 2] [--rt]

The attackers are two processes spinning on a 2-core machine: what they cost the loop beyond
the messages themselves is CPU time taken from it, which `--rt` (SCHED_FIFO) wins back.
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
import time
from pathlib import Path

from channel.control import MasterStatus, SlaveStatus, record_decoder, to_json
from channel.security import Role, Security, create_credentials
from channel.transport import TransportConfig, open_session, subscribe_latest
from core.modes import Failsafe

QT = [sys.executable, "-m", "quadteleop"]

ATTACKER = r"""
import sys, time
from channel.security import Role, Security
from channel.transport import TransportConfig, open_session, declare_teleop_publisher
from channel.wire import Kind, encode_vec3
ep, auth, seconds, role, key = sys.argv[1:6]
seconds = float(seconds)
cfg = TransportConfig(connect=(ep,), security=Security(Role(role), credentials=auth))
n = 0
with open_session(cfg) as s:
    pub = declare_teleop_publisher(s, f"quadteleop/default/{key}")
    data = encode_vec3(Kind.HAND_TARGET if key == "master/hand" else Kind.SLAVE_Y, 1,
                       time.monotonic_ns(), (10.0, 0.0, 0.0), 77)
    t_end = time.monotonic() + seconds
    while time.monotonic() < t_end:
        for _ in range(100):
            pub.put(data)
        n += 100
print(n / seconds)
"""


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def run_once(seconds: float, flood: bool, tmp: Path, rt: bool) -> dict:
    auth = create_credentials(tmp / f"auth-{time.monotonic_ns()}")
    port = free_port()
    e = f"tcp/127.0.0.1:{port}"
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    common = ["--auth", str(auth)]
    procs = [
        subprocess.Popen(
            [*QT, "channel", "--channel", "none", "--listen", e, *common],
            env=env,
            stderr=subprocess.DEVNULL,
        ),
        subprocess.Popen(
            [*QT, "slave", "--connect", e, *common], env=env, stderr=subprocess.DEVNULL
        ),
        subprocess.Popen(
            [
                *QT,
                "master",
                "--connect",
                e,
                "--device",
                "stylus",
                "--duration",
                str(seconds + 3.0),
                "--recordings",
                str(tmp / "rec"),
                *common,
            ],
            env=env,
            stderr=subprocess.DEVNULL,
        ),
    ]
    attackers = []
    mon = TransportConfig(connect=(e,), security=Security(Role.MONITOR, credentials=auth))
    with open_session(mon) as s:
        st = subscribe_latest(s, mon.keys.master_status, record_decoder((MasterStatus,)))
        sst = subscribe_latest(s, mon.keys.slave_status, record_decoder((SlaveStatus,)))
        modes: set[str] = set()
        st.wait_for(lambda m: m.body.t_s > 1.0, timeout_s=30.0)
        if flood:
            for role, key in (("webui", "master/hand"), ("relay", "relay/y")):
                attackers.append(
                    subprocess.Popen(
                        [sys.executable, "-c", ATTACKER, e, str(auth), str(seconds), role, key],
                        env=env,
                        stdout=subprocess.PIPE,
                        stderr=subprocess.DEVNULL,
                        text=True,
                    )
                )
        t_end = time.monotonic() + seconds + 30.0
        while not st.wait_for(lambda m: m.body.final, timeout_s=0.25):
            slave = sst.get()
            if slave is not None:
                modes.add(Failsafe(slave.body.failsafe).name.lower())
            if time.monotonic() > t_end:
                break
        final = to_json(st.get().body)
    offered = [float(a.communicate(timeout=30)[0] or 0.0) for a in attackers]
    for p in procs:
        p.send_signal(2)
    for p in procs:
        p.wait(timeout=10)
    t = final["timing"]
    hand = final["rejects"]["hand"]
    return {
        "flood": flood,
        "p50_us": t["p50_us"],
        "p99_us": t["p99_us"],
        "p999_us": t["p999_us"],
        "late_per_1e4": 1e4 * t["late"] / max(1, t["ticks"]),
        "hand_offered_hz": offered[0] if offered else 0.0,
        "y_offered_hz": offered[1] if offered else 0.0,
        "hand_reaching_master_hz": (final["hand_received"] + sum(hand.values())) / seconds,
        "y_rejected": final["rejects"]["y"],
        "slave_failsafe_seen": sorted(modes),
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=20.0)
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--rt", action="store_true", help="the master's loop under SCHED_FIFO")
    args = ap.parse_args()
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for _ in range(args.repeats):
            for flood in (False, True):
                rows.append(run_once(args.seconds, flood, Path(tmp), args.rt))
                print(json.dumps(rows[-1]), flush=True)
    for flood in (False, True):
        sel = [r for r in rows if r["flood"] == flood]

        def med(key: str, sel=sel) -> float:
            return statistics.median(r[key] for r in sel)

        print(
            f"{'flooded' if flood else 'quiet  '}: p99 {med('p99_us'):.1f} us, "
            f"p99.9 {med('p999_us'):.1f} us, late {med('late_per_1e4'):.2f} per 10^4, "
            f"hand offered {med('hand_offered_hz'):.0f} Hz, "
            f"reaching the master {med('hand_reaching_master_hz'):.0f} Hz"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
