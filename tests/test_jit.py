"""One source, two runtimes (core/jit.py): the compiled and the CPython runs agree to the bit.

- the paper task on every packaged channel profile, a replayed operator, and the flight
  experiments: the same metrics, events and logged series, bit for bit (numba is run without
  fastmath, so no fused operations differ);
- the ticks themselves on hypothesis-drawn inputs (adversarial y, saturating hands, every
  failsafe state);
- compilation is announced once, with its time, and is cached; QUADTELEOP_JIT=0 never imports
  numba.
"""

from __future__ import annotations

import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from core.jit import compiled
from core.vec import Vec3
from link.profiles import load_profile
from master.tick import MasterParams, master_tick, master_tick_init, master_tick_params
from quadteleop.compose import build_slave
from quadteleop.cosim import TeleopResult, run_teleop
from quadteleop.flight import FlightConfig, run_flight
from sessions.operator_csv import ReplayOperator
from slave.tick import slave_tick, slave_tick_init
from tests.tiers import examples
from world.scenario import load_scenario

pytestmark = pytest.mark.slow  # a tier: `make test-fast` leaves it out

ROOT = Path(__file__).resolve().parents[1]
PROFILES = sorted(p.stem for p in (ROOT / "link" / "profiles").glob("*.toml"))
RUNTIME_ONLY = ("wall_time_s", "real_time_factor", "wall_loop_s", "wall_draws_s", "jit")


def _same_run(a: TeleopResult, b: TeleopResult) -> None:
    ma = {k: v for k, v in a.metrics.items() if k not in RUNTIME_ONLY}
    mb = {k: v for k, v in b.metrics.items() if k not in RUNTIME_ONLY}
    assert ma.keys() == mb.keys()
    for k, v in ma.items():
        w = mb[k]
        both_nan = isinstance(v, float) and isinstance(w, float) and math.isnan(v) and math.isnan(w)
        assert both_nan or v == w, (k, v, w)
    assert a.events == b.events and a.hand_record == b.hand_record
    for name in a.series:
        assert np.array_equal(a.series[name], b.series[name], equal_nan=True), name
    for name in a.delays:
        assert np.array_equal(a.delays[name], b.delays[name]), name
    assert a.metrics["jit"] is False and b.metrics["jit"] is True


@pytest.mark.parametrize("profile", PROFILES)
def test_the_paper_task_is_the_same_compiled_and_in_cpython(profile: str) -> None:
    assert len(PROFILES) >= 3
    scn = load_scenario("paper-task")
    plain = run_teleop(scn, load_profile(profile), seed=3, jit=False)
    fast = run_teleop(scn, load_profile(profile), seed=3, jit=True)
    _same_run(plain, fast)
    if profile != "outage-demo":  # (the outage lands the vehicle: the task is not finished)
        assert fast.metrics["goals_reached"] >= 4  # the run flew the task


def test_a_replayed_operator_is_the_same_compiled_and_in_cpython() -> None:
    scn = load_scenario("paper-task")
    live = run_teleop(scn, load_profile("paper-35ms"), seed=1, duration_s=12.0, jit=False)
    rec = tuple(live.hand_record)
    plain = run_teleop(scn, load_profile("paper-35ms"), seed=1, operator=ReplayOperator(rec),
                       duration_s=12.0, jit=False)  # fmt: skip
    fast = run_teleop(scn, load_profile("paper-35ms"), seed=1, operator=ReplayOperator(rec),
                      duration_s=12.0, jit=True)  # fmt: skip
    _same_run(plain, fast)
    # and the replay reproduces the live run (the recording is at the operator's rate)
    assert np.array_equal(plain.series["x"], live.series["x"])


@pytest.mark.parametrize("experiment", ["trajectory", "velocity-field"])
@pytest.mark.parametrize("plant", ["mixed", "dynamic"])
def test_the_flight_experiments_are_the_same_compiled_and_in_cpython(
    experiment: str, plant: str
) -> None:
    cfg = FlightConfig(experiment=experiment, plant=plant, duration_s=16.0)
    a, b = run_flight(cfg, jit=False), run_flight(cfg, jit=True)
    for name in ("t", "x", "x_ref", "error", "mass", "accel_est", "accel_true", "thrust"):
        assert np.array_equal(getattr(a, name), getattr(b, name), equal_nan=True), name
    for k, v in a.metrics.items():
        if k not in RUNTIME_ONLY:
            assert v == b.metrics[k] or (v != v and b.metrics[k] != b.metrics[k]), k


vec = st.tuples(*[st.floats(-0.2, 0.2, allow_nan=False)] * 3)
big = st.tuples(*[st.floats(-3.0, 3.0, allow_nan=False)] * 3)


