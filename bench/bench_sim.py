"""Simulated seconds per wall second of the Sec. 5.2 experiment with a 1 kHz controller.

Runs the experiment `--repeats` times in this one process (one core) and prints the median and
the spread, so that a noisy shared machine shows as spread rather than as a wrong figure.

    .venv/bin/python bench/bench_sim.py [--repeats 7] [--duration 30] [--plant mixed]
"""

from __future__ import annotations

import argparse
import statistics
import time

from quadteleop.flight import FlightConfig, run_flight


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--duration", type=float, default=30.0)
    ap.add_argument("--plant", choices=("mixed", "dynamic"), default="mixed")
    ap.add_argument("--experiment", choices=("trajectory", "velocity-field"), default="trajectory")
    args = ap.parse_args()
    cfg = FlightConfig(experiment=args.experiment, duration_s=args.duration, plant=args.plant)
    run_flight(FlightConfig(duration_s=2.0, settle_s=1.0))  # warm-up: imports, caches
    factors = []
    for _ in range(args.repeats):
        t0 = time.perf_counter()
        res = run_flight(cfg)
        wall = time.perf_counter() - t0
        factors.append(res.config.duration_s / wall)
    factors.sort()
    q = statistics.quantiles(factors, n=10) if len(factors) >= 2 else factors * 9
    steps = args.duration * cfg.control_rate_hz
    print(
        f"sim {args.experiment} ({args.plant} plant, 1 kHz control, "
        f"{args.duration:.0f} s simulated, {args.repeats} runs)\n"
        f"  real-time factor: median {statistics.median(factors):.1f}x, "
        f"p10 {q[0]:.1f}x, p90 {q[-1]:.1f}x, min {factors[0]:.1f}x, max {factors[-1]:.1f}x\n"
        f"  per control step (tracker + plant + logging): "
        f"{1e6 * args.duration / statistics.median(factors) / steps:.1f} us median"
    )


if __name__ == "__main__":
    main()
