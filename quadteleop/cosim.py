"""Deterministic virtual-time co-simulation of master, channel and slave.

The processes it stands in for: README.md, "Real time over zenoh".

One clock drives everything: link, tick. The master's tick (`master.tick.master_tick`, the
function the real-time master runs) runs at `master_hz` (2 kHz) on the same virtual stylus
device as real time, the slave's (`slave.tick.slave_tick`) every `master_hz / slave_hz` ticks
(1 kHz); q(k) and y(k) go, when the ticks say they are due, through two seeded
`ImpairedLink`s (one per direction, with the profile's outages), and each receiver hands its
tick the newest sample that arrived (`LatestReceiver`), as the real-time latest-wins slots do.
The operator updates its hand target at `operator_hz` from what it sees. The figures of merit
come from the ticks' own monitors (`quadteleop.metrics`).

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
from channel.vec import Vec3
from master.devices import VirtualStylusDevice
from master.operator import Operator, OperatorView, TaskOperator
from master.tick import hand_due, master_tick, master_tick_init
from quadteleop.compose import build_operator, build_task_monitor, compose
from quadteleop.metrics import LinkCounts, Metrics, teleop_metrics
from quadteleop.scenario import Scenario
from slave.tick import slave_tick, slave_tick_init

ZERO: Vec3 = (0.0, 0.0, 0.0)


@dataclass
class TeleopResult:
    """Metrics and the recorded time series of one run."""

    metrics: Metrics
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
    comp = compose(scn)
    mp, sp, slave_every = comp.master, comp.slave, comp.slave_every
    dt_m = mp.dt_s
    log_every = max(1, round(scn.rates.master_hz / log_rate_hz))
    horizon = scn.duration_max_s if duration_s is None else duration_s
    n_ticks = int(round(horizon * scn.rates.master_hz))

    potential = sp.laws.potential
    operator = build_operator(scn) if operator is None else operator
    # Task progress is judged from the vehicle alone, so a replayed or live operator is scored
    # by the same conditions as the scripted one.
    monitor = operator if isinstance(operator, TaskOperator) else build_task_monitor(scn)
    device = VirtualStylusDevice(mp.laws.stylus)
    device.open()
    device.arm()
    ms = master_tick_init(mp)
    ss = slave_tick_init(sp, scn.start, scn.mass_init_kg)
    link_q: ImpairedLink[Sample] = ImpairedLink(profile.build(2 * seed, "master_to_slave"))
    link_y: ImpairedLink[Sample] = ImpairedLink(profile.build(2 * seed + 1, "slave_to_master"))
    rx_q, rx_y = LatestReceiver(), LatestReceiver()
    seq_q = seq_y = 0
    target: Vec3 = ZERO
    q_in: Vec3 = ZERO
    y_in: Vec3 = ZERO
    f_last: Vec3 = ZERO
    hand_record: list[tuple[float, Vec3]] = []

    K1 = scn.master.coupling.K1[0]
    eta = scn.slave.vp.eta_per_s
    inf_reach = max((ob.influence_m - ob.radius_m for ob in scn.obstacles), default=0.0)
    cruise_err: list[float] = []
    done_at: float | None = None
    delays_q: list[tuple[float, float]] = []
    delays_y: list[tuple[float, float]] = []
    log: dict[str, list[object]] = {
        k: [] for k in ("t", "x", "p", "q", "f", "E", "h", "m", "clear")
    }
    t = 0.0
    i = 0
    for i in range(n_ticks):
        t = i * dt_m
        # The newest feedback sample this tick, as the real-time master's latest-wins slot.
        y_fresh = False
        for t_del, smp in link_y.pop_due_timed(t):
            delays_y.append((t, t - smp.send_time_s))
            if rx_y.accept(smp, t_del):
                y_fresh, y_in = True, smp.values  # type: ignore[assignment]
        q, qd = device.read()
        hand_fresh = hand_due(mp, i)
        if hand_fresh:
            view = OperatorView(t, ss.laws.vehicle.x, ss.laws.vehicle.v, q, f_last)
            target = operator.hand_target(view)
            if monitor is not operator:
                monitor.hand_target(view)
            if done_at is None and monitor.done:
                done_at = t
        ms, mo = master_tick(mp, ms, i, q, qd, hand_fresh, target, y_fresh, y_in)
        if hand_fresh:
            hand_record.append((t, ms.hand_m))
        device.apply_force(mo.tau_N)
        device.advance(dt_m, mo.hand_N)
        f = f_last = mo.hand_N
        if mo.q_due:
            link_q.send(t, Sample(seq_q, t, q))
            seq_q += 1

        if i % slave_every == 0:
            q_fresh = False
            for t_del, smp in link_q.pop_due_timed(t):
                delays_q.append((t, t - smp.send_time_s))
                if rx_q.accept(smp, t_del):
                    q_fresh, q_in = True, smp.values  # type: ignore[assignment]
            ss, so = slave_tick(sp, ss, i // slave_every, q_fresh, q_in)
            if so.y_due:
                link_y.send(t, Sample(seq_y, t, so.y))
                seq_y += 1
            if i % log_every == 0:
                veh = so.vehicle
                x, v, p = veh.x, veh.v, so.ref.p_m
                c = potential.clearance(x) if sp.has_obstacles else math.inf
                speed = math.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])
                # Cruise: moving, clear of every obstacle's reach, stylus steady.
                if (
                    speed > 0.25
                    and c > inf_reach + 0.05
                    and abs(qd[0]) + abs(qd[1]) + abs(qd[2]) < 0.005
                    and x[2] < -0.3
                ):
                    fe = (f[0] - K1 * v[0] / eta, f[1] - K1 * v[1] / eta, f[2] - K1 * v[2] / eta)
                    cruise_err.append(
                        math.sqrt(fe[0] ** 2 + fe[1] ** 2 + fe[2] ** 2) / (K1 * speed / eta)
                    )
                log["t"].append(t)
                log["x"].append(x)
                log["p"].append(p)
                log["q"].append(q)
                log["f"].append(f)
                log["E"].append(ms.pspm.energy)
                log["h"].append(ms.hand_m)
                log["m"].append(ss.laws.ctrl.mass_kg)
                log["clear"].append(c)
        if done_at is not None and t >= done_at + linger_s:
            break

    sim_time = (i + 1) * dt_m
    wall = time.perf_counter() - wall0
    all_delays = np.array([d for _, d in delays_q] + [d for _, d in delays_y])
    events = monitor.events
    shared = teleop_metrics(
        ms.mon,
        ss.mon,
        LinkCounts(seq_q, rx_q.unique, seq_y, rx_y.unique),
        reservoir_final_J=ms.pspm.energy,
        receptions=ms.pspm.receptions,
        modulated=ms.pspm.modulated,
        mass_estimate_kg=ss.laws.ctrl.mass_kg,
    )
    metrics: Metrics = {
        "scenario": scn.name,
        "channel": profile.name,
        "seed": seed,
        "pspm": scn.master.use_pspm,
        "task_completed": done_at is not None,
        "task_time_s": done_at if done_at is not None else math.nan,
        "goals_reached": len(events),
        **shared,
        "cruise_force_error_rel": float(np.median(cruise_err)) if cruise_err else math.nan,
        "delay_mean_ms": 1e3 * float(all_delays.mean()) if all_delays.size else math.nan,
        "delay_std_ms": 1e3 * float(all_delays.std()) if all_delays.size else math.nan,
        "delay_min_ms": 1e3 * float(all_delays.min()) if all_delays.size else math.nan,
        "delay_max_ms": 1e3 * float(all_delays.max()) if all_delays.size else math.nan,
        "stale_dropped": rx_q.stale + rx_y.stale,
        "duplicates_dropped": rx_q.duplicate + rx_y.duplicate,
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
