"""The real-time master process: device, coupling (28) and PSPM at 2 kHz over zenoh.

Each period reads the newest y(k), hand target and device state, runs `master_tick` (the
function virtual time runs too), applies the force and publishes q(k) when due. Commands
(`MASTER_COMMANDS`) are validated in the callback and acted on by the loop; hand targets are
clamped, gains taken only within bounds. Usage: README.md, "Real time over zenoh";
docs/design.md, "Processes and ticks".
"""

from __future__ import annotations

import argparse
import math
import threading
import time
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import zenoh

from channel.control import (
    MASTER_COMMANDS,
    ChannelStats,
    MasterCommand,
    MasterState,
    MasterStatus,
    Replay,
    SetCoupling,
    StartRecording,
    StopRecording,
    StopReplay,
    optional,
    record_decoder,
    to_json,
)
from channel.control import RoundTrip as RoundTripStats
from channel.keys import Keys
from channel.logs import RateLimitedLog, Refusals
from channel.messages import LatestReceiver, Sample
from channel.scheduler import (
    Every,
    PeriodicScheduler,
    SchedulerParams,
    TickStats,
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
    subscribe_samples,
)
from channel.wire import ECHO_MESSAGE_SIZE, JSON, Kind, Message, Reason, Rejects, decode_echo
from core.modes import Feedback
from core.vec import Vec3, vec3_of
from master.coupling import CouplingParams
from master.devices import CHECK_EVERY_TICKS, DeviceError, HapticDevice, device_kinds
from master.methods import method_activity, method_ledger, method_set_position
from master.operator import OperatorView
from master.tick import (
    FEEDBACK_STALE_AFTER_S,
    HAND_TIMEOUT_S,
    MasterTickParams,
    MasterTickState,
    check_watchdog,
    for_device,
    hand_due,
    master_tick,
    master_tick_init,
    with_coupling,
)
from sessions.operator_csv import (
    ReplayOperator,
    list_recordings,
    read_recording_file,
    resolve_recording,
    write_new_recording,
)

Log = Callable[[str], None]
ZERO: Vec3 = (0.0, 0.0, 0.0)
MAX_CATCH_UP = 20  # periods a simulated device or vehicle catches up after a stall
# Live gain changes: the web UI's own bounds, N/m and N s/m ...
GAIN_BOUNDS: dict[str, tuple[float, float]] = {
    "K": (1.0, 2000.0),
    "K1": (1.0, 2000.0),
    "B": (0.1, 100.0),
}
# ... and the sampled coupling keeping half its damping (master.tick.check_coupling).
HAND_MAX_HZ = 240.0  # hand targets taken per second (the web UI sends 60)
CONTROL_MAX_HZ = 20.0  # commands taken per second (the web UI spaces them by 0.25 s)
RECORDINGS_REFRESH_S = 5.0  # the status's list of recordings is re-read this often
# The loop sleeps until SPIN_S before each deadline, then spins; with the thread's timer slack
# at 1 ns (the kernel then wakes it about when asked) the spin covers the scheduling latency
# only. bench/bench_realtime.py --rt, whole stack: 100 us against the former 300 us kept the
# period error (p99 74 vs 69 us) and cut the loop's CPU from 66 % to 26 % of a core, so the
# relay and zenoh's threads get theirs (relay timer p99 0.37 vs 1.04 ms, round trip p99 1.55
# vs 4.55 ms).
SPIN_S = 1e-4
TIMER_SLACK_NS = 1
# q(k) send times remembered for telling this master's echoes from another's: 8 s of q at
# 500 Hz, past any round trip a valid profile allows (600 ms each way).
ECHO_WINDOW = 4096
MAX_RECORDING_ROWS = 250 * 3600  # an hour of hand targets at 250 Hz; then saved and stopped
STATS_MAX_HZ = 10.0  # the relay's stats taken per second (it sends them at 2 Hz)
CHANNEL_STATS_FRESH_S = 2.0  # the relay's stats (2 Hz) say which profile is in force this long


