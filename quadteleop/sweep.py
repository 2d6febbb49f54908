"""Network-impairment sweeps: the paper task over a grid of delay and loss (and seeds).

Each grid point is a channel profile with a truncated-normal delay (mean `d`, standard
deviation `jitter * d`, cut at `d (1 -+ 3 jitter)`) and Bernoulli loss `l`; the runs are
independent virtual-time co-simulations, spread over the machine's cores. A grid point
outside the profiles' bounds (a delay beyond `channel.profiles.MAX_DELAY_MS`, a loss outside
[0, 1], a negative or non-finite jitter, a jitter no truncated normal can realise) is a
one-line ValueError before anything runs.

Every finished run is kept in `OUT/runs/HASH.json`, HASH a hash of the run's full configuration
(the scenario with its method, the grid point's channel, the seed) and of the sources
(`run_key`): an interrupted sweep started again runs only what is missing and gives the same
table; a changed scenario, profile or code runs again.
"""

from __future__ import annotations

import contextlib
import csv
import math
import os
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, TypeAlias

from channel.profiles import (
    MAX_DELAY_MS,
    BernoulliLossSpec,
    ChannelProfile,
    ConstantDelaySpec,
    DelaySpec,
    NoLossSpec,
    TruncatedNormalDelaySpec,
)
from quadteleop.scenario import Scenario

# One CSV row: the grid point and the run's metrics of COLUMNS (numbers; task_completed a
# bool).
SweepRow: TypeAlias = dict[str, float | bool | str]

COLUMNS = (
    "method",
    "delay_ms",
    "loss",
    "seed",
    "task_completed",
    "task_time_s",
    "min_clearance_m",
    "max_force_N",
    "reservoir_min_J",
    "operator_energy_min_J",
    "rms_tracking_error_m",
    "delay_mean_ms",
    "delay_std_ms",
    "loss_rate",
    "pspm_modulated_fraction",
    "ledger_min_J",
    "force_error_rms_N",
    "force_error_max_N",
    "setpoint_drift_rms_m",
    "force_jump_max_N",
    "passivity_activity",
    "sim_time_s",
    "wall_time_s",
)


@dataclass(frozen=True)
class SweepPoint:
    delay_ms: float  # mean one-way delay, ms
    loss: float  # Bernoulli loss probability
    seed: int  # channel seed
    method: str = "pspm"  # the master's passivity method


def grid_profile(delay_ms: float, loss: float, jitter: float) -> ChannelProfile:
    """The channel of one grid point: mean delay `delay_ms` (ms, in [0, MAX_DELAY_MS]),
    Bernoulli loss `loss` (in [0, 1]), delay std `jitter` x mean (finite, >= 0)."""
    if not (math.isfinite(delay_ms) and 0.0 <= delay_ms <= MAX_DELAY_MS):
        raise ValueError(f"delay_ms must lie in [0, {MAX_DELAY_MS:g}] ms, got {delay_ms!r}")
    if not 0.0 <= loss <= 1.0:
        raise ValueError(f"loss must lie in [0, 1], got {loss!r}")
    if not (math.isfinite(jitter) and jitter >= 0.0):
        raise ValueError(f"jitter must be a finite number >= 0, got {jitter!r}")
    d = delay_ms / 1000.0
    std = jitter * d
    delay: DelaySpec
    if d > 0.0 and std > 0.0:
        delay = TruncatedNormalDelaySpec(d, std, max(0.0, d - 3.0 * std), d + 3.0 * std)
    else:
        delay = ConstantDelaySpec(d)
    loss_spec = BernoulliLossSpec(loss) if loss > 0.0 else NoLossSpec()
    return ChannelProfile(name=f"d{delay_ms:g}ms-l{loss:g}", delay=delay, loss=loss_spec)


def run_key(scn: Scenario, pt: SweepPoint, jitter: float, code: str) -> str:
    """The hash of a run's full configuration: the scenario as it runs (method included), the
    grid point's channel profile, the seed, and the sources (`code`): a cached row is reused
    only for exactly this run of exactly this code."""
    import hashlib
    import json

    from quadteleop.scenario import scenario_to_dict

    run = replace(scn, master=scn.master._replace(method=pt.method))
    config = {
        "scenario": scenario_to_dict(run),
        "channel": grid_profile(pt.delay_ms, pt.loss, jitter).to_toml(),
        "seed": pt.seed,
        "code": code,
    }
    text = json.dumps(config, sort_keys=True, allow_nan=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:32]


