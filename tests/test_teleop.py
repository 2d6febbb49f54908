"""The teleoperation loop in virtual time: the paper's Internet task (Sec. 5.3) and passivity."""

import dataclasses
import json
import math
import subprocess
import sys

import pytest

from link.profiles import load_profile
from quadteleop.cosim import run_teleop
from sessions.recording import ReplayOperator, read_recording, write_recording
from world.scenario import load_scenario


@pytest.fixture(scope="module")
def paper():
    return load_scenario("paper-task")


@pytest.fixture(scope="module")
def runs(paper):
    return {ch: run_teleop(paper, load_profile(ch), seed=0) for ch in ("paper-35ms", "paper-500ms")}


@pytest.mark.parametrize("channel", ["paper-35ms", "paper-500ms"])
def test_paper_task_completes_without_collision(runs, channel):
    m = runs[channel].metrics
    assert m["task_completed"] and m["goals_reached"] == 5
    labels = [label for _, label in runs[channel].events]
    assert labels == [
        "touch column",
        "land on pad 1",
        "touch column",
        "land on pad 2",
        "return to start",
    ]
    # Proposition 1: the VP stops ~0.15 m from the surface however hard the operator pushes.
    assert 0.1 < m["min_clearance_m"] < 0.25
    assert m["reservoir_min_J"] >= 0.0
    assert m["operator_energy_min_J"] >= -0.05 - 1e-6  # -E(0)
    assert m["max_force_N"] <= 12.0 + 1e-9
    assert m["rms_tracking_error_m"] < 0.02  # vehicle to VP, landings included


def test_the_500ms_channel_makes_the_task_longer(runs):
    fast, slow = runs["paper-35ms"].metrics, runs["paper-500ms"].metrics
    assert slow["task_time_s"] > fast["task_time_s"] + 5.0


@pytest.mark.parametrize(
    ("channel", "lo", "hi", "mean", "std", "loss"),
    [
        ("paper-35ms", 20.0, 50.0, 35.0, 6.1, 0.5962),
        ("paper-500ms", 400.0, 600.0, 500.1, 40.8, 0.8124),
    ],
)
def test_realised_channel_statistics_match_the_profile(runs, channel, lo, hi, mean, std, loss):
    m = runs[channel].metrics
    # Deliveries are observed at the 0.5 ms master tick: allow one tick of quantisation.
    assert lo - 0.5 <= m["delay_min_ms"] and m["delay_max_ms"] <= hi + 0.5
    assert m["delay_mean_ms"] == pytest.approx(mean, abs=1.5)
    assert m["delay_std_ms"] == pytest.approx(std, rel=0.08)
    assert m["loss_rate"] == pytest.approx(loss, abs=0.02)


def test_cruise_force_approaches_K1_over_eta_times_velocity(paper):
    m = run_teleop(paper, load_profile("none"), seed=0).metrics
    # f -> (K1 / eta) x' in steady cruise (docs/equations.md, section 9); median relative error
    # over cruise samples
    assert m["cruise_force_error_rel"] < 0.05


def _wiggle(paper, pspm: bool, duration: float):
    scn = dataclasses.replace(
        paper,
        operator=dataclasses.replace(paper.operator, kind="wiggle", wiggle_amplitude_m=0.02),
        master=paper.master._replace(method="pspm" if pspm else "none"),
    )
    return run_teleop(scn, load_profile("paper-500ms"), seed=0, duration_s=duration).metrics


def test_without_pspm_the_delayed_loop_generates_energy_and_with_pspm_it_cannot(paper):
    free20 = _wiggle(paper, pspm=False, duration=20.0)
    free40 = _wiggle(paper, pspm=False, duration=40.0)
    # The operator keeps receiving energy: the integral of f^T q' falls, and keeps falling.
    assert free20["operator_energy_final_J"] < -0.3
    assert free40["operator_energy_final_J"] < 1.6 * free20["operator_energy_final_J"]
    passive = _wiggle(paper, pspm=True, duration=40.0)
    assert passive["operator_energy_min_J"] >= -paper.master.E0_J - 1e-6  # Theorem 2: -E(0)
    assert passive["reservoir_min_J"] >= 0.0
    assert passive["pspm_modulated_fraction"] > 0.1  # PSPM had to act


