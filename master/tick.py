"""One master tick: feedback reception with PSPM, the coupling (28), the hand, the monitors.

`master_tick` is the only master period (real time, virtual time and the tests call it): the
rate division, the hand target's reach and timeout, the feedback watchdog and Theorem 2's
monitors; the device stays behind `master.devices.HapticDevice`.
As implemented: docs/equations.md, sections 9, 10 and 12.
"""

from __future__ import annotations

import math
from typing import Any, NamedTuple, Self

from core.modes import Feedback
from core.rates import ticks_per
from core.vec import Vec3, clamp_norm
from master.coupling import CouplingParams, coupling_force
from master.hand import HandParams, hand_force
from master.methods import (
    REGISTRY,
    Gains,
    PassivityMethod,
    method_charge,
    method_damp,
    method_ledger,
    method_limit,
    method_names,
    method_observe,
    method_receive,
    method_set_position,
)
from master.pspm import sampled_derating, sampled_harvest_damping
from master.stylus import StylusParams, saturate_force
from master.tdpa import ALPHA_MAX_NS_PER_M

ZERO: Vec3 = (0.0, 0.0, 0.0)
FEEDBACK_STALE_AFTER_S = 1.5  # no fresh y(k) for this long: Feedback.STALE, s (default)
MAX_STALE_AFTER_S = 60.0  # longest watchdog delay one may set, s
HAND_REACH_RADII = 1.25  # a hand target reaches this many workspace radii (the slave's q_max)
# The sampled coupling's harvest damping B - (dt/2)(K1 + K + B^2/M) is kept above
# (1 - MAX_DERATING) B, for a scenario's gains and for live changes alike, so that PSPM's
# passivity margin (master/pspm.py) stays wide.
MAX_DERATING = 0.5
# The watchdog's states as plain ints (the tick is compiled: core/jit.py).
_NONE, _FRESH, _STALE = int(Feedback.NONE), int(Feedback.FRESH), int(Feedback.STALE)


def check_method(method: str) -> str:
    """The method's name if a method of that name is registered, else ValueError (one line)."""
    if method not in REGISTRY:
        raise ValueError(f"method must be one of {', '.join(method_names())}, got {method!r}")
    return method


_COUPLING, _STYLUS, _HAND = CouplingParams(), StylusParams(), HandParams()  # the defaults


# A browser hand target older than this is released (hand = 0): the real-time master's
# hand_timeout_s, and how a session's recorded hand is read back (sessions.mcap)
HAND_TIMEOUT_S = 1.0


class _MasterFields(NamedTuple):
    coupling: CouplingParams  # B, K1, K of (28)
    stylus: StylusParams  # M, workspace radius, force limit
    hand: HandParams  # operator grip (a simulated hand)
    E0_J: float  # initial reservoir E(0) (TDPA: W(0)), J
    Ebar_J: float  # reservoir cap (TDPA: the ledger's), J
    method_code: int  # the passivity method, an index into the registry (see `method`)
    alpha_max: float  # TDPA: the most damping its controller adds, N s/m


