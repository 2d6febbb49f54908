"""The paper's flight experiments in simulation: velocity field (Sec. 5.1) and trajectory (5.2).

Both fly the 0.8 kg vehicle from rest with an initial mass estimate of 0.55 kg and push it by
hand (a horizontal force pulse) near 5 s and 11 s. The controller runs at `control_rate_hz`
with its command held over each period (zero-order hold); the plant integrates exactly over
that period (mixed) or in sub-steps (dynamic).
"""

from __future__ import annotations

import dataclasses
import math
import random
import time
from dataclasses import dataclass, field
from typing import Any, TypeAlias

import numpy as np

from core.jit import CompileClock, compiled, first_call, jit_enabled
from core.vec import Vec3
from slave.backstepping import ControllerLimits, ControllerState, initial_state
from slave.field import LimitCycleField
from slave.field_follower import FieldGains, field_step
from slave.plant import (
    DynamicPlant,
    MixedPlant,
    QuadState,
    make_plant,
    plant_acceleration,
    plant_step,
)
from slave.so3 import IDENTITY
from slave.tracker import TrackerGains, tracker_step
from slave.trajectory import CircleTrajectory, trajectory_evaluate

EXPERIMENTS = ("trajectory", "velocity-field")
MAX_DURATION_S = 3600.0  # longest flight, s (memory and time grow with duration x rate)
MIN_CONTROL_RATE_HZ = 50.0  # slowest controller rate, Hz (the plant steps at this rate)
MAX_CONTROL_RATE_HZ = 20_000.0  # fastest controller rate, Hz

# A run's metrics: numbers, and the few settings that label them (experiment, plant, adapt).
Metrics: TypeAlias = dict[str, float | str | bool]


@dataclass(frozen=True, slots=True)
class Push:
    """A hand push: a constant horizontal force over an interval."""

    start_s: float  # onset, s
    duration_s: float  # length, s
    force_N: Vec3  # force in NED, N

    def at(self, t: float) -> Vec3:
        if self.start_s <= t < self.start_s + self.duration_s:
            return self.force_N
        return (0.0, 0.0, 0.0)


def paper_pushes(seed: int, magnitude_N: float = 3.0) -> tuple[Push, ...]:
    """Two 0.5 s pushes near 5 s and 11 s; the seed draws their directions and exact onsets."""
    rng = random.Random(seed)
    pushes = []
    for nominal in (5.0, 11.0):
        heading = rng.uniform(0.0, 2.0 * math.pi)
        onset = nominal + rng.uniform(-0.25, 0.25)
        force = (magnitude_N * math.cos(heading), magnitude_N * math.sin(heading), 0.0)
        pushes.append(Push(start_s=onset, duration_s=0.5, force_N=force))
    return tuple(pushes)