@dataclass(frozen=True)
class MasterNodeConfig:
    """How the master process runs."""

    # The tick: laws, rates (loop, q(k), hand targets), reach, feedback watchdog; from
    # quadteleop.compose.build_master for a scenario.
    params: MasterTickParams
    state_hz: float = 60.0  # fast state for the UI, Hz
    via_relay: bool = True  # read y from the channel relay (False: from the slave directly)
    device: str = "stylus"  # "stylus", "omega3" or "replay"
    replay: tuple[tuple[float, Vec3], ...] | None = None  # hand targets for "replay"
    record_meta: dict[str, JSON] = field(default_factory=dict)  # added to recordings' meta
    realtime: bool = False  # pin to the last CPU and use SCHED_FIFO where permitted
    duration_s: float | None = None  # stop after this long (replay: at its end + 1 s)
    y_send_hz: float = 500.0  # the slave's y(k) rate, Hz (bounds how fast its seq can grow)
    recordings_dir: Path = Path("recordings")  # the only place recordings are written or read
    spin_s: float = SPIN_S  # the loop spins this long before each deadline, s


class RoundTrip:
    """Round trip q(k) -> slave -> echo, on the master's own clock (valid across hosts).

    It also tells whether this master's q(k) reach the slave at all: an echo is this
    master's when it names a (seq, send time) this master sent (`sent`), so another master's
    stream, which the slave may follow, does not count.
    """

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.hist = TickStats()  # round trips, ns
        self.rejects = Rejects()
        self._sent = [0] * ECHO_WINDOW  # send time (monotonic ns) of q seq, by seq % window
        self.ours_ns = 0  # arrival (monotonic ns) of the newest echo of this master's q(k)

    def sent(self, seq: int, send_time_ns: int) -> None:
        """This master published q(k) number `seq` at `send_time_ns`."""
        self._sent[seq % ECHO_WINDOW] = send_time_ns

    def on_sample(self, sample: zenoh.Sample) -> None:
        now = time.monotonic_ns()
        if len(sample.payload) != ECHO_MESSAGE_SIZE:
            self.rejects.add(Reason.LENGTH)
            return
        msg = decode_echo(sample.payload.to_bytes(), self.rejects)
        if msg is not None:
            q_seq, q_ns = msg.body
            with self.lock:
                self.hist.record(now - q_ns)
                if self._sent[q_seq % ECHO_WINDOW] == q_ns:
                    self.ours_ns = now

    def summary(self) -> RoundTripStats:
        with self.lock:
            h = self.hist
            if not h.ticks:
                return RoundTripStats(0, None, None, None, None)
            return RoundTripStats(
                h.ticks,
                1e-6 * h.percentile_ns(50.0),
                1e-6 * h.percentile_ns(99.0),
                1e-6 * h.percentile_ns(99.9),
                1e-6 * h.max_ns,
            )


def make_device(cfg: MasterNodeConfig) -> HapticDevice:
    """The configured device (`replay`: the virtual stylus, driven by the recording)."""
    kinds = device_kinds()
    name = "stylus" if cfg.device == "replay" else cfg.device
    if name not in kinds:
        raise DeviceError(f"unknown device {cfg.device!r}: expected {', '.join(device_choices())}")
    return kinds[name].make(cfg.params.laws.stylus)


def device_choices() -> tuple[str, ...]:
    """What `--device` takes: every registered device, and `replay`."""
    return (*device_kinds(), "replay")


def _gains_update(params: MasterTickParams, cmd: SetCoupling) -> MasterTickParams | str:
    """New params from a SetCoupling command, or the reason it is refused."""
    c = params.laws.coupling
    new: dict[str, Vec3] = {}
    for name, value in (("K", cmd.K_N_per_m), ("K1", cmd.K1_N_per_m), ("B", cmd.B_Ns_per_m)):
        if value is None:
            continue
        lo, hi = GAIN_BOUNDS[name]
        if not lo <= value <= hi:
            return f"gains: {name} = {value:g} is outside [{lo:g}, {hi:g}]"
        new[name] = (value, value, value)
    B, K1, K = new.get("B", c.B), new.get("K1", c.K1), new.get("K", c.K)
    try:
        return with_coupling(params, CouplingParams(B=B, K1=K1, K=K))
    except ValueError as exc:
        return f"gains: {exc}"


