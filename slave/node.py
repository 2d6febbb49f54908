"""The real-time slave process: filter, VP, potential, tracker and simulated vehicle at 1 kHz.

Each period takes the newest q(k), runs `slave_tick` (the function virtual time runs too) and
publishes y(k), the vehicle state and the status when due. Commands (`SLAVE_COMMANDS`) are
validated in the callback and acted on by the loop; eta is taken only within [`ETA_MIN_PER_S`,
`eta_ceiling`]. Usage: README.md, "Real time over zenoh"; docs/design.md, "Processes and ticks".
"""

from __future__ import annotations

import argparse
import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import zenoh

from channel.control import (
    SLAVE_COMMANDS,
    OperatorFailsafe,
    ResetVehicle,
    SetAdaptation,
    SlaveCommand,
    SlaveStatus,
    optional,
    record_decoder,
    to_json,
)
from channel.keys import Keys
from channel.logs import Refusals
from channel.messages import LatestReceiver, Sample
from channel.scheduler import (
    CatchUp,
    Every,
    PeriodicScheduler,
    SchedulerParams,
    add_loop_args,
    apply_realtime_on,
    run_process,
    spin_window_s,
)
from channel.transport import (
    Latest,
    StreamPublisher,
    TransportConfig,
    TransportError,
    declare_status_publisher,
    declare_teleop_publisher,
    open_session,
    subscribe_latest,
)
from channel.wire import (
    VEC3_MESSAGE_SIZE,
    Kind,
    Message,
    VehicleState,
    decode_sample,
    encode_echo,
)
from core.jit import compiled, first_call, jit_enabled
from core.modes import Failsafe
from core.vec import Vec3, vec3_of
from slave.so3 import quat_wxyz
from slave.tick import (
    ETA_MIN_PER_S,
    HOVER_AFTER_S,
    LAND_AFTER_S,
    SlaveTickOutput,
    SlaveTickParams,
    SlaveTickState,
    eta_ceiling,
    rms_tracking_error_m,
    slave_tick,
    slave_tick_init,
    with_failsafe,
    with_laws,
)
from slave.virtual_point import VirtualPointParams

CONTROL_MAX_HZ = 20.0  # commands taken per second
STATE_HZ = 60.0  # vehicle state for the UI, Hz
# Periods the simulated vehicle catches up after a stall: a real vehicle flies on while the
# process stalls, and a velocity-commanded one that lost time would stay behind the operator
# for good. Longer stalls are not replayed; the catch-up takes at most CATCH_UP_SHARE of
# each period (channel.scheduler.CatchUp: a group's ticks cost up to 0.4 ms each).
MAX_CATCH_UP = 500
CATCH_UP_SHARE = 0.5
SPIN_S = 1e-4  # the loop sleeps until this long before each deadline, then spins, s


@dataclass(frozen=True)
class SlaveNodeConfig:
    """How the slave process runs."""

    # The tick: laws, rates (loop, y(k), vehicle state), failsafe; from
    # quadteleop.compose.build_slave for a scenario.
    params: SlaveTickParams
    # initial (and reset) position, NED m, and mass estimate, kg: one, or a group's each
    start: Vec3 | tuple[Vec3, ...] = (-1.5, 0.0, -1.0)
    mass_init_kg: float | tuple[float, ...] = 0.8
    q_send_hz: float = 500.0  # the master's q(k) rate, Hz (bounds how fast its seq can grow)
    via_relay: bool = True  # read q from the channel relay (False: from the master directly)
    realtime: bool = False  # pin to a CPU and use SCHED_FIFO where permitted
    spin_s: float = SPIN_S  # the loop spins this long before each deadline, s
    duration_s: float | None = None  # stop after this long
    # run the tick compiled (the same function, bit for bit: core.jit): 2-3x cheaper for a
    # group of vehicles; its kernels are compiled at the first start (minutes) and cached
    compiled: bool = False


class Echo:
    """Answers each q(k) taken with its seq and send time, from the receive callback: the
    master's round trip then measures the network path, not this loop's 1 ms sampling."""

    def __init__(self, publisher: zenoh.Publisher) -> None:
        self.publisher = publisher
        self.seq = 0

    def answer(self, sample: Sample | None) -> None:
        if sample is None:
            return
        self.publisher.put(
            encode_echo(self.seq, time.monotonic_ns(), sample.seq, round(sample.send_time_s * 1e9))
        )
        self.seq += 1


