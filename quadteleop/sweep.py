"""Network-impairment sweeps: the paper task over a grid of channels, methods and seeds.

A `SweepGrid`'s runs are independent co-simulations on a dask.distributed cluster; a grid point
outside the profiles' bounds is refused before anything runs. Each finished run is kept under a
hash of its configuration and of the sources (`run_key`), so that an interrupted sweep resumes.
Usage and outputs: README.md, "Teleoperation in virtual time (Sec. 5.3)".
"""

from __future__ import annotations

import contextlib
import csv
import itertools
import math
import os
import statistics
import sys
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any, TypeAlias

from link.profiles import (
    MAX_DELAY_MS,
    BernoulliLoss,
    ChannelProfile,
    ConstantDelay,
    DelaySpec,
    GilbertElliottLoss,
    LossSpec,
    NoLoss,
    TraceLoss,
    TruncatedNormalDelay,
)
from quadteleop.textout import NOT_MEASURED
from world.scenario import Scenario

if TYPE_CHECKING:  # matplotlib is imported by the figure's code only
    from matplotlib.figure import Figure

# One CSV row: the grid point and the run's metrics of COLUMNS (numbers; task_completed a
# bool; method and profile strings).
SweepRow: TypeAlias = dict[str, float | bool | str]

GRID_COLUMNS = ("method", "profile", "delay_ms", "jitter", "loss", "burst_len", "duplicate",
                "vehicles", *(GROUP_AXES := ("avoid_gain", "avoid_distance_m", "formation_gain")),
                "seed")  # fmt: skip
COLUMNS = (
    *GRID_COLUMNS,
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
    "vehicle_distance_min_m",  # a group's (nan for one vehicle)
    "formation_error_rms_m",
    "vehicles_on_their_pads",
)

# The parametric axes, in the order the figure picks its x axis and its lines from.
AXES = ("delay_ms", "loss", "jitter", "burst_len", "duplicate", "vehicles", *GROUP_AXES)
AXIS_LABELS = {
    "vehicles": "vehicles (the scenario's first N)",
    "avoid_gain": "avoidance gain c_a [1/(m^2 s)]",
    "avoid_distance_m": "avoidance distance d_a [m]",
    "formation_gain": "formation gain k_f [1/s]",
    "delay_ms": "mean delay [ms]",
    "loss": "loss rate",
    "jitter": "jitter [std / mean]",
    "burst_len": "mean loss burst [samples]",
    "duplicate": "duplicate probability",
}


@dataclass(frozen=True)
class SweepPoint:
    """One run: a method, a channel and a seed. `delay_ms` ... `duplicate` are the channel's
    coordinates (for a packaged or file profile, its nominal values: `nominal`)."""

    method: str  # the master's passivity method
    channel: ChannelProfile  # the run's channel (both directions, seeded by `seed`)
    seed: int  # channel seed
    delay_ms: float  # mean one-way delay, ms
    jitter: float  # delay std / mean (nan for a profile whose delay is not a truncated normal)
    loss: float  # mean loss rate
    burst_len: float  # mean run of consecutive losses (samples); 0: independent losses
    duplicate: float  # duplicate probability
    vehicles: int = 0  # the scenario's first N vehicles (0: all of them)
    # A group's terms ([group]'s keys; nan: the scenario's own, and for one vehicle)
    avoid_gain: float = math.nan
    avoid_distance_m: float = math.nan
    formation_gain: float = math.nan

    @property
    def group(self) -> tuple[float, float, float]:
        return self.avoid_gain, self.avoid_distance_m, self.formation_gain

    def coordinates(self) -> SweepRow:
        return {"method": self.method, "profile": self.channel.name, "delay_ms": self.delay_ms,
                "jitter": self.jitter, "loss": self.loss, "burst_len": self.burst_len,
                "duplicate": self.duplicate, "vehicles": self.vehicles,
                "avoid_gain": self.avoid_gain, "avoid_distance_m": self.avoid_distance_m,
                "formation_gain": self.formation_gain, "seed": self.seed}  # fmt: skip