class _Commands:
    """What the control commands change: the tick's parameters, the replay, the recording."""

    def __init__(self, cfg: MasterNodeConfig, params: MasterTickParams, log: Log) -> None:
        self.cfg = cfg
        self.params = params
        self.log = log
        self.refused = Refusals("master", log)
        self.files = _RecordingFiles(cfg, log)
        self.replay = ReplayOperator(cfg.replay) if cfg.device == "replay" and cfg.replay else None
        self.recording: list[tuple[float, Vec3]] | None = None
        self.record_channel: dict[str, JSON] = {}  # the relay's profile and seed at its start
        self.record_started_s = 0.0  # its start, time.time() s
        self.record_name: str | None = None
        self.recordings = _list_recordings(cfg.recordings_dir)
        self.recordings_t = 0.0

    def act(self, cmd: MasterCommand, channel: dict[str, JSON] | None = None) -> None:
        """Act on a command (already validated by the codec: types, ranges of the record);
        `channel`: the relay's profile and seed in force, for a recording that starts now."""
        if isinstance(cmd, SetCoupling):
            upd = _gains_update(self.params, cmd)
            if isinstance(upd, str):
                self.refused(cmd.tag, upd)
            else:
                self.params = upd
                self.log(f"master: gains now {upd.laws.coupling}")
        elif isinstance(cmd, StartRecording):
            if self.recording is None:
                self.recording, self.record_name = [], None
                self.record_channel = dict(channel or {})
                self.record_started_s = time.time()  # the file is named by its start
                said = "the relay's" if channel else "the configured"
                self.log(f"master: recording the operator (its meta names {said} channel)")
        elif isinstance(cmd, StopRecording):
            if self.recording is not None:
                self.files.save(self.recording, self.record_channel, self.record_started_s)
                self.recording = None
        elif isinstance(cmd, Replay):
            if not self.files.load(cmd.name):
                self.refused(cmd.tag, "replay: a recording is still being saved or loaded")
        elif isinstance(cmd, StopReplay):
            self.replay = None

    def take_file_results(self, t: float) -> None:
        """File work runs on its own thread, never in the loop: take its results."""
        for result in self.files.results():
            if isinstance(result, _Saved):
                self.record_name = result.name
                self.files.relist()
            elif isinstance(result, _Loaded):
                rows = result.rows
                # Replay from now: shift the recording's clock to this tick.
                self.replay = ReplayOperator(tuple((t + tr, h) for tr, h in rows))
                self.log(f"master: replaying {result.name} ({len(rows)} rows)")
            elif isinstance(result, _Listed):
                self.recordings = result.names
            else:
                self.refused("replay", result.reason)
        if self.recording is not None and len(self.recording) >= MAX_RECORDING_ROWS:
            self.log("master: recording reached its length limit: saved, recording stopped")
            self.files.save(self.recording, self.record_channel, self.record_started_s)
            self.recording = None

    def refresh_list(self, t: float) -> None:
        if t - self.recordings_t >= RECORDINGS_REFRESH_S:
            self.files.relist()
            self.recordings_t = t

    def close(self) -> None:
        if self.recording is not None:
            self.files.save(self.recording, self.record_channel, self.record_started_s)
        self.files.close()


