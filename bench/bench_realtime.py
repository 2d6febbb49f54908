"""The whole real-time stack on this machine: master period, relay timer, round trip.

Starts `quadteleop run --headless`-style children (relay, slave, master with the virtual
stylus; and the web UI with --ui), drives the stylus with a slow circular hand motion from a
client session, and after `--seconds` reads the processes' own statistics:
  - master: period error p50 / p99 / p99.9 / max and ticks late by more than 1 ms;
  - relay: delay error (realised publish time minus the delivery time the profile drew),
    p50 / p99, under the `--profile` (default paper-35ms);
  - round trip q(k) -> relay -> slave -> echo -> master on the master's clock, in a second
    run with the impairment off (profile none).

    .venv/bin/python bench/bench_realtime.py [--seconds 60] [--rt] [--ui]

`--rt` pins the master's loop to the last CPU with SCHED_FIFO (the slave and relay share the
other: on two cores, two real-time spinners starve the relay).
"""

from __future__ import annotations

import argparse
import math
import os
import signal
import socket
import subprocess
import sys
import threading
import time

from channel.control import ChannelStats, MasterStatus, record_decoder, to_json
from channel.transport import (
    StreamPublisher,
    TransportConfig,
    declare_teleop_publisher,
    open_session,
    subscribe_latest,
)
from channel.wire import Kind

QT = [sys.executable, "-m", "quadteleop"]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def stop_children(procs: list[subprocess.Popen], timeout_s: float = 10.0) -> None:
    """SIGINT to every child, then wait for each; kill one that hangs."""
    for p in procs:
        p.send_signal(signal.SIGINT)
    for p in procs:
        try:
            p.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            p.kill()


def circle_the_hand(hand: StreamPublisher, stop: threading.Event) -> threading.Thread:
    """A thread sending a slow circle of hand targets (3 cm, 0.5 rad/s) at 60 Hz until
    `stop` is set (the operator of the real-time benchmarks)."""

    def operator() -> None:
        t0 = time.monotonic()
        while not stop.wait(1 / 60):
            t = time.monotonic() - t0
            hand.put_vec3(
                Kind.HAND_TARGET, (0.03 * math.cos(0.5 * t), 0.03 * math.sin(0.5 * t), 0.0)
            )

    th = threading.Thread(target=operator, daemon=True)
    th.start()
    return th


def run_once(profile: str, seconds: float, rt: bool, ui: bool, spin: list[str]) -> dict:
    port = free_port()
    e = f"tcp/127.0.0.1:{port}"
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    rtf = ["--rt"] if rt else []
    cmds = [
        [*QT, "channel", "--channel", profile, "--listen", e],
        [*QT, "slave", "--connect", e],
        [*QT, "master", "--connect", e, "--device", "stylus", *rtf, *spin],
    ]
    if ui:
        cmds.append([*QT, "webui", "--connect", e, "--port", str(free_port())])
    procs = [subprocess.Popen(c, env=env, stderr=subprocess.DEVNULL) for c in cmds]
    try:
        cfg = TransportConfig(connect=(e,))
        with open_session(cfg) as session:
            k = cfg.keys
            mstat = subscribe_latest(session, k.master_status, record_decoder((MasterStatus,)))
            cstat = subscribe_latest(session, k.channel_stats, record_decoder((ChannelStats,)))
            hand = StreamPublisher(declare_teleop_publisher(session, k.master_hand))
            if not mstat.wait(timeout_s=30.0):
                raise SystemExit("the master did not come up")
            stop = threading.Event()
            th = circle_the_hand(hand, stop)
            # Statistics are cumulative since each process started: discard the start-up.
            time.sleep(seconds)
            stop.set()
            th.join()
            m = to_json(mstat.get().body)
            c_msg = cstat.get()
            c = to_json(c_msg.body) if c_msg is not None else {}
    finally:
        stop_children(procs, 5.0)
    return {"master": m, "channel": c}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--profile", default="paper-35ms")
    ap.add_argument("--rt", action="store_true", help="CPU affinity and SCHED_FIFO")
    ap.add_argument("--ui", action="store_true", help="also run the web UI process")
    ap.add_argument("--spin-us", type=float, help="the master's spin window (default: its own)")
    args = ap.parse_args()
    tag = f"{'RT' if args.rt else 'no RT'}{', web UI' if args.ui else ''}"
    if args.spin_us is not None:
        tag += f", master spin {args.spin_us:g} us"
    spin = [] if args.spin_us is None else ["--spin-us", str(args.spin_us)]
    a = run_once(args.profile, args.seconds, args.rt, args.ui, spin)
    t = a["master"]["timing"]
    per_10k = 1e4 * t["late"] / max(t["ticks"], 1)
    print(f"whole stack, {args.seconds:.0f} s, {tag}, profile {args.profile}")
    print(
        f"  master 2 kHz period error: p50 {t['p50_us']:.1f} us, p99 {t['p99_us']:.1f} us, "
        f"p99.9 {t['p999_us']:.0f} us, max {t['max_us'] / 1e3:.1f} ms; late > 1 ms: "
        f"{t['late']} of {t['ticks']} ticks ({per_10k:.1f} per 10,000), skipped "
        f"{t['skipped']}; master loop CPU {t.get('cpu_percent') or float('nan'):.1f} % of a core"
    )
    for d in ("q", "y"):
        s = a["channel"].get(d, {})
        print(
            f"  relay {d}: delay error p50 {s.get('timer_error_p50_us', float('nan')):.0f} us,"
            f" p99 {s.get('timer_error_p99_us', float('nan')):.0f} us, max "
            f"{s.get('timer_error_max_us', float('nan')):.0f} us; realised delay mean "
            f"{s.get('delay_mean_ms', float('nan')):.2f} ms, std "
            f"{s.get('delay_std_ms', float('nan')):.2f} ms, loss {s.get('drop_rate', 0):.4f}"
        )
    b = run_once("none", args.seconds, args.rt, args.ui, spin)
    r = b["master"]["round_trip"]
    print(
        f"  round trip master -> relay -> slave -> master, impairment off: p50 "
        f"{r['p50_ms']:.2f} ms, p99 {r['p99_ms']:.2f} ms, p99.9 {r['p999_ms']:.2f} ms, "
        f"max {r['max_ms']:.1f} ms ({r['count']} echoes)"
    )


if __name__ == "__main__":
    main()
