"""Deterministic virtual-time co-simulation of master, channel and slave.

The processes it stands in for: README.md, "Real time over zenoh".

One clock drives everything: master ticks at `master_hz` (2 kHz), the slave runs every
`master_hz / slave_hz` ticks (1 kHz), the master sends q(k) and the slave sends y(k) at their
send rates through two seeded `ImpairedLink`s, and the receivers keep the newest sample
(`LatestReceiver`). The operator updates its hand target at `operator_hz` from what it sees.

Send rates: both streams default to 500 Hz (README.md, "Scenario format (TOML)"). That is
four master ticks and two slave ticks per sample: fast enough that the held q(k) and the PSPM
receptions add well under a period of the filter's (22) 10 rad/s double pole to the loop, slow
enough to be a realistic network load (two 40-byte streams), and the rate at which the paper's
losses were measured.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from channel.impairment import ImpairedLink
from channel.messages import LatestReceiver, Sample
from channel.profiles import ChannelProfile
from master.coupling import CouplingParams
from master.hand import HandParams
from master.master_loop import MasterParams, master_init, master_receive, master_step
from master.operator import (
    Goal,
    Goto,
    IdleOperator,
    Land,
    Operator,
    OperatorView,
    TaskOperator,
    TaskParams,
    Touch,
    WiggleOperator,
)
from master.stylus import StylusParams
from quadteleop.scenario import Scenario
from slave.plant import make_plant
from slave.potential import ColumnObstacle, PotentialSum, SphereObstacle, check_proposition1
from slave.slave_loop import SlaveParams, slave_init, slave_step
from slave.smoothing_filter import FilterParams
from slave.tracker import TrackerGains
from slave.virtual_point import VirtualPointParams

Vec3 = tuple[float, float, float]


def build_potential(scn: Scenario) -> PotentialSum:
    """The scenario's obstacles as one summed potential."""
    obstacles = []
    for ob in scn.obstacles:
        if ob.kind == "column":
            obstacles.append(
                ColumnObstacle(
                    (ob.centre[0], ob.centre[1]), ob.radius_m, ob.influence_m, ob.strength
                )
            )
        else:
            obstacles.append(SphereObstacle(ob.centre, ob.radius_m, ob.influence_m, ob.strength))
    return PotentialSum(tuple(obstacles))


def build_slave_params(scn: Scenario, potential: PotentialSum | None = None) -> SlaveParams:
    """Slave laws from the scenario; checks Proposition 1 for the stylus workspace."""
    potential = build_potential(scn) if potential is None else potential
    # The wall lets the hand press the handle slightly past the workspace radius.
    q_max = 1.25 * scn.master.workspace_radius_m
    try:
        check_proposition1(potential, scn.slave.eta, q_max)
    except ValueError as exc:
        raise ValueError(f"scenario {scn.name}: {exc}") from None
    return SlaveParams(
        potential=potential,
        vp=VirtualPointParams(eta_per_s=scn.slave.eta),
        filt=FilterParams(b_prime_per_s=scn.slave.filter_b),
        tracker=TrackerGains(adapt=scn.slave.adapt),
        plant=make_plant(scn.slave.plant, scn.slave.mass_kg),
        q_max_m=q_max,
    )


def build_master_params(scn: Scenario) -> MasterParams:
    m = scn.master
    return MasterParams(
        dt_s=1.0 / scn.rates.master_hz,
        coupling=CouplingParams(B=(m.B,) * 3, K1=(m.K1,) * 3, K=(m.K,) * 3),
        stylus=StylusParams(
            mass_kg=m.mass_kg, radius_m=m.workspace_radius_m, force_limit_N=m.force_limit_N
        ),
        hand=HandParams(K_h=m.hand_stiffness, B_h=m.hand_damping),
        E0_J=m.E0_J,
        Ebar_J=m.Ebar_J,
        use_pspm=m.pspm,
    )


def task_goals(scn: Scenario) -> tuple[Goal, ...]:
    """The paper's task: touch the obstacle, land on pad 1, touch again, land on pad 2, return."""
    goals: list[Goal] = []
    touch = None
    if scn.obstacles:
        ob = scn.obstacles[0]
        touch = Touch(ob.centre, ob.kind == "column", ob.influence_m, f"touch {ob.kind}")
    pads = [Land(p.centre, p.radius_m, f"land on {p.name}") for p in scn.pads[:2]]
    for pad in pads:
        if touch is not None:
            goals.append(touch)
        goals.append(pad)
    if not pads and touch is not None:
        goals.append(touch)
    goals.append(Goto(scn.start, 0.1, "return to start"))
    return tuple(goals)