class _MasterIO:
    """The master's side of the network: what it publishes, and the newest of what it reads.

    zenoh's callback threads fill latest-wins slots; the loop only reads them, and each read
    says whether the value is fresh (newer than the one the loop took last).
    """

    def __init__(self, session: zenoh.Session, keys: Keys, cfg: MasterNodeConfig) -> None:
        self.q = StreamPublisher(declare_teleop_publisher(session, keys.master_q))
        self.state = StreamPublisher(declare_status_publisher(session, keys.master_state))
        self.status = StreamPublisher(declare_status_publisher(session, keys.master_status))
        # The slave's numbers grow at y_send_hz; the relay may deliver copies in bunches.
        self.y_rx = LatestReceiver(max_rate_hz=2.0 * cfg.y_send_hz)
        self.y_slot = subscribe_samples(
            session,
            keys.master_y_in(cfg.via_relay),
            Kind.SLAVE_Y,
            self.y_rx,
            max_rate_hz=4.0 * cfg.y_send_hz,
        )
        self.hand_rx = LatestReceiver(max_rate_hz=2.0 * HAND_MAX_HZ)
        self.hand_slot = subscribe_samples(
            session, keys.master_hand, Kind.HAND_TARGET, self.hand_rx, max_rate_hz=HAND_MAX_HZ
        )
        self.ctl_slot: Latest[Message[MasterCommand]] = subscribe_latest(
            session,
            keys.master_control,
            record_decoder(MASTER_COMMANDS),
            max_rate_hz=CONTROL_MAX_HZ,
        )
        # The relay's stats: the channel profile in force, named in recordings' meta.
        self.channel_slot: Latest[Message[ChannelStats]] | None = (
            subscribe_latest(
                session,
                keys.channel_stats,
                record_decoder((ChannelStats,)),
                max_rate_hz=STATS_MAX_HZ,
            )
            if cfg.via_relay
            else None
        )
        self.rtt = RoundTrip()
        self._echo = session.declare_subscriber(keys.slave_echo, self.rtt.on_sample)
        self._versions = {"y": 0, "hand": 0, "control": 0}

    def _fresh(self, name: str, version: int) -> bool:
        if version == self._versions[name]:
            return False
        self._versions[name] = version
        return True

    def newest_y(self) -> Vec3 | None:
        """The newest y(k) if it is fresh, else None."""
        smp, _, version = self.y_slot.get_stamped()
        return vec3_of(smp.values) if smp is not None and self._fresh("y", version) else None

    def newest_hand(self) -> Vec3 | None:
        """The browser's newest hand target if it is fresh, else None."""
        smp, _, version = self.hand_slot.get_stamped()
        return vec3_of(smp.values) if smp is not None and self._fresh("hand", version) else None

    def newest_command(self) -> MasterCommand | None:
        msg, _, version = self.ctl_slot.get_stamped()
        return msg.body if msg is not None and self._fresh("control", version) else None

    def channel_in_force(self) -> dict[str, JSON]:
        """The relay's profile and seed from its newest stats, for a recording's meta; {}
        when no stats are fresh or the profile did not fit in them (the configured ones
        stand)."""
        if self.channel_slot is None:
            return {}
        msg, recv_ns, _ = self.channel_slot.get_stamped()
        if msg is None or time.monotonic_ns() - recv_ns > CHANNEL_STATS_FRESH_S * 1e9:
            return {}
        body = msg.body
        if body.profile is None:
            return {}
        return {"channel": body.profile.to_dict(), "seed": body.seed}

    def close(self) -> None:
        if self.channel_slot is not None:
            self.channel_slot.undeclare()
        self._echo.undeclare()


