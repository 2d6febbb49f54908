"""The two runtimes of virtual time, measured in one run: CPython against numba (core/jit.py).

Interleaved, in this one process (one core), kernels loaded from the cache:
- the paper task (Sec. 5.3) per channel profile: simulated seconds per wall second of the whole
  run, and of the compiled loop alone (`_loop`: ticks, stylus, task script, receivers; the
  channel's seeded draws stay in CPython, `_DrawnLink.draw`);
- the flight experiments (Sec. 5.1, 5.2; mixed and dynamic plant);
- one tick called from Python (what a real-time node would pay to call the compiled tick);
- `quadteleop sim teleop --scenario paper-task --json` end to end, in a fresh process each time.
Sweeps: bench/bench_sweep.py. Medians with p10 and p90 (or min and max for few runs): the
machine is shared and noisy.

    .venv/bin/python bench/bench_jit.py [--repeats 7]
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import time
from pathlib import Path

import quadteleop.cosim as cosim
from core.jit import compiled
from link.profiles import load_profile
from quadteleop.compose import compose
from quadteleop.flight import FlightConfig, run_flight
from world.scenario import load_scenario

ROOT = Path(__file__).resolve().parents[1]


def spread(xs: list[float]) -> str:
    xs = sorted(xs)
    if len(xs) >= 5:
        q = statistics.quantiles(xs, n=10)
        return f"median {statistics.median(xs):.1f}, p10 {q[0]:.1f}, p90 {q[-1]:.1f}"
    return f"median {statistics.median(xs):.1f}, min {xs[0]:.1f}, max {xs[-1]:.1f}"


def teleop(repeats: int) -> None:
    scn = load_scenario("paper-task")
    for name in ("paper-35ms", "paper-500ms"):
        prof = load_profile(name)
        plain, fast, loop_only, draws = [], [], [], []
        for seed in range(repeats):
            for jit in (False, True):
                m = cosim.run_teleop(scn, prof, seed=seed, jit=jit).metrics
                sim = float(m["sim_time_s"])
                (fast if jit else plain).append(sim / float(m["wall_time_s"]))
                if jit:
                    loop_only.append(sim / float(m["wall_loop_s"]))
                    draws.append(1e3 * float(m["wall_draws_s"]))
        ratio = statistics.median(fast) / statistics.median(plain)
        print(
            f"paper task, {name} ({sim:.0f} s simulated, {repeats} runs each, x real time):\n"
            f"  CPython {spread(plain)}\n  numba   {spread(fast)}  ({ratio:.0f}x CPython)\n"
            f"  numba, the loop alone {spread(loop_only)}; "
            f"the channel's draws (CPython) {statistics.median(draws):.1f} ms per run"
        )


def flights(repeats: int) -> None:
    for exp in ("trajectory", "velocity-field"):
        for plant in ("mixed", "dynamic"):
            cfg = FlightConfig(experiment=exp, plant=plant)
            plain, fast = [], []
            for _ in range(repeats):
                for jit, out in ((False, plain), (True, fast)):
                    m = run_flight(cfg, jit=jit).metrics
                    out.append(float(m["real_time_factor"]))
            print(
                f"flight {exp}, {plant} plant ({cfg.duration_s:.0f} s at 1 kHz, x real time): "
                f"CPython {spread(plain)}; numba {spread(fast)}"
            )


def tick_calls(n: int = 4000) -> None:
    from master.tick import master_tick, master_tick_init
    from slave.tick import slave_tick, slave_tick_init

    scn = load_scenario("paper-task")
    comp = compose(scn)
    mp, sp = comp.master, comp.slave
    ms = master_tick_init(mp)
    ss = slave_tick_init(sp, scn.start, scn.mass_init_kg)
    z = (0.0, 0.0, 0.0)
    q, y = (0.01, 0.0, -0.01), (0.02, 0.0, 0.0)
    for label, fn, args in (
        ("master_tick", master_tick, (mp, ms, 1, q, z, False, z, True, y)),
        ("slave_tick", slave_tick, (sp, ss, 1, True, q, z)),
    ):
        fast = compiled(fn)
        fast(*args)
        per = {}
        for name, f in (("CPython", fn), ("numba, called from Python", fast)):
            runs = []
            for _ in range(5):
                t0 = time.perf_counter()
                for _ in range(n):
                    f(*args)
                runs.append(1e6 * (time.perf_counter() - t0) / n)
            per[name] = statistics.median(runs)
        print(f"one {label} call: " + ", ".join(f"{k} {v:.2f} us" for k, v in per.items()))


def end_to_end(repeats: int) -> None:
    cmd = [str(ROOT / ".venv/bin/quadteleop"), "sim", "teleop", "--scenario", "paper-task",
           "--json"]  # fmt: skip
    subprocess.run(cmd, capture_output=True, check=True)  # the kernels in the cache
    walls = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        subprocess.run(cmd, capture_output=True, check=True)
        walls.append(time.perf_counter() - t0)
    walls.sort()
    print(
        f"quadteleop sim teleop --scenario paper-task --json, end to end ({repeats} runs): "
        f"median {statistics.median(walls):.2f} s, min {walls[0]:.2f} s, max {walls[-1]:.2f} s"
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=7)
    args = ap.parse_args()
    cosim.run_teleop(load_scenario("paper-task"), load_profile("none"), duration_s=1.0)
    for plant in ("mixed", "dynamic"):  # kernels loaded (one per plant), imports done
        run_flight(FlightConfig(duration_s=2.0, settle_s=1.0, plant=plant))
    tick_calls()
    teleop(args.repeats)
    flights(max(3, args.repeats // 2))
    end_to_end(5)
    sys.stdout.flush()


if __name__ == "__main__":
    main()