class MasterParams(_MasterFields):
    """The master's laws: device, coupling (28), passivity method and ledger, hand model.

    `method` is given by name (none, pspm or tdpa: master/methods.py) and kept as its index,
    so that the record holds numbers only (the compiled loop takes it in well under a
    microsecond; a string field makes numba type the whole record the slow way, 68 us).
    """

    __slots__ = ()

    def __new__(
        cls,
        coupling: CouplingParams = _COUPLING,
        stylus: StylusParams = _STYLUS,
        hand: HandParams = _HAND,
        E0_J: float = 0.05,
        Ebar_J: float = 0.1,
        method: str | int = "pspm",
        alpha_max: float = ALPHA_MAX_NS_PER_M,
    ) -> Self:
        """`method` by name, or by its index into the registry (as a copy or a pickle passes
        it)."""
        names = method_names()
        if isinstance(method, int) and not isinstance(method, bool):
            if not 0 <= method < len(names):
                raise ValueError(f"method must index {names}, got {method}")
            code = method
        else:
            code = names.index(check_method(str(method)))
        if not (math.isfinite(alpha_max) and alpha_max > 0.0):
            raise ValueError(f"alpha_max must be finite and > 0, got {alpha_max!r}")
        return super().__new__(
            cls, coupling, stylus, hand, float(E0_J), float(Ebar_J), code, float(alpha_max)
        )

    def _replace(self, **changes: Any) -> Self:
        """A copy with `changes` (`method` by name), validated like the constructor."""
        fields: dict[str, Any] = self._asdict()
        fields["method"] = fields.pop("method_code")
        fields.update(changes)
        return type(self)(**fields)

    @property
    def method(self) -> str:
        """The passivity method's name: none, pspm or tdpa."""
        return method_names()[self.method_code]

    @property
    def use_pspm(self) -> bool:
        return self.method == "pspm"


class MasterTickParams(NamedTuple):
    """Everything `master_tick` reads; build it with `master_tick_params`."""

    laws: MasterParams
    passivity: PassivityMethod  # the method's record, on the coupling's K and sampled B
    dt_s: float  # tick, s (the coupling force is held over it)
    q_every: int  # ticks per q(k) sent
    hand_every: int  # ticks per hand target taken (the operator's rate)
    hand_reach_m: float  # a hand target reaches at most this far from the centre, m
    hand_timeout_s: float  # a hand target older than this is released (inf: never), s
    feedback_stale_after_s: float  # no fresh y(k) for this long: Feedback.STALE, s
    simulated_hand: bool  # the hand is the model of master.hand (else a real hand: f = -tau)


def check_coupling(coupling: CouplingParams, mass_kg: float, dt_s: float) -> None:
    """ValueError (one line) unless the coupling, held over ticks of dt_s, keeps at least
    (1 - MAX_DERATING) of its damping B (docs/equations.md, section 10)."""
    c = coupling
    derating = sampled_derating(c.B, c.K1, c.K, mass_kg, dt_s)
    if derating > MAX_DERATING:
        i = max(range(3), key=lambda j: (c.K1[j] + c.K[j]) / max(c.B[j], 1e-300))
        raise ValueError(
            f"B = {c.B[i]:g} is too small for K1 + K = {c.K1[i] + c.K[i]:g} at "
            f"{1.0 / dt_s:g} Hz (the sampled coupling would lose {100 * min(derating, 99.99):.0f}"
            f" % of its damping; at most {100 * MAX_DERATING:.0f} %)"
        )


def check_watchdog(feedback_stale_after_s: float) -> float:
    """The feedback watchdog's delay if it is in (0, MAX_STALE_AFTER_S] s, else ValueError."""
    s = float(feedback_stale_after_s)
    if not 0.0 < s <= MAX_STALE_AFTER_S:
        raise ValueError(
            f"the feedback watchdog must be in (0, {MAX_STALE_AFTER_S:g}] s, got {s:g}"
        )
    return s