def parametric_profile(
    delay_ms: float, loss: float, jitter: float, burst_len: float = 0.0, duplicate: float = 0.0
) -> ChannelProfile:
    """The channel of one parametric grid point: mean delay `delay_ms` (ms, in
    [0, MAX_DELAY_MS]) with std `jitter` x mean (a normal truncated to mean (1 -+ 3 jitter),
    realising both), loss rate `loss` (in [0, 1]) independent when `burst_len` is 0 and in
    Gilbert-Elliott bursts of mean length `burst_len` samples otherwise, and a second copy with
    probability `duplicate`. Out of range: a one-line ValueError naming the coordinate."""
    if not (math.isfinite(delay_ms) and 0.0 <= delay_ms <= MAX_DELAY_MS):
        raise ValueError(f"delay_ms must lie in [0, {MAX_DELAY_MS:g}] ms, got {delay_ms!r}")
    if not 0.0 <= loss <= 1.0:
        raise ValueError(f"loss must lie in [0, 1], got {loss!r}")
    if not (math.isfinite(jitter) and jitter >= 0.0):
        raise ValueError(f"jitter must be a finite number >= 0, got {jitter!r}")
    if not 0.0 <= duplicate <= 1.0:
        raise ValueError(f"duplicate must lie in [0, 1], got {duplicate!r}")
    if not (burst_len == 0.0 or 1.0 <= burst_len <= 1e6):
        raise ValueError(
            f"burst_len must be 0 (independent losses) or in [1, 1e6], got {burst_len!r}"
        )
    std = jitter * delay_ms
    delay: DelaySpec
    if delay_ms > 0.0 and std > 0.0:
        lo = max(0.0, delay_ms - 3.0 * std)
        delay = TruncatedNormalDelay(delay_ms, std, lo, delay_ms + 3.0 * std)
    else:
        delay = ConstantDelay(delay_ms)
    loss_spec: LossSpec
    if loss == 0.0:
        loss_spec = NoLoss()
    elif burst_len == 0.0:
        loss_spec = BernoulliLoss(loss)
    else:
        if loss >= 1.0:
            raise ValueError("loss must be < 1 for bursty losses (burst_len > 0)")
        if burst_len < loss / (1.0 - loss):
            raise ValueError(
                f"burst_len must be >= {loss / (1.0 - loss):.4g} samples for loss {loss:g}, "
                f"got {burst_len:g}"
            )
        loss_spec = GilbertElliottLoss.from_rate_and_burst(loss, burst_len)
    name = f"d{delay_ms:.12g}ms-j{jitter:.12g}-l{loss:.12g}-b{burst_len:.12g}-u{duplicate:.12g}"
    return ChannelProfile(name=name, delay=delay, loss=loss_spec, duplicate_probability=duplicate)


def nominal(profile: ChannelProfile) -> tuple[float, float, float, float]:
    """A profile's nominal (delay_ms, jitter, loss, burst_len): the mean delay of its model,
    std / mean (nan unless a truncated normal), its mean loss rate, its mean loss burst (0 for
    independent losses; for a trace, the mean run of its lost samples)."""
    spec = profile.delay
    jitter = math.nan
    if isinstance(spec, TruncatedNormalDelay) and spec.mean_ms > 0.0:
        jitter = spec.std_ms / spec.mean_ms
    loss = profile.loss
    rate, burst = loss.mean_loss_rate, 0.0
    if isinstance(loss, GilbertElliottLoss | TraceLoss):
        burst = loss.mean_burst
    return round(spec.mean_ms, 9), jitter, rate, burst