def _cached(path: Path) -> SweepRow | None:
    """A cached row, or None (missing or unreadable: it is run again)."""
    import json

    try:
        row = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    ok = isinstance(row, dict) and set(row) == set(COLUMNS)
    return {k: (math.nan if v is None else v) for k, v in row.items()} if ok else None


def _store(path: Path, row: SweepRow) -> None:
    """Write a row atomically (an interrupted sweep leaves whole rows or none)."""
    import json

    tmp = path.with_suffix(".tmp")
    clean = {k: (None if isinstance(v, float) and math.isnan(v) else v) for k, v in row.items()}
    tmp.write_text(json.dumps(clean))
    os.replace(tmp, path)


@contextlib.contextmanager
def _dask_client(scheduler: str | None, jobs: int) -> Iterator[Any]:
    """A client of the cluster at `scheduler`, or of a local cluster of `jobs` worker
    processes (one thread each: the runs hold the GIL), it and its HTTP server on loopback
    only, shut down on exit. (distributed's Client, LocalCluster and as_completed are
    unannotated: the ignores below.)"""
    import logging

    from distributed import Client, LocalCluster

    logging.getLogger("distributed").setLevel(logging.ERROR)  # its start-up chatter
    if scheduler is not None:
        try:
            client = Client(scheduler, timeout=10)  # type: ignore[no-untyped-call]
        except OSError as exc:
            raise ValueError(f"--scheduler {scheduler}: cannot connect ({exc})") from None
        with client:
            yield client
        return
    with (
        LocalCluster(  # type: ignore[no-untyped-call]
            n_workers=jobs,
            threads_per_worker=1,
            processes=True,
            host="127.0.0.1",
            dashboard_address="127.0.0.1:0",  # (its HTTP server: a free port, loopback)
            silence_logs=logging.ERROR,
        ) as cluster,
        Client(cluster) as client,  # type: ignore[no-untyped-call]
    ):
        yield client


def _run_point(args: tuple[Scenario, SweepPoint, float]) -> SweepRow:
    from quadteleop.cosim import run_teleop

    scn, pt, jitter = args
    scn = replace(scn, master=scn.master._replace(method=pt.method))
    res = run_teleop(scn, grid_profile(pt.delay_ms, pt.loss, jitter), seed=pt.seed)
    m = res.metrics
    row: SweepRow = {"method": pt.method, "delay_ms": pt.delay_ms, "loss": pt.loss,
                     "seed": pt.seed}  # fmt: skip
    for k in COLUMNS:
        if k in row:
            continue
        v = m.get(k)
        if isinstance(v, float | bool):
            row[k] = v
        elif isinstance(v, int):
            row[k] = float(v)
        elif v is None:
            row[k] = math.nan
    return row


