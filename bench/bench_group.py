"""What a group costs: the slave tick and virtual time against the number of vehicles N.

For N in --sizes (default 1 2 4 8 16): a ring of N vehicles 0.8 m apart with the group's
avoidance and formation (no obstacles: (25g) with N eta q_max holds for every N here), the
operator wiggling the formation. Figures, medians over --repeats:
  - slave tick: us per slave_tick in CPython (the real-time slave's loop body, no I/O), p50 and
    p99 of single ticks; compiled: us per tick of a compiled loop of ticks;
  - virtual time: simulated s per wall s of run_teleop (--seconds of simulated time; compiled
    warm, its kernels loaded; CPython over a fifth of it), and group-task's own, compiled.
Real-time aim (issue 21): the slave holds 1 kHz with 8 vehicles: its p99 tick under 1000 us.

    .venv/bin/python bench/bench_group.py [--sizes 1 2 4 8 16] [--repeats 3] [--seconds 20]
"""

from __future__ import annotations

import argparse
import math
import statistics
import time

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


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[1, 2, 4, 8, 16])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--ticks", type=int, default=3000)
    ap.add_argument("--seconds", type=float, default=20.0)
    args = ap.parse_args()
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
    if jit_enabled():
        gt = load_scenario("group-task")
        print(f"group-task, compiled: {virtual_speed(gt, 37.0, args.repeats, True):.0f}x real time")


if __name__ == "__main__":
    main()