def master_tick_params(
    laws: MasterParams,
    *,
    rate_hz: float,
    q_send_hz: float,
    hand_hz: float,
    hand_reach: float = HAND_REACH_RADII,
    hand_timeout_s: float = math.inf,
    feedback_stale_after_s: float = FEEDBACK_STALE_AFTER_S,
    simulated_hand: bool = True,
) -> MasterTickParams:
    """The tick's parameters from the laws and the rates; ValueError (one line) if bad.

    `hand_reach` is in workspace radii. A coupling force held over a tick dissipates a little
    less than B q'^2: PSPM harvests with the derated B (`sampled_harvest_damping`), which keeps
    the sampled loop exactly passive (docs/equations.md, section 10).
    """
    if not (math.isfinite(rate_hz) and rate_hz > 0.0):
        raise ValueError(f"master rate must be a finite number > 0 Hz, got {rate_hz!r}")
    if not 0.0 <= laws.E0_J <= laws.Ebar_J:
        raise ValueError(f"E0_J ({laws.E0_J}) must lie in [0, Ebar_J = {laws.Ebar_J}]")
    if not (hand_timeout_s > 0.0 and hand_reach > 0.0):
        raise ValueError("hand_timeout_s and hand_reach must be > 0")
    dt = 1.0 / rate_hz
    c = laws.coupling
    check_coupling(c, laws.stylus.mass_kg, dt)
    return MasterTickParams(
        laws=laws,
        passivity=passivity_params(laws, c, dt),
        dt_s=dt,
        q_every=ticks_per(q_send_hz, rate_hz, "q_send_hz"),
        hand_every=ticks_per(hand_hz, rate_hz, "operator_hz"),
        hand_reach_m=hand_reach * laws.stylus.radius_m,
        hand_timeout_s=float(hand_timeout_s),
        feedback_stale_after_s=check_watchdog(feedback_stale_after_s),
        simulated_hand=bool(simulated_hand),
    )


def passivity_params(laws: MasterParams, c: CouplingParams, dt_s: float) -> PassivityMethod:
    """The method's parameters (master/methods.py, its registry): PSPM and TDPA work on the
    coupling's K and credit the sampled harvest damping B_s (docs/equations.md, sections 10
    and 13)."""
    method = REGISTRY[check_method(laws.method)]
    B = sampled_harvest_damping(c.B, c.K1, c.K, laws.stylus.mass_kg, dt_s)
    return method.build(Gains(c.K, B, laws.Ebar_J, laws.alpha_max))  # type: ignore[no-any-return]


def with_coupling(p: MasterTickParams, coupling: CouplingParams) -> MasterTickParams:
    """The same tick with other coupling gains (and PSPM's derived damping with them);
    ValueError (one line) if they keep too little damping at this rate."""
    check_coupling(coupling, p.laws.stylus.mass_kg, p.dt_s)
    laws = p.laws._replace(coupling=coupling)
    return p._replace(laws=laws, passivity=passivity_params(laws, coupling, p.dt_s))


def for_device(p: MasterTickParams, force_limit_N: float, simulates_hand: bool) -> MasterTickParams:
    """The tick for a device: forces limited to its rating too, its kind of hand."""
    laws = p.laws
    if force_limit_N < laws.stylus.force_limit_N:
        laws = laws._replace(stylus=laws.stylus._replace(force_limit_N=float(force_limit_N)))
    return p._replace(laws=laws, simulated_hand=bool(simulates_hand))


class MasterMonitors(NamedTuple):
    """Theorem 2's figures and the tick's counts, on the code that flies."""

    reservoir_min_J: float  # min over receptions of E(k), J
    hand_work_J: float  # sum f^T dq of the (simulated) hand so far (dq: the device's moves), J
    hand_work_min_J: float  # its minimum (>= -E(0) - stored energy if passive), J
    max_force_N: float  # largest |f| of the hand, N
    q_sent: int  # q(k) due so far
    y_taken: int  # fresh y(k) taken
    hand_clamped: int  # hand targets beyond hand_reach_m, clamped
    limited_ticks: int  # ticks whose force (28) exceeded the actuator's limit
    stale_at_s: float  # when the feedback last went stale, s (nan: never)
    fresh_at_s: float  # when it last came back from stale, s (nan: never)
    shortfall_J: float  # energy the limited force failed to absorb, charged to the ledger, J
    force_jump_max_N: float  # largest change of tau between two ticks, N
    ticks: int  # ticks so far