class _MasterLoop:
    """One real-time master tick, as read, tick, publish; the state between ticks."""

    def __init__(
        self, cfg: MasterNodeConfig, device: HapticDevice, io: _MasterIO, rate_hz: float, log: Log
    ) -> None:
        params = for_device(cfg.params, device.force_limit_N, device.simulates_hand)
        if cfg.device == "stylus":  # the browser's hand lets go when its targets stop
            params = params._replace(hand_timeout_s=HAND_TIMEOUT_S)
        self.cfg, self.device, self.io = cfg, device, io
        self.params = params
        self.ms = master_tick_init(params)
        self.cmds = _Commands(cfg, params, log)
        self.watchdog_log = RateLimitedLog(log)
        self.first_q_ns = 0  # when this master sent its first q(k), monotonic ns
        self.first_y_ns = 0  # when it took its first fresh y(k) (the slave is up), ns
        self.unheard = False  # none of its q(k) has reached the slave for the watchdog's time
        self.y_in: Vec3 = ZERO
        self.target: Vec3 = ZERO
        # Chores by count, not k % n: a stall skips ticks (channel.scheduler.Every)
        self.check_due = Every(CHECK_EVERY_TICKS)
        self.state_due = Every.at(rate_hz, cfg.state_hz, 1)
        self.status_due = Every.at(rate_hz, 2.0, 3)
        self.control_due = Every.at(rate_hz, 10.0, 2)
        self.reach_due = Every.at(rate_hz, 10.0)

    def tick(self, k: int, skipped: int, sched: PeriodicScheduler) -> None:
        p, io, device = self.params, self.io, self.device
        t = k * p.dt_s
        if self.check_due.due(k):
            device.check()  # a watchdog trip or any force-off cause stops the loop
        y = io.newest_y()
        if y is not None:
            self.y_in = y
            self.first_y_ns = self.first_y_ns or time.monotonic_ns()
        q, qd = device.read()
        hand_fresh = hand_due(p, k) and self._hand_target(t, q)
        before = self.ms.feedback
        self.ms, out = master_tick(
            p, self.ms, k, q, qd, hand_fresh, self.target, y is not None, self.y_in
        )
        ms = self.ms
        device.apply_force(out.tau_N)
        # After a stall the virtual device catches up with the clock (a real one would have
        # moved meanwhile); capped so that a long stall is not replayed in a burst.
        for _ in range(1 + min(skipped, MAX_CATCH_UP)):
            device.advance(p.dt_s, out.hand_N)
        if out.feedback_changed and Feedback.STALE in (ms.feedback, before):
            was, now = Feedback(before).name.lower(), Feedback(ms.feedback).name.lower()
            self.watchdog_log(f"master: feedback {was} -> {now} at t = {t:.2f} s")
        if out.hand_due and self.cmds.recording is not None:
            self.cmds.recording.append((t, ms.hand_m))
        if out.q_due:
            now_ns = time.monotonic_ns()
            io.rtt.sent(io.q.put_vec3(Kind.MASTER_Q, q, now_ns), now_ns)
            self.first_q_ns = self.first_q_ns or now_ns
        if self.state_due.due(k):
            ybar = method_set_position(self.params.passivity, ms.passivity)
            ledger = _finite_or_zero(method_ledger(self.params.passivity, ms.passivity))
            fast = MasterState(
                t, q, ms.hand_m, out.tau_N, out.hand_N, ybar, ledger,
                Feedback(ms.feedback),
            )  # fmt: skip
            io.state.put_json(to_json(fast))
        if self.control_due.due(k):
            cmd = io.newest_command()
            if cmd is not None:
                start = isinstance(cmd, StartRecording)
                self.cmds.act(cmd, io.channel_in_force() if start else None)
                self.params = self.cmds.params
            self.cmds.take_file_results(t)
        if self.reach_due.due(k):
            self._check_reach(t)
        if self.status_due.due(k):
            self.cmds.refresh_list(t)
            io.status.put_json(to_json(self.status(t, sched)))

    def _check_reach(self, t: float) -> None:
        """Say in one line when none of this master's q(k) has reached the slave (no echo of
        them) for the feedback watchdog's time, and when they do again. A master given
        another role's credential or certificate runs, and even hears y(k), while the hub
        drops everything it publishes: only the echoes tell. The clock starts with the first
        y(k) as well as the first q(k), so that a slave still starting up is no alarm."""
        if not (self.first_q_ns and self.first_y_ns):
            return  # no slave to echo yet: the feedback watchdog's business
        heard_ns = max(self.first_q_ns, self.first_y_ns, self.io.rtt.ours_ns)
        silent_s = (time.monotonic_ns() - heard_ns) * 1e-9
        unheard = silent_s > self.params.feedback_stale_after_s
        if unheard and not self.unheard:
            never = self.io.rtt.ours_ns == 0
            self.watchdog_log(
                f"master: {'none' if never else 'no more'} of this master's q(k) "
                f"{'has' if never else 'have'} reached the slave for {silent_s:.1f} s "
                f"(no echo) at t = {t:.2f} s, though y(k) arrive: does the hub take this "
                "master's credential or certificate as the master role?"
            )
        elif self.unheard and not unheard:
            self.watchdog_log(f"master: q(k) reach the slave again at t = {t:.2f} s")
        self.unheard = unheard

    def _hand_target(self, t: float, q: Vec3) -> bool:
        """Take this hand tick's target (a replay's, or the browser's); False if none is new."""
        cmds = self.cmds
        if cmds.replay is not None and cmds.replay.done and self.cfg.device != "replay":
            cmds.replay = None  # a replay started from the UI ended: the browser's hand again
        if cmds.replay is not None:
            self.target = cmds.replay.hand_target(OperatorView(t, ZERO, ZERO, q, ZERO))
            return True
        hand = self.io.newest_hand()
        if hand is None:
            return False
        self.target = hand
        return True

    def status(self, t: float, sched: PeriodicScheduler, final: bool = False) -> MasterStatus:
        io = self.io
        return _status(
            self.cfg, self.device, sched, self.ms, self.cmds, io.rtt, t, final,
            y_slot=io.y_slot, hand_slot=io.hand_slot, ctl_slot=io.ctl_slot, hand_rx=io.hand_rx,
        )  # fmt: skip


