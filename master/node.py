"""The real-time master process: device, coupling (28) and PSPM at 2 kHz over zenoh.

Every tick (`PeriodicScheduler`, absolute deadlines, sleep then spin):

    y(k) newer than the last one?  -> master_receive (PSPM modulates it into ybar)
    q, q' = device.read();  tau = master_force(...);  device.apply_force(tau)
    stylus: hand force from the hand target (browser or replay);  device.advance(dt)
    every rate/q_send_hz ticks: publish q(k) with its sequence number and send time

The feedback arrives in a latest-wins slot filled by zenoh's callback thread; the loop only
reads it. Status (timing, metrics) goes out at 2 Hz, the fast state for the UI at `state_hz`.
Commands on `<prefix>/master/control` (JSON) are only recorded by the callback and acted on
by the loop: {"cmd": "gains", "K": .., "K1": .., "B": ..}, {"cmd": "record", "path": ..},
{"cmd": "stop_record"}, {"cmd": "replay", "path": ..} (hand targets from a recording, from
now on), {"cmd": "stop_replay"}.
"""

from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass, field, replace
from pathlib import Path

from channel.messages import LatestReceiver
from channel.scheduler import (
    PeriodicScheduler,
    SchedulerParams,
    TickStats,
    add_loop_args,
    apply_realtime_on,
    run_process,
)
from channel.transport import (
    StreamPublisher,
    TransportConfig,
    TransportError,
    declare_control_publisher,
    declare_teleop_publisher,
    open_session,
    subscribe_latest,
    subscribe_samples,
)
from channel.wire import Kind, Rejects, decode_echo, decode_json
from master.coupling import CouplingParams
from master.devices import DeviceError, HapticDevice, VirtualStylusDevice
from master.hand import hand_force
from master.master_loop import (
    MasterParams,
    MasterState,
    master_force,
    master_init,
    master_receive,
)
from master.operator import OperatorView
from master.recording import ReplayOperator, read_recording_file, write_recording_file
from master.stylus import StylusState

Vec3 = tuple[float, float, float]
ZERO: Vec3 = (0.0, 0.0, 0.0)
HAND_TIMEOUT_S = 1.0  # a browser hand target older than this is released (hand = 0)
MAX_CATCH_UP = 20  # periods a simulated device or vehicle catches up after a stall


@dataclass(frozen=True)
class MasterNodeConfig:
    """How the master process runs."""

    params: MasterParams = field(default_factory=MasterParams)  # the control laws' gains
    rate_hz: float = 2000.0  # loop rate, Hz
    q_send_hz: float = 500.0  # q(k) publication rate, Hz
    state_hz: float = 60.0  # fast state for the UI, Hz
    operator_hz: float = 250.0  # rate of recorded hand targets, Hz
    via_relay: bool = True  # read y from the channel relay (False: from the slave directly)
    device: str = "stylus"  # "stylus", "omega3" or "replay"
    replay: tuple[tuple[float, Vec3], ...] | None = None  # hand targets for "replay"
    record_meta: dict = field(default_factory=dict)  # added to recordings' meta line
    realtime: bool = False  # pin to the last CPU and use SCHED_FIFO where permitted
    duration_s: float | None = None  # stop after this long (replay: at its end + 1 s)


class RoundTrip:
    """Round trip q(k) -> slave -> echo, on the master's own clock (valid across hosts)."""

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.hist = TickStats()  # round trips, ns
        self.rejects = Rejects()

    def on_sample(self, sample) -> None:
        now = time.monotonic_ns()
        msg = decode_echo(sample.payload.to_bytes(), self.rejects)
        if msg is not None:
            with self.lock:
                self.hist.record(now - msg.body[1])

    def summary(self) -> dict:
        with self.lock:
            h = self.hist
            if not h.ticks:
                return {"count": 0, "p50_ms": None, "p99_ms": None, "p999_ms": None, "max_ms": None}
            return {
                "count": h.ticks,
                "p50_ms": 1e-6 * h.percentile_ns(50.0),
                "p99_ms": 1e-6 * h.percentile_ns(99.0),
                "p999_ms": 1e-6 * h.percentile_ns(99.9),
                "max_ms": 1e-6 * h.max_ns,
            }


def make_device(cfg: MasterNodeConfig) -> HapticDevice:
    if cfg.device in ("stylus", "replay"):
        return VirtualStylusDevice(cfg.params.stylus)
    if cfg.device == "omega3":
        from master.omega3 import Omega3Config, Omega3Device

        return Omega3Device(Omega3Config(force_limit_N=cfg.params.stylus.force_limit_N))
    raise DeviceError(f"unknown device {cfg.device!r}: expected stylus, omega3 or replay")


def _gains_update(params: MasterParams, body: dict) -> MasterParams | str:
    """New params from a {"cmd": "gains"} message, or an error line."""
    c = params.coupling
    new = {}
    for name in ("B", "K1", "K"):
        if name in body:
            v = body[name]
            if (
                isinstance(v, bool)
                or not isinstance(v, int | float)
                or not (math.isfinite(v) and v > 0)
            ):
                return f"gains: {name} must be a number > 0"
            new[name] = (float(v),) * 3
    try:
        return replace(
            params,
            coupling=CouplingParams(
                **{"B": new.get("B", c.B), "K1": new.get("K1", c.K1), "K": new.get("K", c.K)}
            ),
        )
    except ValueError as exc:
        return f"gains: {exc}"


