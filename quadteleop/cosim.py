"""Deterministic virtual-time co-simulation of master, channel and slave.

One clock drives the master tick (2 kHz), the slave tick (1 kHz), two seeded links and the
operator; the loop runs compiled by numba or in CPython with the same results, the channel's
draws made ahead. As implemented: docs/equations.md, section 12; the processes it stands in
for: README.md, "Real time over zenoh".
"""

from __future__ import annotations

import contextlib
import functools
import math
import time
from dataclasses import dataclass, field
from typing import Any, NamedTuple

import numpy as np

from channel.messages import ACCEPTED, LatestReceiver, ReceiverRule, ReceiverState, receiver_take
from core.jit import CompileClock, compiled, first_call, jit_enabled
from core.vec import Vec3
from link.profiles import ChannelProfile
from master.coupling import coupling_force
from master.devices import DeviceError, gate_force
from master.methods import method_activity, method_ledger, method_set_position
from master.operator import (
    GoalSpec,
    Operator,
    OperatorView,
    TaskOperator,
    TaskParams,
    TaskState,
    task_step,
)
from master.stylus import StylusState, saturate_force, stylus_step
from master.tick import (
    MasterTickParams,
    MasterTickState,
    hand_due,
    master_tick,
    master_tick_init,
)
from quadteleop.compose import build_operator, build_task_monitor, compose, fleet_start
from quadteleop.metrics import LinkCounts, Metrics, teleop_metrics, vehicles_on_their_pads
from slave.potential import potential_clearance
from slave.tick import SlaveTickParams, SlaveTickState, group_centre, slave_tick, slave_tick_init
from world.scenario import Scenario

ZERO: Vec3 = (0.0, 0.0, 0.0)
STRETCH_S = 1.0  # simulated time per call of the loop (the channel is drawn ahead by this)
# The columns of the log rows `_loop` writes, by name (a 3-vector takes three from its first):
# time, vehicle, VP, stylus, felt force, the method's ledger, hand, mass estimate, clearance,
# and the vehicle's velocity and the stylus' (those two feed the cruise-force error only).
LOG_T, LOG_X, LOG_P, LOG_Q, LOG_F, LOG_E, LOG_H, LOG_M, LOG_CLEAR, LOG_V, LOG_QD = (
    0, 1, 4, 7, 10, 13, 14, 17, 18, 19, 22,
)  # fmt: skip
LOG_WIDTH = 25
# each vehicle's position, VP and clearance, per log row (a group's; one vehicle: the log's own)
FLEET_X, FLEET_P, FLEET_CLEAR = 0, 3, 6
FLEET_WIDTH = 7
SERIES = ("t", "x", "p", "q", "f", "E", "h", "m", "clear")


@dataclass
class TeleopResult:
    """Metrics and the recorded time series of one run."""

    metrics: Metrics
    events: list[tuple[float, str]]  # (time, goal reached)
    hand_record: list[tuple[float, Vec3]]  # operator hand targets at operator rate
    series: dict[str, np.ndarray] = field(default_factory=dict)  # at log rate
    delays: dict[str, np.ndarray] = field(default_factory=dict)  # (N, 2): recv time, delay