@dataclass(frozen=True, slots=True)
class FlightConfig:
    """One run of Sec. 5.1 or 5.2."""

    experiment: str = "trajectory"  # "trajectory" (5.2) or "velocity-field" (5.1)
    duration_s: float = 30.0  # simulated time, s
    mass_kg: float = 0.8  # true mass, kg
    mass_init_kg: float = 0.55  # initial estimate mhat(0), kg
    adapt: bool = True  # adaptation law (11) on
    plant: str = "mixed"  # "mixed" or "dynamic"
    drag_Nspm: float = 0.0  # linear drag of the dynamic plant, N s/m
    seed: int = 0  # draws the pushes' directions and onsets
    pushes: bool = True  # the two hand pushes
    control_rate_hz: float = 1000.0  # controller (and plant step) rate, Hz
    settle_s: float = 10.0  # metrics are taken after this time, s
    log_rate_hz: float = 100.0  # rate of the recorded time series, Hz
    start: Vec3 = (0.9, 0.0, -0.6)  # initial position, at rest, level, NED m
    tracker: TrackerGains = field(default_factory=TrackerGains)
    follower: FieldGains = field(default_factory=FieldGains)

    def __post_init__(self) -> None:
        if self.experiment not in EXPERIMENTS:
            raise ValueError(f"experiment must be one of {EXPERIMENTS}, got {self.experiment!r}")
        positive = ("duration_s", "mass_kg", "mass_init_kg", "control_rate_hz", "log_rate_hz")
        for name in positive:
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(
                    f"{name.replace('_', '-')} must be a finite number > 0, got {value}"
                )
        if self.duration_s > MAX_DURATION_S:
            raise ValueError(f"duration {self.duration_s} s must be <= {MAX_DURATION_S:g} s")
        if not MIN_CONTROL_RATE_HZ <= self.control_rate_hz <= MAX_CONTROL_RATE_HZ:
            raise ValueError(
                f"control rate {self.control_rate_hz} Hz must lie in "
                f"[{MIN_CONTROL_RATE_HZ:g}, {MAX_CONTROL_RATE_HZ:g}] Hz"
            )
        if not (math.isfinite(self.drag_Nspm) and self.drag_Nspm >= 0.0):
            raise ValueError(f"drag {self.drag_Nspm} N s/m must be a finite number >= 0")
        lo, hi = ControllerLimits().mass_bounds_kg
        if not lo <= self.mass_init_kg <= hi:
            raise ValueError(
                f"mass-init {self.mass_init_kg} kg outside the projection bounds [{lo}, {hi}] kg"
            )
        if not 0.0 <= self.settle_s < self.duration_s:
            raise ValueError(
                f"settle time {self.settle_s} s must lie in [0, duration {self.duration_s} s)"
            )


@dataclass
class FlightResult:
    """Metrics and the recorded time series (at `log_rate_hz`)."""

    config: FlightConfig
    metrics: Metrics
    t: np.ndarray  # (N,) s
    x: np.ndarray  # (N, 3) position, NED m
    x_ref: np.ndarray  # (N, 3) reference position (trajectory) or NaN (field), m
    error: np.ndarray  # (N,) position error norm (trajectory) or velocity error norm (field)
    mass: np.ndarray  # (N,) mhat, kg
    accel_est: np.ndarray  # (N, 3) xhat'' of (15), m/s^2
    accel_true: np.ndarray  # (N, 3) true x'', m/s^2
    thrust: np.ndarray  # (N,) lambda, N
    pushes: tuple[Push, ...]


