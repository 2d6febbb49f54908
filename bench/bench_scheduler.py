"""Period error of the 2 kHz scheduler with a small master-like workload per tick.

Each tick runs a few microseconds of float math (a coupling law on 3-vectors and a
semi-implicit Euler step of a point mass), as the master does, and the scheduler records how
late every tick starts. With --rt the loop's thread is pinned to one CPU and runs SCHED_FIFO
(applied after start-up, as the master applies it after zenoh has started its threads).

    .venv/bin/python bench/bench_scheduler.py [--seconds 60] [--rate 2000] [--rt]
        [--cpu N] [--priority 80]
"""

from __future__ import annotations

import argparse
import os
import time

from channel.scheduler import PeriodicScheduler, SchedulerParams, Tick, set_timer_slack


class Workload:
    """tau = -B q' - K1 q - K (q - y), then M q'' = tau + f by semi-implicit Euler, in floats."""

    def __init__(self, dt_s: float):
        self.dt_s = dt_s
        self.q = [0.01, -0.02, 0.005]
        self.v = [0.0, 0.0, 0.0]
        self.y = (0.02, 0.0, -0.01)

    def __call__(self, tick: Tick) -> None:
        B, K1, K, M, h = 4.0, 40.0, 150.0, 0.25, self.dt_s
        q, v, y = self.q, self.v, self.y
        for i in range(3):
            tau = -B * v[i] - K1 * q[i] - K * (q[i] - y[i])
            f = 0.5 if (tick.k // 2000) % 2 else -0.5  # a slow square-wave push
            v[i] += h * (tau + f) / M
            q[i] += h * v[i]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--rate", type=float, default=2000.0, help="tick rate, Hz")
    ap.add_argument("--rt", action="store_true", help="pin to one CPU and run SCHED_FIFO")
    ap.add_argument("--cpu", type=int, default=None, help="CPU for --rt (default: the last)")
    ap.add_argument("--priority", type=int, default=80, help="SCHED_FIFO priority for --rt")
    ap.add_argument("--spin", type=float, default=SchedulerParams().spin_s * 1e6,
                    help="spin window before each deadline, us")  # fmt: skip
    ap.add_argument("--slack", type=int, default=None, help="timer slack, ns (default: kept)")
    args = ap.parse_args()

    if args.slack is not None:
        set_timer_slack(args.slack)
    sched = PeriodicScheduler(SchedulerParams(rate_hz=args.rate, spin_s=args.spin * 1e-6))
    rt = "off"
    if args.rt:
        cpu = args.cpu if args.cpu is not None else max(os.sched_getaffinity(0))
        rt = sched.apply_realtime(cpus={cpu}, fifo_priority=args.priority).line()
    cpu0, wall0 = time.process_time(), time.monotonic()
    summary = sched.run(Workload(sched.period_s), args.seconds)
    cpu = (time.process_time() - cpu0) / (time.monotonic() - wall0)
    print(
        f"scheduler {args.rate:.0f} Hz for {args.seconds:.0f} s, spin {args.spin:.0f} us, "
        f"timer slack {'kept' if args.slack is None else f'{args.slack} ns'}, realtime: {rt}"
    )
    print(f"  CPU {100 * cpu:.1f} % of one core")
    print(f"  {summary.line()}")
    print(
        f"  expected ticks {round(args.seconds * args.rate)}, mean period error"
        f" {summary.mean_us:.1f} us, late = period error > 1 ms"
    )


if __name__ == "__main__":
    main()