def run_master(
    cfg: MasterNodeConfig, transport: TransportConfig, stop: threading.Event, log: Log = print
) -> MasterStatus:
    """Run until `stop` is set (or the duration / replay ends); returns the final status.

    Each tick: take the newest y(k) and hand target, read the device, `master_tick`, apply
    its force, publish what it says is due (`_MasterLoop.tick`). Everything else is I/O.
    """
    device = make_device(cfg)
    duration = cfg.duration_s
    if cfg.device == "replay" and cfg.replay and duration is None:
        duration = ReplayOperator(cfg.replay).duration_s + 1.0
    rate_hz = 1.0 / cfg.params.dt_s
    # The device first, the network next, forces last: opening leaves forces off and the
    # brakes on, so a missing SDK, no device or an uncalibrated one is said in milliseconds
    # rather than after seconds of waiting for a hub; a device armed before a session that
    # may fail to open, or wait for its hub, would sit armed with nobody ticking.
    device.open()  # forces off until arm(), just before the first tick
    session: zenoh.Session | None = None
    try:
        session = open_session(transport)
        io = _MasterIO(session, transport.keys, cfg)
        sched = PeriodicScheduler(
            SchedulerParams(rate_hz=rate_hz, spin_s=cfg.spin_s, timer_slack_ns=TIMER_SLACK_NS)
        )
        if cfg.realtime:
            log(f"master: real-time: {apply_realtime_on(-1, 80).line()}")
        loop = _MasterLoop(cfg, device, io, rate_hz, log)
        sched.start()
        device.arm()
        k = 0
        while not stop.is_set():
            tick = sched.wait()
            k = tick.k
            if duration is not None and k * cfg.params.dt_s >= duration:
                break
            loop.tick(k, tick.skipped, sched)
        loop.cmds.close()
        status = loop.status(k * cfg.params.dt_s, sched, final=True)
        io.status.put_json(to_json(status))
        io.close()
        return status
    finally:
        # Forces off, brakes on, device closed (close never raises); then the session.
        problem = device.close()
        if problem:
            log(f"master: {problem}")
        if session is not None:
            session.close()


@dataclass(frozen=True, slots=True)
class _Saved:
    name: str | None  # the recording's name (None: it could not be written)


@dataclass(frozen=True, slots=True)
class _Loaded:
    name: str
    rows: tuple[tuple[float, Vec3], ...]  # (t, hand target) from 0 s


@dataclass(frozen=True, slots=True)
class _Listed:
    names: list[str]


@dataclass(frozen=True, slots=True)
class _Refused:
    reason: str


_FileResult = _Saved | _Loaded | _Listed | _Refused