def _flight_loop(
    is_traj: bool,
    circle: CircleTrajectory,
    vfield: LimitCycleField,
    tracker_gains: TrackerGains,
    follower_gains: FieldGains,
    limits: ControllerLimits,
    plant: MixedPlant | DynamicPlant,
    ctrl: ControllerState,
    state: QuadState,
    pushes: np.ndarray,
    n_steps: int,
    dt: float,
    log_every: int,
    settle_s: float,
    alt_from: float,
    target_altitude: float,
    log: np.ndarray,
) -> tuple[Any, ...]:
    """The flight's control periods: one source for CPython and numba (core/jit.py).
    `pushes` rows: start, duration, force (3); `log` rows: t, x, x_ref, error, mhat, xhat'',
    x'', lambda. Returns the final states, the metrics' sums and the rows written."""
    sum_e2 = sum_ev2 = 0.0
    max_e = 0.0
    n_settled = 0
    alt_sum = 0.0
    n_alt = 0
    n_log = 0
    nan3 = (math.nan, math.nan, math.nan)
    for i in range(n_steps):
        t = i * dt
        if is_traj:
            xd, xd1, xd2, xd3 = trajectory_evaluate(circle, t)
            ctrl, cmd = tracker_step(
                tracker_gains, limits, ctrl, dt, state.x, state.v, state.R, xd, xd1, xd2, xd3
            )
            x = state.x
            ex, ey, ez = x[0] - xd[0], x[1] - xd[1], x[2] - xd[2]
            err2 = ex * ex + ey * ey + ez * ez
            ev2 = 0.0
        else:
            ctrl, cmd, ev = field_step(
                follower_gains, limits, ctrl, vfield, dt, state.x, state.v, state.R
            )
            xd = nan3
            err2 = 0.0
            ev2 = ev[0] * ev[0] + ev[1] * ev[1] + ev[2] * ev[2]
        dist = (0.0, 0.0, 0.0)
        for k in range(pushes.shape[0]):  # the hand pushes (Push.at)
            if pushes[k, 0] <= t < pushes[k, 0] + pushes[k, 1]:
                f = (float(pushes[k, 2]), float(pushes[k, 3]), float(pushes[k, 4]))
                if f[0] != 0.0 or f[1] != 0.0 or f[2] != 0.0:
                    dist = f
        if t >= settle_s:
            n_settled += 1
            sum_e2 += err2
            sum_ev2 += ev2
            e = math.sqrt(err2)
            if e > max_e:
                max_e = e
        if t >= alt_from:
            alt_sum += target_altitude + state.x[2]
            n_alt += 1
        if i % log_every == 0:
            row = log[n_log]
            x, ae = state.x, cmd.accel_estimate
            at = plant_acceleration(plant, state, cmd.thrust_N, dist)
            row[0] = t
            row[1], row[2], row[3] = x[0], x[1], x[2]
            row[4], row[5], row[6] = xd[0], xd[1], xd[2]
            row[7] = math.sqrt(err2 if is_traj else ev2)
            row[8] = ctrl.mass_kg
            row[9], row[10], row[11] = ae[0], ae[1], ae[2]
            row[12], row[13], row[14] = at[0], at[1], at[2]
            row[15] = cmd.thrust_N
            n_log += 1
        state = plant_step(plant, state, cmd.thrust_N, cmd.rates, dt, dist)
    return ctrl, state, sum_e2, sum_ev2, max_e, n_settled, alt_sum, n_alt, n_log