@dataclass(frozen=True)
class SweepGrid:
    """What a sweep runs: every method x channel x seed. The channels are `profiles` when
    given (packaged or file profiles, as they are), else every combination of the parametric
    axes (`parametric_profile`)."""

    methods: tuple[str, ...] = ("pspm",)
    delays_ms: tuple[float, ...] = (0.0,)
    losses: tuple[float, ...] = (0.0,)
    jitters: tuple[float, ...] = (0.1,)
    bursts: tuple[float, ...] = (0.0,)
    duplicates: tuple[float, ...] = (0.0,)
    seeds: tuple[int, ...] = (0,)
    profiles: tuple[ChannelProfile, ...] = field(default=())
    vehicles: tuple[int, ...] = (0,)  # group sizes: the scenario's first N (0: all)
    # a group's terms (nan: the scenario's own)
    avoid_gains: tuple[float, ...] = (math.nan,)
    avoid_distances_m: tuple[float, ...] = (math.nan,)
    formation_gains: tuple[float, ...] = (math.nan,)

    def groups(self) -> list[tuple[int, tuple[float, float, float]]]:
        """Each (group size, (avoid_gain, avoid_distance_m, formation_gain)) of the grid."""
        return [
            (n, (a, d, f))
            for n in self.vehicles
            for a in self.avoid_gains
            for d in self.avoid_distances_m
            for f in self.formation_gains
        ]

    def channels(self) -> list[tuple[ChannelProfile, tuple[float, float, float, float, float]]]:
        """Each channel with its coordinates (delay_ms, jitter, loss, burst_len, duplicate);
        every one built once, so that a bad point fails before any run."""
        out = []
        if self.profiles:
            for p in self.profiles:
                p.build_link(0, "master_to_slave")
                d, j, l, b = nominal(p)
                out.append((p, (d, j, l, b, p.duplicate_probability)))
        else:
            for d, j, l, b, u in itertools.product(
                self.delays_ms, self.jitters, self.losses, self.bursts, self.duplicates
            ):
                where = (f"delay {d:g} ms, jitter {j:g}, loss {l:g}, burst {b:g}, "
                         f"duplicate {u:g}")  # fmt: skip
                try:
                    profile = parametric_profile(d, l, j, b, u)
                    profile.build_link(0, "master_to_slave")
                except ValueError as exc:
                    raise ValueError(f"grid point ({where}): {exc}") from None
                out.append((profile, (d, j, l, b, u)))
        return out

    def points(self) -> list[SweepPoint]:
        channels = self.channels()
        points = [
            SweepPoint(m, p, s, d, j, l, b, u, n, *g)
            for m in self.methods
            for n, g in self.groups()
            for p, (d, j, l, b, u) in channels
            for s in self.seeds
        ]
        if not points:
            raise ValueError("the sweep grid is empty (no methods, channels or seeds)")
        return points


def channel_digest(channel: ChannelProfile) -> str:
    """The hash of a channel profile's every field (a trace's values included: the repr of a
    frozen record of floats, exact and canonical, and ten times faster than its TOML)."""
    import hashlib

    return hashlib.sha256(repr(channel).encode()).hexdigest()


def scenario_of(
    scn: Scenario,
    method: str,
    vehicles: int,
    group: tuple[float, float, float] = (math.nan, math.nan, math.nan),
) -> Scenario:
    """The scenario a grid point runs: its method, its first `vehicles` (0: all), its group's
    (avoid_gain, avoid_distance_m, formation_gain) where given (nan: the scenario's own)."""
    from world.scenario import first_vehicles

    run = replace(scn, master=scn.master._replace(method=method))
    terms = {k: v for k, v in zip(GROUP_AXES, group, strict=True) if math.isfinite(v)}
    if terms:
        run = replace(run, group=replace(run.group, **terms))
    return first_vehicles(run, vehicles) if vehicles else run