class _RecordingFiles:
    """Saving, loading and listing recordings on a thread of their own.

    A recording of an hour is about a million rows: formatting or parsing it takes seconds,
    which inside the 2 kHz loop would stall it (and starve the stylus of forces). The loop
    hands work over here and takes the results at its next control tick.
    """

    def __init__(self, cfg: MasterNodeConfig, log: Log) -> None:
        self._cfg = cfg
        self._log = log
        self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="recordings")
        self._pending: list[Future[_FileResult]] = []

    def save(
        self, samples: list[tuple[float, Vec3]], meta: dict[str, JSON], started_s: float
    ) -> None:
        """Queue saving `samples`, `meta` over the configured meta (the channel in force),
        named by `started_s` (time.time() at the recording's start)."""
        self._pending.append(self._pool.submit(self._save, samples, meta, started_s))

    def load(self, name: str) -> bool:
        """Queue loading `name`; False while other file work is pending."""
        if self._pending:
            return False
        self._pending.append(self._pool.submit(self._load, name))
        return True

    def relist(self) -> None:
        if not self._pending:
            self._pending.append(self._pool.submit(self._list))

    def results(self) -> list[_FileResult]:
        done = [f for f in self._pending if f.done()]
        self._pending = [f for f in self._pending if not f.done()]
        return [f.result() for f in done]

    def close(self) -> None:
        """Finish what was asked (a recording being saved is not lost)."""
        self._pool.shutdown(wait=True)

    def _save(
        self, samples: list[tuple[float, Vec3]], meta: dict[str, JSON], started_s: float
    ) -> _FileResult:
        path = _save(self._cfg, samples, self._log, meta, started_s)
        return _Saved(None if path is None else path.name)

    def _load(self, name: str) -> _FileResult:
        try:
            path = resolve_recording(self._cfg.recordings_dir, name)
            return _Loaded(path.name, read_recording_file(path)[1])
        except ValueError as exc:
            return _Refused(f"replay: {exc}")

    def _list(self) -> _FileResult:
        return _Listed(_list_recordings(self._cfg.recordings_dir))


def _list_recordings(directory: Path) -> list[str]:
    try:
        return list_recordings(directory, limit=50)
    except OSError:
        return []


def _save(
    cfg: MasterNodeConfig,
    samples: list[tuple[float, Vec3]],
    log: Log,
    extra: dict[str, JSON],
    started_s: float,
) -> Path | None:
    meta: dict[str, JSON] = {
        "operator_hz": 1.0 / (cfg.params.dt_s * cfg.params.hand_every),
        **cfg.record_meta,
        **extra,
    }
    # Recordings start at 0 s, whenever they were started, so that they replay as written.
    t0 = samples[0][0] if samples else 0.0
    rows = [(t - t0, h) for t, h in samples]
    try:
        path = write_new_recording(cfg.recordings_dir, meta, rows, started_s)
    except OSError as exc:
        why = exc.strerror or str(exc)
        log(f"master: cannot write a recording in {cfg.recordings_dir}: {why}")
        return None
    log(f"master: recorded {len(rows)} hand targets to {path}")
    return path


def _finite_or_zero(x: float) -> float:
    """A ledger for a status (finite numbers only): 0 for a method without one (none)."""
    return x if math.isfinite(x) else 0.0