class _SlaveIO:
    """The slave's side of the network: what it publishes, and the newest of what it reads."""

    def __init__(self, session: zenoh.Session, keys: Keys, cfg: SlaveNodeConfig) -> None:
        self.y = StreamPublisher(declare_teleop_publisher(session, keys.slave_y))
        self.state = StreamPublisher(declare_teleop_publisher(session, keys.slave_state))
        # A group's other vehicles, each on its own key (vehicles[0] on slave_state)
        self.others = tuple(
            StreamPublisher(declare_teleop_publisher(session, keys.vehicle_state(k)))
            for k in range(1, len(cfg.params.plants))
        )
        self.status = StreamPublisher(declare_status_publisher(session, keys.slave_status))
        # The master numbers q(k) at q_send_hz; arrivals (with the relay's duplicates and
        # bunching) are capped at twice that again before decoding.
        self.q_slot: Latest[Sample] = Latest(
            lambda data, rejects: decode_sample(data, Kind.MASTER_Q, rejects),
            LatestReceiver(max_rate_hz=2.0 * cfg.q_send_hz),
            max_rate_hz=4.0 * cfg.q_send_hz,
            max_bytes=VEC3_MESSAGE_SIZE,
        )
        echo = Echo(declare_teleop_publisher(session, keys.slave_echo))

        def on_q(sample: zenoh.Sample) -> None:
            if self.q_slot.on_sample(sample):
                echo.answer(self.q_slot.get())

        self.q_slot.subscriber = session.declare_subscriber(keys.slave_q_in(cfg.via_relay), on_q)
        self.ctl_slot: Latest[Message[SlaveCommand]] = subscribe_latest(
            session, keys.slave_control, record_decoder(SLAVE_COMMANDS), max_rate_hz=CONTROL_MAX_HZ
        )
        self._q_version = self._ctl_version = 0

    def newest_q(self) -> Vec3 | None:
        """The newest q(k) if it is fresh, else None."""
        smp, _, version = self.q_slot.get_stamped()
        if smp is None or version == self._q_version:
            return None
        self._q_version = version
        return vec3_of(smp.values)

    def newest_command(self) -> SlaveCommand | None:
        msg, _, version = self.ctl_slot.get_stamped()
        if msg is None or version == self._ctl_version:
            return None
        self._ctl_version = version
        return msg.body


def run_slave(
    cfg: SlaveNodeConfig,
    transport: TransportConfig,
    stop: threading.Event,
    log: Callable[[str], None] = print,
) -> SlaveStatus:
    """Run until `stop` is set (or the duration ends); returns the final status.

    Each tick: take the newest q(k), `slave_tick` (after the ticks a stall skipped), publish
    what it says is due. Everything else is I/O.
    """
    params = cfg.params
    rate_hz = 1.0 / params.dt_s
    # Chores by count, not k % n: a stall skips ticks (channel.scheduler.Every)
    status_due, control_due = Every.at(rate_hz, 2.0, 2), Every.at(rate_hz, 10.0, 1)
    session = open_session(transport)
    try:
        io = _SlaveIO(session, transport.keys, cfg)
        eta_max = eta_ceiling(params.laws, len(params.plants))  # (a group: its whole command)
        refusals = Refusals("slave", log)
        # 1 kHz needs no sub-100 us precision: a short spin leaves the CPU to master and relay.
        sched = PeriodicScheduler(
            SchedulerParams(rate_hz=rate_hz, spin_s=cfg.spin_s, timer_slack_ns=1)
        )
        if cfg.realtime:
            log(f"slave: real-time: {apply_realtime_on(0, 70).line()}")
        ss = slave_tick_init(params, cfg.start, cfg.mass_init_kg)
        tick_of = _tick_function(cfg.compiled, params, ss, log)
        q_in: Vec3 = (0.0, 0.0, 0.0)
        k = 0
        catch = CatchUp(params.dt_s, MAX_CATCH_UP, CATCH_UP_SHARE)

        def status_now(t_s: float, final: bool = False) -> SlaveStatus:
            behind = (catch.behind(k), catch.dropped)
            return _status(sched, ss, params, io, refusals, eta_max, t_s, final, behind)

        sched.start()
        while not stop.is_set():
            tick = sched.wait()
            k = tick.k
            t = k * params.dt_s
            if cfg.duration_s is not None and t >= cfg.duration_s:
                break
            q = io.newest_q()
            if q is not None:
                q_in = q
            # After a stall the simulated vehicle catches up with the clock (a real one would
            # have flown on), a share of each period at a time (CatchUp); the newest q is
            # taken by the newest tick run; what any of them made due is published.
            first, n = catch.plan(k)
            y_out = state_out = None
            t_run = time.perf_counter()
            for j in range(first, first + n):
                before = ss.failsafe
                ss, out = tick_of(params, ss, j, q is not None and j == first + n - 1, q_in)
                if out.failsafe_changed:
                    was, now = Failsafe(before).name.lower(), Failsafe(ss.failsafe).name.lower()
                    log(f"slave: failsafe {was} -> {now} at t = {j * params.dt_s:.2f} s")
                y_out = out if out.y_due else y_out
                state_out = (ss, out) if out.state_due else state_out
            catch.took(n, time.perf_counter() - t_run)
            if y_out is not None:
                io.y.put_vec3(Kind.SLAVE_Y, y_out.y)
            if state_out is not None:  # one stamp for the group's states; vehicles[0]'s last,
                now_ns = time.monotonic_ns()  # so that a reader scoring on it has them all
                for i, other in enumerate(io.others, 1):
                    other.put_vehicle_state(_vehicle_state(*state_out, i), now_ns)
                io.state.put_vehicle_state(_vehicle_state(*state_out, 0), now_ns)
            if control_due.due(k):
                cmd = io.newest_command()
                if cmd is not None:
                    params, ss = _control(cmd, params, ss, cfg, log, eta_max, refusals)
            if status_due.due(k):
                io.status.put_json(to_json(status_now(t)))
        status = status_now(k * params.dt_s, final=True)
        io.status.put_json(to_json(status))
        return status
    finally:
        session.close()


