"""The `quadteleop sim` entry points, run as a user runs them."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.slow  # a tier: `make test-fast` leaves it out

QT = [sys.executable, "-m", "quadteleop"]
ENV = {**os.environ, "MPLBACKEND": "Agg"}
REQUIRED = {
    "rms_position_error_m",
    "max_position_error_m",
    "steady_state_altitude_error_m",
    "final_mass_estimate_kg",
    "sim_time_s",
    "wall_time_s",
}


def _run(*args, timeout=120):
    return subprocess.run([*QT, *args], capture_output=True, text=True, timeout=timeout, env=ENV)


@pytest.mark.parametrize("experiment", ["trajectory", "velocity-field"])
def test_json_is_one_complete_object_and_figures_are_written(experiment, tmp_path: Path):
    r = _run("sim", experiment, "--duration", "12", "--seed", "3", "--json", "--out", str(tmp_path))
    assert r.returncode == 0, r.stderr
    metrics = json.loads(r.stdout)
    need = REQUIRED | ({"rms_velocity_error_mps"} if experiment == "velocity-field" else set())
    assert need <= metrics.keys()
    assert metrics["sim_time_s"] == pytest.approx(12.0)
    assert all(isinstance(metrics[k], float) for k in need)
    pngs = sorted(p.name for p in tmp_path.glob("*.png"))
    assert len(pngs) == 3 and all(p.stat().st_size > 10_000 for p in tmp_path.glob("*.png"))


def test_options_reach_the_simulation():
    r = _run(
        "sim",
        "trajectory",
        "--duration",
        "15",
        "--no-adapt",
        "--mass",
        "1.0",
        "--mass-init",
        "0.6",
        "--plant",
        "dynamic",
        "--no-push",
        "--json",
    )
    m = json.loads(r.stdout)
    assert m["true_mass_kg"] == 1.0 and m["final_mass_estimate_kg"] == 0.6
    assert m["plant"] == "dynamic" and m["adapt"] is False
    assert m["steady_state_altitude_error_m"] > 0.1


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["--mass", "-1"], "--mass"),
        (["--settle", "50"], "settle"),
        (["--mass-init", "3"], "mass-init"),
        (["--plant", "rocket"], "--plant"),
        (["--drag", "0.2"], "--drag"),
    ],
)
def test_bad_input_is_one_clear_line_not_a_traceback(args, needle):
    r = _run("sim", "trajectory", "--duration", "12", *args)
    assert r.returncode == 2
    assert "Traceback" not in r.stderr
    assert needle in r.stderr.strip().splitlines()[-1]