def run_flight(cfg: FlightConfig, jit: bool | None = None) -> FlightResult:
    """Fly one experiment and measure it (`jit`: compiled, CPython, or as QUADTELEOP_JIT
    says when None)."""
    wall0 = time.perf_counter()
    dt = 1.0 / cfg.control_rate_hz
    n_steps = int(round(cfg.duration_s * cfg.control_rate_hz))
    log_every = max(1, int(round(cfg.control_rate_hz / cfg.log_rate_hz)))
    plant = make_plant(cfg.plant, cfg.mass_kg, cfg.drag_Nspm)
    limits = ControllerLimits()
    ctrl = initial_state(cfg.mass_init_kg, limits)
    state = QuadState(x=cfg.start, v=(0.0, 0.0, 0.0), R=IDENTITY, thrust_N=ctrl.thrust_N)
    pushes = paper_pushes(cfg.seed) if cfg.pushes else ()
    is_traj = cfg.experiment == "trajectory"
    tracker_gains = TrackerGains(**{**_fields(cfg.tracker), "adapt": cfg.adapt})
    follower_gains = FieldGains(**{**_fields(cfg.follower), "adapt": cfg.adapt})
    circle = CircleTrajectory()
    vfield = LimitCycleField()
    target_altitude = circle.height_m if is_traj else vfield.height_m

    push_table = np.array(
        [(p.start_s, p.duration_s, *p.force_N) for p in pushes], dtype=float
    ).reshape(-1, 5)
    alt_from = cfg.duration_s - min(5.0, cfg.duration_s - cfg.settle_s)
    log = np.zeros((n_steps // log_every + 2, 16))
    use_jit = jit_enabled() if jit is None else jit
    loop: Any = _flight_loop
    clock = CompileClock("flight")
    with clock:
        if use_jit:
            loop = compiled(_flight_loop)
        ctrl, state, sum_e2, sum_ev2, max_e, n_settled, alt_sum, n_alt, n_log = first_call(
            loop,
            is_traj, circle, vfield, tracker_gains, follower_gains, limits, plant, ctrl, state,
            push_table, n_steps, dt, log_every, cfg.settle_s, alt_from, target_altitude, log,
        )  # fmt: skip
    rows = log[:n_log]
    result = FlightResult(
        config=cfg,
        metrics={},
        t=rows[:, 0].copy(),
        x=rows[:, 1:4].copy(),
        x_ref=rows[:, 4:7].copy(),
        error=rows[:, 7].copy(),
        mass=rows[:, 8].copy(),
        accel_est=rows[:, 9:12].copy(),
        accel_true=rows[:, 12:15].copy(),
        thrust=rows[:, 15].copy(),
        pushes=pushes,
    )
    wall = time.perf_counter() - wall0
    m: Metrics = {
        "experiment": cfg.experiment,
        "plant": cfg.plant,
        "adapt": cfg.adapt,
        "true_mass_kg": cfg.mass_kg,
        "initial_mass_estimate_kg": cfg.mass_init_kg,
        "settle_s": cfg.settle_s,
        "final_mass_estimate_kg": ctrl.mass_kg,
        "mass_estimate_error_pct": 100.0 * abs(ctrl.mass_kg - cfg.mass_kg) / cfg.mass_kg,
        "steady_state_altitude_error_m": abs(alt_sum / max(n_alt, 1)),
        "sim_time_s": n_steps * dt,
        "wall_time_s": wall,
        "real_time_factor": n_steps * dt / wall,
        "jit": use_jit,
    }
    if is_traj:
        m["rms_position_error_m"] = math.sqrt(sum_e2 / max(n_settled, 1))
        m["max_position_error_m"] = max_e
    else:
        m["rms_velocity_error_mps"] = math.sqrt(sum_ev2 / max(n_settled, 1))
        # The field fixes no position along the circle: the position error is the distance
        # to the limit cycle (radial and vertical).
        settled = result.t >= cfg.settle_s
        xs = result.x[settled]
        radial = np.hypot(xs[:, 0], xs[:, 1]) - vfield.radius_m
        vertical = xs[:, 2] + vfield.height_m
        dist_cycle = np.hypot(radial, vertical)
        m["rms_position_error_m"] = float(np.sqrt(np.mean(dist_cycle**2)))
        m["max_position_error_m"] = float(np.max(dist_cycle))
    m.update(_push_metrics(result, pushes, threshold=0.01))
    result.metrics = m
    return result


def _fields(gains: object) -> dict[str, Any]:
    """A gains record's fields by name, a dataclass's or a NamedTuple's.

    Any: each goes back, unchanged, to the constructor of the record it came from."""
    if dataclasses.is_dataclass(gains) and not isinstance(gains, type):
        return {f.name: getattr(gains, f.name) for f in dataclasses.fields(gains)}
    names: tuple[str, ...] = getattr(type(gains), "_fields", ())
    return {name: getattr(gains, name) for name in names}


def _push_metrics(
    res: FlightResult, pushes: tuple[Push, ...], threshold: float
) -> dict[str, float]:
    """Peak error after each push and the time from its onset until back under threshold."""
    out: dict[str, float] = {}
    peaks: list[float] = []
    recoveries: list[float] = []
    for i, p in enumerate(pushes):
        end = pushes[i + 1].start_s if i + 1 < len(pushes) else p.start_s + 6.0
        window = (res.t >= p.start_s) & (res.t < min(end, p.start_s + 6.0))
        if not window.any():
            continue
        err = res.error[window]
        ts = res.t[window]
        peaks.append(float(err.max()))
        above = np.nonzero(err > threshold)[0]
        recoveries.append(float(ts[above[-1]] - p.start_s) if above.size else 0.0)
    if peaks:
        out["push_peak_error"] = max(peaks)
        out["push_recovery_s"] = max(recoveries)
    return out
