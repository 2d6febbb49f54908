"""The figures, read back from their matplotlib objects: the data each one draws, its axis
limits, labels and legends (quadteleop/figures.py, the sweep's figure in quadteleop/sweep.py).

The teleoperation figures draw a real virtual-time run of the paper task; the sweep's figure
draws rows whose medians, extremes and units are known; the latency figure a recorded
session whose stages are known (tests/test_mcap.py's chain of streams)."""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
import pytest
from matplotlib.container import BarContainer, ErrorbarContainer

from link.profiles import load_profile
from quadteleop.cosim import run_teleop
from quadteleop.figures import force_figure, latency_plot
from quadteleop.report import latency_figure
from quadteleop.sweep import COLUMNS, PANELS, SweepRow, summary_table, sweep_plot
from sessions.mcap import STAGES, latency_breakdown, transport_latencies
from tests.test_mcap import _chain_session
from world.scenario import load_scenario

pytestmark = pytest.mark.slow  # a tier: `make test-fast` leaves it out

PANEL = {key: i for i, (key, *_) in enumerate(PANELS)}


@pytest.fixture(scope="module")
def far_run():
    """The paper task from 3 m west of the column: clearances beyond 2.5 m at the start."""
    scn = replace(load_scenario("paper-task"), start=(-3.0, 0.0, -1.0))
    return run_teleop(scn, load_profile("paper-35ms"), seed=0)


def test_the_force_figure_names_its_lines_and_holds_the_whole_clearance(far_run) -> None:
    res = far_run
    clear = res.series["clear"]
    assert clear.max() > 2.5  # the old fixed axis ended at 1.5 m
    goals = [(t, label) for t, label in res.events if not label.startswith("touch")]
    touches = [t for t, label in res.events if label.startswith("touch")]
    assert len(goals) >= 3 and touches  # the pads, the return, and a touch of the column
    fig = force_figure(res)
    try:
        force, _, clearance = fig.axes[:3]
        lo, hi = clearance.get_ylim()
        assert lo == 0.0 and clear.max() <= hi <= 1.1 * clear.max()
        assert clearance.get_ylabel() == "clearance [m]"
        (line,) = clearance.get_lines()
        np.testing.assert_array_equal(line.get_ydata(), clear)
        # every goal a dotted line at its time, named beside it; the touches dashed
        dotted = [ln.get_xdata()[0] for ln in force.get_lines() if ln.get_linestyle() == ":"]
        dashed = [ln.get_xdata()[0] for ln in force.get_lines() if ln.get_linestyle() == "--"]
        assert dotted == pytest.approx([t for t, _ in goals])
        assert dashed == pytest.approx(touches)
        names = {(round(t.get_position()[0], 6), t.get_text().strip()) for t in force.texts}
        assert names == {(round(t, 6), label) for t, label in goals}
        legend = [t.get_text() for t in force.get_legend().get_texts()]
        assert legend == ["|f| felt", "obstacle touched", "goal reached"]
    finally:
        plt.close(fig)


def _row(method: str, delay: float, loss: float, seed: int, **values: float) -> SweepRow:
    row: SweepRow = {k: math.nan for k in COLUMNS}
    row.update(method=method, profile=f"d{delay:g}-l{loss:g}", delay_ms=delay, jitter=0.1,
               loss=loss, burst_len=0.0, duplicate=0.0, seed=seed,
               task_completed=True)  # fmt: skip
    row.update(values)
    return row


def _grid_rows() -> list[SweepRow]:
    """Two delays x two losses x three seeds of one method; per point, seeds 0, 1, 2 give the
    drift base + 0, + 4, + 1 mm (median base + 1 mm, min base, max base + 4 mm) and a
    clearance that varies by a millimetre only."""
    rows = []
    for delay in (0.0, 100.0):
        for loss in (0.0, 0.5):
            base = 0.010 + 0.001 * delay / 100.0 + 0.002 * loss
            for seed, extra in zip((0, 1, 2), (0.0, 0.004, 0.001), strict=True):
                rows.append(_row("pspm", delay, loss, seed,
                                 setpoint_drift_rms_m=base + extra,
                                 min_clearance_m=0.160 + 0.0005 * seed,
                                 task_time_s=40.0 + delay / 10.0 + seed,
                                 operator_energy_min_J=-0.01 * seed, force_error_rms_N=1.0,
                                 force_jump_max_N=0.5))  # fmt: skip
    return rows


def _errorbars(ax) -> list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]]:
    """(x, y of the line, bar bottoms, bar tops) of each errorbar drawn on `ax`."""
    out = []
    for c in ax.containers:
        if isinstance(c, ErrorbarContainer):
            line, _, (bars,) = c.lines
            segs = np.array(bars.get_segments())  # (N, 2, 2)
            x = line.get_xdata() if line is not None else segs[:, 0, 0]
            y = line.get_ydata() if line is not None else np.nan * segs[:, 0, 1]
            x, y = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
            out.append((x, y, segs[:, :, 1].min(1), segs[:, :, 1].max(1)))
    return out


