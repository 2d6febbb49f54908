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
from channel.vec import Vec3, vec3_of
from master.devices import VirtualStylusDevice
from master.operator import Operator, OperatorView, TaskOperator
from master.tick import MasterTickState, hand_due, master_tick, master_tick_init
from quadteleop.compose import build_operator, build_task_monitor, compose
from quadteleop.metrics import LinkCounts, Metrics, teleop_metrics
from quadteleop.scenario import Scenario
from slave.tick import SlaveTickOutput, SlaveTickState, slave_tick, slave_tick_init

ZERO: Vec3 = (0.0, 0.0, 0.0)


@dataclass
class TeleopResult:
    """Metrics and the recorded time series of one run."""

    metrics: Metrics
    events: list[tuple[float, str]]  # (time, goal reached)
    hand_record: list[tuple[float, Vec3]]  # operator hand targets at operator rate
    series: dict[str, np.ndarray] = field(default_factory=dict)  # at log rate
    delays: dict[str, np.ndarray] = field(default_factory=dict)  # (N, 2): recv time, delay


class _VirtualLink:
    """One direction in virtual time: the impaired link (with the profile's outages) and the
    receiver that keeps the newest sample, as the real-time latest-wins slot does."""

    def __init__(self, profile: ChannelProfile, seed: int, direction: str) -> None:
        self.link: ImpairedLink[Sample] = ImpairedLink(profile.build_link(seed, direction))
        self.rx = LatestReceiver()
        self.sent = 0
        self._delays: list[tuple[float, float]] = []  # (receive time, one-way delay), s

    def send(self, t: float, values: Vec3) -> None:
        self.link.send(t, Sample(self.sent, t, values))
        self.sent += 1

    def newest(self, t: float) -> Vec3 | None:
        """The newest sample taken up by `t`, if one arrived since the last call."""
        fresh: Vec3 | None = None
        for t_del, smp in self.link.pop_due_timed(t):
            self._delays.append((t, t - smp.send_time_s))
            if self.rx.accept(smp, t_del):
                fresh = vec3_of(smp.values)
        return fresh

    def delays(self) -> np.ndarray:
        return np.array(self._delays).reshape(-1, 2)