def run_master(
    cfg: MasterNodeConfig, transport: TransportConfig, stop: threading.Event, log=print
) -> dict:
    """Run until `stop` is set (or the duration / replay ends); returns the final status."""
    device = make_device(cfg)
    device.open()
    params = cfg.params
    keys = transport.keys
    dt = 1.0 / cfg.rate_hz
    q_every = max(1, round(cfg.rate_hz / cfg.q_send_hz))
    state_every = max(1, round(cfg.rate_hz / cfg.state_hz))
    op_every = max(1, round(cfg.rate_hz / cfg.operator_hz))
    status_every = round(cfg.rate_hz / 2.0)
    control_every = round(cfg.rate_hz / 10.0)
    replay = ReplayOperator(cfg.replay) if cfg.device == "replay" and cfg.replay else None
    duration = cfg.duration_s
    if replay is not None and duration is None:
        duration = replay.duration_s + 1.0
    session = open_session(transport)
    try:
        q_pub = StreamPublisher(
            declare_teleop_publisher(session, keys.master_q), first_seq=time.time_ns() // 1000
        )
        state_pub = StreamPublisher(declare_control_publisher(session, keys.master_state))
        status_pub = StreamPublisher(declare_control_publisher(session, keys.master_status))
        y_rx = LatestReceiver()
        y_slot = subscribe_samples(session, keys.master_y_in(cfg.via_relay), Kind.SLAVE_Y, y_rx)
        hand_slot = subscribe_samples(session, keys.master_hand, Kind.HAND_TARGET)
        ctl_slot = subscribe_latest(session, keys.master_control, decode_json)
        rtt = RoundTrip()
        session.declare_subscriber(keys.slave_echo, rtt.on_sample)
        sched = PeriodicScheduler(SchedulerParams(rate_hz=cfg.rate_hz))
        if cfg.realtime:
            log(f"master: real-time: {apply_realtime_on(-1, 80).line()}")
        ms = master_init(params, 0.0)
        y_ver = hand_ver = ctl_ver = 0
        hand: Vec3 = ZERO
        hand_t = -math.inf
        energy = energy_min = 0.0
        e_min = ms.pspm.energy
        f_max = 0.0
        recording: list[tuple[float, Vec3]] | None = None
        record_path: Path | None = None
        hand_params = params.hand
        n_sent = 0

        def status_now(t_s: float, recording_on: bool) -> dict:
            return _status(
                rtt,
                cfg,
                device,
                sched,
                ms,
                y_slot,
                energy_min,
                energy,
                e_min,
                f_max,
                n_sent,
                t_s,
                replay,
                recording_on,
            )

        sched.start()
        status: dict = {}
        k = 0
        while not stop.is_set():
            tick = sched.wait()
            k = tick.k
            t = k * dt
            if duration is not None and t >= duration:
                break
            y_s, _, ver = y_slot.get_stamped()
            if ver != y_ver and y_s is not None:
                y_ver = ver
                ms = master_receive(params, ms, t, y_s.values)  # type: ignore[arg-type]
                if ms.pspm.energy < e_min:
                    e_min = ms.pspm.energy
            if k % op_every == 0:
                if replay is not None and replay.done and cfg.device != "replay":
                    replay = None  # a replay started from the UI ended: back to the browser
                if replay is not None:
                    hand = replay.hand_target(OperatorView(t, ZERO, ZERO, ms.device.q, ZERO))
                else:
                    h_s, h_recv_ns, hv = hand_slot.get_stamped()
                    if hv != hand_ver and h_s is not None:
                        hand_ver = hv
                        hand = h_s.values  # type: ignore[assignment]
                        hand_t = t
                    elif t - hand_t > HAND_TIMEOUT_S:
                        hand = ZERO
                if recording is not None:
                    recording.append((t, hand))
            q, qd = device.read()
            pspm_state, tau = master_force(params, ms.pspm, t, q, qd)
            ms = MasterState(StylusState(q, qd), pspm_state)
            device.apply_force(tau)
            if isinstance(device, VirtualStylusDevice):
                f = hand_force(hand_params, hand, ZERO, q, qd)
                device.set_hand_force(f)
                energy += (f[0] * qd[0] + f[1] * qd[1] + f[2] * qd[2]) * dt
                if energy < energy_min:
                    energy_min = energy
            else:
                f = (-tau[0], -tau[1], -tau[2])  # what the hand holds against, at rest
            # After a stall the virtual device catches up with the clock (a real one would
            # have moved meanwhile); capped so that a long stall is not replayed in a burst.
            for _ in range(1 + min(tick.skipped, MAX_CATCH_UP)):
                device.advance(dt)
            fn = math.sqrt(f[0] * f[0] + f[1] * f[1] + f[2] * f[2])
            if fn > f_max:
                f_max = fn
            if k % q_every == 0:
                q_pub.put_vec3(Kind.MASTER_Q, q)
                n_sent += 1
            if k % state_every == 1:
                state_pub.put_json(
                    {
                        "t": t,
                        "q": q,
                        "hand": hand,
                        "force_N": tau,
                        "hand_force_N": f,
                        "ybar": ms.pspm.ybar,
                        "energy_J": ms.pspm.energy,
                    }
                )
            if k % control_every == 2:
                c = ctl_slot.get_stamped()
                if c[2] != ctl_ver and c[0] is not None:
                    ctl_ver = c[2]
                    body = c[0].body
                    cmd = body.get("cmd")
                    if cmd == "gains":
                        upd = _gains_update(params, body)
                        if isinstance(upd, str):
                            log(f"master: rejected: {upd}")
                        else:
                            params = upd
                            log(f"master: gains now {params.coupling}")
                    elif cmd == "record" and isinstance(body.get("path"), str):
                        recording, record_path = [], Path(body["path"])
                    elif cmd == "stop_record" and recording is not None and record_path:
                        _save(record_path, recording, cfg, log)
                        recording = None
                    elif cmd == "replay" and isinstance(body.get("path"), str):
                        try:
                            rows = read_recording_file(Path(body["path"]))[1]
                        except ValueError as exc:
                            log(f"master: rejected replay: {exc}")
                        else:
                            # Replay from now: shift the recording's clock to this tick.
                            replay = ReplayOperator(tuple((t + tr, h) for tr, h in rows))
                            log(f"master: replaying {body['path']} ({len(rows)} rows)")
                    elif cmd == "stop_replay":
                        replay = None
            if k % status_every == 3:
                status = status_now(t, recording is not None)
                status_pub.put_json(status)
        if recording is not None and record_path is not None:
            _save(record_path, recording, cfg, log)
        status = status_now(k * dt, False)
        status["final"] = True
        status_pub.put_json(status)
        return status
    finally:
        device.close()
        session.close()


