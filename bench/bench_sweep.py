"""Sweep throughput on this machine: runs and simulated seconds per wall second.

The paper task over the README's delay x loss grid (5 x 4 channels, PSPM), with 1, 3 and 9
seeds (20, 60 and 180 runs), on 1 and on 2 single-threaded dask workers, two ways:

- cold: `quadteleop.sweep.run_sweep` as `quadteleop sweep` runs it, the local cluster started
  and stopped inside (its start-up, the figure and the CSV included);
- warm: the same runs on an already running cluster (`scheduler=`), what a long campaign or
  a shared cluster sees.

The kernels are compiled (and cached) before anything is timed. Every sweep starts from an
empty run cache, so every run is computed. Each configuration is timed `--repeats` times,
interleaved; the medians are printed and drawn into `--figure` (default
docs/sweep_throughput.png), with the min-max range as error bars.

    python bench/bench_sweep.py [--repeats 3] [--figure docs/sweep_throughput.png]
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import statistics
import tempfile
import time
from pathlib import Path

from quadteleop.sweep import SweepGrid, run_sweep
from world.scenario import Scenario, load_scenario

DELAYS = (0.0, 35.0, 100.0, 250.0, 500.0)
LOSSES = (0.0, 0.3, 0.6, 0.8)


def _one(
    scn: Scenario, seeds: int, workers: int, scheduler: str | None
) -> tuple[float, float, int]:
    """(wall s, simulated s, runs) of one sweep from an empty cache."""
    grid = SweepGrid(delays_ms=DELAYS, losses=LOSSES, seeds=tuple(range(seeds)))
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        rows = run_sweep(scn, grid, workers, Path(tmp), progress=False, scheduler=scheduler)
        wall = time.perf_counter() - t0
    sim = sum(float(r["sim_time_s"]) for r in rows if not math.isnan(float(r["sim_time_s"])))
    return wall, sim, len(rows)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--seeds", default="1,3,9", help="seeds per grid point, comma-separated")
    ap.add_argument("--figure", type=Path, default=Path("docs/sweep_throughput.png"))
    args = ap.parse_args()
    from distributed import Client, LocalCluster

    logging.getLogger("distributed").setLevel(logging.ERROR)
    scn = load_scenario("paper-task")
    seed_counts = [int(s) for s in args.seeds.split(",")]
    results: dict[tuple[str, int, int], list[tuple[float, float, int]]] = {}
    for workers in (1, 2):
        with (
            LocalCluster(n_workers=workers, threads_per_worker=1, host="127.0.0.1",
                         dashboard_address=None, silence_logs=logging.ERROR) as cluster,
            Client(cluster) as client,
        ):  # fmt: skip
            _one(scn, 1, workers, cluster.scheduler_address)  # compile or load the kernels
            client.run(lambda: None)
            for _ in range(args.repeats):
                for seeds in seed_counts:
                    for mode in ("cold", "warm"):
                        sched = None if mode == "cold" else cluster.scheduler_address
                        res = _one(scn, seeds, workers, sched)
                        results.setdefault((mode, workers, seeds), []).append(res)
                        wall, sim, runs = res
                        print(
                            f"{mode} {workers} worker(s), {runs:3d} runs: {wall:6.2f} s wall, "
                            f"{sim / wall:6.0f} sim s/s, {runs / wall:5.2f} runs/s",
                            flush=True,
                        )
    print("\nmedians over", args.repeats, "repeats (min - max):")
    print("| mode | workers | runs | wall [s] | runs per s | simulated s per s |")
    print("|---|---|---|---|---|---|")
    table: dict[tuple[str, int], list[tuple[int, float, float, float]]] = {}
    for (mode, workers, _seeds), res in sorted(results.items()):
        rates = [sim / wall for wall, sim, _ in res]
        walls = [wall for wall, _, _ in res]
        runs = res[0][2]
        med = statistics.median(rates)
        print(f"| {mode} | {workers} | {runs} | {statistics.median(walls):.2f} | "
              f"{statistics.median([runs / w for w in walls]):.2f} | {med:.0f} "
              f"({min(rates):.0f} - {max(rates):.0f}) |")  # fmt: skip
        table.setdefault((mode, workers), []).append((runs, med, min(rates), max(rates)))
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4.2))
    for (mode, workers), pts in sorted(table.items()):
        pts.sort()
        xs = [p[0] for p in pts]
        ys = [p[1] for p in pts]
        err = [[p[1] - p[2] for p in pts], [p[3] - p[1] for p in pts]]
        ax.errorbar(xs, ys, yerr=err, marker="o", capsize=3, ls="-" if mode == "warm" else "--",
                    label=f"{workers} worker{'s' if workers > 1 else ''}, {mode}")  # fmt: skip
    ax.set_xscale("log")
    ax.set_xticks([p[0] for p in next(iter(table.values()))], minor=False)
    ax.xaxis.set_minor_locator(matplotlib.ticker.NullLocator())
    ax.get_xaxis().set_major_formatter(matplotlib.ticker.ScalarFormatter())
    ax.set_xlabel("runs in the sweep (the paper task, 5 delays x 4 losses x seeds)")
    ax.set_ylabel("simulated seconds per wall second")
    ax.set_title("sweep throughput on 2 cores (dask.distributed; median, min-max)", fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    args.figure.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.figure, dpi=100)
    raw = args.figure.with_suffix(".json")
    raw.write_text(json.dumps([{"mode": m, "workers": w, "seeds": s, "runs": r[0][2],
                                "wall_s": [x[0] for x in r], "sim_s": [x[1] for x in r]}
                               for (m, w, s), r in sorted(results.items())], indent=1))  # fmt: skip
    print(f"wrote {args.figure} and {raw}")


if __name__ == "__main__":
    main()