def _tick_function(
    want_compiled: bool, params: SlaveTickParams, ss: SlaveTickState, log: Callable[[str], None]
) -> Callable[..., tuple[SlaveTickState, SlaveTickOutput]]:
    """`slave_tick`, or its compiled twin (compiled or loaded now, before the loop starts)."""
    if not want_compiled:
        return slave_tick
    if not jit_enabled():
        log("slave: QUADTELEOP_JIT=0: the tick runs in CPython, not compiled")
        return slave_tick
    fast: Callable[..., tuple[SlaveTickState, SlaveTickOutput]] = compiled(slave_tick)
    t0 = time.monotonic()
    first_call(fast, params, ss, 0, False, (0.0, 0.0, 0.0))
    log(f"slave: the compiled tick is ready ({time.monotonic() - t0:.1f} s)")
    return fast


def _vehicle_state(ss: SlaveTickState, out: SlaveTickOutput, i: int) -> VehicleState:
    """Vehicle i at the tick's time, for the UI (the tracking error: the group's largest)."""
    veh = out.vehicles[i]
    return VehicleState(
        p_world_m=veh.x,
        v_world_mps=veh.v,
        q_world_body_wxyz=quat_wxyz(veh.R),
        vp_world_m=out.refs[i].p_m,
        mass_estimate_kg=ss.laws[i].ctrl.mass_kg,
        thrust_N=out.commands[i].thrust_N,
        failsafe=ss.failsafe,
        tracking_error_m=out.tracking_error_m,
    )


def _control(
    cmd: SlaveCommand,
    params: SlaveTickParams,
    ss: SlaveTickState,
    cfg: SlaveNodeConfig,
    log: Callable[[str], None],
    eta_max: float,
    refused: Refusals,
) -> tuple[SlaveTickParams, SlaveTickState]:
    """Act on a command (its types already validated by the codec); the new params and state."""
    laws = params.laws
    if isinstance(cmd, OperatorFailsafe):
        what = {Failsafe.LAND: "land now", Failsafe.HOVER: "hold", Failsafe.NOMINAL: "release"}
        log(f"slave: operator: {what[cmd.mode]}")
        return params, ss._replace(operator=int(cmd.mode))
    if isinstance(cmd, ResetVehicle):
        log("slave: reset to the start point")
        masses = tuple(law.ctrl.mass_kg for law in ss.laws)
        fresh = slave_tick_init(params, cfg.start, masses, ss.q_t_s)
        return params, fresh._replace(mon=ss.mon, failsafe=ss.failsafe, operator=ss.operator)
    if isinstance(cmd, SetAdaptation):
        log(f"slave: adaptation {'on' if cmd.on else 'off'}")
        tracker = laws.tracker._replace(adapt=cmd.on)
        return with_laws(params, laws._replace(tracker=tracker)), ss
    eta = cmd.eta_per_s
    if not ETA_MIN_PER_S <= eta <= eta_max:
        refused(
            cmd.tag,
            f"gains: eta = {eta:g} is outside [{ETA_MIN_PER_S:g}, {eta_max:.4g}] 1/s "
            "(Proposition 1's condition (25) for this scenario's obstacles)",
        )
        return params, ss
    try:
        new = with_laws(params, laws._replace(vp=VirtualPointParams(eta_per_s=eta)))
    except ValueError as exc:
        refused(cmd.tag, f"gains: {exc}")
        return params, ss
    log(f"slave: eta now {eta}")
    return new, ss