def _save(path: Path, samples, cfg: MasterNodeConfig, log) -> None:
    meta = {"operator_hz": cfg.operator_hz, **cfg.record_meta}
    try:
        write_recording_file(path, meta, samples)
        log(f"master: recorded {len(samples)} hand targets to {path}")
    except OSError as exc:
        log(f"master: cannot write recording {path}: {exc.strerror}")


def _status(
    rtt,
    cfg,
    device,
    sched,
    ms,
    y_slot,
    energy_min,
    energy,
    e_min,
    f_max,
    n_sent,
    t,
    replay,
    recording,
) -> dict:
    s = sched.stats.summary()
    rx = y_slot.stats()
    return {
        "t": t,
        "device": device.name if cfg.device != "replay" else "replay",
        "timing": {
            "ticks": s.ticks,
            "p50_us": s.p50_us,
            "p99_us": s.p99_us,
            "p999_us": s.p999_us,
            "max_us": s.max_us,
            "late": s.late,
            "skipped": s.skipped,
        },
        "energy_J": ms.pspm.energy,
        "reservoir_min_J": e_min,
        "operator_energy_J": energy,
        "operator_energy_min_J": energy_min,
        "max_force_N": f_max,
        "receptions": ms.pspm.receptions,
        "modulated": ms.pspm.modulated,
        "q_sent": n_sent,
        "y_received": None if rx is None else rx.accepted,
        "y_rejected": y_slot.rejects.total,
        "replay_done": None if replay is None else replay.done,
        "recording": recording,
        "round_trip": rtt.summary(),
    }


def main_entry(cfg: MasterNodeConfig, transport: TransportConfig) -> int:
    """Run as a process: SIGINT/SIGTERM stop it cleanly; errors are one line."""
    return run_process(
        "master",
        lambda stop, log: run_master(cfg, transport, stop, log),
        (DeviceError, TransportError, ValueError),
    )


def add_node_args(p) -> None:
    """Runtime options of the master process (gains come from the caller)."""
    from channel.transport import add_transport_args

    p.add_argument(
        "--device",
        choices=("stylus", "omega3", "replay"),
        default="stylus",
        help="stylus: hand targets from the web UI; omega3: a Force Dimension "
        "Omega.3; replay: the hand targets of --replay FILE",
    )
    p.add_argument(
        "--replay",
        type=Path,
        metavar="FILE",
        help="operator recording to replay (implies --device replay)",
    )
    p.add_argument(
        "--direct",
        action="store_true",
        help="read y from the slave directly, not through the channel relay",
    )
    add_loop_args(p)
    add_transport_args(p)


def node_config_from_args(args, params: MasterParams, **extra) -> MasterNodeConfig:
    """MasterNodeConfig from `add_node_args` options; ValueError (one line) if bad."""
    from master.recording import read_recording_file

    device = "replay" if args.replay is not None else args.device
    replay = None
    if device == "replay":
        if args.replay is None:
            raise ValueError("--device replay needs --replay FILE")
        replay = read_recording_file(args.replay)[1]
    return MasterNodeConfig(
        params=params,
        device=device,
        replay=replay,
        via_relay=not args.direct,
        realtime=args.rt,
        duration_s=args.duration,
        **extra,
    )