def run_sweep(
    scn: Scenario,
    delays_ms: list[float],
    losses: list[float],
    seeds: list[int],
    jitter: float,
    jobs: int,
    out_dir: Path,
    progress: bool = True,
    methods: tuple[str, ...] | None = None,
    scheduler: str | None = None,
) -> list[SweepRow]:
    """Run the grid in parallel (every method on the same channel draws: the seed is the
    grid point's), write `sweep.csv` and `sweep.png` into out_dir. `methods`: the master's
    passivity methods to compare (default: the scenario's). The runs go to a dask.distributed
    cluster: `scheduler` (tcp://HOST:PORT of a running one), or by default a local one of
    `jobs` single-threaded worker processes on loopback, started and stopped here."""
    methods = (scn.master.method,) if methods is None else methods
    points = [
        SweepPoint(d, l, s, m) for m in methods for d in delays_ms for l in losses for s in seeds
    ]
    if not points:
        raise ValueError("the sweep grid is empty (no delays, losses or seeds)")
    for d in delays_ms:
        for l in losses:
            grid_profile(d, l, jitter).build(0)  # every grid point valid before any run
    out_dir.mkdir(parents=True, exist_ok=True)
    runs_dir = out_dir / "runs"  # one file per finished run, named by its configuration's hash
    runs_dir.mkdir(exist_ok=True)
    from channel.jit import sources_hash

    code = sources_hash()
    rows: list[SweepRow] = []
    todo: list[tuple[SweepPoint, Path]] = []
    for p in points:
        path = runs_dir / f"{run_key(scn, p, jitter, code)}.json"
        row = _cached(path)
        if row is None:
            todo.append((p, path))
        else:
            rows.append(row)
    t0 = time.perf_counter()
    done = len(rows)
    if progress and done:
        print(f"{done} of {len(points)} runs already done ({runs_dir})", file=sys.stderr)
    if todo:
        with _dask_client(scheduler, max(1, min(jobs, len(todo)))) as client:
            from distributed import as_completed

            futures = {
                client.submit(_run_point, (scn, p, jitter), pure=False): path for p, path in todo
            }
            for fut in as_completed(futures):  # type: ignore[no-untyped-call]
                row = fut.result()
                _store(futures[fut], row)
                rows.append(row)
                done += 1
                if progress:
                    _progress(done, len(points), time.perf_counter() - t0)
    if progress:
        print(file=sys.stderr)
    order = {m: i for i, m in enumerate(methods)}
    rows.sort(key=lambda r: (order[str(r["method"])], r["delay_ms"], r["loss"], r["seed"]))
    with open(out_dir / "sweep.csv", "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=COLUMNS)
        writer.writeheader()
        writer.writerows(rows)
    sweep_figure(rows, out_dir / "sweep.png")
    return rows


def _progress(done: int, total: int, elapsed: float) -> None:
    width = 30
    filled = int(width * done / total)
    eta = elapsed / done * (total - done)
    bar = "#" * filled + "-" * (width - filled)
    print(
        f"\r[{bar}] {done}/{total} runs, {elapsed:.0f} s elapsed, ~{eta:.0f} s left",
        end="",
        file=sys.stderr,
        flush=True,
    )


def sweep_figure(rows: list[SweepRow], path: Path) -> None:
    """Small multiples: a row of panels per method (task time, passivity margin, force error,
    clearance against the mean delay, one line per loss), means over the seeds."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    methods = list(dict.fromkeys(str(r["method"]) for r in rows))
    delays = sorted({float(r["delay_ms"]) for r in rows})
    losses = sorted({float(r["loss"]) for r in rows})
    panels = (
        ("task_time_s", "task time [s]"),
        ("operator_energy_min_J", "min operator energy [J]"),
        ("force_error_rms_N", "force error RMS [N]"),
        ("min_clearance_m", "min clearance [m]"),
    )
    fig, axes = plt.subplots(
        len(methods), len(panels), figsize=(15, 3.4 * len(methods)), squeeze=False,
        sharex=True, sharey="col",
    )  # fmt: skip
    for row_axes, method in zip(axes, methods, strict=True):
        for ax, (key, label) in zip(row_axes, panels, strict=True):
            for loss in losses:
                ys: list[float] = []
                for d in delays:
                    vals = [
                        float(r[key])
                        for r in rows
                        if r["method"] == method
                        and r["delay_ms"] == d
                        and r["loss"] == loss
                        and not math.isnan(float(r[key]))
                    ]
                    ys.append(float(np.mean(vals)) if vals else math.nan)
                ax.plot(delays, ys, "o-", label=f"loss {loss:.0%}")
            ax.set_title(f"{method}: {label}", fontsize=10)
            ax.grid(alpha=0.3)
        row_axes[0].set_ylabel(method)
    for ax in axes[-1]:
        ax.set_xlabel("mean delay [ms]")
    axes[0][0].legend(fontsize=8)
    fig.suptitle("the paper task under network impairment, per passivity method (mean over seeds)")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def default_jobs() -> int:
    if hasattr(os, "sched_getaffinity"):
        return len(os.sched_getaffinity(0))
    return os.cpu_count() or 1


def with_scenario_duration(scn: Scenario, duration_s: float | None) -> Scenario:
    return scn if duration_s is None else replace(scn, duration_max_s=duration_s)
