"""The real-time slave process: filter, VP, potential, tracker and simulated vehicle at 1 kHz.

Every tick the newest q(k) (a latest-wins slot filled by zenoh's callback thread) drives
`slave_step`; y(k) goes back at `y_send_hz`, the vehicle state for the UI at `state_hz`, a JSON
status at 2 Hz.

Failsafe, when master samples stop arriving (no new q(k) accepted):
  - after `hover_after_s` (default 1.5 s, well above the worst expected delay, 600 ms, and the
    longest loss bursts of the paper's 81 % channel) the VP is brought to rest: q := 0, so
    p' = -grad phi and the vehicle hovers where it is;
  - after `land_after_s` (default 6 s) the VP descends at `land_speed_mps` (0.3 m/s) until the
    vehicle rests on the ground;
  - a fresh stream (any newer sample, or a restarted master's new stream, which the
    receiver takes up once the old one has been silent for 0.5 s) resumes normal operation
    at once.
Commands on `<prefix>/slave/control` (JSON), recorded by the callback and acted on by the loop:
{"cmd": "reset"} (vehicle back to the start, at rest), {"cmd": "adapt", "on": bool},
{"cmd": "gains", "eta": ..}.

What the slave accepts from the network is its own to judge: q(k) is clamped to Proposition
1's q_max inside `slave_step`, so that no q from any peer brings the VP closer to an obstacle
than the potential allows; eta is taken only within [`ETA_MIN`, `eta_limit`] (condition (25)
with a margin, `slave.potential.eta_limit`) and refused otherwise, with the reason in the
status; q(k) is rate-limited before decoding and follows one sender's stream
(`LatestReceiver`), so that no forged or replayed sequence number locks the real master out.
"""

from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass, field, replace

from channel.logs import Refusals
from channel.messages import LatestReceiver, Sample
from channel.scheduler import (
    PeriodicScheduler,
    SchedulerParams,
    add_loop_args,
    apply_realtime_on,
    run_process,
)
from channel.transport import (
    Latest,
    StreamPublisher,
    TransportConfig,
    TransportError,
    declare_control_publisher,
    declare_teleop_publisher,
    open_session,
    subscribe_latest,
)
from channel.wire import (
    VEC3_MESSAGE_SIZE,
    Kind,
    VehicleState,
    decode_json,
    decode_sample,
    encode_echo,
)
from slave.potential import eta_limit
from slave.slave_loop import SlaveParams, slave_init, slave_step
from slave.so3 import quat_wxyz
from slave.virtual_point import VirtualPointParams

Vec3 = tuple[float, float, float]
NOMINAL, HOVER, LAND = 0, 1, 2
ETA_MIN = 0.5  # least eta a live change may set, 1/s
ETA_CAP = 50.0  # most eta a live change may set without obstacles (VP at eta q_max m/s), 1/s
CONTROL_MAX_HZ = 20.0  # commands taken per second
# Periods the simulated vehicle catches up after a stall: a real vehicle flies on while the
# process stalls, and a velocity-commanded one that lost time would stay behind the operator
# for good. 500 steps (0.5 s) cost about 10 ms to compute; longer stalls are not replayed.
MAX_CATCH_UP = 500
SPIN_S = 1e-4  # the loop sleeps until this long before each deadline, then spins, s
FAILSAFE_NAMES = {NOMINAL: "nominal", HOVER: "hover", LAND: "land"}


@dataclass(frozen=True)
class SlaveNodeConfig:
    """How the slave process runs."""

    params: SlaveParams = field(default_factory=SlaveParams)  # the control laws
    start: Vec3 = (-1.5, 0.0, -1.0)  # initial (and reset) position, NED m
    mass_init_kg: float = 0.8  # initial mass estimate, kg
    rate_hz: float = 1000.0  # loop rate, Hz
    y_send_hz: float = 500.0  # y(k) publication rate, Hz
    q_send_hz: float = 500.0  # the master's q(k) rate, Hz (bounds how fast its seq can grow)
    state_hz: float = 60.0  # vehicle state for the UI, Hz
    via_relay: bool = True  # read q from the channel relay (False: from the master directly)
    hover_after_s: float = 1.5  # no fresh q for this long: hover
    land_after_s: float = 6.0  # no fresh q for this long: land
    land_speed_mps: float = 0.3  # failsafe descent speed, m/s
    realtime: bool = False  # pin to a CPU and use SCHED_FIFO where permitted
    duration_s: float | None = None  # stop after this long


class Echo:
    """Answers each q(k) taken with its seq and send time, from the receive callback: the
    master's round trip then measures the network path, not this loop's 1 ms sampling."""

    def __init__(self, publisher) -> None:
        self.publisher = publisher
        self.seq = 0

    def answer(self, sample: Sample | None) -> None:
        if sample is None:
            return
        self.publisher.put(
            encode_echo(self.seq, time.monotonic_ns(), sample.seq, round(sample.send_time_s * 1e9))
        )
        self.seq += 1