def test_same_seed_same_metrics_to_the_last_digit(paper):
    profile = load_profile("paper-35ms")
    a = run_teleop(paper, profile, seed=7, duration_s=12.0).metrics
    b = run_teleop(paper, profile, seed=7, duration_s=12.0).metrics
    c = run_teleop(paper, profile, seed=8, duration_s=12.0).metrics
    strip = {"wall_time_s", "real_time_factor", "wall_loop_s", "wall_draws_s"}
    assert {k: v for k, v in a.items() if k not in strip} == {
        k: v for k, v in b.items() if k not in strip
    }
    assert a["delay_mean_ms"] != c["delay_mean_ms"]


def test_record_and_replay_give_the_same_metrics(paper, tmp_path):
    profile = load_profile("paper-500ms")
    live = run_teleop(paper, profile, seed=3, duration_s=15.0)
    path = tmp_path / "op.csv"
    write_recording(path, paper, profile, 3, live.hand_record)
    rec = read_recording(path)
    assert rec.seed == 3 and rec.scenario == paper and rec.samples == tuple(live.hand_record)
    again = run_teleop(
        rec.scenario,
        rec.channel,
        seed=rec.seed,
        operator=ReplayOperator(rec.samples),
        duration_s=15.0,
    )
    strip = {"wall_time_s", "real_time_factor", "wall_loop_s", "wall_draws_s"}
    for key, value in live.metrics.items():
        if key not in strip:
            assert again.metrics[key] == value or (
                isinstance(value, float) and math.isnan(value) and math.isnan(again.metrics[key])
            ), key


@pytest.mark.parametrize(
    ("text", "needle"),
    [
        ("nonsense", "first line"),
        ('# quadteleop operator recording\n# meta: {"operator_hz": 250}\nt_s,x\n', "header"),
        (
            '# quadteleop operator recording\n# meta: {"operator_hz": 250}\n'
            "t_s,hand_north_m,hand_east_m,hand_down_m\n0,0,0\n",
            ":4: expected 4 numbers",
        ),
        (
            '# quadteleop operator recording\n# meta: {"operator_hz": 250}\n'
            "t_s,hand_north_m,hand_east_m,hand_down_m\n0,0,0,nan\n",
            "finite",
        ),
        (
            '# quadteleop operator recording\n# meta: {"operator_hz": 250}\n'
            "t_s,hand_north_m,hand_east_m,hand_down_m\n1,0,0,0\n0.5,0,0,0\n",
            "increase",
        ),
    ],
)
def test_bad_recordings_are_rejected_with_the_line(tmp_path, text, needle):
    path = tmp_path / "bad.csv"
    path.write_text(text)
    with pytest.raises(ValueError, match=needle):
        read_recording(path)