def _status(
    cfg: MasterNodeConfig,
    device: HapticDevice,
    sched: PeriodicScheduler,
    ms: MasterTickState,
    cmds: _Commands,
    rtt: RoundTrip,
    t: float,
    final: bool,
    *,
    y_slot: Latest[Sample],
    hand_slot: Latest[Sample],
    ctl_slot: Latest[Message[MasterCommand]],
    hand_rx: LatestReceiver,
) -> MasterStatus:
    rx = y_slot.stats()
    mon = ms.mon
    c = cmds.params.laws.coupling
    return MasterStatus(
        t_s=t,
        device=device.name if cfg.device != "replay" else "replay",
        timing=sched.timing(),
        feedback=Feedback(ms.feedback),
        y_age_s=None if ms.y_t_s == -math.inf else t - ms.y_t_s,
        energy_J=_finite_or_zero(method_ledger(cmds.params.passivity, ms.passivity)),
        reservoir_min_J=_finite_or_zero(mon.reservoir_min_J),
        operator_energy_J=mon.hand_work_J,
        operator_energy_min_J=mon.hand_work_min_J,
        max_force_N=mon.max_force_N,
        hand_clamped=mon.hand_clamped,
        force_limited=mon.limited_ticks,
        force_shortfall_J=mon.shortfall_J,
        feedback_stale_s=optional(mon.stale_at_s),
        feedback_resume_s=optional(mon.fresh_at_s),
        receptions=mon.y_taken,
        modulated=method_activity(cmds.params.passivity, ms.passivity),
        q_sent=mon.q_sent,
        y_received=0 if rx is None else rx.accepted,
        y_unique=0 if rx is None else rx.unique,
        hand_received=hand_rx.accepted,
        rejects={
            "y": y_slot.reject_counts(),
            "hand": hand_slot.reject_counts(),
            "control": ctl_slot.rejects.as_dict(),
            "echo": rtt.rejects.as_dict(),
        },
        refused=cmds.refused.latest,
        refusals=cmds.refused.count,
        gains={"K": c.K[0], "K1": c.K1[0], "B": c.B[0]},
        gain_limits=dict(GAIN_BOUNDS),
        recording=cmds.record_name if cmds.recording is not None else None,
        recordings=tuple(cmds.recordings),
        replay_done=None if cmds.replay is None else cmds.replay.done,
        round_trip=rtt.summary(),
        final=final,
    )


def main_entry(cfg: MasterNodeConfig, transport: TransportConfig) -> int:
    """Run as a process: SIGINT/SIGTERM stop it cleanly; errors are one line."""
    return run_process(
        "master",
        lambda stop, log: run_master(cfg, transport, stop, log),
        (DeviceError, TransportError, ValueError),
    )


def add_node_args(p: argparse.ArgumentParser) -> None:
    """Runtime options of the master process (gains come from the caller)."""
    from channel.transport import add_transport_args

    kinds = device_kinds()
    p.add_argument(
        "--device",
        choices=device_choices(),
        default="stylus",
        help="; ".join(f"{k.name}: {k.summary}" for k in kinds.values())
        + "; replay: the hand targets of --replay FILE",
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
    p.add_argument(
        "--recordings",
        type=Path,
        default=Path("recordings"),
        metavar="DIR",
        help="the only directory recordings are written to and replayed from (default "
        "./recordings)",
    )
    p.add_argument(
        "--feedback-stale-after",
        type=float,
        default=FEEDBACK_STALE_AFTER_S,
        metavar="S",
        help="no fresh y for S seconds: tell the operator the feedback is stale (default "
        f"{FEEDBACK_STALE_AFTER_S:g})",
    )
    add_loop_args(p)
    add_transport_args(p)


def node_config_from_args(
    args: argparse.Namespace, params: MasterTickParams, **extra: Any
) -> MasterNodeConfig:
    """MasterNodeConfig from `add_node_args` options; ValueError (one line) if bad."""
    from sessions.operator_csv import read_recording_file

    device = "replay" if args.replay is not None else args.device
    replay = None
    if device == "replay":
        if args.replay is None:
            raise ValueError("--device replay needs --replay FILE")
        replay = read_recording_file(args.replay)[1]
    try:
        stale = check_watchdog(args.feedback_stale_after)
    except ValueError as exc:
        raise ValueError(f"--feedback-stale-after: {exc}") from None
    return MasterNodeConfig(
        params=params._replace(feedback_stale_after_s=stale),
        device=device,
        replay=replay,
        via_relay=not args.direct,
        realtime=args.rt,
        duration_s=args.duration,
        recordings_dir=args.recordings,
        spin_s=SPIN_S if args.spin_us is None else spin_window_s(args.spin_us, params.dt_s),
        **extra,
    )