def failsafe_state(age_s: float, cfg: SlaveNodeConfig) -> int:
    """The failsafe state for a stream whose newest sample is `age_s` old."""
    if age_s < cfg.hover_after_s:
        return NOMINAL
    if age_s < cfg.land_after_s:
        return HOVER
    return LAND


def failsafe_command(state: int, q_held: Vec3, eta: float, land_speed: float) -> Vec3:
    """The q the VP follows in each failsafe state (q = VP velocity / eta)."""
    if state == NOMINAL:
        return q_held
    if state == HOVER:
        return (0.0, 0.0, 0.0)
    return (0.0, 0.0, land_speed / eta)


def run_slave(
    cfg: SlaveNodeConfig, transport: TransportConfig, stop: threading.Event, log=print
) -> dict:
    """Run until `stop` is set (or the duration ends); returns the final status."""
    params = cfg.params
    keys = transport.keys
    dt = 1.0 / cfg.rate_hz
    y_every = max(1, round(cfg.rate_hz / cfg.y_send_hz))
    state_every = max(1, round(cfg.rate_hz / cfg.state_hz))
    status_every = round(cfg.rate_hz / 2.0)
    control_every = round(cfg.rate_hz / 10.0)
    session = open_session(transport)
    try:
        y_pub = StreamPublisher(declare_teleop_publisher(session, keys.slave_y))
        state_pub = StreamPublisher(declare_teleop_publisher(session, keys.slave_state))
        status_pub = StreamPublisher(declare_control_publisher(session, keys.slave_status))
        # The master numbers q(k) at q_send_hz; arrivals (with the relay's duplicates and
        # bunching) are capped at twice that again before decoding.
        q_slot: Latest[Sample] = Latest(
            lambda data, rejects: decode_sample(data, Kind.MASTER_Q, rejects),
            LatestReceiver(max_rate_hz=2.0 * cfg.q_send_hz),
            max_rate_hz=4.0 * cfg.q_send_hz,
            max_bytes=VEC3_MESSAGE_SIZE,
        )
        echo = Echo(declare_teleop_publisher(session, keys.slave_echo))

        def on_q(sample) -> None:
            if q_slot.on_sample(sample):
                echo.answer(q_slot.get())

        q_slot.subscriber = session.declare_subscriber(keys.slave_q_in(cfg.via_relay), on_q)
        ctl_slot = subscribe_latest(
            session, keys.slave_control, decode_json, max_rate_hz=CONTROL_MAX_HZ
        )
        eta_max = min(ETA_CAP, eta_limit(params.potential, params.q_max_m))
        refusals = Refusals("slave", log)
        q_clamped = 0
        # 1 kHz needs no sub-100 us precision: a short spin leaves the CPU to master and relay.
        sched = PeriodicScheduler(SchedulerParams(rate_hz=cfg.rate_hz, spin_s=SPIN_S))
        if cfg.realtime:
            log(f"slave: real-time: {apply_realtime_on(0, 70).line()}")
        ss = slave_init(params, cfg.start, cfg.mass_init_kg)
        q_held: Vec3 = (0.0, 0.0, 0.0)
        q_ver = ctl_ver = 0
        last_fresh = 0.0
        mode = NOMINAL
        potential = params.potential
        clearance_min = math.inf
        track_sum = 0.0
        n = 0
        k = 0
        sched.start()
        while not stop.is_set():
            tick = sched.wait()
            k = tick.k
            t = k * dt
            if cfg.duration_s is not None and t >= cfg.duration_s:
                break
            smp, _, ver = q_slot.get_stamped()
            if ver != q_ver and smp is not None:
                q_ver = ver
                q_held = smp.values  # type: ignore[assignment]
                last_fresh = t
            new_mode = failsafe_state(t - last_fresh, cfg)
            if new_mode != mode:
                log(
                    f"slave: failsafe {FAILSAFE_NAMES[mode]} -> {FAILSAFE_NAMES[new_mode]} "
                    f"at t = {t:.2f} s"
                )
                mode = new_mode
            q_cmd = failsafe_command(mode, q_held, params.vp.eta_per_s, cfg.land_speed_mps)
            prev = ss.vehicle
            # After a stall the simulated vehicle catches up with the clock (a real one would
            # have flown on); capped so that a long stall is not replayed in a burst.
            for _ in range(min(tick.skipped, MAX_CATCH_UP)):
                ss, _ = slave_step(params, ss, q_cmd, dt)
            ss, out = slave_step(params, ss, q_cmd, dt)
            if out.q_clamped:
                q_clamped += 1
            x, p = prev.x, out.ref.p_m
            ex, ey, ez = x[0] - p[0], x[1] - p[1], x[2] - p[2]
            e2 = ex * ex + ey * ey + ez * ez
            track_sum += e2
            n += 1
            if potential.obstacles:
                c = potential.clearance(x)
                if c < clearance_min:
                    clearance_min = c
            if k % y_every == 0:
                y_pub.put_vec3(Kind.SLAVE_Y, out.y)
            if k % state_every == 0:
                state_pub.put_vehicle_state(
                    VehicleState(
                        p_world_m=x,
                        v_world_mps=prev.v,
                        q_world_body_wxyz=quat_wxyz(prev.R),
                        vp_world_m=p,
                        mass_estimate_kg=ss.ctrl.mass_kg,
                        thrust_N=out.command.thrust_N,
                        failsafe=mode,
                        tracking_error_m=math.sqrt(e2),
                    )
                )
            if k % control_every == 1:
                c_msg, _, cv = ctl_slot.get_stamped()
                if cv != ctl_ver and c_msg is not None:
                    ctl_ver = cv
                    params, ss = _control(c_msg.body, params, ss, cfg, log, eta_max, refusals)
                    potential = params.potential
            if k % status_every == 2:
                age = t - last_fresh
                st = _status(sched, ss, mode, q_slot, clearance_min, track_sum, n, t, age)
                st.update(_guard_status(q_slot, ctl_slot, q_clamped, refusals, eta_max, params))
                status_pub.put_json(st)
        status = _status(
            sched, ss, mode, q_slot, clearance_min, track_sum, n, k * dt, k * dt - last_fresh
        )
        status.update(_guard_status(q_slot, ctl_slot, q_clamped, refusals, eta_max, params))
        status["final"] = True
        status_pub.put_json(status)
        return status
    finally:
        session.close()