def run_key(scn: Scenario, pt: SweepPoint, code: str, channel: str) -> str:
    """The hash of a run's full configuration: the scenario as it runs (method included), the
    grid point's channel profile (`channel`: its `channel_digest`, taken once per channel of
    a grid), the seed, and the sources (`code`): a cached row is reused only for exactly
    this run of exactly this code."""
    import hashlib
    import json

    from world.scenario import scenario_to_dict

    run = scenario_of(scn, pt.method, pt.vehicles, pt.group)
    config = {
        "scenario": scenario_to_dict(run),
        "channel": channel,
        "seed": pt.seed,
        "code": code,
    }
    text = json.dumps(config, sort_keys=True, allow_nan=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:32]


def _same(a: object, b: object) -> bool:
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
        return True
    return a == b


def _cached(path: Path, pt: SweepPoint) -> SweepRow | None:
    """The cached row of `pt`, or None (missing, unreadable, or not this point's: it is run
    again)."""
    import json

    try:
        row = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    if not (isinstance(row, dict) and set(row) == set(COLUMNS)):
        return None
    row = {k: (math.nan if v is None else v) for k, v in row.items()}
    want = pt.coordinates()
    if not all(_same(row[k], v) for k, v in want.items()):
        return None
    if not all(isinstance(row[k], int | float) for k in COLUMNS if k not in want):
        return None
    return row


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
    # The workers start with SIGINT ignored (an ignored signal stays ignored across exec):
    # Ctrl-C in a terminal reaches the whole process group, and it is this process's to
    # handle (it stops the cluster), not the workers' (each would print a traceback).
    with _sigint_ignored():
        cluster = LocalCluster(  # type: ignore[no-untyped-call]
            n_workers=jobs,
            threads_per_worker=1,
            processes=True,
            host="127.0.0.1",
            dashboard_address="127.0.0.1:0",  # (its HTTP server: a free port, loopback)
            silence_logs=logging.ERROR,
        )
    with cluster, Client(cluster) as client:  # type: ignore[no-untyped-call]
        yield client


@contextlib.contextmanager
def _sigint_ignored() -> Iterator[None]:
    import signal
    import threading

    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)


def _run_point(scn: Scenario, coordinates: SweepRow, channel: ChannelProfile) -> SweepRow:
    """One grid point's run (on a worker): its row, the point's `coordinates` (method and
    seed among them) and the run's figures. The channel travels apart, once per channel."""
    from quadteleop.cosim import run_teleop

    method, seed = str(coordinates["method"]), int(coordinates["seed"])
    group = tuple(float(coordinates.get(k, math.nan)) for k in GROUP_AXES)
    run = scenario_of(scn, method, int(coordinates["vehicles"]), group)  # type: ignore[arg-type]
    res = run_teleop(run, channel, seed=seed)
    m = res.metrics
    row = dict(coordinates)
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


def _sort_key(methods: Sequence[str], channels: Sequence[str]) -> Any:
    order = {m: i for i, m in enumerate(methods)}
    where = {c: i for i, c in enumerate(channels)}
    return lambda r: (order[str(r["method"])], r["vehicles"], *_terms(r),
                      where[str(r["profile"])], r["seed"])  # fmt: skip


