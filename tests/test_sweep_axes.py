"""Sweeps over every channel axis (quadteleop/sweep.py): delay, jitter, loss, loss bursts,
duplicates, packaged and file profiles, seeds; each axis shapes the channel the runs draw, the
rows carry their coordinates, and profiles run as they are."""

from __future__ import annotations

import csv
import json
import math
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import pytest

from link.profiles import (
    BernoulliLoss,
    GilbertElliottLoss,
    TruncatedNormalDelay,
    load_profile,
)
from quadteleop.sweep import SweepGrid, nominal, parametric_profile, run_sweep
from world.scenario import load_scenario

pytestmark = pytest.mark.slow  # a tier: `make test-fast` leaves it out

ROOT = Path(__file__).resolve().parents[1]


def _draw(profile, n: int = 200_000, seed: int = 4) -> tuple[float, float, float, float]:
    """(loss rate, mean loss run, duplicate fraction of deliveries, delay std / mean) of n
    samples sent at 500 Hz through one direction of `profile`."""
    link = profile.build_link(seed, "master_to_slave")
    lost, runs, copies, delays = 0, 0, 0, []
    was_lost = False
    for i in range(n):
        t = i / 500.0
        d = link.deliveries(t)
        if not d:
            lost += 1
            runs += not was_lost
            was_lost = True
            continue
        was_lost = False
        copies += len(d) - 1
        delays.append(d[0] - t)
    mean = sum(delays) / len(delays)
    std = math.sqrt(sum((x - mean) ** 2 for x in delays) / len(delays))
    return lost / n, (lost / runs if runs else 0.0), copies / (n - lost), std / mean


def test_each_axis_shapes_the_channel() -> None:
    base = parametric_profile(100.0, 0.3, 0.1)
    assert isinstance(base.loss, BernoulliLoss) and base.duplicate_probability == 0.0
    d = base.delay
    assert isinstance(d, TruncatedNormalDelay)
    assert (d.mean_ms, d.std_ms, d.min_ms, d.max_ms) == pytest.approx((100.0, 10.0, 70.0, 130.0))
    rate, run, dup, jit = _draw(base)
    assert abs(rate - 0.3) < 0.005 and abs(run - 1 / 0.7) < 0.02  # independent: 1 / (1 - p)
    assert dup == 0.0 and abs(jit - 0.1) < 0.003
    bursty = parametric_profile(100.0, 0.3, 0.25, burst_len=40.0, duplicate=0.05)
    assert isinstance(bursty.loss, GilbertElliottLoss)
    rate, run, dup, jit = _draw(bursty, n=400_000)
    assert abs(rate - 0.3) < 0.03 and abs(run - 40.0) < 3.0  # the same rate, in bursts
    assert abs(dup - 0.05) < 0.003 and abs(jit - 0.25) < 0.005
    assert nominal(bursty) == pytest.approx((100.0, 0.25, 0.3, 40.0))


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        ((-1.0, 0.0, 0.1), "delay_ms"),
        ((100.0, 1.2, 0.1), "loss"),
        ((100.0, 0.3, -0.1), "jitter"),
        ((100.0, 0.8, 0.1, 2.0), "burst_len must be >= 4"),
        ((100.0, 0.3, 0.1, 0.5), "burst_len must be 0"),
        ((100.0, 0.3, 0.1, 0.0, 1.5), "duplicate"),
    ],
)
def test_a_bad_grid_point_names_its_coordinate(args: tuple[float, ...], needle: str) -> None:
    with pytest.raises(ValueError, match=needle):
        parametric_profile(*args)


