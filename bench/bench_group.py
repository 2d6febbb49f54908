"""What a group costs: the slave tick and virtual time against the number of vehicles N.

For N in --sizes (default 1 2 4 8 16): a ring of N vehicles 0.8 m apart with the group's
avoidance and formation (no obstacles: (25g) with N eta q_max holds for every N here), the
operator wiggling the formation. Figures, medians over --repeats:
  - slave tick: us per slave_tick in CPython (the real-time slave's loop body, no I/O), p50 and
    p99 of single ticks; compiled: us per tick of a compiled loop of ticks;
  - virtual time: simulated s per wall s of run_teleop (--seconds of simulated time; compiled
    warm, its kernels loaded; CPython over a fifth of it), and group-task's own, compiled.
  - real time (--realtime S): the slave process flying the ring at 1 kHz for S seconds
    beside the relay (the hub) and the master (virtual stylus, a slow circle of the hand), as
    `quadteleop run` starts them: the slave loop's period error p50 / p99 / p99.9 / max, the
    ticks late by more than 1 ms and skipped, its CPU, and the states of every vehicle heard.
Real-time aim (issue 21): the slave holds 1 kHz with 8 vehicles.

    .venv/bin/python bench/bench_group.py [--sizes 1 2 4 8 16] [--repeats 3] [--json F]
    .venv/bin/python bench/bench_group.py --realtime 30 [--sizes 1 4 8 16]
    .venv/bin/python bench/bench_group.py --json F --figure bench/group.png
"""

from __future__ import annotations

import argparse
import json
import math
import os
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

from bench_realtime import circle_the_hand, free_port, stop_children

from core.jit import compiled, jit_enabled
from link.profiles import load_profile
from quadteleop.compose import build_slave, fleet_start
from quadteleop.cosim import run_teleop
from slave.tick import slave_tick, slave_tick_init
from world.scenario import load_scenario, scenario_from_dict


def ring(n: int, spacing_m: float = 0.8) -> dict[str, object]:
    """A scenario document: n vehicles on a ring `spacing_m` apart, wiggled by the operator."""
    radius = 0.0 if n == 1 else spacing_m / (2.0 * math.sin(math.pi / n))
    vehicles = []
    for k in range(n):
        a = 2.0 * math.pi * k / n
        r = [radius * math.cos(a), radius * math.sin(a), 0.0]
        vehicles.append({"start": [r[0], r[1], -1.0], "offset": r})
    return {
        "name": f"ring-{n}",
        "channel": "paper-35ms",
        "slave": {"eta": 5.0},
        "group": {"avoid_gain": 400.0, "avoid_distance_m": 0.6, "formation_gain": 0.5},
        "vehicles": vehicles,
        "operator": {"kind": "wiggle", "wiggle_amplitude_m": 0.03, "wiggle_frequency_hz": 0.5},
    }


def _ticks(p, s, k0: int, n: int):  # type: ignore[no-untyped-def]
    """n slave ticks with a fresh q every other one (compiled as a whole for the figure)."""
    q = (0.02, 0.01, -0.005)
    for k in range(k0, k0 + n):
        s, _ = slave_tick(p, s, k, k % 2 == 0, q)
    return s