class _Log:
    """The time series at the log rate, and the cruise-force error of Sec. 5.3."""

    NAMES = ("t", "x", "p", "q", "f", "E", "h", "m", "clear")

    def __init__(self, scn: Scenario) -> None:
        self.K1 = scn.master.coupling.K1[0]
        self.eta = scn.slave.vp.eta_per_s
        self.potential = scn.slave.potential
        self.reach = max((ob.influence_m - ob.radius_m for ob in scn.obstacles), default=0.0)
        self.cruise_err: list[float] = []
        self.rows: dict[str, list[object]] = {k: [] for k in self.NAMES}

    def record(
        self,
        t: float,
        so: SlaveTickOutput,
        q: Vec3,
        qd: Vec3,
        f: Vec3,
        ms: MasterTickState,
        ss: SlaveTickState,
    ) -> None:
        x, v, p = so.vehicle.x, so.vehicle.v, so.ref.p_m
        c = self.potential.clearance(x) if self.potential.obstacles else math.inf
        speed = math.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])
        # Cruise: moving, clear of every obstacle's reach, stylus steady. The felt force should
        # then be K1 q = K1 v / eta (the hand holds the stylus where the VP moves at v).
        if (
            speed > 0.25
            and c > self.reach + 0.05
            and abs(qd[0]) + abs(qd[1]) + abs(qd[2]) < 0.005
            and x[2] < -0.3
        ):
            k = self.K1 / self.eta
            fe = (f[0] - k * v[0], f[1] - k * v[1], f[2] - k * v[2])
            self.cruise_err.append(math.sqrt(fe[0] ** 2 + fe[1] ** 2 + fe[2] ** 2) / (k * speed))
        for name, value in zip(
            self.NAMES,
            (t, x, p, q, f, ms.pspm.energy, ms.hand_m, ss.laws.ctrl.mass_kg, c),
            strict=True,
        ):
            self.rows[name].append(value)

    def cruise_force_error_rel(self) -> float:
        return float(np.median(self.cruise_err)) if self.cruise_err else math.nan

    def series(self) -> dict[str, np.ndarray]:
        return {k: np.array(v) for k, v in self.rows.items()}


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

    operator = build_operator(scn) if operator is None else operator
    # Task progress is judged from the vehicle alone, so a replayed or live operator is scored
    # by the same conditions as the scripted one.
    monitor = operator if isinstance(operator, TaskOperator) else build_task_monitor(scn)
    device = VirtualStylusDevice(mp.laws.stylus)
    device.open()
    device.arm()
    ms = master_tick_init(mp)
    ss = slave_tick_init(sp, scn.start, scn.mass_init_kg)
    link_q = _VirtualLink(profile, seed, "master_to_slave")
    link_y = _VirtualLink(profile, seed, "slave_to_master")
    target: Vec3 = ZERO
    q_in: Vec3 = ZERO
    y_in: Vec3 = ZERO
    f_last: Vec3 = ZERO
    hand_record: list[tuple[float, Vec3]] = []

    log = _Log(scn)
    done_at: float | None = None
    t = 0.0
    i = 0
    for i in range(n_ticks):
        t = i * dt_m
        y = link_y.newest(t)
        if y is not None:
            y_in = y
        q, qd = device.read()
        hand_fresh = hand_due(mp, i)
        if hand_fresh:
            view = OperatorView(t, ss.laws.vehicle.x, ss.laws.vehicle.v, q, f_last)
            target = operator.hand_target(view)
            if monitor is not operator:
                monitor.hand_target(view)
            if done_at is None and monitor.done:
                done_at = t
        ms, mo = master_tick(mp, ms, i, q, qd, hand_fresh, target, y is not None, y_in)
        if hand_fresh:
            hand_record.append((t, ms.hand_m))
        device.apply_force(mo.tau_N)
        device.advance(dt_m, mo.hand_N)
        f = f_last = mo.hand_N
        if mo.q_due:
            link_q.send(t, q)

        if i % slave_every == 0:
            qk = link_q.newest(t)
            if qk is not None:
                q_in = qk
            ss, so = slave_tick(sp, ss, i // slave_every, qk is not None, q_in)
            if so.y_due:
                link_y.send(t, so.y)
            if i % log_every == 0:
                log.record(t, so, q, qd, f, ms, ss)
        if done_at is not None and t >= done_at + linger_s:
            break

    sim_time = (i + 1) * dt_m
    wall = time.perf_counter() - wall0
    all_delays = np.concatenate([link_q.delays()[:, 1], link_y.delays()[:, 1]])
    events = monitor.events
    shared = teleop_metrics(
        ms.mon,
        ss.mon,
        LinkCounts(link_q.sent, link_q.rx.unique, link_y.sent, link_y.rx.unique),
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
        "cruise_force_error_rel": log.cruise_force_error_rel(),
        "delay_mean_ms": 1e3 * float(all_delays.mean()) if all_delays.size else math.nan,
        "delay_std_ms": 1e3 * float(all_delays.std()) if all_delays.size else math.nan,
        "delay_min_ms": 1e3 * float(all_delays.min()) if all_delays.size else math.nan,
        "delay_max_ms": 1e3 * float(all_delays.max()) if all_delays.size else math.nan,
        "stale_dropped": link_q.rx.stale + link_y.rx.stale,
        "duplicates_dropped": link_q.rx.duplicate + link_y.rx.duplicate,
        "sim_time_s": sim_time,
        "wall_time_s": wall,
        "real_time_factor": sim_time / wall,
    }
    series = log.series()
    return TeleopResult(
        metrics=metrics,
        events=[(e.t_s, e.label) for e in events],
        hand_record=hand_record,
        series=series,
        delays={"q": link_q.delays(), "y": link_y.delays()},
    )