def test_a_sweep_over_bursts_and_duplicates_keeps_its_coordinates(tmp_path: Path) -> None:
    scn = replace(load_scenario("paper-task"), duration_max_s=3.0)
    grid = SweepGrid(("pspm",), delays_ms=(35.0,), losses=(0.4,), jitters=(0.1,),
                     bursts=(0.0, 50.0), duplicates=(0.0, 0.2), seeds=(1, 2))  # fmt: skip
    rows = run_sweep(scn, grid, 2, tmp_path, progress=False)
    assert [(r["burst_len"], r["duplicate"], r["seed"]) for r in rows] == [
        (b, u, s) for b in (0.0, 50.0) for u in (0.0, 0.2) for s in (1, 2)
    ]
    assert len({r["profile"] for r in rows}) == 4
    for r in rows:
        assert r["delay_ms"] == 35.0 and r["loss"] == 0.4 and r["jitter"] == 0.1
        assert 0.2 < float(r["loss_rate"]) < 0.65  # 1500 samples of the channel, both kinds
    # bursts change the draws (the same rate, another pattern), duplicates the delivered copies
    by = {(r["burst_len"], r["duplicate"], r["seed"]): r for r in rows}
    assert by[(0.0, 0.0, 1)]["loss_rate"] != by[(50.0, 0.0, 1)]["loss_rate"]
    table = list(csv.DictReader((tmp_path / "sweep.csv").open()))
    assert [row["burst_len"] for row in table] == [str(r["burst_len"]) for r in rows]
    # a run file edited into another point's row (or into nonsense) is run again, not trusted
    runs = sorted((tmp_path / "runs").glob("*.json"))
    import json

    for path, change in zip(runs[:2], ({"method": "magic"}, {"seed": 7}), strict=True):
        path.write_text(json.dumps({**json.loads(path.read_text()), **change}))
    again = run_sweep(scn, grid, 2, tmp_path, progress=False)

    def strip(rs: list[dict[str, object]]) -> str:
        return json.dumps([{k: v for k, v in r.items() if k != "wall_time_s"} for r in rs])

    assert strip(again) == strip(rows)
    assert all(json.loads(p.read_text())["method"] == "pspm" for p in runs)


def test_profiles_run_as_they_are_beside_a_file_profile(tmp_path: Path) -> None:
    own = tmp_path / "my-link.toml"
    own.write_text(
        'name = "my-link"\n[delay]\nmodel = "constant"\nvalue_ms = 80.0\n'
        '[loss]\nmodel = "bernoulli"\nrate = 0.25\n'
    )
    out = subprocess.run(
        [sys.executable, "-m", "quadteleop", "sweep", "--scenario", "wiggle-column",
         "--profiles", f"paper-500ms,bursty-35ms,{own}", "--methods", "none,tdpa",
         "--seeds", "2", "--first-seed", "5", "--out", str(tmp_path / "sw")],
        capture_output=True, text=True, timeout=600, cwd=ROOT,
    )  # fmt: skip
    assert out.returncode == 0, out.stderr
    rows = list(csv.DictReader((tmp_path / "sw" / "sweep.csv").open()))
    assert [(r["method"], r["profile"], r["seed"]) for r in rows] == [
        (m, p, s) for m in ("none", "tdpa") for p in ("paper-500ms", "bursty-35ms", "my-link")
        for s in ("5", "6")
    ]  # fmt: skip
    nominal_of = {r["profile"]: (float(r["delay_ms"]), float(r["loss"])) for r in rows}
    assert nominal_of["paper-500ms"] == pytest.approx((500.1, 0.8124))
    assert nominal_of["bursty-35ms"] == pytest.approx((35.0, 0.4))
    assert nominal_of["my-link"] == (80.0, 0.25)
    assert all(r["burst_len"] == "100.0" for r in rows if r["profile"] == "bursty-35ms")
    e = {(r["method"], r["profile"]): float(r["operator_energy_min_J"]) for r in rows}
    # the reference link: the hand draws energy out without a method, not with TDPA
    assert e[("none", "paper-500ms")] < -0.25 and e[("tdpa", "paper-500ms")] > -0.08
    assert (tmp_path / "sw" / "sweep.png").stat().st_size > 30_000
    # the summary: one line per method and channel, mean +- std over the two seeds
    table = out.stdout.strip().splitlines()
    assert table == (tmp_path / "sw" / "summary.md").read_text().strip().splitlines()
    assert len(table) == 2 + 6 and table[0].startswith("| method | channel | done |")
    none_500 = next(line for line in table if line.startswith("| none | paper-500ms |"))
    vals = [float(r["operator_energy_min_J"]) for r in rows
            if r["method"] == "none" and r["profile"] == "paper-500ms"]  # fmt: skip
    mean = sum(vals) / len(vals)
    assert f"| {mean:.3f} +- " in none_500
    assert load_profile(own).name == "my-link"


