"""Passivity methods behind one interface (master/methods.py): none, PSPM, TDPA.

- TDPA's ledger: a deficit is paid back at once when the damper is not saturated and the
  handle moves; it waits at rest; debits and credits are the spring's and the damper's energy;
- behind an impaired link with adversarial feedback and a moving hand (hypothesis), the hand's
  energy stays above -E(0) with PSPM and above -(E(0) - min W) with TDPA, while `none` is
  shown active on the reference wiggle by the column (the check can fail);
- the methods run in both runtimes, to the bit, and reach the command line and the scenario.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
from dataclasses import replace
from pathlib import Path
from typing import NamedTuple

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from core.vec import Vec3
from link.profiles import load_profile
from master.methods import REGISTRY, Method, NoPassivity, PassivityMethod, method_names, register
from master.operator import WiggleOperator
from master.pspm import PSPMParams
from master.tdpa import TDPAParams, tdpa_damp, tdpa_init, tdpa_receive
from quadteleop.cosim import run_teleop
from tests.master_runs import fly_master
from tests.tiers import examples
from world.scenario import load_scenario, scenario_from_dict, scenario_to_dict

pytestmark = pytest.mark.slow  # a tier: `make test-fast` leaves it out

ROOT = Path(__file__).resolve().parents[1]
ZERO: Vec3 = (0.0, 0.0, 0.0)
K: Vec3 = (150.0, 150.0, 150.0)
B: Vec3 = (3.9, 3.9, 3.9)


def test_every_method_record_is_a_passivity_method() -> None:
    for record in (NoPassivity(), PSPMParams(K, B, 0.1), TDPAParams(K, B, 0.1)):
        assert isinstance(record, PassivityMethod)
    assert method_names()[:3] == ("none", "pspm", "tdpa")


def test_tdpa_debits_a_jump_and_pays_it_back_as_soon_as_the_handle_moves() -> None:
    p = TDPAParams(K, B, Wbar=0.1, alpha_max=30.0)
    s = tdpa_init(p, 0.01)
    q = (0.01, 0.0, 0.0)
    s = tdpa_receive(p, s, q, (0.03, 0.0, 0.0))  # the spring: 1/2 150 0.01^2 -> 1/2 150 0.02^2
    assert s.W == pytest.approx(0.01 - 0.5 * 150.0 * (0.02**2 - 0.01**2), abs=1e-15)
    assert s.ybar == (0.03, 0.0, 0.0) and s.W_min == s.W
    at_rest, f = tdpa_damp(p, s, ZERO, 5e-4)
    assert f == (-0.0, -0.0, -0.0) and at_rest.W == s.W  # at rest the deficit waits
    dt, v = 5e-4, (1.0, 0.0, 0.0)
    paid, f = tdpa_damp(p, s, v, dt)
    credit = dt * 3.9 * 1.0
    alpha = -(s.W + credit) / (dt * 1.0)
    assert alpha < 30.0  # unsaturated: the whole deficit is paid this tick
    assert paid.alpha == pytest.approx(alpha) and f[0] == pytest.approx(-alpha * 1.0)
    assert paid.W == pytest.approx(0.0, abs=1e-15) and paid.damped_ticks == 1
    slow, _ = tdpa_damp(p, s, (0.05, 0.0, 0.0), dt)  # alpha would be 1000s: saturated
    assert slow.alpha == 30.0 and slow.saturated_ticks == 1 and slow.W < 0.0
    capped = tdpa_receive(p, tdpa_init(p, 0.1), (0.03, 0.0, 0.0), (0.03, 0.0, 0.0))
    assert tdpa_damp(p, capped, (1.0, 0.0, 0.0), dt)[0].W == 0.1  # credits stop at Wbar


vec = st.tuples(*[st.floats(-0.5, 0.5, allow_nan=False)] * 3)


@settings(max_examples=examples(30), deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    ys=st.lists(vec, min_size=1, max_size=30),
    amp=st.floats(0.0, 0.1),
    hz=st.floats(0.2, 5.0),
    profile=st.sampled_from(["paper-35ms", "paper-500ms", "outage-demo"]),
    seed=st.integers(0, 2**16),
)
def test_pspm_and_tdpa_keep_the_hand_passive_behind_an_impaired_link(
    ys: list[Vec3], amp: float, hz: float, profile: str, seed: int
) -> None:
    pspm = fly_master(ys, amp, hz, profile, seed, method="pspm")
    e0 = -pspm.bound
    assert pspm.work_min >= -e0 - 1e-9, pspm.work_min
    tdpa = fly_master(ys, amp, hz, profile, seed, method="tdpa")
    w_min = tdpa.state.passivity.W_min
    assert w_min <= e0 and tdpa.work_min >= -(e0 - w_min) - 1e-9, (tdpa.work_min, w_min)
    # the tick's monitor sees W at the end of each tick; W_min also between debit and credit
    assert tdpa.state.mon.reservoir_min_J >= w_min


def _wiggle(method: str) -> dict[str, object]:
    scn = load_scenario("paper-task")
    scn = replace(scn, master=scn.master._replace(method=method))
    op = WiggleOperator(0.02, 0.7)
    return run_teleop(
        scn, load_profile("paper-500ms"), seed=0, operator=op, duration_s=20.0
    ).metrics


def test_none_is_active_where_pspm_and_tdpa_are_not() -> None:
    """The reference case (docs/equations.md, section 13: 2 cm, 0.7 Hz wiggle, 400-600 ms and
    81 % loss, 20 s): none -0.49 J, PSPM -0.048 J, TDPA -0.055 J with min W -0.022 J."""
    none, pspm, tdpa = (_wiggle(m) for m in ("none", "pspm", "tdpa"))
    e0 = 0.05
    assert none["operator_energy_min_J"] < -5 * e0  # the hand extracted energy: active
    assert -e0 - 1e-9 <= pspm["operator_energy_min_J"] < -0.8 * e0  # PSPM at its bound
    w_min = tdpa["ledger_min_J"]
    assert isinstance(w_min, float) and -0.05 < w_min < 0.0  # deficits were pending
    assert tdpa["operator_energy_min_J"] >= -(e0 - w_min) - 1e-9
    assert tdpa["tdpa_saturated_ticks"] > 0 and tdpa["passivity_activity"] > 0.1
    assert pspm["passivity_activity"] > 0.1 and none["passivity_activity"] == 0.0
    for m in (none, pspm, tdpa):
        for key in ("force_error_rms_N", "setpoint_drift_rms_m", "force_jump_max_N"):
            assert isinstance(m[key], float) and math.isfinite(m[key]), key
    # PSPM's signature is the set position's drift from y, TDPA's the force jumps
    assert pspm["setpoint_drift_rms_m"] > tdpa["setpoint_drift_rms_m"]  # type: ignore[operator]


@pytest.mark.parametrize("method", ["none", "tdpa"])
def test_every_method_is_the_same_compiled_and_in_cpython(method: str) -> None:
    scn = load_scenario("paper-task")
    scn = replace(scn, master=scn.master._replace(method=method))
    op = WiggleOperator(0.02, 0.7)
    runs = [
        run_teleop(scn, load_profile("paper-500ms"), seed=2, operator=op, duration_s=8.0, jit=j)
        for j in (False, True)
    ]
    skip = ("wall_time_s", "real_time_factor", "wall_loop_s", "wall_draws_s", "jit")
    a, b = ({k: v for k, v in r.metrics.items() if k not in skip} for r in runs)
    assert json.dumps(a, default=str) == json.dumps(b, default=str)
    for name in runs[0].series:
        assert np.array_equal(runs[0].series[name], runs[1].series[name], equal_nan=True)


def test_the_method_comes_from_the_scenario_and_the_older_pspm_key() -> None:
    base = scenario_to_dict(load_scenario("paper-task"))
    assert base["master"]["method"] == "pspm"
    for given_, method in (({"method": "tdpa"}, "tdpa"), ({"pspm": False}, "none")):
        master = {k: v for k, v in base["master"].items() if k != "method"} | given_
        assert scenario_from_dict({**base, "master": master}).master.method == method
    with pytest.raises(ValueError, match="method and pspm"):
        scenario_from_dict({**base, "master": base["master"] | {"pspm": True}})
    with pytest.raises(ValueError, match="master: method must be one of none, pspm, tdpa"):
        scenario_from_dict({**base, "master": base["master"] | {"method": "magic"}})


def test_method_on_the_command_line() -> None:
    def teleop(*extra: str) -> dict[str, object]:
        out = subprocess.run(
            [sys.executable, "-m", "quadteleop", "sim", "teleop", "--duration", "3", "--json",
             *extra], capture_output=True, text=True, timeout=300, cwd=ROOT,
        )  # fmt: skip
        assert out.returncode == 0, out.stderr
        return json.loads(out.stdout)  # type: ignore[no-any-return]

    assert teleop("--method", "tdpa")["method"] == "tdpa"
    assert teleop("--no-pspm")["method"] == "none"
    bad = subprocess.run(
        [sys.executable, "-m", "quadteleop", "sim", "teleop", "--no-pspm", "--method", "tdpa"],
        capture_output=True, text=True, timeout=120, cwd=ROOT,
    )  # fmt: skip
    assert bad.returncode == 2 and "contradict" in bad.stderr and "Traceback" not in bad.stderr


def test_a_sweep_compares_the_methods_on_the_same_channel_draws(tmp_path: Path) -> None:
    from quadteleop.sweep import SweepGrid, run_sweep

    scn = replace(load_scenario("paper-task"), duration_max_s=4.0)
    grid = SweepGrid(
        methods=("none", "pspm", "tdpa"), delays_ms=(200.0,), losses=(0.0, 0.5), seeds=(3,)
    )
    rows = run_sweep(scn, grid, 2, tmp_path, progress=False)
    assert [(r["method"], r["loss"]) for r in rows] == [
        (m, loss) for m in ("none", "pspm", "tdpa") for loss in (0.0, 0.5)
    ]
    for loss in (0.0, 0.5):
        same = [r for r in rows if r["loss"] == loss]
        # the same seed, the same sends: the same realised channel for every method
        assert len({r["delay_mean_ms"] for r in same}) == 1
        assert len({r["loss_rate"] for r in same}) == 1
    header = (tmp_path / "sweep.csv").read_text().splitlines()[0].split(",")
    for key in ("method", "operator_energy_min_J", "ledger_min_J", "force_error_rms_N",
                "setpoint_drift_rms_m", "force_jump_max_N", "passivity_activity"):  # fmt: skip
        assert key in header, key
    assert (tmp_path / "sweep.png").stat().st_size > 20_000


def test_sweep_methods_option_is_checked() -> None:
    out = subprocess.run(
        [sys.executable, "-m", "quadteleop", "sweep", "--methods", "pspm,magic"],
        capture_output=True, text=True, timeout=120, cwd=ROOT,
    )  # fmt: skip
    assert out.returncode == 2 and "--methods must be distinct names" in out.stderr


def test_an_interrupted_sweep_resumes_and_gives_the_same_table(tmp_path: Path) -> None:
    from quadteleop.sweep import SweepGrid, run_sweep

    scn = replace(load_scenario("paper-task"), duration_max_s=3.0)
    grid = SweepGrid(("pspm", "tdpa"), delays_ms=(0.0, 200.0), losses=(0.0, 0.5), seeds=(1,))
    first = run_sweep(scn, grid, 2, tmp_path, progress=False)
    runs = sorted((tmp_path / "runs").glob("*.json"))
    assert len(runs) == 8
    for path in runs[::2]:  # "interrupted": half the runs never finished
        path.unlink()
    again = run_sweep(scn, grid, 2, tmp_path, progress=False)

    def table(rows: list[dict[str, object]]) -> str:
        return json.dumps([{k: v for k, v in r.items() if k != "wall_time_s"} for r in rows])

    assert table(again) == table(first)
    kept = {p.name: p.stat().st_mtime_ns for p in (tmp_path / "runs").glob("*.json")}
    run_sweep(scn, grid, 2, tmp_path, progress=False)
    assert {p.name: p.stat().st_mtime_ns for p in (tmp_path / "runs").glob("*.json")} == kept
    # another scenario is another configuration: nothing is reused
    other = replace(scn, duration_max_s=2.5)
    run_sweep(other, replace(grid, methods=("pspm",)), 2, tmp_path, progress=False)
    assert len(list((tmp_path / "runs").glob("*.json"))) == 12


def _free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def test_a_sweep_on_a_dask_cluster_gives_the_local_table(tmp_path: Path) -> None:
    """A real `dask scheduler` and two `dask worker` processes on loopback."""
    import os
    import time

    from distributed import Client

    from quadteleop.sweep import SweepGrid, run_sweep

    dask = str(Path(sys.executable).with_name("dask"))
    port = _free_port()
    addr = f"tcp://127.0.0.1:{port}"
    env = {**os.environ, "QUADTELEOP_JIT": "1"}
    procs = [
        subprocess.Popen(
            [dask, "scheduler", "--host", "127.0.0.1", "--port", str(port), "--no-dashboard"],
            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env,
        )
    ]  # fmt: skip
    try:
        for _ in range(2):
            procs.append(
                subprocess.Popen(
                    [dask, "worker", addr, "--nworkers", "1", "--nthreads", "1",
                     "--no-dashboard", "--host", "127.0.0.1"],
                    stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env, cwd=ROOT,
                )
            )  # fmt: skip
        deadline = time.monotonic() + 60.0
        while True:  # the scheduler listens, then the workers join
            try:
                with Client(addr, timeout=5) as c:
                    c.wait_for_workers(2, timeout=60)
                break
            except OSError:
                assert time.monotonic() < deadline, "the dask scheduler did not start"
                time.sleep(0.5)
        scn = replace(load_scenario("paper-task"), duration_max_s=3.0)
        grid = SweepGrid(("pspm", "tdpa"), delays_ms=(0.0, 200.0), losses=(0.0, 0.5),
                         seeds=(1, 2))  # fmt: skip
        remote = run_sweep(scn, grid, 2, tmp_path / "remote", progress=False, scheduler=addr)
        local = run_sweep(scn, grid, 2, tmp_path / "local", progress=False)
        strip = [{k: v for k, v in r.items() if k != "wall_time_s"} for r in remote]
        assert len(remote) == 16
        assert json.dumps(strip) == json.dumps(
            [{k: v for k, v in r.items() if k != "wall_time_s"} for r in local]
        )
    finally:
        for p in procs:
            p.terminate()
        for p in procs:
            p.wait(timeout=30)


def test_an_unreachable_scheduler_is_one_line(tmp_path: Path) -> None:
    out = subprocess.run(
        [sys.executable, "-m", "quadteleop", "sweep", "--delays", "0", "--losses", "0",
         "--scheduler", f"tcp://127.0.0.1:{_free_port()}", "--out", str(tmp_path)],
        capture_output=True, text=True, timeout=120, cwd=ROOT,
    )  # fmt: skip
    assert out.returncode == 2 and "Traceback" not in out.stderr, out.stderr
    assert "--scheduler tcp://127.0.0.1" in out.stderr and "cannot connect" in out.stderr


# -- the registry: a method is its module and one line ------------------------------------------


class EchoState(NamedTuple):
    ybar: Vec3
    receptions: int


class Echo(NamedTuple):
    """A method defined here alone: `none` by another name and record (ybar = y(k), held)."""

    code: int = 7

    def start(self, E0: float, t0: float) -> EchoState:
        return EchoState((0.0, 0.0, 0.0), 0)

    def receive(self, s: EchoState, t: float, q: Vec3, y: Vec3) -> EchoState:
        return EchoState((y[0], y[1], y[2]), s.receptions + 1)

    def observe(self, s: EchoState, t: float, q: Vec3) -> EchoState:
        return s

    def damp(self, s: EchoState, q_dot: Vec3, dt: float) -> tuple[EchoState, Vec3]:
        return s, (0.0, 0.0, 0.0)

    def limit(self, s: EchoState, q: Vec3, a: Vec3, limit_N: float) -> EchoState:
        return s

    def charge(self, s: EchoState, shortfall_J: float) -> EchoState:
        return s

    def set_position(self, s: EchoState) -> Vec3:
        return s.ybar

    def ledger(self, s: EchoState) -> float:
        return math.nan

    def activity(self, s: EchoState) -> int:
        return 0

    def figures(self, s: EchoState) -> dict[str, float]:
        return {"echo_receptions": float(s.receptions)}


if "echo-test" not in REGISTRY:
    register(Method("echo-test", Echo, lambda gains: Echo()))


@pytest.mark.parametrize("jit", [False, True], ids=["cpython", "compiled"])
def test_a_method_registered_in_a_test_runs_through_a_scenario_in_both_runtimes(
    tmp_path: Path, jit: bool
) -> None:
    """Registered here, named in a scenario's `[master] method`, it flies the paper task as
    `none` does, to the last digit (it is `none` under another record), in both runtimes."""
    text = (ROOT / "world" / "scenarios" / "paper-task.toml").read_text()
    f = tmp_path / "echo.toml"
    f.write_text(text.replace("pspm = true", 'method = "echo-test"', 1))
    scn = load_scenario(f)
    assert scn.master.method == "echo-test"
    none = replace(scn, master=scn.master._replace(method="none"))
    profile = load_profile("paper-35ms")
    a = run_teleop(scn, profile, seed=1, duration_s=6.0, jit=jit).metrics
    b = run_teleop(none, profile, seed=1, duration_s=6.0, jit=jit).metrics
    assert a["method"] == "echo-test" and a["echo_receptions"] > 500  # 60 % lost of 3000
    for key in ("force_error_rms_N", "operator_energy_min_J", "min_clearance_m", "max_force_N"):
        assert a[key] == b[key], key


def test_a_name_taken_or_a_record_without_the_functions_is_refused() -> None:
    with pytest.raises(ValueError, match="registered already"):
        register(Method("pspm", Echo, lambda gains: Echo()))
    with pytest.raises(ValueError, match="lacks"):
        register(Method("bare-test", tuple, lambda gains: ()))