def _control(body: dict, params: SlaveParams, ss, cfg: SlaveNodeConfig, log, eta_max, refused):
    cmd = body.get("cmd")
    if cmd == "reset":
        log("slave: reset to the start point")
        return params, slave_init(params, cfg.start, ss.ctrl.mass_kg)
    if cmd == "adapt":
        if not isinstance(body.get("on"), bool):
            refused(cmd, "adapt: on must be true or false")
            return params, ss
        log(f"slave: adaptation {'on' if body['on'] else 'off'}")
        return replace(params, tracker=replace(params.tracker, adapt=body["on"])), ss
    if cmd == "gains":
        eta = body.get("eta")
        if isinstance(eta, bool) or not isinstance(eta, int | float) or not math.isfinite(eta):
            refused(cmd, "gains: eta must be a finite number")
        elif not ETA_MIN <= eta <= eta_max:
            refused(
                cmd,
                f"gains: eta = {eta:g} is outside [{ETA_MIN:g}, {eta_max:.4g}] 1/s "
                "(Proposition 1's condition (25) for this scenario's obstacles)",
            )
        else:
            log(f"slave: eta now {eta}")
            return replace(params, vp=VirtualPointParams(eta_per_s=float(eta))), ss
        return params, ss
    refused(cmd, "unknown command")
    return params, ss


def _guard_status(q_slot, ctl_slot, q_clamped, refusals, eta_max, params) -> dict:
    """What the slave refused, dropped and clamped, for the status."""
    return {
        "rejects": {"q": q_slot.reject_counts(), "control": ctl_slot.rejects.as_dict()},
        "q_clamped": q_clamped,
        "q_max_m": params.q_max_m,
        "refused": refusals.latest,
        "refusals": refusals.count,
        "eta": params.vp.eta_per_s,
        "eta_limits": [ETA_MIN, eta_max],
    }


def _status(sched, ss, mode, q_slot, clearance_min, track_sum, n, t, age) -> dict:
    s = sched.stats.summary()
    rx = q_slot.stats()
    return {
        "t": t,
        "failsafe": FAILSAFE_NAMES[mode],
        "q_age_s": age,
        "timing": {
            "ticks": s.ticks,
            "p50_us": s.p50_us,
            "p99_us": s.p99_us,
            "p999_us": s.p999_us,
            "max_us": s.max_us,
            "late": s.late,
        },
        "vehicle": {"x": ss.vehicle.x, "v": ss.vehicle.v},
        "mass_estimate_kg": ss.ctrl.mass_kg,
        "min_clearance_m": clearance_min if math.isfinite(clearance_min) else None,
        "rms_tracking_error_m": math.sqrt(track_sum / n) if n else None,
        "q_received": None if rx is None else rx.accepted,
        "q_rejected": q_slot.rejects.total,
    }


def main_entry(cfg: SlaveNodeConfig, transport: TransportConfig) -> int:
    """Run as a process: SIGINT/SIGTERM stop it cleanly; errors are one line."""
    return run_process(
        "slave",
        lambda stop, log: run_slave(cfg, transport, stop, log),
        (TransportError, ValueError),
    )


def add_node_args(p) -> None:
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
        default=1.5,
        metavar="S",
        help="no fresh q for S seconds: hover (default 1.5)",
    )
    p.add_argument(
        "--land-after",
        type=float,
        default=6.0,
        metavar="S",
        help="no fresh q for S seconds: land (default 6)",
    )
    add_loop_args(p)
    add_transport_args(p)


def node_config_from_args(args, params: SlaveParams, **extra) -> SlaveNodeConfig:
    if not 0.0 < args.hover_after < args.land_after:
        raise ValueError("--hover-after must be > 0 and less than --land-after")
    return SlaveNodeConfig(
        params=params,
        via_relay=not args.direct,
        hover_after_s=args.hover_after,
        land_after_s=args.land_after,
        realtime=args.rt,
        duration_s=args.duration,
        **extra,
    )