def _task_params(scn: Scenario) -> TaskParams:
    op = scn.operator
    return TaskParams(
        eta=scn.slave.eta,
        compliance=1.0 + scn.master.K1 / max(scn.master.hand_stiffness, 1e-9),
        speed_mps=op.speed_mps,
        gain=op.gain,
        cruise_altitude_m=op.cruise_altitude_m,
        push_deflection_m=min(op.push_deflection_m, 0.95 * scn.master.workspace_radius_m),
    )


def build_task_monitor(scn: Scenario) -> TaskOperator:
    """Scores the paper's task from the vehicle's motion (its hand output is not used)."""
    return TaskOperator(_task_params(scn), task_goals(scn))


def build_operator(scn: Scenario) -> Operator:
    op = scn.operator
    if op.kind == "task":
        return TaskOperator(_task_params(scn), task_goals(scn))
    if op.kind == "wiggle":
        return WiggleOperator(op.wiggle_amplitude_m, op.wiggle_frequency_hz)
    return IdleOperator()


@dataclass
class TeleopResult:
    """Metrics and the recorded time series of one run."""

    metrics: dict
    events: list[tuple[float, str]]  # (time, goal reached)
    hand_record: list[tuple[float, Vec3]]  # operator hand targets at operator rate
    series: dict[str, np.ndarray] = field(default_factory=dict)  # at log rate
    delays: dict[str, np.ndarray] = field(default_factory=dict)  # (N, 2): recv time, delay