def test_the_sweep_figure_shows_medians_and_the_seeds_spread_in_the_summarys_units() -> None:
    rows = _grid_rows()
    fig = sweep_plot(rows, e0_J=0.05, task="paper-task")
    try:
        axes = np.array(fig.axes).reshape(1, len(PANELS))[0]
        drift = axes[PANEL["setpoint_drift_rms_m"]]
        assert drift.get_title() == "pspm: set-point drift RMS [mm]"
        (low, high) = _errorbars(drift)  # one line per loss, against the delay
        for (x, y, bottom, top), loss in zip((low, high), (0.0, 0.5), strict=True):
            assert list(x) == [0.0, 100.0]
            base = 10.0 + np.array([0.0, 1.0]) + 2.0 * loss  # mm
            np.testing.assert_allclose(y, base + 1.0)  # the median seed
            np.testing.assert_allclose(bottom, base)  # min
            np.testing.assert_allclose(top, base + 4.0)  # max
        assert [t.get_text() for t in axes[1].get_legend().get_texts()] == [
            "-E(0)", "loss rate 0", "loss rate 0.5"
        ]  # fmt: skip
        # the clearance varies by 1 mm over the seeds: the axis still spans 50 mm
        clearance = axes[PANEL["min_clearance_m"]]
        lo, hi = clearance.get_ylim()
        assert hi - lo == pytest.approx(0.05) and lo < 0.160 and hi > 0.161
        (_, y, bottom, top), _ = _errorbars(clearance)
        np.testing.assert_allclose(y, 0.1605)
        np.testing.assert_allclose(top - bottom, 0.001)
        task = axes[PANEL["task_time_s"]]
        (_, y, _, _), _ = _errorbars(task)
        np.testing.assert_allclose(y, [41.0, 51.0])
        assert "median over seeds" in fig.texts[0].get_text()
    finally:
        plt.close(fig)


def test_a_sweep_without_a_task_says_so_in_its_panel_and_summary() -> None:
    rows = [{**r, "task_completed": False, "task_time_s": math.nan} for r in _grid_rows()]
    fig = sweep_plot(rows, task="wiggle-column", has_task=False)
    try:
        task = fig.axes[PANEL["task_time_s"]]
        assert not task.containers and not task.get_lines()
        assert any("no task" in t.get_text() for t in task.texts)
        assert _errorbars(fig.axes[PANEL["force_error_rms_N"]])  # the others are drawn
    finally:
        plt.close(fig)
    table = summary_table(rows, task=False).splitlines()
    assert all("| 3 runs, no task |" in line for line in table[2:]) and len(table) == 6
    assert "0/3" not in "\n".join(table)
    assert "| 0/3 |" in summary_table(rows)  # with a task: none of the three finished it


def test_the_profiles_figure_draws_each_seed_its_median_and_their_extremes() -> None:
    rows = []
    for method in ("none", "pspm"):
        for prof, drift in (("paper-35ms", 0.011), ("paper-500ms", 0.014)):
            for seed, extra in enumerate((0.002, 0.0, 0.005)):
                rows.append({**_row(method, 35.0, 0.6, seed, setpoint_drift_rms_m=drift + extra,
                                    min_clearance_m=0.16, task_time_s=40.0),
                             "profile": prof})  # fmt: skip
    fig = sweep_plot(rows, by_profile=True, task="wiggle-column")
    try:
        drift = fig.axes[PANEL["setpoint_drift_rms_m"]]
        assert drift.get_title() == "set-point drift RMS [mm]"
        bars = [c for c in drift.containers if isinstance(c, BarContainer)]
        heights = [p.get_height() for c in bars for p in c.patches]
        assert heights == pytest.approx([13.0, 16.0, 13.0, 16.0])  # median, mm
        whiskers = _errorbars(drift)
        assert [v for _, _, b, t in whiskers for v in (b[0], t[0])] == pytest.approx(
            [11.0, 16.0, 14.0, 19.0] * 2
        )  # min, max per method and profile
        dots = [ln for ln in drift.get_lines() if ln.get_marker() == "."]
        assert sorted(v for ln in dots for v in ln.get_ydata()) == pytest.approx(
            sorted(1000.0 * float(r["setpoint_drift_rms_m"]) for r in rows)
        )
        assert [t.get_text() for t in drift.get_xticklabels()] == ["paper-35ms", "paper-500ms"]
    finally:
        plt.close(fig)


def test_the_latency_figure_counts_motions_in_whole_numbers_beside_its_legend(
    tmp_path: Path,
) -> None:
    stages = {"hand to q": 0.006, "q to slave": 0.035, "slave to y": 0.020,
              "y to master": 0.030, "y to force": 0.024}  # fmt: skip
    log = _chain_session(stages, [1.0, 2.5, 4.0], tmp_path / "chain.mcap")
    rows = latency_breakdown(log)
    assert len(rows) == 3
    fig = latency_plot(rows, transport_latencies(log), "chain")
    try:
        bars = fig.axes[0]
        ticks = [t for t in bars.get_yticks() if bars.get_ylim()[0] <= t <= bars.get_ylim()[1]]
        assert ticks == [0.0, 1.0, 2.0]  # one tick per motion, no 0.5
        widths = [p.get_width() for c in bars.containers for p in c.patches]
        assert widths == pytest.approx([1e3 * r[s] for r in rows for s, _ in STAGES])
        fig.canvas.draw()
        legend = bars.get_legend()
        assert {t.get_text() for t in legend.get_texts()} == {
            *(s for s, _ in STAGES),
            "vehicle moves",
        }
        box = legend.get_window_extent()
        # beside the bars, not over them (and not over the other panel either)
        assert box.x0 >= bars.get_window_extent().x1
        assert box.x1 <= fig.axes[1].get_tightbbox().x0
    finally:
        plt.close(fig)
    (png,) = latency_figure(log, tmp_path / "report")
    assert png.stat().st_size > 20_000