def run_sweep(
    scn: Scenario,
    grid: SweepGrid,
    jobs: int,
    out_dir: Path,
    progress: bool = True,
    scheduler: str | None = None,
) -> list[SweepRow]:
    """Run the grid (every method on the same channel draws: the seed is the grid point's),
    write `sweep.csv` (one row per run, in grid order), `sweep.png` and `summary.md` (per
    method and channel, mean +- std over the seeds: `summary_table`) into out_dir. The runs
    go to a dask.distributed cluster: `scheduler` (tcp://HOST:PORT of a running one), or by
    default a local one of `jobs` single-threaded worker processes on loopback, started and
    stopped here. Finished runs are cached under out_dir/runs (see the module docstring)."""
    points = grid.points()  # every channel built: a bad grid fails before any run
    out_dir.mkdir(parents=True, exist_ok=True)
    runs_dir = out_dir / "runs"  # one file per finished run, named by its configuration's hash
    runs_dir.mkdir(exist_ok=True)
    from core.jit import sources_hash

    code = sources_hash()
    rows: list[SweepRow] = []
    todo: list[tuple[SweepPoint, Path]] = []
    channels = {id(p.channel): p.channel for p in points}  # the grid's distinct channels
    digests = {k: channel_digest(c) for k, c in channels.items()}  # (a trace: megabytes)
    for p in points:
        path = runs_dir / f"{run_key(scn, p, code, digests[id(p.channel)])}.json"
        row = _cached(path, p)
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

            # each distinct channel travels to the workers once, not with every run
            needed = {id(p.channel) for p, _ in todo}
            shared = {k: client.scatter(channels[k], broadcast=True) for k in needed}
            futures = {
                client.submit(
                    _run_point, scn, p.coordinates(), shared[id(p.channel)], pure=False
                ): path
                for p, path in todo
            }
            try:
                for fut in as_completed(futures):  # type: ignore[no-untyped-call]
                    row = fut.result()
                    _store(futures[fut], row)
                    rows.append(row)
                    done += 1
                    if progress:
                        _progress(done, len(points), time.perf_counter() - t0)
            except KeyboardInterrupt:
                if progress:
                    print(f"\ninterrupted: {done} of {len(points)} runs done, kept in "
                          f"{runs_dir}; the same command resumes", file=sys.stderr)  # fmt: skip
                raise
    if progress:
        print(file=sys.stderr)
    names = list(dict.fromkeys(p.channel.name for p in points))
    rows.sort(key=_sort_key(grid.methods, names))
    with open(out_dir / "sweep.csv", "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=COLUMNS)
        writer.writeheader()
        writer.writerows(rows)
    sweep_figure(rows, out_dir / "sweep.png", bool(grid.profiles), scn.master.E0_J, scn.name,
                 has_task(scn))  # fmt: skip
    (out_dir / "summary.md").write_text(summary_table(rows, has_task(scn)) + "\n")
    return rows


def has_task(scn: Scenario) -> bool:
    """Whether the scenario's operator flies a task that can be completed (and timed): the
    paper's task does; a wiggle or an idle hand has no goal."""
    from master.operator import OPERATORS

    return OPERATORS[scn.operator.kind].scored


SUMMARY_FIGURES = (
    ("operator_energy_min_J", "min operator energy [J]", ".3f"),
    ("ledger_min_J", "min ledger [J]", ".3f"),
    ("force_error_rms_N", "force error RMS [N]", ".3f"),
    ("setpoint_drift_rms_m", "drift RMS [mm]", ".2f"),
    ("force_jump_max_N", "largest force jump [N]", ".2f"),
    ("passivity_activity", "activity", ".3f"),
    ("task_time_s", "task time [s]", ".1f"),
    ("min_clearance_m", "min clearance [m]", ".3f"),
)
GROUP_FIGURES = (  # shown where the runs flew a group
    ("vehicle_distance_min_m", "least vehicle distance [m]", ".3f"),
    ("formation_error_rms_m", "formation error RMS [mm]", ".1f"),
    ("vehicles_on_their_pads", "on their pads", ".1f"),
)
MM = {"setpoint_drift_rms_m", "formation_error_rms_m"}  # shown in mm


def _figures(rows: list[SweepRow]) -> tuple[tuple[str, str, str], ...]:
    group = any(not math.isnan(float(r.get("vehicle_distance_min_m", math.nan))) for r in rows)
    return SUMMARY_FIGURES + GROUP_FIGURES if group else SUMMARY_FIGURES


def _key(v: object) -> float:
    """An axis value as a comparable number (nan, a term left the scenario's own: -1)."""
    x = float(v)  # type: ignore[arg-type]
    return x if math.isfinite(x) else -1.0


def _size(r: SweepRow) -> int:
    """A row's group size (0: the scenario's own, also for rows written without one)."""
    v = float(r.get("vehicles", 0))
    return int(v) if math.isfinite(v) else 0


def _terms(r: SweepRow) -> tuple[float, float, float]:
    """A row's group terms (nan: the scenario's own, also for rows written without them),
    as a sortable and hashable key (nan as -1: every term is >= 0)."""
    out = []
    for k in GROUP_AXES:
        v = float(r.get(k, math.nan))
        out.append(v if math.isfinite(v) else -1.0)
    return out[0], out[1], out[2]


def summarise(rows: list[SweepRow]) -> list[dict[str, Any]]:
    """Per method, channel, group size and group terms (in the table's order): the number of
    runs, how many finished the task, and the mean and standard deviation over the seeds of
    each of SUMMARY_FIGURES (runs where a figure is undefined left out of it)."""
    groups: dict[tuple[str, str, int, tuple[float, float, float]], list[SweepRow]] = {}
    for r in rows:
        where = (str(r["method"]), str(r["profile"]), _size(r), _terms(r))
        groups.setdefault(where, []).append(r)
    out = []
    for (method, profile, vehicles, terms), rs in groups.items():
        done = sum(bool(r["task_completed"]) for r in rs)
        entry: dict[str, Any] = {"method": method, "profile": profile, "vehicles": vehicles,
                                 "terms": terms, "runs": len(rs), "completed": done}  # fmt: skip
        for key, _, _ in _figures(rows):
            vals = [float(r[key]) for r in rs if math.isfinite(float(r[key]))]
            scale = 1000.0 if key in MM else 1.0
            mean = scale * sum(vals) / len(vals) if vals else math.nan
            var = sum((scale * v - mean) ** 2 for v in vals) / len(vals) if vals else math.nan
            entry[key] = (mean, math.sqrt(var))
        out.append(entry)
    return out


def summary_table(rows: list[SweepRow], task: bool = True) -> str:
    """`summarise` as a Markdown table: mean +- std over the seeds. "done" is how many runs
    completed the task, of how many ran; without a task (`task` False: a wiggle, an idle
    hand) it says how many runs there were and that no task was flown, not "0/N"."""
    figures = _figures(rows)
    sizes = len({_size(r) for r in rows}) > 1
    varied = [i for i in range(len(GROUP_AXES)) if len({_terms(r)[i] for r in rows}) > 1]
    head = ["method", "channel", *(["vehicles"] if sizes else []),
            *[GROUP_AXES[i] for i in varied], "done",
            *[label for _, label, _ in figures]]  # fmt: skip
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for e in summarise(rows):
        done = f"{e['completed']}/{e['runs']}" if task else f"{e['runs']} runs, no task"
        cells = [e["method"], e["profile"], *([str(e["vehicles"])] if sizes else []),
                 *[f"{e['terms'][i]:g}" for i in varied], done]  # fmt: skip
        for key, _, fmt in figures:
            mean, std = e[key]
            cells.append(NOT_MEASURED if math.isnan(mean) else f"{mean:{fmt}} +- {std:{fmt}}")
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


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


# The figure's panels: (column, title, scale to the unit shown, least span of the y axis in
# that unit). The drift is shown in mm, as summary.md gives it. The least span keeps an axis
# from zooming into the seeds' noise (a clearance that varied by 3 mm once filled a panel).
PANELS = (
    ("task_time_s", "task time [s]", 1.0, 2.0),
    ("operator_energy_min_J", "min operator energy [J]", 1.0, 0.02),
    ("force_error_rms_N", "force error RMS [N]", 1.0, 0.2),
    ("setpoint_drift_rms_m", "set-point drift RMS [mm]", 1000.0, 2.0),
    ("force_jump_max_N", "largest force jump [N]", 1.0, 0.2),
    ("min_clearance_m", "min clearance [m]", 1.0, 0.05),
)
SIGNED = {"operator_energy_min_J"}  # the panels whose values may be negative


def spread(vals: list[float]) -> tuple[float, float, float]:
    """(median, min, max) of the values that are numbers (nan left out); nans for none."""
    v = sorted(x for x in vals if not math.isnan(x))
    if not v:
        return math.nan, math.nan, math.nan
    return statistics.median(v), v[0], v[-1]


def _bound(ax: Any, key: str, e0_J: float | None) -> None:
    """-E(0) on the operator's energy panel: above it, the hand drew no more than the
    reservoir's initial energy (the passivity bound)."""
    if key == "operator_energy_min_J" and e0_J is not None:
        ax.axhline(-e0_J, color="k", ls="--", lw=0.8, label="-E(0)")


def _least_span(ax: Any, key: str, span: float) -> None:
    """Widen the y axis to `span` around its middle when it is narrower (not below 0 for a
    quantity that cannot be negative)."""
    lo, hi = ax.get_ylim()
    if not (math.isfinite(lo) and math.isfinite(hi)) or hi - lo >= span:
        return
    bottom = 0.5 * (lo + hi) - 0.5 * span
    if key not in SIGNED:
        bottom = max(bottom, 0.0)
    ax.set_ylim(bottom, bottom + span)


def _notes(axes: Any, rows: list[SweepRow], task: bool, name: str) -> None:
    """Say so on a panel that has nothing to show: the task time of a scenario without a task,
    or when no run finished it; a figure that no run has a number for."""
    for ax, (key, *_) in zip(axes, PANELS, strict=True):
        if key == "task_time_s" and not task:
            text = f"no task in\n{name}"
            ax.set_yticks([])
        elif all(math.isnan(float(r[key])) for r in rows):
            text = "no run finished the task" if key == "task_time_s" else "no data"
        else:
            continue
        ax.text(0.5, 0.5, text, ha="center", va="center", transform=ax.transAxes, color="0.4")


def sweep_plot(
    rows: list[SweepRow],
    by_profile: bool = False,
    e0_J: float | None = None,
    task: str = "the task",
    has_task: bool = True,
) -> Figure:
    """The sweep's figure: six panels (task time, unless the scenario has no task
    (`has_task` False); the passivity margin, as the operator's least energy, with -E(0)
    dashed when `e0_J` is given; force error; set-point drift in mm; the largest force jump;
    clearance), each value the median over the seeds with bars from their min to their max.
    Parametric grids: small multiples, a row of panels per method, against the first axis
    that varies (delay, loss, jitter, burst, duplicates), one line per value of the second,
    further axes pooled with the seeds. Profiles (`by_profile`): the profiles along x, the
    methods side by side, each seed a dot, the median a bar."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    methods = list(dict.fromkeys(str(r["method"]) for r in rows))
    shown = [p for p in PANELS if has_task or p[0] != "task_time_s"]
    if by_profile:
        profiles = list(dict.fromkeys(str(r["profile"]) for r in rows))
        fig, axes = plt.subplots(2, len(PANELS) // 2, figsize=(14, 8), squeeze=False)
        width = 0.8 / len(methods)
        for ax, (key, label, scale, span) in zip(axes.flat, PANELS, strict=True):
            ax.set_title(label, fontsize=10)
            ax.set_xticks(range(len(profiles)), profiles, rotation=20, ha="right", fontsize=8)
            ax.set_xlim(-0.5, len(profiles) - 0.5)
            if (key, label, scale, span) not in shown:
                continue
            _bound(ax, key, e0_J)
            for mi, method in enumerate(methods):
                for pi, prof in enumerate(profiles):
                    vals = [scale * float(r[key]) for r in rows
                            if r["method"] == method and r["profile"] == prof]  # fmt: skip
                    mid, lo, hi = spread(vals)
                    x = pi - 0.4 + width * (mi + 0.5)
                    colour = f"C{mi}"
                    ax.bar(x, mid, width * 0.9, color=colour, alpha=0.35,
                           label=method if pi == 0 else None)  # fmt: skip
                    if not math.isnan(mid):
                        ax.errorbar(x, mid, yerr=[[mid - lo], [hi - mid]], fmt="none",
                                    ecolor=colour, capsize=3, lw=1.0)  # fmt: skip
                    ax.plot([x] * len(vals), vals, ".", color=colour, ms=4)
            ax.grid(alpha=0.3, axis="y")
            _least_span(ax, key, span)
        axes[0][1].legend(fontsize=8, loc="best")
        _notes(axes.flat, rows, has_task, task)
        seeds = len({r["seed"] for r in rows})
        fig.suptitle(f"{task} per channel profile and passivity method ({seeds} seeds: dots; "
                     "their median: bars, min to max: whiskers)")  # fmt: skip
    else:
        varying = [a for a in AXES if len({_key(r.get(a, math.nan)) for r in rows}) > 1]
        x_axis = varying[0] if varying else "delay_ms"
        line_axis = varying[1] if len(varying) > 1 else None
        xs = sorted({_key(r.get(x_axis, math.nan)) for r in rows})
        lines = (
            sorted({_key(r.get(line_axis, math.nan)) for r in rows}) if line_axis else [math.nan]
        )
        fig, axes = plt.subplots(
            len(methods), len(PANELS), figsize=(15, 3.4 * len(methods)), squeeze=False,
            sharex=True, sharey="col",
        )  # fmt: skip
        for row_axes, method in zip(axes, methods, strict=True):
            for ax, (key, label, scale, span) in zip(row_axes, PANELS, strict=True):
                ax.set_title(f"{method}: {label}", fontsize=10)
                if (key, label, scale, span) not in shown:
                    continue
                _bound(ax, key, e0_J)
                for value in lines:
                    stats = [
                        spread([scale * float(r[key]) for r in rows if r["method"] == method
                                and _key(r.get(x_axis, math.nan)) == x
                                and (line_axis is None
                                     or _key(r.get(line_axis, math.nan)) == value)])
                        for x in xs
                    ]  # fmt: skip
                    medians = [m for m, _, _ in stats]
                    below = [m - lo for m, lo, _ in stats]
                    above = [hi - m for m, _, hi in stats]
                    name = None if line_axis is None else f"{AXIS_LABELS[line_axis]} {value:g}"
                    ax.errorbar(xs, medians, yerr=[below, above], fmt="o-", capsize=3,
                                label=name)  # fmt: skip
                ax.grid(alpha=0.3)
            row_axes[0].set_ylabel(method)
            _notes(row_axes, rows, has_task, task)
        for ax, (key, _, _, span) in zip(axes[0], PANELS, strict=True):
            _least_span(ax, key, span)  # (the column shares it)
        for ax in axes[-1]:
            ax.set_xlabel(AXIS_LABELS[x_axis])
        if line_axis is not None:
            axes[0][1].legend(fontsize=8, loc="best")
        rest = [AXIS_LABELS[a].split(" [")[0] for a in varying[2:]]
        over = ", ".join(["seeds", *rest])
        fig.suptitle(f"{task} under network impairment, per passivity method (median over "
                     f"{over}; bars: min to max)")  # fmt: skip
    fig.tight_layout()
    return fig


def sweep_figure(
    rows: list[SweepRow],
    path: Path,
    by_profile: bool = False,
    e0_J: float | None = None,
    task: str = "the task",
    has_task: bool = True,
) -> None:
    """`sweep_plot`, written to `path` as PNG."""
    import matplotlib.pyplot as plt

    fig = sweep_plot(rows, by_profile, e0_J, task, has_task)
    fig.savefig(path, dpi=100)
    plt.close(fig)


def default_jobs() -> int:
    if hasattr(os, "sched_getaffinity"):
        return len(os.sched_getaffinity(0))
    return os.cpu_count() or 1


def with_scenario_duration(scn: Scenario, duration_s: float | None) -> Scenario:
    return scn if duration_s is None else replace(scn, duration_max_s=duration_s)