def _status(
    sched: PeriodicScheduler,
    ss: SlaveTickState,
    params: SlaveTickParams,
    io: _SlaveIO,
    refusals: Refusals,
    eta_max: float,
    t: float,
    final: bool,
    behind: tuple[int, int] = (0, 0),
) -> SlaveStatus:
    q_slot, ctl_slot = io.q_slot, io.ctl_slot
    rx = q_slot.stats()
    mon = ss.mon
    veh = ss.laws[0].vehicle

    return SlaveStatus(
        t_s=t,
        failsafe=Failsafe(ss.failsafe),
        q_age_s=t - ss.q_t_s,
        timing=sched.timing(),
        x_m=veh.x,
        v_mps=veh.v,
        mass_estimate_kg=ss.laws[0].ctrl.mass_kg,
        min_clearance_m=mon.clearance_min_m if math.isfinite(mon.clearance_min_m) else None,
        rms_tracking_error_m=rms_tracking_error_m(mon) if mon.ticks else None,
        failsafe_hover_s=optional(mon.hover_at_s),
        failsafe_land_s=optional(mon.land_at_s),
        failsafe_resume_s=optional(mon.resume_at_s),
        y_sent=mon.y_sent,
        q_received=0 if rx is None else rx.accepted,
        q_unique=0 if rx is None else rx.unique,
        q_rejected=q_slot.rejects.total,
        q_clamped=mon.q_clamped,
        q_max_m=params.laws.q_max_m,
        rejects={"q": q_slot.reject_counts(), "control": ctl_slot.rejects.as_dict()},
        refused=refusals.latest,
        refusals=refusals.count,
        eta_per_s=params.laws.vp.eta_per_s,
        eta_limits=(ETA_MIN_PER_S, eta_max),
        operator_failsafe=Failsafe(ss.operator),
        final=final,
        vehicles=len(ss.laws),
        behind_s=behind[0] * params.dt_s,
        ticks_dropped=behind[1],
        vehicle_distance_min_m=mon.pair_min_m if math.isfinite(mon.pair_min_m) else None,
        formation_error_rms_m=(
            math.sqrt(mon.formation_sq_sum_m2 / mon.ticks)
            if mon.ticks and len(ss.laws) > 1
            else None
        ),
    )


def main_entry(cfg: SlaveNodeConfig, transport: TransportConfig) -> int:
    """Run as a process: SIGINT/SIGTERM stop it cleanly; errors are one line."""
    return run_process(
        "slave",
        lambda stop, log: run_slave(cfg, transport, stop, log),
        (TransportError, ValueError),
    )


def add_node_args(p: argparse.ArgumentParser) -> None:
    """Runtime options of the slave process (laws and world come from the caller)."""
    from channel.transport import add_transport_args

    p.add_argument(
        "--direct",
        action="store_true",
        help="read q from the master directly, not through the channel relay",
    )
    p.add_argument(
        "--hover-after",
        type=float,
        default=HOVER_AFTER_S,
        metavar="S",
        help=f"no fresh q for S seconds: hover (default {HOVER_AFTER_S:g})",
    )
    p.add_argument(
        "--land-after",
        type=float,
        default=LAND_AFTER_S,
        metavar="S",
        help=f"no fresh q for S seconds: land (default {LAND_AFTER_S:g})",
    )
    p.add_argument(
        "--compiled",
        action="store_true",
        help="run the tick compiled (numba; the same numbers): 2-3x cheaper for a group of "
        "vehicles; the first start compiles it (minutes), later ones load it",
    )
    add_loop_args(p)
    add_transport_args(p)


def node_config_from_args(
    args: argparse.Namespace, params: SlaveTickParams, **extra: Any
) -> SlaveNodeConfig:
    """SlaveNodeConfig from `add_node_args` options; ValueError (one line) if bad."""
    try:
        params = with_failsafe(params, args.hover_after, args.land_after)
    except ValueError as exc:
        raise ValueError(f"--hover-after, --land-after: {exc}") from None
    spin_s = SPIN_S if args.spin_us is None else spin_window_s(args.spin_us, params.dt_s)
    return SlaveNodeConfig(
        params=params,
        via_relay=not args.direct,
        spin_s=spin_s,
        realtime=args.rt,
        duration_s=args.duration,
        compiled=args.compiled,
        **extra,
    )