class MasterTickState(NamedTuple):
    """The master's integrated state between ticks (the device's own state is the device's)."""

    passivity: Any  # the method's state: ybar, its ledger (the one its record starts)
    hand_m: Vec3  # the held hand target, m
    hand_t_s: float  # when it was taken, s
    y_t_s: float  # when the newest fresh y(k) was taken, s (-inf: never)
    feedback: int  # Feedback
    mon: MasterMonitors
    q_prev_m: Vec3  # the device's q at the previous tick, m (the move since is dq)
    hand_prev_N: Vec3  # the hand force of the previous tick (held over its move dq), N
    tau_gap_N: Vec3  # the previous tick's (28) minus the force applied (the limit's cut), N
    tau_prev_N: Vec3  # the previous tick's force, N


class MasterTickOutput(NamedTuple):
    """What one tick produced, at its start time t = k dt."""

    t_s: float  # tick time, s
    tau_N: Vec3  # coupling force for the device (after the force limit), N
    hand_N: Vec3  # force of the hand on the device (the model's, or -tau for a real hand), N
    q_due: bool  # publish q(k) (the q read this tick) now
    hand_due: bool  # a hand-target tick (the operator's rate)
    feedback_changed: bool  # state.feedback differs from the previous tick's


def master_tick_init(p: MasterTickParams, t0_s: float = 0.0) -> MasterTickState:
    """At rest: ybar = 0, the ledger at E0, no feedback yet, hand target at the centre."""
    m = p.passivity
    state = m.start(p.laws.E0_J, t0_s)
    ledger = method_ledger(m, state)
    mon = MasterMonitors(ledger, 0.0, 0.0, 0.0, 0, 0, 0, 0, math.nan, math.nan, 0.0, 0.0, 0)
    return MasterTickState(
        state, ZERO, t0_s, -math.inf, int(Feedback.NONE), mon, ZERO, ZERO, ZERO, ZERO
    )


def hand_due(p: MasterTickParams, k: int) -> bool:
    """Whether tick k takes a hand target (the caller asks its operator only then)."""
    return k % p.hand_every == 0