@pytest.mark.slow
def test_cli_teleop_json_replay_and_errors(tmp_path):
    rec = tmp_path / "op.csv"
    qt = [sys.executable, "-m", "quadteleop"]
    r = subprocess.run(
        [
            *qt,
            "sim",
            "teleop",
            "--channel",
            "paper-35ms",
            "--duration",
            "8",
            "--json",
            "--record",
            str(rec),
            "--out",
            str(tmp_path),
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert r.returncode == 0, r.stderr
    m = json.loads(r.stdout)
    need = {
        "task_completed",
        "task_time_s",
        "min_clearance_m",
        "reservoir_min_J",
        "operator_energy_min_J",
        "max_force_N",
        "rms_tracking_error_m",
        "delay_mean_ms",
        "delay_std_ms",
        "delay_min_ms",
        "delay_max_ms",
        "loss_rate",
        "sim_time_s",
        "wall_time_s",
    }
    assert need <= m.keys()
    assert len(list(tmp_path.glob("*.png"))) == 3
    r2 = subprocess.run(
        [*qt, "replay", str(rec), "--json"], capture_output=True, text=True, timeout=300
    )
    m2 = json.loads(r2.stdout)
    assert m2["min_clearance_m"] == m["min_clearance_m"]
    assert m2["max_force_N"] == m["max_force_N"]
    for args, needle in (
        (["sim", "teleop", "--channel", "nope"], "nope"),
        (["sim", "teleop", "--scenario", "nope.toml"], "nope.toml"),
        (["replay", str(tmp_path / "missing.csv")], "missing.csv"),
    ):
        bad = subprocess.run([*qt, *args], capture_output=True, text=True, timeout=60)
        assert bad.returncode == 2 and "Traceback" not in bad.stderr
        assert needle in bad.stderr.strip().splitlines()[-1]


@pytest.mark.slow
def test_sweep_writes_csv_and_figure(tmp_path):
    qt = [sys.executable, "-m", "quadteleop"]
    toml = tmp_path / "short.toml"
    toml.write_text('duration_max_s = 6.0\n[operator]\nkind = "task"\n')
    r = subprocess.run(
        [
            *qt,
            "sweep",
            "--scenario",
            str(toml),
            "--delays",
            "0,200",
            "--losses",
            "0,0.5",
            "--jobs",
            "2",
            "--out",
            str(tmp_path / "sw"),
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert r.returncode == 0, r.stderr
    lines = (tmp_path / "sw" / "sweep.csv").read_text().splitlines()
    assert len(lines) == 1 + 4
    assert (tmp_path / "sw" / "sweep.png").stat().st_size > 10_000
    assert "4/4 runs" in r.stderr


def test_scenario_errors_name_the_key(tmp_path):
    for text, needle in (
        ("[master]\nK = -1\n", "master.K must be > 0"),
        ("[slave]\nplant = 'rocket'\n", "plant"),
        ("[[obstacles]]\nradius_m = 0.3\ninfluence_m = 0.2\n", "influence_m"),
        ("bogus = 1\n", "bogus"),
    ):
        path = tmp_path / "s.toml"
        path.write_text(text)
        with pytest.raises(ValueError, match=needle):
            load_scenario(path)
    weak = tmp_path / "weak.toml"
    for key in ("gain", "strength"):  # "strength": the name in files written before "gain"
        weak.write_text(f"[[obstacles]]\n{key} = 1.0\n")
        with pytest.raises(ValueError, match="Proposition 1"):
            run_teleop(load_scenario(weak), load_profile("none"), duration_s=0.1)


def test_the_3d_path_has_equal_axes_that_hold_every_pad():
    import matplotlib
    import numpy as np

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from quadteleop.figures import _equal_axes
    from world.scenario import load_scenario

    scn = load_scenario("paper-task")
    path = np.array([[-1.5, 0.0, -1.0], [0.5, 0.2, -1.2]])
    ax = plt.figure().add_subplot(projection="3d")
    _equal_axes(ax, path, scn)
    spans = [hi - lo for lo, hi in (ax.get_xlim(), ax.get_ylim(), ax.get_zlim())]
    assert spans[0] == pytest.approx(spans[1]) == pytest.approx(spans[2])  # round pads
    for pad in scn.pads:
        assert ax.get_xlim()[0] < pad.centre[0] - pad.radius_m
        assert pad.centre[1] + pad.radius_m < ax.get_ylim()[1]
    plt.close("all")


@pytest.mark.slow
@pytest.mark.parametrize("mass_init", [0.4, 1.6])
def test_the_paper_task_started_on_the_ground_completes_with_a_wrong_estimate(mass_init):
    """From the ground, where the lift-off measures the mass: the five goals, the last one
    (return to start) flown to at cruise altitude and landed on, not slid to."""
    base = load_scenario("paper-task")
    scn = dataclasses.replace(base, start=(-1.5, 0.0, 0.0), mass_init_kg=mass_init)
    res = run_teleop(scn, load_profile("paper-35ms"), seed=0, jit=False)
    m = res.metrics
    assert m["task_completed"] and 40.0 < m["task_time_s"] < 46.0
    assert m["min_clearance_m"] > 0.15
    assert m["final_mass_estimate_kg"] == pytest.approx(0.8, rel=0.01)
