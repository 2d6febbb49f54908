"""Which congestion control for the teleoperation streams: DROP or BLOCK? Measure it.

Two processes on loopback, as in a real-time run: this one publishes MASTER_Q samples at
`--rate` Hz through `channel.transport` (express=True, Priority.REAL_TIME), a child process
subscribes and records, per run, the sequence numbers that arrived and the one-way latency
(receive monotonic_ns - send monotonic_ns, one host clock). Runs alternate DROP and BLOCK.
Reported per congestion control: samples lost, lost bursts, latency percentiles, and how
long put() took (BLOCK's cost, if any). The verdict is recorded in channel/transport.py.

    .venv/bin/python bench/bench_zenoh_qos.py [--n 5000] [--rate 2000] [--reps 3] [--json]
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import zenoh  # noqa: E402

from channel.transport import (  # noqa: E402
    StreamPublisher,
    TransportConfig,
    declare_control_publisher,
    declare_teleop_publisher,
    open_session,
    wait_for_subscribers,
)
from channel.wire import Kind, Rejects, decode_json, decode_sample, encode_master_q  # noqa: E402

RUN_KEY = "bench/qos/run"
CTL_KEY = "bench/qos/ctl"
CONGESTION = {"DROP": zenoh.CongestionControl.DROP, "BLOCK": zenoh.CongestionControl.BLOCK}


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _percentile(sorted_values: list[float], p: float) -> float:
    if not sorted_values:
        return float("nan")
    i = min(len(sorted_values) - 1, max(0, round(p / 100.0 * (len(sorted_values) - 1))))
    return sorted_values[i]


def _bursts(missing: list[int]) -> int:
    return sum(1 for i, s in enumerate(missing) if i == 0 or missing[i - 1] != s - 1)


def subscriber(port: int) -> None:
    """Child: listen, record every run, print one JSON line per run on request."""
    runs: dict[str, list[tuple[int, int]]] = {}
    current: list[list[tuple[int, int]]] = [[]]
    rejects = Rejects()
    lock = threading.Lock()
    done = threading.Event()

    def on_run(sample: zenoh.Sample) -> None:
        now = time.monotonic_ns()
        s = decode_sample(sample.payload.to_bytes(), Kind.MASTER_Q, rejects)
        if s is not None:
            with lock:
                current[0].append((s.seq, now - round(s.send_time_s * 1e9)))

    def on_ctl(sample: zenoh.Sample) -> None:
        m = decode_json(sample.payload.to_bytes(), rejects)
        if m is None:
            return
        cmd = m.body
        with lock:
            if cmd["op"] == "start":
                current[0] = runs.setdefault(cmd["run"], [])
            elif cmd["op"] == "end":
                got = runs.get(cmd["run"], [])
                seqs = {seq for seq, _ in got}
                missing = [k for k in range(cmd["sent"]) if k not in seqs]
                lat = sorted(d * 1e-6 for _, d in got)
                out = {
                    "run": cmd["run"],
                    "received": len(got),
                    "lost": len(missing),
                    "bursts": _bursts(missing),
                    "lat_ms": [_percentile(lat, p) for p in (50, 99, 99.9, 100)],
                }
                print(json.dumps(out), flush=True)
            elif cmd["op"] == "quit":
                done.set()

    with open_session(TransportConfig.loopback_listener(port)) as session:
        session.declare_subscriber(RUN_KEY, on_run)
        session.declare_subscriber(CTL_KEY, on_ctl)
        print("ready", flush=True)
        done.wait(600)


def publish_run(
    session: zenoh.Session, ctl: StreamPublisher, name: str, cc: str, n: int, rate_hz: float
) -> dict:
    pub = declare_teleop_publisher(session, RUN_KEY, congestion_control=CONGESTION[cc])
    try:
        if not wait_for_subscribers(pub, 5.0):
            raise RuntimeError("subscriber did not match")
        ctl.put_json({"op": "start", "run": name})
        time.sleep(0.05)  # a bench, not a test: let the start command land first
        period_ns = round(1e9 / rate_hz)
        put_ns: list[int] = []
        late = 0
        t0 = time.monotonic_ns() + period_ns
        for k in range(n):
            deadline = t0 + k * period_ns
            # Sleep until 0.3 ms before the deadline, then spin (FACTS: holds 2 kHz here).
            slack = deadline - time.monotonic_ns() - 300_000
            if slack > 0:
                time.sleep(slack * 1e-9)
            while time.monotonic_ns() < deadline:
                pass
            now = time.monotonic_ns()
            if now - deadline > period_ns:
                late += 1
            data = encode_master_q(k, now, (0.01 * (k % 100), 0.0, -0.5))
            pub.put(data)
            put_ns.append(time.monotonic_ns() - now)
        time.sleep(0.3)
        ctl.put_json({"op": "end", "run": name, "sent": n})
    finally:
        pub.undeclare()
    put_us = sorted(x * 1e-3 for x in put_ns)
    return {"put_us": [_percentile(put_us, p) for p in (50, 99, 100)], "late_ticks": late}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--role", choices=("pub", "sub"), default="pub")
    ap.add_argument("--port", type=int, default=0)
    ap.add_argument("--n", type=int, default=5000, help="samples per run")
    ap.add_argument("--rate", type=float, default=2000.0, help="publication rate (Hz)")
    ap.add_argument("--reps", type=int, default=3, help="runs of each congestion control")
    ap.add_argument("--json", action="store_true", help="print the results as JSON")
    args = ap.parse_args()
    if args.role == "sub":
        subscriber(args.port)
        return

    port = args.port or _free_port()
    child = subprocess.Popen(
        [sys.executable, __file__, "--role", "sub", "--port", str(port)],
        stdout=subprocess.PIPE,
        text=True,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )
    assert child.stdout is not None
    results: dict[str, list[dict]] = {"DROP": [], "BLOCK": []}
    try:
        if child.stdout.readline().strip() != "ready":
            raise RuntimeError("subscriber failed to start")
        with open_session(TransportConfig.loopback_connector(port)) as session:
            ctl_pub = declare_control_publisher(session, CTL_KEY)
            if not wait_for_subscribers(ctl_pub, 5.0):
                raise RuntimeError("control subscriber did not match")
            ctl = StreamPublisher(ctl_pub)
            for rep in range(args.reps):
                for cc in ("DROP", "BLOCK"):
                    name = f"{cc}-{rep}"
                    local = publish_run(session, ctl, name, cc, args.n, args.rate)
                    remote = json.loads(child.stdout.readline())
                    results[cc].append({**remote, **local})
                    if not args.json:
                        print(f"{name}: {results[cc][-1]}", flush=True)
            ctl.put_json({"op": "quit"})
        child.wait(10)
    finally:
        if child.poll() is None:
            child.kill()
            child.wait()

    summary = {}
    for cc, runs in results.items():
        summary[cc] = {
            "runs": len(runs),
            "sent": args.n * len(runs),
            "lost": sum(r["lost"] for r in runs),
            "bursts": sum(r["bursts"] for r in runs),
            "lat_ms_p50": max(r["lat_ms"][0] for r in runs),
            "lat_ms_p99": max(r["lat_ms"][1] for r in runs),
            "lat_ms_p99.9": max(r["lat_ms"][2] for r in runs),
            "lat_ms_max": max(r["lat_ms"][3] for r in runs),
            "put_us_p50": max(r["put_us"][0] for r in runs),
            "put_us_p99": max(r["put_us"][1] for r in runs),
            "put_us_max": max(r["put_us"][2] for r in runs),
            "late_ticks": sum(r["late_ticks"] for r in runs),
        }
    if args.json:
        print(json.dumps({"n": args.n, "rate_hz": args.rate, "summary": summary}, indent=2))
        return
    print(f"\n{args.reps} runs x {args.n} samples at {args.rate:g} Hz (worst run per column)")
    print("cc     lost/sent  bursts  p50 ms  p99 ms  p99.9 ms  max ms  put p99 us  put max us")
    for cc, s in summary.items():
        print(
            f"{cc:<6} {s['lost']:>4}/{s['sent']:<5} {s['bursts']:>6}  {s['lat_ms_p50']:6.3f}  "
            f"{s['lat_ms_p99']:6.3f}  {s['lat_ms_p99.9']:8.3f}  {s['lat_ms_max']:6.2f}  "
            f"{s['put_us_p99']:10.1f}  {s['put_us_max']:10.1f}"
        )


if __name__ == "__main__":
    main()