def slave_cost(n: int, ticks: int, repeats: int) -> dict[str, float]:
    scn = scenario_from_dict(ring(n))
    p = build_slave(scn)
    out: dict[str, list[float]] = {"cpython_p50_us": [], "cpython_p99_us": [], "compiled_us": []}
    fast = compiled(_ticks) if jit_enabled() else None
    for _ in range(repeats):
        s = slave_tick_init(p, *fleet_start(scn))
        times = []
        for k in range(ticks):
            t0 = time.perf_counter_ns()
            s, _ = slave_tick(p, s, k, k % 2 == 0, (0.02, 0.01, -0.005))
            times.append(time.perf_counter_ns() - t0)
        times.sort()
        out["cpython_p50_us"].append(times[len(times) // 2] / 1e3)
        out["cpython_p99_us"].append(times[int(0.99 * (len(times) - 1))] / 1e3)
        if fast is not None:
            s = slave_tick_init(p, *fleet_start(scn))
            s = fast(p, s, 0, 10)  # (compiles, or loads from the cache)
            big = 20 * ticks
            t0 = time.perf_counter()
            fast(p, s, 10, big)
            out["compiled_us"].append((time.perf_counter() - t0) / big * 1e6)
    return {k: statistics.median(v) if v else math.nan for k, v in out.items()}


def virtual_speed(scn, seconds: float, repeats: int, jit: bool) -> float:  # type: ignore[no-untyped-def]
    profile = load_profile(scn.channel)
    if jit:
        run_teleop(scn, profile, duration_s=1.0, jit=True)  # kernels compiled or loaded
    rates = []
    for _ in range(repeats):
        m = run_teleop(scn, profile, duration_s=seconds, jit=jit).metrics
        rates.append(float(m["sim_time_s"]) / float(m["wall_time_s"]))
    return statistics.median(rates)


QT = [sys.executable, "-m", "quadteleop"]


def realtime_slave(n: int, seconds: float, compiled_tick: bool = False) -> dict[str, float]:
    """The slave process with the ring of n at 1 kHz beside the relay and the master for
    `seconds`: its loop's timing from its status, and the vehicle states heard a second."""
    from channel.control import SlaveStatus, record_decoder, to_json
    from channel.transport import (
        StreamPublisher,
        TransportConfig,
        declare_teleop_publisher,
        open_session,
        subscribe_latest,
    )
    from world.scenario import scenario_to_dict

    tmp = Path(tempfile.mkdtemp(prefix="bench-group-"))
    doc = tmp / f"ring-{n}.json"
    doc.write_text(json.dumps(scenario_to_dict(scenario_from_dict(ring(n)))))
    e = f"tcp/127.0.0.1:{free_port()}"
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    cmds = [
        [*QT, "channel", "--channel", "none", "--listen", e],
        [*QT, "slave", "--connect", e, "--scenario", str(doc)]
        + (["--compiled"] if compiled_tick else []),
        [*QT, "master", "--connect", e, "--device", "stylus", "--scenario", str(doc)],
    ]
    procs = [subprocess.Popen(c, env=env, stderr=subprocess.DEVNULL) for c in cmds]
    heard = [0] * n

    def count(i: int) -> object:
        return lambda _sample: heard.__setitem__(i, heard[i] + 1)

    try:
        cfg = TransportConfig(connect=(e,))
        with open_session(cfg) as session:
            k = cfg.keys
            status = subscribe_latest(session, k.slave_status, record_decoder((SlaveStatus,)))
            subs = [
                session.declare_subscriber(
                    k.slave_state if i == 0 else k.vehicle_state(i), count(i)
                )
                for i in range(n)
            ]
            hand = StreamPublisher(declare_teleop_publisher(session, k.master_hand))
            if not status.wait(timeout_s=900.0):  # (a compiled tick's first start compiles)
                raise SystemExit(f"N = {n}: the slave did not come up")
            stop = threading.Event()
            th = circle_the_hand(hand, stop)
            time.sleep(2.0)  # (the start-up left out: the counts from here)
            before, t_before = list(heard), time.monotonic()
            first = to_json(status.get().body)["timing"]  # type: ignore[union-attr]
            time.sleep(seconds)
            stop.set()
            th.join()
            span = time.monotonic() - t_before
            rate = min(h - b for h, b in zip(heard, before, strict=True)) / span
            t = to_json(status.get().body)["timing"]  # type: ignore[union-attr]
            for sub in subs:
                sub.undeclare()
    finally:
        stop_children(procs)
    ticks = max(1, t["ticks"] - first["ticks"])
    return {
        "p50_us": t["p50_us"], "p99_us": t["p99_us"], "p999_us": t["p999_us"],
        "max_us": t["max_us"], "late_per_10k": 1e4 * (t["late"] - first["late"]) / ticks,
        "skipped": t["skipped"] - first["skipped"],
        "cpu_percent": t.get("cpu_percent") or math.nan, "states_hz_least": rate,
    }  # fmt: skip


def figure(results: dict[str, object], path: Path) -> None:
    """Per-tick cost and virtual-time speed against N, both runtimes (log-log)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows: list[dict[str, float]] = results["sizes"]  # type: ignore[assignment]
    ns = [r["n"] for r in rows]
    fig, panels = plt.subplots(1, 2, figsize=(10, 3.8))
    curves = (
        ((("cpython_p50_us", "o-", "CPython tick, p50"),
          ("cpython_p99_us", "o:", "CPython tick, p99"),
          ("compiled_us", "s-", "compiled tick")), 1000.0, "1 kHz period", "slave tick [us]"),
        ((("virtual_compiled_x", "s-", "compiled"), ("virtual_cpython_x", "o-", "CPython")),
         1.0, "real time", "virtual time [x real time]"),
    )  # fmt: skip
    for ax, (lines, level, level_label, ylabel) in zip(panels, curves, strict=True):
        for key, style, label in lines:
            ax.loglog(ns, [r[key] for r in rows], style, label=label)
        ax.axhline(level, color="k", lw=0.8, ls="--", label=level_label)
        ax.set_xlabel("vehicles N")
        ax.set_ylabel(ylabel)
        ax.legend(fontsize=8)
    fig.suptitle("A group's cost: the slave tick and virtual time against N")
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[1, 2, 4, 8, 16])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--ticks", type=int, default=3000)
    ap.add_argument("--seconds", type=float, default=20.0)
    ap.add_argument("--realtime", type=float, metavar="S", help="the real-time slave for S s")
    ap.add_argument("--compiled", action="store_true", help="--realtime: the slave's --compiled")
    ap.add_argument("--json", type=Path, help="write (or, with --figure, read) the figures")
    ap.add_argument("--figure", type=Path, help="draw the figure from --json's file")
    args = ap.parse_args()
    if args.figure is not None:
        if args.json is None:
            raise SystemExit("--figure needs --json FILE (a run's figures)")
        figure(json.loads(args.json.read_text()), args.figure)
        print(f"wrote {args.figure}")
        return
    if args.realtime is not None:
        print(f"{'N':>3} {'period error p50':>17} {'p99':>9} {'p99.9':>9} {'max':>9} "
              f"{'late/10k':>9} {'skipped':>8} {'CPU':>6} {'states/s':>9}")  # fmt: skip
        for n in args.sizes:
            r = realtime_slave(n, args.realtime, args.compiled)
            print(
                f"{n:>3} {r['p50_us']:>14.1f} us {r['p99_us']:>6.0f} us {r['p999_us']:>6.0f} us "
                f"{r['max_us'] / 1e3:>6.1f} ms {r['late_per_10k']:>9.1f} {r['skipped']:>8.0f} "
                f"{r['cpu_percent']:>5.0f}% {r['states_hz_least']:>9.1f}",
                flush=True,
            )
        return
    sizes: list[dict[str, float]] = []
    results: dict[str, object] = {"sizes": sizes}

    print(
        f"{'N':>3} {'tick CPython p50':>17} {'p99':>8} {'compiled':>9} "
        f"{'virtual compiled':>17} {'CPython':>8}"
    )
    for n in args.sizes:
        cost = slave_cost(n, args.ticks, args.repeats)
        scn = scenario_from_dict(ring(n))
        fast = virtual_speed(scn, args.seconds, args.repeats, True) if jit_enabled() else math.nan
        slow = virtual_speed(scn, args.seconds / 5.0, 1, False)
        print(
            f"{n:>3} {cost['cpython_p50_us']:>14.1f} us {cost['cpython_p99_us']:>5.0f} us "
            f"{cost['compiled_us']:>6.2f} us {fast:>15.0f}x {slow:>7.1f}x",
            flush=True,
        )
        sizes.append({"n": n, **cost, "virtual_compiled_x": fast, "virtual_cpython_x": slow})
    if jit_enabled():
        gt = load_scenario("group-task")
        speed = virtual_speed(gt, 37.0, args.repeats, True)
        results["group_task_compiled_x"] = speed
        print(f"group-task, compiled: {speed:.0f}x real time")
    if args.json is not None:
        args.json.write_text(json.dumps(results, indent=1))
        print(f"wrote {args.json}")


if __name__ == "__main__":
    main()