def run_teleop(
    scn: Scenario,
    profile: ChannelProfile,
    seed: int = 0,
    operator: Operator | None = None,
    duration_s: float | None = None,
    log_rate_hz: float = 100.0,
    linger_s: float = 1.0,
) -> TeleopResult:
    """Run the scenario until the operator is done (plus `linger_s`) or `duration_s`."""
    wall0 = time.perf_counter()
    r = scn.rates
    dt_m = 1.0 / r.master_hz
    slave_every = round(r.master_hz / r.slave_hz)
    dt_s = slave_every * dt_m
    q_every = round(r.master_hz / r.q_send_hz)
    y_every = round(r.slave_hz / r.y_send_hz)
    op_every = round(r.master_hz / r.operator_hz)
    log_every = max(1, round(r.master_hz / log_rate_hz))
    horizon = scn.duration_max_s if duration_s is None else duration_s
    n_ticks = int(round(horizon * r.master_hz))

    potential = build_potential(scn)
    sp = build_slave_params(scn, potential)
    mp = build_master_params(scn)
    operator = build_operator(scn) if operator is None else operator
    # Task progress is judged from the vehicle alone, so a replayed or live operator is scored
    # by the same conditions as the scripted one.
    monitor = operator if isinstance(operator, TaskOperator) else build_task_monitor(scn)
    ss = slave_init(sp, scn.start, scn.slave.mass_init_kg)
    ms = master_init(mp, 0.0)
    link_q: ImpairedLink[Sample] = ImpairedLink(profile.build(2 * seed))
    link_y: ImpairedLink[Sample] = ImpairedLink(profile.build(2 * seed + 1))
    rx_q, rx_y = LatestReceiver(), LatestReceiver()
    q_held: Vec3 = (0.0, 0.0, 0.0)
    seq_q = seq_y = 0
    hand: Vec3 = (0.0, 0.0, 0.0)
    f_last: Vec3 = (0.0, 0.0, 0.0)
    hand_record: list[tuple[float, Vec3]] = []

    K1 = scn.master.K1
    eta = scn.slave.eta
    inf_reach = max((ob.influence_m - ob.radius_m for ob in scn.obstacles), default=0.0)
    energy_in = 0.0
    energy_min = 0.0
    e_min = ms.pspm.energy
    f_max = 0.0
    clearance_min = math.inf
    track_sum = 0.0
    n_track = 0
    cruise_err: list[float] = []
    done_at: float | None = None
    delays_q: list[tuple[float, float]] = []
    delays_y: list[tuple[float, float]] = []
    log: dict[str, list] = {k: [] for k in ("t", "x", "p", "q", "f", "E", "h", "m", "clear")}
    out = None
    t = 0.0
    i = 0
    for i in range(n_ticks):
        t = i * dt_m
        # Feedback receptions at the master: PSPM turns each accepted y(k) into ybar(k).
        for t_del, smp in link_y.pop_due_timed(t):
            delays_y.append((t, t - smp.send_time_s))
            if rx_y.accept(smp, t_del):
                ms = master_receive(mp, ms, t, smp.values)  # type: ignore[arg-type]
                if ms.pspm.energy < e_min:
                    e_min = ms.pspm.energy
        if i % op_every == 0:
            view = OperatorView(t, ss.vehicle.x, ss.vehicle.v, ms.device.q, f_last)
            hand = operator.hand_target(view)
            hand_record.append((t, hand))
            if monitor is not operator:
                monitor.hand_target(view)
            if done_at is None and monitor.done:
                done_at = t
        q_now, qd_now = ms.device.q, ms.device.q_dot
        ms, mout = master_step(mp, ms, t, hand, dt_m)
        f = mout.hand_N
        f_last = f
        energy_in += (f[0] * qd_now[0] + f[1] * qd_now[1] + f[2] * qd_now[2]) * dt_m
        if energy_in < energy_min:
            energy_min = energy_in
        fn = math.sqrt(f[0] * f[0] + f[1] * f[1] + f[2] * f[2])
        if fn > f_max:
            f_max = fn
        if i % q_every == 0:
            link_q.send(t, Sample(seq_q, t, q_now))
            seq_q += 1

        if i % slave_every == 0:
            for t_del, smp in link_q.pop_due_timed(t):
                delays_q.append((t, t - smp.send_time_s))
                if rx_q.accept(smp, t_del):
                    q_held = smp.values  # type: ignore[assignment]
            ss_prev = ss
            ss, out = slave_step(sp, ss, q_held, dt_s)
            x, p = ss_prev.vehicle.x, out.ref.p_m
            ex, ey, ez = x[0] - p[0], x[1] - p[1], x[2] - p[2]
            track_sum += ex * ex + ey * ey + ez * ez
            n_track += 1
            c = potential.clearance(x) if potential.obstacles else math.inf
            if c < clearance_min:
                clearance_min = c
            if (i // slave_every) % y_every == 0:
                link_y.send(t, Sample(seq_y, t, out.y))
                seq_y += 1
            if i % log_every == 0:
                v = ss_prev.vehicle.v
                speed = math.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])
                # Cruise: moving, clear of every obstacle's reach, stylus steady.
                if (
                    speed > 0.25
                    and c > inf_reach + 0.05
                    and abs(qd_now[0]) + abs(qd_now[1]) + abs(qd_now[2]) < 0.005
                    and ss_prev.vehicle.x[2] < -0.3
                ):
                    fe = (f[0] - K1 * v[0] / eta, f[1] - K1 * v[1] / eta, f[2] - K1 * v[2] / eta)
                    cruise_err.append(
                        math.sqrt(fe[0] ** 2 + fe[1] ** 2 + fe[2] ** 2) / (K1 * speed / eta)
                    )
                log["t"].append(t)
                log["x"].append(x)
                log["p"].append(p)
                log["q"].append(q_now)
                log["f"].append(f)
                log["E"].append(ms.pspm.energy)
                log["h"].append(hand)
                log["m"].append(ss_prev.ctrl.mass_kg)
                log["clear"].append(c)
        if done_at is not None and t >= done_at + linger_s:
            break

    sim_time = (i + 1) * dt_m
    wall = time.perf_counter() - wall0
    all_delays = np.array([d for _, d in delays_q] + [d for _, d in delays_y])
    sent = seq_q + seq_y
    delivered = rx_q.unique + rx_y.unique
    events = monitor.events
    metrics = {
        "scenario": scn.name,
        "channel": profile.name,
        "seed": seed,
        "pspm": scn.master.pspm,
        "task_completed": done_at is not None,
        "task_time_s": done_at if done_at is not None else math.nan,
        "goals_reached": len(events),
        "min_clearance_m": clearance_min,
        "reservoir_min_J": e_min,
        "reservoir_final_J": ms.pspm.energy,
        "operator_energy_min_J": energy_min,
        "operator_energy_final_J": energy_in,
        "max_force_N": f_max,
        "rms_tracking_error_m": math.sqrt(track_sum / max(n_track, 1)),
        "cruise_force_error_rel": float(np.median(cruise_err)) if cruise_err else math.nan,
        "delay_mean_ms": 1e3 * float(all_delays.mean()) if all_delays.size else math.nan,
        "delay_std_ms": 1e3 * float(all_delays.std()) if all_delays.size else math.nan,
        "delay_min_ms": 1e3 * float(all_delays.min()) if all_delays.size else math.nan,
        "delay_max_ms": 1e3 * float(all_delays.max()) if all_delays.size else math.nan,
        "loss_rate": 1.0 - delivered / sent if sent else math.nan,
        "stale_dropped": rx_q.stale + rx_y.stale,
        "duplicates_dropped": rx_q.duplicate + rx_y.duplicate,
        "pspm_receptions": ms.pspm.receptions,
        "pspm_modulated_fraction": ms.pspm.modulated / max(ms.pspm.receptions, 1),
        "final_mass_estimate_kg": ss.ctrl.mass_kg,
        "sim_time_s": sim_time,
        "wall_time_s": wall,
        "real_time_factor": sim_time / wall,
    }
    series = {k: np.array(v) for k, v in log.items()}
    return TeleopResult(
        metrics=metrics,
        events=[(e.t_s, e.label) for e in events],
        hand_record=hand_record,
        series=series,
        delays={"q": np.array(delays_q).reshape(-1, 2), "y": np.array(delays_y).reshape(-1, 2)},
    )