def master_tick(
    p: MasterTickParams,
    s: MasterTickState,
    k: int,
    q: Vec3,
    q_dot: Vec3,
    hand_fresh: bool,
    hand_target: Vec3,
    y_fresh: bool,
    y: Vec3,
) -> tuple[MasterTickState, MasterTickOutput]:
    """Tick k: the device reads (q, q_dot); `hand_target` and `y` are taken if fresh.

    A hand target is taken only on hand ticks (`hand_due`); without one for hand_timeout_s
    the hand lets go (target 0). The device applies `tau_N`, and a simulated hand `hand_N`.
    The passivity method (none, PSPM, TDPA) is asked through master/methods.py.
    """
    t = k * p.dt_s
    laws = p.laws
    mon = s.mon
    pm = p.passivity
    ps = s.passivity
    # The previous tick's forces were held while the device moved by dq: the hand's work, and
    # what the limited force put in beyond (28), owed to the method's ledger (section 10).
    qp, fp, gp = s.q_prev_m, s.hand_prev_N, s.tau_gap_N
    d0, d1, d2 = q[0] - qp[0], q[1] - qp[1], q[2] - qp[2]
    work = mon.hand_work_J + fp[0] * d0 + fp[1] * d1 + fp[2] * d2
    work_min = work if work < mon.hand_work_min_J else mon.hand_work_min_J
    shortfall_total = mon.shortfall_J
    shortfall = -(gp[0] * d0 + gp[1] * d1 + gp[2] * d2)
    if shortfall > 0.0:
        shortfall_total += shortfall
        ps = method_charge(pm, ps, shortfall)
    y_t = s.y_t_s
    y_taken = mon.y_taken
    if y_fresh:
        ps = method_receive(pm, ps, t, q, y)
        y_t = t
        y_taken += 1
    if y_t == -math.inf:
        feedback = _NONE
    elif t - y_t >= p.feedback_stale_after_s:
        feedback = _STALE
    else:
        feedback = _FRESH

    hand, hand_t, clamped_n = s.hand_m, s.hand_t_s, mon.hand_clamped
    due = k % p.hand_every == 0
    if due:
        if hand_fresh:
            hand, clamped = clamp_norm(hand_target, p.hand_reach_m)
            hand_t = t
            if clamped:
                clamped_n += 1
        elif t - hand_t > p.hand_timeout_s:
            hand = ZERO

    ps = method_observe(pm, ps, t, q)
    limit = laws.stylus.force_limit_N
    c = laws.coupling
    tau = coupling_force(c, q, q_dot, method_set_position(pm, ps))
    ps, extra = method_damp(pm, ps, q_dot, p.dt_s)  # TDPA's variable damper
    damped = extra[0] != 0.0 or extra[1] != 0.0 or extra[2] != 0.0
    if damped:
        tau = (tau[0] + extra[0], tau[1] + extra[1], tau[2] + extra[2])
    limited = mon.limited_ticks
    gap = ZERO
    if tau[0] * tau[0] + tau[1] * tau[1] + tau[2] * tau[2] > limit * limit:
        # Within the actuator's limit by moving ybar where the method does (PSPM), never by
        # scaling tau alone (pspm_limit); what scaling must still cut is charged.
        limited += 1
        a = (
            -c.B[0] * q_dot[0] - c.K1[0] * q[0],
            -c.B[1] * q_dot[1] - c.K1[1] * q[1],
            -c.B[2] * q_dot[2] - c.K1[2] * q[2],
        )
        if damped:
            a = (a[0] + extra[0], a[1] + extra[1], a[2] + extra[2])
        ps = method_limit(pm, ps, q, a, limit)
        tau = coupling_force(c, q, q_dot, method_set_position(pm, ps))
        if damped:
            tau = (tau[0] + extra[0], tau[1] + extra[1], tau[2] + extra[2])
        # Rounding, or what the damper and the centring spring alone exceed: the cut is
        # charged to the ledger once the device has moved (the next tick).
        nominal = tau
        tau = saturate_force(tau, limit)
        gap = (nominal[0] - tau[0], nominal[1] - tau[1], nominal[2] - tau[2])
    if p.simulated_hand:
        f = hand_force(laws.hand, hand, ZERO, q, q_dot)
    else:
        f = (-tau[0], -tau[1], -tau[2])  # what a real hand holds against, at rest
    fn = math.sqrt(f[0] * f[0] + f[1] * f[1] + f[2] * f[2])
    q_due = k % p.q_every == 0
    stale_at, fresh_at = mon.stale_at_s, mon.fresh_at_s
    if feedback != s.feedback:
        if feedback == _STALE:
            stale_at = t
        elif s.feedback == _STALE:
            fresh_at = t
    ledger = method_ledger(pm, ps)
    reservoir_min = ledger if ledger < mon.reservoir_min_J else mon.reservoir_min_J
    tp = s.tau_prev_N
    j0, j1, j2 = tau[0] - tp[0], tau[1] - tp[1], tau[2] - tp[2]
    jump = math.sqrt(j0 * j0 + j1 * j1 + j2 * j2) if mon.ticks > 0 else 0.0
    mon = MasterMonitors(
        reservoir_min,
        work,
        work_min,
        fn if fn > mon.max_force_N else mon.max_force_N,
        mon.q_sent + 1 if q_due else mon.q_sent,
        y_taken,
        clamped_n,
        limited,
        stale_at,
        fresh_at,
        shortfall_total,
        jump if jump > mon.force_jump_max_N else mon.force_jump_max_N,
        mon.ticks + 1,
    )
    state = MasterTickState(
        ps,
        hand,
        hand_t,
        y_t,
        feedback,
        mon,
        (q[0], q[1], q[2]),
        f if p.simulated_hand else ZERO,
        gap,
        tau,
    )
    return state, MasterTickOutput(t, tau, f, q_due, due, feedback != s.feedback)