@settings(max_examples=examples(150), deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(q=vec, qd=big, hand=vec, y=big, y_fresh=st.booleans(), k=st.integers(0, 40),
       steps=st.integers(1, 30), K1=st.sampled_from([40.0, 2000.0]))  # fmt: skip
def test_the_compiled_master_tick_equals_the_plain_one(
    q: Vec3, qd: Vec3, hand: Vec3, y: Vec3, y_fresh: bool, k: int, steps: int, K1: float
) -> None:
    """Every branch: receptions (modulated or not), the force limit and its charge, the hand's
    reach, the watchdog; the same state and output, bit for bit."""
    from master.coupling import CouplingParams

    laws = MasterParams(coupling=CouplingParams(K1=(K1,) * 3))
    p = master_tick_params(laws, rate_hz=2000.0, q_send_hz=500.0, hand_hz=250.0)
    fast = compiled(master_tick)
    a = b = master_tick_init(p)
    for n in range(steps):
        qn = (q[0] + 0.001 * n, q[1], q[2] - 0.002 * n)
        a, oa = master_tick(p, a, k + n, qn, qd, True, hand, y_fresh, y)
        b, ob = fast(p, b, k + n, qn, qd, True, hand, y_fresh, y)
        assert repr(oa) == repr(ob) and repr(a) == repr(b)  # repr: NaNs compare equal


@settings(max_examples=examples(60), deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(q=st.tuples(*[st.floats(-0.3, 0.3, allow_nan=False)] * 3), gap=st.integers(0, 16000),
       steps=st.integers(1, 20))  # fmt: skip
def test_the_compiled_slave_tick_equals_the_plain_one(q: Vec3, gap: int, steps: int) -> None:
    """Nominal, clamped q, hover and land (a gap of up to 8 s without a fresh q)."""
    scn = load_scenario("paper-task")
    p = build_slave(scn)
    fast = compiled(slave_tick)
    a = b = slave_tick_init(p, scn.start, scn.mass_init_kg)
    for n in range(steps):
        fresh = n == 0
        a, oa = slave_tick(p, a, gap + n, fresh, q, (0.0, 0.0, 0.0))
        b, ob = fast(p, b, gap + n, fresh, q, (0.0, 0.0, 0.0))
        assert repr(oa) == repr(ob) and repr(a) == repr(b)


def _run_cli(env: dict[str, str], *args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "quadteleop.cli", "sim", "teleop", *args],
        capture_output=True, text=True, timeout=300, env={**os.environ, **env}, cwd=ROOT,
    )  # fmt: skip


def test_compilation_is_announced_once_and_cached(tmp_path: Path) -> None:
    env = {"NUMBA_CACHE_DIR": str(tmp_path), "QUADTELEOP_JIT": "1"}
    args = ("--scenario", "paper-task", "--channel", "none", "--duration", "2", "--json")
    first = _run_cli(env, *args)
    assert first.returncode == 0, first.stderr
    lines = [ln for ln in first.stderr.splitlines() if "compiled" in ln]
    assert len(lines) == 1 and "kernels in" in lines[0], first.stderr
    second = _run_cli(env, *args)
    assert second.returncode == 0 and "compiled" not in second.stderr, second.stderr
    assert any(p.suffix == ".nbc" for p in tmp_path.rglob("*"))


def test_quadteleop_jit_0_runs_in_cpython_without_numba() -> None:
    code = (
        "import sys; from quadteleop.cosim import run_teleop; "
        "from world.scenario import load_scenario; from link.profiles import "
        "load_profile; r = run_teleop(load_scenario('paper-task'), load_profile('none'), "
        "duration_s=0.5); print(r.metrics['jit'], 'numba' in sys.modules)"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=120,
        env={**os.environ, "QUADTELEOP_JIT": "0"}, cwd=ROOT,
    )  # fmt: skip
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == ["False", "False"]


def test_an_unwritable_cache_compiles_without_one_and_writes_nothing_beside_the_sources(
    tmp_path: Path,
) -> None:
    """numba's own fallback (the sources' __pycache__) is not keyed by the sources: after an
    edit elsewhere it would keep a stale kernel, so it must never be used."""
    blocker = tmp_path / "file"
    blocker.write_text("not a directory")
    env = {"NUMBA_CACHE_DIR": str(blocker / "cache"), "QUADTELEOP_JIT": "1"}
    out = _run_cli(env, "--scenario", "paper-task", "--channel", "none", "--duration", "1")
    assert out.returncode == 0, out.stderr
    assert "cannot be written" in out.stderr and "without a cache" in out.stderr
    assert not list(ROOT.glob("*/__pycache__/*.nbi")), "kernels written beside the sources"


def test_a_damaged_cache_is_rebuilt_with_one_line(tmp_path: Path) -> None:
    env = {"NUMBA_CACHE_DIR": str(tmp_path), "QUADTELEOP_JIT": "1"}
    args = ("--scenario", "paper-task", "--channel", "none", "--duration", "1", "--json")
    assert _run_cli(env, *args).returncode == 0
    for f in tmp_path.rglob("*.nbc"):
        f.write_bytes(f.read_bytes()[:20])  # truncated: pickle data ends early
    again = _run_cli(env, *args)
    assert again.returncode == 0, again.stderr
    assert "damaged" in again.stderr and "Traceback" not in again.stderr


def test_quadteleop_jit_reads_its_value_in_any_case(monkeypatch: pytest.MonkeyPatch) -> None:
    from core.jit import jit_enabled

    for off in ("0", "false", "False", "OFF", "No"):
        monkeypatch.setenv("QUADTELEOP_JIT", off)
        assert not jit_enabled(), off
    monkeypatch.setenv("QUADTELEOP_JIT", "1")
    assert jit_enabled()


def test_a_task_operator_with_its_own_hand_target_is_refused() -> None:
    from master.operator import TaskOperator, TaskParams

    class Mine(TaskOperator):
        def hand_target(self, view):  # type: ignore[no-untyped-def]
            return (0.0, 0.0, 0.0)

    scn = load_scenario("paper-task")
    with pytest.raises(TypeError, match="Mine: run_teleop runs the task script itself"):
        run_teleop(scn, load_profile("none"), operator=Mine(TaskParams(), ()), duration_s=0.1)
