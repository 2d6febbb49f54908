"""Per-tick cost of the master and slave ticks, as the real-time nodes run them (no I/O).

master: device.read, master_tick (a y(k) every 4th tick, a hand target every 8th), apply_force,
advance -- the real-time master's loop body without zenoh; slave: slave_tick with a fresh q(k)
every other tick near the paper's column; cosim: run_teleop's wall time per master tick (the
paper task over paper-35ms, 20 s). Each figure is the median over `--repeats` runs of the run's
p50 or p99 (one core, this process), so a noisy shared machine shows as spread.

    .venv/bin/python bench/bench_tick.py [--repeats 5] [--ticks 40000]
"""

from __future__ import annotations

import argparse
import math
import statistics
import time

from link.profiles import load_profile
from master.devices import VirtualStylusDevice
from master.tick import hand_due, master_tick, master_tick_init
from quadteleop.compose import compose
from quadteleop.cosim import run_teleop
from slave.tick import slave_tick, slave_tick_init
from world.scenario import load_scenario


def pct(xs: list[int], p: float) -> float:
    xs = sorted(xs)
    return float(xs[int(p / 100.0 * (len(xs) - 1))])


def master_ticks(n: int) -> list[int]:
    comp = compose(load_scenario("paper-task"))
    p = comp.master
    dev = VirtualStylusDevice(p.laws.stylus)
    dev.open()
    dev.arm()
    s = master_tick_init(p)
    target = (0.0, 0.0, 0.0)
    out: list[int] = []
    clock = time.perf_counter_ns
    for k in range(n):
        t0 = clock()
        t = k * p.dt_s
        y_fresh = k % 4 == 0
        y = (0.01 * math.sin(t), 0.0, 0.005)
        due = hand_due(p, k)
        if due:
            target = (0.05 * math.sin(t), 0.02, 0.0)
        q, qd = dev.read()
        s, o = master_tick(p, s, k, q, qd, due, target, y_fresh, y)
        dev.apply_force(o.tau_N)
        dev.advance(p.dt_s, o.hand_N)
        out.append(clock() - t0)
    return out


def slave_ticks(n: int) -> list[int]:
    scn = load_scenario("paper-task")
    p = compose(scn).slave
    s = slave_tick_init(p, scn.start, scn.mass_init_kg)
    out: list[int] = []
    clock = time.perf_counter_ns
    for k in range(n):
        t0 = clock()
        t = k * p.dt_s
        q = (0.03 * math.sin(t), 0.01, -0.01)
        s, o = slave_tick(p, s, k, k % 2 == 0, q)
        out.append(clock() - t0)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--ticks", type=int, default=40000)
    args = ap.parse_args()
    for name, fn, n in (
        ("master tick (2 kHz body, no I/O)", master_ticks, args.ticks),
        ("slave tick (1 kHz body, no I/O)", slave_ticks, args.ticks // 2),
    ):
        runs = [fn(n) for _ in range(args.repeats)]
        p50 = statistics.median(pct(r, 50) for r in runs) / 1e3
        p99 = statistics.median(pct(r, 99) for r in runs) / 1e3
        print(f"{name}: p50 {p50:.2f} us, p99 {p99:.2f} us (median of {args.repeats} runs)")
    scn = load_scenario("paper-task")
    prof = load_profile("paper-35ms")
    walls = []
    for r in range(max(3, args.repeats // 2)):
        res = run_teleop(scn, prof, seed=r, duration_s=20.0)
        wall = res.metrics["wall_time_s"]
        assert isinstance(wall, float)
        walls.append(wall / (20.0 * scn.rates.master_hz))
    per_tick_us = 1e6 * statistics.median(walls)
    print(f"cosim per master tick (paper task, paper-35ms, 20 s): {per_tick_us:.2f} us")


if __name__ == "__main__":
    main()
