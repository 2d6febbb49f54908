"""Simulated seconds per wall second of the paper task (Sec. 5.3) in virtual time.

Master 2 kHz, slave 1 kHz, q and y at 500 Hz through the impaired channel, scripted operator:
one process, one core. Repeats each channel profile and prints median and spread.

    .venv/bin/python bench/bench_teleop.py [--repeats 5] [--channels none,paper-35ms,paper-500ms]
"""

from __future__ import annotations

import argparse
import statistics

from channel.profiles import load_profile
from quadteleop.cosim import run_teleop
from quadteleop.scenario import load_scenario


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--channels", default="none,paper-35ms,paper-500ms")
    args = ap.parse_args()
    scn = load_scenario("paper-task")
    run_teleop(scn, load_profile("none"), duration_s=1.0)  # warm-up
    for name in args.channels.split(","):
        profile = load_profile(name)
        factors, sim = [], 0.0
        for seed in range(args.repeats):
            m = run_teleop(scn, profile, seed=seed).metrics
            factors.append(m["real_time_factor"])
            sim = m["sim_time_s"]
        factors.sort()
        print(
            f"paper task, channel {name:<12} ({sim:.0f} s simulated, {args.repeats} runs): "
            f"median {statistics.median(factors):.1f}x real time, "
            f"min {factors[0]:.1f}x, max {factors[-1]:.1f}x"
        )


if __name__ == "__main__":
    main()