class _DrawnLink:
    """One direction of the channel, drawn ahead by its own code: when each sample sent is
    delivered (`Impairment.deliveries`, the seeded draws, in CPython), at which receiving tick
    it is taken (the first poll at or after its delivery, as `ImpairedLink.pop_due_timed`
    would) and what the latest-wins receiver makes of it (`receiver_take`, the rule of
    `LatestReceiver`): `_take_deliveries`, compiled or not with the loop. None of it depends on
    the values sent, so the loop only reads `fresh[poll]`: the sample taken then, or -1.

    Samples are sent at master ticks `seq * send_every` (at t = tick * dt), polled at master
    ticks `poll * poll_every`; `after_send` when the receiver polls before the sender sends
    within a tick (y: the master polls, then the slave sends).
    """

    def __init__(
        self,
        profile: ChannelProfile,
        seed: int,
        direction: str,
        dt_s: float,
        send_every: int,
        poll_every: int,
        after_send: bool,
        take: Any,
    ) -> None:
        self.imp = profile.build_link(seed, direction)
        rx = LatestReceiver()  # the co-simulation's receivers: its defaults
        self.rule, self.rx_state, self.seen = rx.rule, rx.state, rx._seen
        self.dt, self.send_every, self.poll_every = dt_s, send_every, poll_every
        self.after_send = after_send
        self.take = take
        self.fresh = np.full(0, -1, dtype=np.int64)  # both grown by `draw` (`reserve`)
        self.values = np.zeros((0, 3))
        # deliveries drawn but not taken yet: time, order, sample number, send tick
        self._pending = (np.zeros(0), np.zeros(0, np.int64), np.zeros(0, np.int64),
                         np.zeros(0, np.int64))  # fmt: skip
        self._order = 0
        self._next_seq = 0
        # per delivery taken, in order: poll tick, receive time, delay, receiver's counts
        self.taken = np.zeros((64, 6))
        self.n_taken = 0

    def reserve(self, upto_tick: int) -> None:
        """Room in `fresh` and `values` for the ticks before `upto_tick` (grown by doubling, so
        that a long horizon costs memory only as far as the run goes)."""
        need_f = upto_tick // self.poll_every + 2
        if need_f > self.fresh.size:
            grown = np.full(max(need_f, 2 * self.fresh.size), -1, dtype=np.int64)
            grown[: self.fresh.size] = self.fresh
            self.fresh = grown
        need_v = upto_tick // self.send_every + 2
        if need_v > self.values.shape[0]:
            bigger = np.zeros((max(need_v, 2 * self.values.shape[0]), 3))
            bigger[: self.values.shape[0]] = self.values
            self.values = bigger

    def draw(self, upto_tick: int) -> None:
        """Draw every sample sent before master tick `upto_tick`, and take what arrives at
        the polls before it."""
        self.reserve(upto_tick)
        se, dt, deliveries = self.send_every, self.dt, self.imp.deliveries
        first = self._next_seq
        last = max(first, -(-upto_tick // se))  # samples first .. last - 1 are sent
        copies = [deliveries((n * se) * dt) for n in range(first, last)]
        self._next_seq = last
        counts = np.fromiter(map(len, copies), dtype=np.int64, count=len(copies))
        t_new = np.fromiter((t for c in copies for t in c), dtype=float, count=int(counts.sum()))
        seq_new = np.repeat(np.arange(first, last, dtype=np.int64), counts)
        order_new = np.arange(self._order, self._order + t_new.size, dtype=np.int64)
        self._order += t_new.size
        t_del, order, seqs, ticks = t_new, order_new, seq_new, seq_new * se
        pt, po, ps, pk = self._pending
        at = np.concatenate([pt, t_del])
        ao = np.concatenate([po, order])
        aseq = np.concatenate([ps, seqs])
        atick = np.concatenate([pk, ticks])
        by = np.lexsort((ao, at))  # delivery order: time, then the order they were drawn
        at, ao, aseq, atick = at[by], ao[by], aseq[by], atick[by]
        need = self.n_taken + at.size + 1
        if need > self.taken.shape[0]:
            grown = np.zeros((max(need, 2 * self.taken.shape[0]), 6))
            grown[: self.n_taken] = self.taken[: self.n_taken]
            self.taken = grown
        self.rx_state, stop, self.n_taken = self.take(
            self.rule, self.rx_state, self.seen, at, aseq, atick, self.poll_every,
            self.after_send, dt, upto_tick, self.fresh, self.taken, self.n_taken,
        )  # fmt: skip
        self._pending = (at[stop:], ao[stop:], aseq[stop:], atick[stop:])

    def sent_by(self, last_tick: int) -> int:
        return last_tick // self.send_every + 1

    def taken_by(self, last_tick: int) -> tuple[np.ndarray, tuple[int, int, int]]:
        """(receive time, delay) of the deliveries taken by `last_tick`, and the receiver's
        (unique, stale, duplicate) counts then."""
        rows = self.taken[: self.n_taken]
        rows = rows[rows[:, 0] <= last_tick]
        counts = (int(rows[-1, 3]), int(rows[-1, 4]), int(rows[-1, 5])) if len(rows) else (0, 0, 0)
        return rows[:, 1:3].copy(), counts


def _take_deliveries(
    rule: ReceiverRule,
    rx: ReceiverState,
    seen: np.ndarray,
    t_del: np.ndarray,
    seq: np.ndarray,
    send_tick: np.ndarray,
    poll_every: int,
    after_send: bool,
    dt: float,
    upto_tick: int,
    fresh: np.ndarray,
    taken: np.ndarray,
    n_taken: int,
) -> tuple[ReceiverState, int, int]:
    """Take the deliveries (in delivery order) whose poll comes before `upto_tick`: each at
    the first poll whose time is at or after its delivery time, judged by the receiver's rule.
    Returns the receiver, the index of the first delivery left, and the rows of `taken`."""
    pe = poll_every
    for n in range(t_del.size):
        td = t_del[n]
        k = max(0, math.ceil(td / (pe * dt)))
        while k > 0 and ((k - 1) * pe) * dt >= td:
            k -= 1
        while (k * pe) * dt < td:
            k += 1
        if after_send:
            k = max(k, -(-(send_tick[n] + 1) // pe))
        if k * pe >= upto_tick:
            return rx, n, n_taken
        rx, verdict = receiver_take(rule, rx, seen, seq[n], 0, td)
        if verdict == ACCEPTED:
            fresh[k] = seq[n]
        t_poll = (k * pe) * dt
        row = taken[n_taken]
        row[0] = k * pe
        row[1] = t_poll
        row[2] = t_poll - send_tick[n] * dt
        row[3] = rx.unique
        row[4] = rx.stale
        row[5] = rx.duplicate
        n_taken += 1
    return rx, t_del.size, n_taken


class FigureSums(NamedTuple):
    """What a perfect network would have let the operator feel, summed over the ticks (the
    figures of merit of docs/equations.md section 13)."""

    force_err2: float  # sum of |tau - tau_ideal|^2, N^2
    force_err2_max: float  # its largest term, N^2
    drift2: float  # sum of |ybar - y_now|^2, m^2
    ticks: int


NO_SUMS = FigureSums(0.0, 0.0, 0.0, 0)


class Carry(NamedTuple):
    """What one stretch of `_loop` hands the next."""

    master: MasterTickState
    slave: SlaveTickState
    task: TaskState
    device: StylusState
    i: int  # the last master tick run
    stop: bool  # the task is done and lingered on
    fault: int  # the tick at which the device's gate refused a force (-1: none)
    n_log: int  # log rows written
    n_hand: int  # hand rows written
    done_at: float  # when the task was done, s (nan: not yet)
    f_last: Vec3  # the hand's force on the stylus, N
    target: Vec3  # the operator's hand target, m
    q_in: Vec3  # the slave's newest q(k), m
    y_in: Vec3  # the master's newest y(k), m
    tau_fault: Vec3  # the force refused, N
    y_now: Vec3  # the slave's newest y, undelayed, m
    sums: FigureSums


class Loop(NamedTuple):
    """What `_loop` reads, and the buffers it writes, for one stretch."""

    mp: MasterTickParams
    sp: SlaveTickParams
    tp: TaskParams
    goals: tuple[GoalSpec, ...]
    slave_every: int  # master ticks per slave tick
    log_every: int  # master ticks per log row
    scripted: bool  # the operator is the task script (else `table`, the script the monitor)
    table: np.ndarray  # an open-loop operator's targets at its hand ticks
    y_fresh: np.ndarray  # per master tick: the y(k) taken then (its index), or -1
    y_vals: np.ndarray  # y(k) as sent
    q_fresh: np.ndarray  # per slave tick: the q(k) taken then, or -1
    q_vals: np.ndarray  # q(k) as sent
    log: np.ndarray  # LOG_WIDTH columns (LOG_T ...)
    fleet: np.ndarray  # per log row and vehicle, FLEET_WIDTH columns (FLEET_X ...)
    hands: np.ndarray  # t and the hand's position
    event_t: np.ndarray  # when each goal was reached (nan: not yet)
    linger_s: float  # run on this long after the task is done, s


def _loop(lp: Loop, c: Carry, i0: int, i1: int) -> Carry:
    """Master ticks i0 .. i1 - 1 (the slave's every `slave_every`), or until the task is done
    plus `linger_s`. One source for CPython and numba (core/jit.py): only records, floats,
    ints, bools and numpy arrays. Returns what the next stretch carries on, with a device
    fault (-1: none, else the tick)."""
    mp, sp, goals = lp.mp, lp.sp, lp.goals
    slave_every, log_every = lp.slave_every, lp.log_every
    y_fresh, y_vals, q_fresh, q_vals = lp.y_fresh, lp.y_vals, lp.q_fresh, lp.q_vals
    log, hands, event_t, fleet = lp.log, lp.hands, lp.event_t, lp.fleet
    n_vehicles = len(sp.plants)
    ms, ss, ts, dev = c.master, c.slave, c.task, c.device
    n_log, n_hand, done_at = c.n_log, c.n_hand, c.done_at
    f_last, target, q_in, y_in, y_now, sums = c.f_last, c.target, c.q_in, c.y_in, c.y_now, c.sums
    dt = mp.dt_s
    stylus = mp.laws.stylus
    limit = stylus.force_limit_N
    has_obstacles = sp.has_obstacles
    n_goals = len(goals)
    i = i0
    stop = False
    fault = -1
    tau_fault = ZERO
    for i in range(i0, i1):
        t = i * dt
        seq = y_fresh[i]
        y_new = seq >= 0
        if y_new:
            y_in = (float(y_vals[seq, 0]), float(y_vals[seq, 1]), float(y_vals[seq, 2]))
        q, qd = dev.q, dev.q_dot
        hand_fresh = hand_due(mp, i)
        if hand_fresh:
            cx, cv = group_centre(ss)
            view = OperatorView(t, cx, cv, q, f_last)
            index = ts.goal
            ts, reached = task_step(lp.tp, goals, ts, view)
            if reached:
                event_t[index] = t
            if lp.scripted:
                target = ts.hand
            else:
                h = i // mp.hand_every
                target = (float(lp.table[h, 0]), float(lp.table[h, 1]), float(lp.table[h, 2]))
            if math.isnan(done_at) and ts.goal >= n_goals:
                done_at = t
        ms, mo = master_tick(mp, ms, i, q, qd, hand_fresh, target, y_new, y_in)
        tau = mo.tau_N
        ideal = coupling_force(mp.laws.coupling, q, qd, y_now)
        e0, e1, e2 = tau[0] - ideal[0], tau[1] - ideal[1], tau[2] - ideal[2]
        fe2 = e0 * e0 + e1 * e1 + e2 * e2
        yb = method_set_position(mp.passivity, ms.passivity)
        d0, d1, d2 = yb[0] - y_now[0], yb[1] - y_now[1], yb[2] - y_now[2]
        sums = FigureSums(
            sums.force_err2 + fe2,
            fe2 if fe2 > sums.force_err2_max else sums.force_err2_max,
            sums.drift2 + d0 * d0 + d1 * d1 + d2 * d2,
            sums.ticks + 1,
        )
        if hand_fresh:
            hm = ms.hand_m
            hands[n_hand, 0] = t
            hands[n_hand, 1] = hm[0]
            hands[n_hand, 2] = hm[1]
            hands[n_hand, 3] = hm[2]
            n_hand += 1
        # The device's gate (master.devices.gate_force): the caller raises its DeviceError.
        finite = math.isfinite(tau[0]) and math.isfinite(tau[1]) and math.isfinite(tau[2])
        if not finite or max(abs(tau[0]), abs(tau[1]), abs(tau[2])) > limit * (1.0 + 1e-9):
            fault, tau_fault = i, tau
            break
        dev = stylus_step(stylus, dev, saturate_force(tau, limit), mo.hand_N, dt)
        f = f_last = mo.hand_N
        if mo.q_due:
            k = i // mp.q_every
            q_vals[k, 0] = q[0]
            q_vals[k, 1] = q[1]
            q_vals[k, 2] = q[2]
        if i % slave_every == 0:
            j = i // slave_every
            seq = q_fresh[j]
            q_new = seq >= 0
            if q_new:
                q_in = (float(q_vals[seq, 0]), float(q_vals[seq, 1]), float(q_vals[seq, 2]))
            ss, so = slave_tick(sp, ss, j, q_new, q_in, ZERO)
            y_now = so.y
            if so.y_due:
                k = j // sp.y_every
                y_vals[k, 0] = so.y[0]
                y_vals[k, 1] = so.y[1]
                y_vals[k, 2] = so.y[2]
            if i % log_every == 0:
                x, v, p = so.vehicles[0].x, so.vehicles[0].v, so.refs[0].p_m
                hm = ms.hand_m
                row = log[n_log]
                row[LOG_T] = t
                row[LOG_X], row[LOG_X + 1], row[LOG_X + 2] = x[0], x[1], x[2]
                row[LOG_P], row[LOG_P + 1], row[LOG_P + 2] = p[0], p[1], p[2]
                row[LOG_Q], row[LOG_Q + 1], row[LOG_Q + 2] = q[0], q[1], q[2]
                row[LOG_F], row[LOG_F + 1], row[LOG_F + 2] = f[0], f[1], f[2]
                row[LOG_E] = method_ledger(mp.passivity, ms.passivity)
                row[LOG_H], row[LOG_H + 1], row[LOG_H + 2] = hm[0], hm[1], hm[2]
                row[LOG_M] = ss.laws[0].ctrl.mass_kg
                row[LOG_CLEAR] = (
                    potential_clearance(sp.laws.potential, x) if has_obstacles else math.inf
                )
                row[LOG_V], row[LOG_V + 1], row[LOG_V + 2] = v[0], v[1], v[2]
                row[LOG_QD], row[LOG_QD + 1], row[LOG_QD + 2] = qd[0], qd[1], qd[2]
                if n_vehicles > 1:
                    for k in range(n_vehicles):
                        xk, pk = so.vehicles[k].x, so.refs[k].p_m
                        vrow = fleet[n_log, k]
                        vrow[FLEET_X], vrow[FLEET_X + 1], vrow[FLEET_X + 2] = xk[0], xk[1], xk[2]
                        vrow[FLEET_P], vrow[FLEET_P + 1], vrow[FLEET_P + 2] = pk[0], pk[1], pk[2]
                        vrow[FLEET_CLEAR] = (
                            potential_clearance(sp.laws.potential, xk)
                            if has_obstacles
                            else math.inf
                        )
                n_log += 1
        if not math.isnan(done_at) and t >= done_at + lp.linger_s:
            stop = True
            break
    return Carry(
        ms, ss, ts, dev, i, stop, fault, n_log, n_hand, done_at, f_last, target, q_in, y_in,
        tau_fault, y_now, sums,
    )  # fmt: skip


def _room(rows: np.ndarray, need: int) -> np.ndarray:
    """`rows` with at least `need` rows (the old ones kept; grown by doubling)."""
    if need <= rows.shape[0]:
        return rows
    grown = np.zeros((max(need, 2 * rows.shape[0]), *rows.shape[1:]))
    grown[: rows.shape[0]] = rows
    return grown


def _cruise_force_error_rel(scn: Scenario, rows: np.ndarray) -> float:
    """Median relative error of the felt force in cruise (Sec. 5.3): moving, clear of every
    obstacle's reach, stylus steady, above 0.3 m; the felt force should then be
    K1 q = K1 v / eta (the hand holds the stylus where the VP moves at v)."""
    k = scn.master.coupling.K1[0] / scn.slave.vp.eta_per_s
    reach = max((ob.influence_m - ob.radius_m for ob in scn.obstacles), default=0.0)
    v, f, qd = rows[:, LOG_V : LOG_V + 3], rows[:, LOG_F : LOG_F + 3], rows[:, LOG_QD : LOG_QD + 3]
    speed = np.sqrt(v[:, 0] * v[:, 0] + v[:, 1] * v[:, 1] + v[:, 2] * v[:, 2])
    steady = np.abs(qd[:, 0]) + np.abs(qd[:, 1]) + np.abs(qd[:, 2]) < 0.005
    high = rows[:, LOG_X + 2] < -0.3
    cruise = (speed > 0.25) & (rows[:, LOG_CLEAR] > reach + 0.05) & steady & high
    if not cruise.any():
        return math.nan
    fe = f[cruise] - k * v[cruise]
    err = np.sqrt(fe[:, 0] * fe[:, 0] + fe[:, 1] * fe[:, 1] + fe[:, 2] * fe[:, 2])
    return float(np.median(err / (k * speed[cruise])))


def _series(rows: np.ndarray) -> dict[str, np.ndarray]:
    def vec(col: int) -> np.ndarray:
        return rows[:, col : col + 3].copy()

    return {
        "t": rows[:, LOG_T].copy(),
        "x": vec(LOG_X),
        "p": vec(LOG_P),
        "q": vec(LOG_Q),
        "f": vec(LOG_F),
        "E": rows[:, LOG_E].copy(),
        "h": vec(LOG_H),
        "m": rows[:, LOG_M].copy(),
        "clear": rows[:, LOG_CLEAR].copy(),
    }


def _tabulate(operator: Operator, hand_every: int, dt: float, n_ticks: int) -> np.ndarray:
    """An open-loop operator's targets at every hand tick (it reads only the time)."""
    n = (n_ticks - 1) // hand_every + 1
    out = np.zeros((n, 3))
    for h in range(n):
        target = operator.hand_target(OperatorView(h * hand_every * dt, ZERO, ZERO, ZERO, ZERO))
        out[h] = target
    return out


@dataclass
class _Prepared:
    """A run set up: the ticks' parameters, the operator and its monitor, the links, the
    kernels (compiled or not)."""

    scn: Scenario
    profile: ChannelProfile
    seed: int
    mp: MasterTickParams
    sp: SlaveTickParams
    slave_every: int
    log_every: int
    n_ticks: int
    linger_s: float
    scripted: bool
    monitor: TaskOperator
    table: np.ndarray
    use_jit: bool
    loop: Any
    clock: CompileClock
    link_q: _DrawnLink
    link_y: _DrawnLink
    wall0: float


@dataclass
class _Ran:
    """What the stretches left: the last carry, the logs, and where the wall time went."""

    carry: Carry
    log: np.ndarray
    fleet: np.ndarray
    hands: np.ndarray
    event_t: np.ndarray
    wall_loop_s: float
    wall_draws_s: float


def run_teleop(
    scn: Scenario,
    profile: ChannelProfile,
    seed: int = 0,
    operator: Operator | None = None,
    duration_s: float | None = None,
    log_rate_hz: float = 100.0,
    linger_s: float = 1.0,
    jit: bool | None = None,
) -> TeleopResult:
    """Run the scenario until the operator is done (plus `linger_s`) or `duration_s`.

    The operator is the scenario's, a TaskOperator, or an open-loop one (`open_loop = True`:
    its targets depend on the time only, such as a replay). `jit`: compiled (True), CPython
    (False), or as `QUADTELEOP_JIT` says (None).
    """
    run = _prepare(scn, profile, seed, operator, duration_s, log_rate_hz, linger_s, jit)
    return _measure(run, _run(run))


def _prepare(
    scn: Scenario,
    profile: ChannelProfile,
    seed: int,
    operator: Operator | None,
    duration_s: float | None,
    log_rate_hz: float,
    linger_s: float,
    jit: bool | None,
) -> _Prepared:
    wall0 = time.perf_counter()
    comp = compose(scn)
    mp, sp, slave_every = comp.master, comp.slave, comp.slave_every
    dt_m = mp.dt_s
    horizon = scn.duration_max_s if duration_s is None else duration_s
    n_ticks = max(1, int(round(horizon * scn.rates.master_hz)))
    operator = build_operator(scn) if operator is None else operator
    # Task progress is judged from the vehicle alone, so a replayed or live operator is scored
    # by the same conditions as the scripted one.
    scripted = isinstance(operator, TaskOperator)
    if scripted and type(operator).hand_target is not TaskOperator.hand_target:
        raise TypeError(
            f"{type(operator).__name__}: run_teleop runs the task script itself "
            "(master.operator.task_step), so an overridden hand_target would be ignored"
        )
    if not (scripted or getattr(operator, "open_loop", False)):
        raise TypeError(
            f"{type(operator).__name__}: run_teleop takes a TaskOperator or an open-loop "
            "operator (open_loop = True: its targets depend on the time only)"
        )
    monitor = operator if isinstance(operator, TaskOperator) else build_task_monitor(scn)
    table = np.zeros((1, 3)) if scripted else _tabulate(operator, mp.hand_every, dt_m, n_ticks)
    use_jit = jit_enabled() if jit is None else jit
    loop: Any = _loop
    take: Any = _take_deliveries
    clock = CompileClock("virtual-time")
    if use_jit:
        with clock:
            loop, ctake = compiled(_loop), compiled(_take_deliveries)
            take = functools.partial(first_call, ctake)  # (a damaged cache is rebuilt)
    link_q = _DrawnLink(profile, seed, "master_to_slave", dt_m, mp.q_every, slave_every,
                        after_send=False, take=take)  # fmt: skip
    link_y = _DrawnLink(profile, seed, "slave_to_master", dt_m, slave_every * sp.y_every, 1,
                        after_send=True, take=take)  # fmt: skip
    return _Prepared(
        scn, profile, seed, mp, sp, slave_every, max(1, round(scn.rates.master_hz / log_rate_hz)),
        n_ticks, linger_s, scripted, monitor, table, use_jit, loop, clock, link_q, link_y, wall0,
    )  # fmt: skip


def _run(r: _Prepared) -> _Ran:
    """The stretches: the channel drawn ahead of each, then the loop over it."""
    mp = r.mp
    log = np.zeros((0, LOG_WIDTH))
    n_vehicles = len(r.sp.plants)
    fleet = np.zeros((0, n_vehicles if n_vehicles > 1 else 0, FLEET_WIDTH))
    hands = np.zeros((0, 4))
    event_t = np.full(len(r.monitor.specs), math.nan)
    carry = Carry(
        master_tick_init(mp), slave_tick_init(r.sp, *fleet_start(r.scn)),
        r.monitor.state, StylusState(ZERO, ZERO), 0, False, -1, 0, 0, math.nan,
        ZERO, ZERO, ZERO, ZERO, ZERO, ZERO, NO_SUMS,
    )  # fmt: skip
    stretch = max(1, int(round(STRETCH_S / mp.dt_s)))
    i0 = 0
    first = r.use_jit
    wall_loop = wall_draws = 0.0
    while i0 < r.n_ticks:
        i1 = min(r.n_ticks, i0 + stretch)
        log = _room(log, i1 // r.log_every + 2)
        fleet = _room(fleet, i1 // r.log_every + 2)
        hands = _room(hands, i1 // mp.hand_every + 2)
        # (the first stretch compiles the kernels, or loads them from the cache)
        with r.clock if first else contextlib.nullcontext():
            t0 = time.perf_counter()
            r.link_q.draw(i1)
            r.link_y.draw(i1)
            t1 = time.perf_counter()
            lp = Loop(
                mp, r.sp, r.monitor.params, r.monitor.specs, r.slave_every, r.log_every,
                r.scripted, r.table, r.link_y.fresh, r.link_y.values, r.link_q.fresh,
                r.link_q.values, log, fleet, hands, event_t, r.linger_s,
            )  # fmt: skip
            carry = first_call(r.loop, lp, carry, i0, i1)
            t2 = time.perf_counter()
        first = False
        wall_draws += t1 - t0
        wall_loop += t2 - t1
        if carry.fault >= 0:  # what the device's gate says about the force (it raises)
            gate_force(carry.tau_fault, mp.laws.stylus.force_limit_N, "stylus")
            raise DeviceError(f"stylus: force {carry.tau_fault} refused at tick {carry.fault}")
        if carry.stop:
            break
        i0 = i1
    return _Ran(carry, log, fleet, hands, event_t, wall_loop, wall_draws)


def _delay_figures(delays: np.ndarray) -> Metrics:
    """The realised one-way delays' mean, spread and extremes, ms (nan without samples)."""
    if not delays.size:
        return {
            k: math.nan for k in ("delay_mean_ms", "delay_std_ms", "delay_min_ms", "delay_max_ms")
        }
    return {
        "delay_mean_ms": 1e3 * float(delays.mean()),
        "delay_std_ms": 1e3 * float(delays.std()),
        "delay_min_ms": 1e3 * float(delays.min()),
        "delay_max_ms": 1e3 * float(delays.max()),
    }


def _group_metrics(scn: Scenario, ss: SlaveTickState) -> Metrics:
    """A group's own figures (docs/equations.md 14): how many vehicles, the least distance
    between two of them, the VPs' formation error RMS, and how many rest on their own pads."""
    mon = ss.mon
    return {
        "vehicles_on_their_pads": vehicles_on_their_pads(scn, [s.vehicle.x for s in ss.laws]),
        "vehicles": len(ss.laws),
        "vehicle_distance_min_m": mon.pair_min_m,
        "formation_error_rms_m": (
            math.sqrt(mon.formation_sq_sum_m2 / mon.ticks) if mon.ticks else math.nan
        ),
    }


def _method_figures(mp: MasterTickParams, ms: MasterTickState) -> dict[str, float]:
    """The passivity method's own figures (its state is the one its parameters made)."""
    passivity: Any = mp.passivity
    return dict(passivity.figures(ms.passivity))


def _measure(r: _Prepared, ran: _Ran) -> TeleopResult:
    """The run's metrics, events, hand record, series and delays."""
    c, mp, scn = ran.carry, r.mp, r.scn
    ms, ss, i_last, done_at, sums = c.master, c.slave, c.i, c.done_at, c.sums
    monitor = r.monitor
    monitor.state = c.task
    event_t = ran.event_t
    for index in np.argsort(event_t, kind="stable").tolist():
        if not math.isnan(event_t[index]):
            monitor.reached(index, float(event_t[index]))
    sim_time = (i_last + 1) * mp.dt_s
    wall = time.perf_counter() - r.wall0
    delays_q, (uq, stale_q, dup_q) = r.link_q.taken_by(i_last)
    delays_y, (uy, stale_y, dup_y) = r.link_y.taken_by(i_last)
    all_delays = np.concatenate([delays_q[:, 1], delays_y[:, 1]])
    events = monitor.events
    shared = teleop_metrics(
        ms.mon,
        ss.mon,
        LinkCounts(
            r.link_q.sent_by(i_last), uq, r.link_y.sent_by(i_last) if i_last >= 0 else 0, uy
        ),
        reservoir_final_J=method_ledger(mp.passivity, ms.passivity),
        receptions=ms.mon.y_taken,
        modulated=method_activity(mp.passivity, ms.passivity),
        mass_estimate_kg=ss.laws[0].ctrl.mass_kg,
        method=scn.master.method,
    )
    rows = ran.log[: c.n_log]
    finished = not math.isnan(done_at)
    n = sums.ticks
    metrics: Metrics = {
        "scenario": scn.name,
        "channel": r.profile.name,
        "seed": r.seed,
        "pspm": scn.master.use_pspm,
        "force_error_rms_N": math.sqrt(sums.force_err2 / n) if n else math.nan,
        "force_error_max_N": math.sqrt(sums.force_err2_max) if n else math.nan,
        "setpoint_drift_rms_m": math.sqrt(sums.drift2 / n) if n else math.nan,
        **_method_figures(mp, ms),
        "task_completed": finished,
        "task_time_s": float(done_at) if finished else math.nan,
        "goals_reached": len(events),
        **shared,
        "cruise_force_error_rel": _cruise_force_error_rel(scn, rows),
        **_delay_figures(all_delays),
        "stale_dropped": stale_q + stale_y,
        "duplicates_dropped": dup_q + dup_y,
        "sim_time_s": sim_time,
        "wall_time_s": wall,
        "real_time_factor": sim_time / wall,
        "wall_loop_s": ran.wall_loop_s,  # of which in the loop (ticks, stylus, script, receivers)
        "wall_draws_s": ran.wall_draws_s,  # and drawing the channel ahead (its seeded draws)
        "jit": r.use_jit,
    }
    series = _series(rows)
    if scn.vehicles:
        metrics |= _group_metrics(scn, ss)
        # a group's task lands each vehicle on its own pad, not only the formation's centre
        padded = sum(1 for v in scn.vehicles if v.pad)
        if finished and int(metrics["vehicles_on_their_pads"] or 0) < padded:
            metrics["task_completed"], metrics["task_time_s"] = False, math.nan
        fleet = ran.fleet[: c.n_log]
        series |= {
            "fleet_x": fleet[:, :, FLEET_X : FLEET_X + 3].copy(),
            "fleet_p": fleet[:, :, FLEET_P : FLEET_P + 3].copy(),
            "fleet_clear": fleet[:, :, FLEET_CLEAR].copy(),
        }
    return TeleopResult(
        metrics=metrics,
        events=[(e.t_s, e.label) for e in events],
        hand_record=[
            (float(h[0]), (float(h[1]), float(h[2]), float(h[3])))
            for h in ran.hands[: c.n_hand].tolist()
        ],
        series=series,
        delays={"q": delays_q, "y": delays_y},
    )