def test_group_sizes_are_an_axis_of_the_grid_and_bad_ones_one_line(capsys):
    """--vehicles 1,4 on group-task: the scenario's first N as an axis (the runs keyed by it,
    the summary split by it); sizes beyond the scenario's vehicles refused naming the flag."""
    from quadteleop.cli import main
    from quadteleop.sweep import SweepGrid, scenario_of
    from world.scenario import load_scenario

    scn = load_scenario("group-task")
    assert len(scenario_of(scn, "pspm", 2).vehicles) == 2
    assert scenario_of(scn, "pspm", 0) == scn
    pts = SweepGrid(vehicles=(1, 4), seeds=(0, 1)).points()
    assert sorted({p.vehicles for p in pts}) == [1, 4] and len(pts) == 4
    for bad in ("5", "0", "2,2", "two"):
        argv = ["sweep", "--scenario", "group-task", "--profiles", "none", "--vehicles", bad]
        assert main(argv) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and "--vehicles" in err[0], err


def test_the_groups_terms_are_axes_and_a_group_the_slave_would_refuse_is_one_line(capsys):
    """--avoid-gains, --avoid-distances, --formation-gains: each a grid axis (the runs keyed
    by it, the scenario run with it); a value for which the avoidance condition fails is
    refused before any run, naming the option and its value; one vehicle has no terms."""
    from quadteleop.cli import main
    from quadteleop.sweep import SweepGrid, channel_digest, run_key, scenario_of
    from world.scenario import load_scenario

    scn = load_scenario("group-task")
    pts = SweepGrid(avoid_gains=(300.0, 400.0), formation_gains=(0.5, 2.0)).points()
    assert sorted({(p.avoid_gain, p.formation_gain) for p in pts}) == [
        (300.0, 0.5), (300.0, 2.0), (400.0, 0.5), (400.0, 2.0)
    ]  # fmt: skip
    assert all(math.isnan(p.avoid_distance_m) for p in pts)  # the scenario's own
    run = scenario_of(scn, "pspm", 2, (300.0, math.nan, 0.5))
    assert (run.group.avoid_gain, run.group.formation_gain) == (300.0, 0.5)
    assert run.group.avoid_distance_m == scn.group.avoid_distance_m and len(run.vehicles) == 2
    digest = channel_digest(pts[0].channel)
    assert len({run_key(scn, p, "code", digest) for p in pts}) == 4
    cases = [
        (["--scenario", "group-task", "--avoid-gains", "400,10"], "--avoid-gains 10", "avoid_gain"),
        (["--scenario", "group-task", "--formation-gains", "1,1"], "repeats", "--formation-gains"),
        (["--scenario", "paper-task", "--formation-gains", "1"], "one vehicle", "-gains"),
    ]  # fmt: skip
    for argv, *said in cases:
        assert main(["sweep", "--profiles", "none", *argv]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and all(s in err[0] for s in said), (argv, err)
    with pytest.raises(SystemExit):  # (argparse's own line)
        main(["sweep", "--scenario", "group-task", "--avoid-distances", "x"])
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--avoid-distances" in err[0] and "numbers" in err[0], err


@pytest.mark.slow
def test_a_sweep_over_a_groups_avoidance_gain_runs_each_and_splits_the_summary(tmp_path):
    """Two vehicles of group-task under two avoidance gains on the local cluster: a row per
    gain carrying it, the least vehicle distance larger for the stiffer avoidance or equal,
    and the summary's lines told apart by the gain."""
    out = subprocess.run(
        [sys.executable, "-m", "quadteleop", "sweep", "--scenario", "group-task", "--profiles",
         "none", "--vehicles", "2", "--avoid-gains", "300,600", "--out", str(tmp_path / "sw"),
         "--jobs", "2", "--json"],
        capture_output=True, text=True, timeout=1200,
    )  # fmt: skip
    assert out.returncode == 0, out.stderr
    rows = json.loads(out.stdout)
    assert sorted(float(r["avoid_gain"]) for r in rows) == [300.0, 600.0]
    by_gain = {float(r["avoid_gain"]): r for r in rows}
    assert all(r["task_completed"] for r in rows), rows
    soft, stiff = by_gain[300.0], by_gain[600.0]
    assert float(stiff["vehicle_distance_min_m"]) >= float(soft["vehicle_distance_min_m"]) - 1e-3
    table = (tmp_path / "sw" / "summary.md").read_text().splitlines()
    assert "avoid_gain" in table[0] and any("| 300 |" in line for line in table[2:])
