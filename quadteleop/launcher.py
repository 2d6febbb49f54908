"""`quadteleop run`: start channel relay, slave, master and web UI, supervise, stop cleanly.

Checks every option and port before any child starts, gives the children per-setup credentials,
stops them all when one exits or on Ctrl-C, and runs `--headless --replay` with the
virtual-time metrics. Usage: README.md, "Real time over zenoh"; design: docs/design.md,
"The launcher".
"""

from __future__ import annotations

import ctypes
import ctypes.util
import dataclasses
import functools
import math
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import zenoh

from channel.control import (
    ChannelStats,
    MasterState,
    MasterStatus,
    SlaveStatus,
    nan_if_none,
    record_decoder,
)
from channel.keys import check_prefix
from channel.security import Role, Security, create_credentials, read_credentials
from channel.transport import (
    TransportConfig,
    TransportError,
    bind_problem,
    close_session,
    open_session,
    subscribe_latest,
)
from channel.wire import Rejects, decode_vehicle_state
from link.profiles import load_profile
from master.tick import MasterMonitors
from quadteleop.compose import build_task_monitor
from quadteleop.jsonsafe import dumps as json_dumps
from quadteleop.metrics import LinkCounts, teleop_metrics, vehicles_on_their_pads
from quadteleop.replay_verdict import replay_verdict
from sessions.mcap import SessionRecorder
from slave.tick import SlaveMonitors
from webui.fleet import Fleet
from world.scenario import Scenario

GRACE_S = 1.5  # SIGINT, then SIGKILL after this long


@dataclass
class Child:
    name: str
    argv: list[str]
    proc: subprocess.Popen[bytes] | None = None  # set once started


@dataclass
class RunOptions:
    scenario_arg: str  # name or path, passed on to the children
    scenario: Scenario
    channel: str  # profile name or path
    seed: int = 0
    zenoh_port: int = 7448
    ui_host: str = "127.0.0.1"
    ui_port: int = 8080
    headless: bool = False
    replay: Path | None = None  # the operator's CSV recording, as the master replays it
    replay_length_s: float = math.nan  # its last sample's time (the progress's end)
    device: str = "stylus"
    realtime: bool = False
    prefix: str = "quadteleop/default"
    recordings: Path = Path("recordings")  # the master's recordings directory
    credentials: Path | None = None  # an existing credentials file (default: a new one)
    allow_origins: tuple[str, ...] = ()  # extra web origins the UI accepts
    record_mcap: Path | None = None  # record the session's every stream into this new file
    extra: dict[str, object] = field(default_factory=dict)


class LaunchError(ValueError):
    """An option or the machine refuses the setup; one line, before any child starts."""


def check_options(opt: RunOptions) -> None:
    """Refuse bad ports, host or prefix, and ports already taken, before anything starts."""
    for name, port in (("--port", opt.ui_port), ("--zenoh-port", opt.zenoh_port)):
        if not 1 <= port <= 65535:
            raise LaunchError(f"{name} must be in 1..65535, got {port}")
    if opt.ui_port == opt.zenoh_port:
        raise LaunchError(f"--port and --zenoh-port are both {opt.ui_port}")
    try:
        check_prefix(opt.prefix)
    except ValueError as exc:
        raise LaunchError(f"--prefix: {exc}") from None
    if opt.credentials is not None:
        try:
            creds = read_credentials(opt.credentials)
        except ValueError as exc:
            raise LaunchError(f"--auth: {exc}") from None
        missing = [str(r) for r in Role if r not in creds]
        if missing:
            raise LaunchError(
                f"--auth {opt.credentials}: no credentials for {', '.join(missing)} "
                "(every role of the setup needs its own)"
            )
    try:
        load_profile(opt.channel)
    except ValueError as exc:
        raise LaunchError(f"--channel: {exc}") from None
    if opt.allow_origins:
        from webui.guard import parse_origin

        for origin in opt.allow_origins:
            if parse_origin(origin) is None:
                raise LaunchError(
                    f"--allow-origin {origin!r:.80}: expected http(s)://host[:port], no path"
                )
    if opt.device == "omega3" and opt.replay is None:
        # The master would say it in one line, but only once the others were up, and `run`
        # would report a child that failed: an SDK that cannot load is an option refused.
        from master.devices import DeviceError
        from master.omega3 import load_sdk

        try:
            load_sdk()
        except DeviceError as exc:
            raise LaunchError(str(exc)) from None  # ("omega3: ...", one line)
    rec = opt.recordings
    if rec.exists() and (rec.is_symlink() or not rec.is_dir()):
        raise LaunchError(f"--recordings {rec}: not a directory")
    if opt.record_mcap is not None:
        check_new_file(opt.record_mcap, "--record-mcap")
    _check_free("127.0.0.1", opt.zenoh_port, "--zenoh-port", "another setup or zenoh router?")
    if not opt.headless:
        _check_free(opt.ui_host, opt.ui_port, "--port", "another web UI running?")


def check_new_file(path: Path, option: str) -> None:
    """A file to create: its directory exists, the file does not (never overwritten)."""
    if path.exists() or path.is_symlink():
        raise LaunchError(f"{option} {path}: already exists (a recording is never overwritten)")
    if not path.parent.is_dir():
        raise LaunchError(f"{option} {path}: no directory {path.parent}")


def _check_free(host: str, port: int, option: str, hint: str) -> None:
    problem = bind_problem(host, port)
    if problem is None:
        return
    kind, why = problem
    if kind == "host":
        raise LaunchError(f"--host {host!r}: cannot listen there ({why})")
    why = f"is already in use ({hint})" if kind == "in use" else f"cannot be listened on ({why})"
    raise LaunchError(f"{option} {port}: {host}:{port} {why}")


_PR_SET_PDEATHSIG = 1


def _die_with_parent(parent_pid: int) -> Callable[[], None]:
    """A preexec_fn: SIGTERM this child when the launcher dies, however it dies."""
    libc_name = ctypes.util.find_library("c")
    libc = ctypes.CDLL(libc_name, use_errno=True) if libc_name else None

    def preexec() -> None:
        if libc is not None:
            libc.prctl(_PR_SET_PDEATHSIG, signal.SIGTERM, 0, 0, 0)
        if os.getppid() != parent_pid:  # the parent died before prctl: nobody will ask
            os._exit(1)

    return preexec


def _python() -> list[str]:
    return [sys.executable, "-m", "quadteleop"]


def children(opt: RunOptions, credentials: Path) -> list[Child]:
    endpoint = f"tcp/127.0.0.1:{opt.zenoh_port}"
    common = ["--scenario", opt.scenario_arg, "--prefix", opt.prefix, "--auth", str(credentials)]
    rt = ["--rt"] if opt.realtime else []
    kids = [
        Child(
            "channel",
            [
                *_python(),
                "channel",
                *common,
                "--channel",
                opt.channel,
                "--seed",
                str(opt.seed),
                "--listen",
                endpoint,
            ],
        ),
        # Only the master gets real-time scheduling: on two cores a second real-time
        # spinner would starve the relay.
        Child("slave", [*_python(), "slave", *common, "--connect", endpoint]),
    ]
    master = [
        *_python(),
        "master",
        *common,
        "--connect",
        endpoint,
        "--channel",
        opt.channel,
        "--seed",
        str(opt.seed),
        *rt,
        "--recordings",
        str(opt.recordings),
    ]
    if opt.replay is not None:
        master += ["--replay", str(opt.replay)]
    else:
        master += ["--device", opt.device]
    kids.append(Child("master", master))
    if not opt.headless:
        kids.append(
            Child(
                "webui",
                [
                    *_python(),
                    "webui",
                    *common,
                    "--connect",
                    endpoint,
                    "--host",
                    opt.ui_host,
                    "--port",
                    str(opt.ui_port),
                    "--recordings",
                    str(opt.recordings),
                    *[a for o in opt.allow_origins for a in ("--allow-origin", o)],
                ],
            )
        )
    return kids


class Supervisor:
    """Starts the children in order, watches them, and stops them all."""

    def __init__(
        self, kids: list[Child], log: Callable[[str], None] = print, note: Path | None = None
    ) -> None:
        self.kids = kids
        self.log = log
        self.failed: str | None = None
        self.note = note  # where `stop` says why, for the web UI to show (webui.options)

    def start(self, ready_file: Path | None = None, stop: threading.Event | None = None) -> None:
        """Start the children in order; with `ready_file`, the first (the hub) must say it
        listens (by creating that file) before the others start."""
        env = {**os.environ, "PYTHONUNBUFFERED": "1"}
        if self.note is not None:
            from webui.options import STOP_NOTE_ENV

            env[STOP_NOTE_ENV] = str(self.note)
        preexec = _die_with_parent(os.getpid())
        for i, kid in enumerate(self.kids):
            # Children ignore the terminal's Ctrl-C: the supervisor forwards it, in order.
            kid_env = env if i or ready_file is None else {**env, READY_ENV: str(ready_file)}
            kid.proc = subprocess.Popen(
                kid.argv, env=kid_env, start_new_session=True, preexec_fn=preexec
            )
            if i == 0 and ready_file is not None and not _wait_for_hub(kid, ready_file, stop):
                return  # the hub exited (e.g. its port was taken): poll() reports it

    def poll(self) -> str | None:
        """The first child that has exited, as a message; None while all run."""
        for kid in self.kids:
            if kid.proc is not None and kid.proc.poll() is not None:
                return f"{kid.name} exited with code {kid.proc.returncode}"
        return None

    def stop(self, reason: str | None = None) -> None:
        """Stop every child; `reason` (one line) first goes to the note, for the page."""
        if reason is not None and self.note is not None:
            try:
                self.note.write_text(reason + "\n", encoding="utf-8")
            except OSError:
                pass  # the page then says only that the UI stopped
        alive = [(k, k.proc) for k in self.kids if k.proc is not None and k.proc.poll() is None]
        for _, proc in reversed(alive):
            proc.send_signal(signal.SIGINT)
        deadline = time.monotonic() + GRACE_S
        for kid, proc in alive:
            try:
                proc.wait(timeout=max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                self.log(f"quadteleop: {kid.name} did not stop in {GRACE_S} s: killed")
                proc.kill()
                proc.wait()


HUB_WAIT_S = 20.0  # the hub has this long to listen
READY_ENV = "QUADTELEOP_READY_FILE"  # the hub creates this file once it listens


def _wait_for_hub(kid: Child, ready: Path, stop: threading.Event | None) -> bool:
    """Wait until the hub `kid` listens (True) or exits (False); LaunchError on timeout.

    Between the launcher's check that the port is free and the hub's bind, another program
    could take the port and pose as the hub (user/password authenticates the clients to the
    hub, not the hub to them). The hub says it listens only once zenoh itself has bound the
    port, which it cannot while another program holds it (it then exits with one line): so
    the others start only once the listener is the hub's.
    """
    assert kid.proc is not None
    deadline = time.monotonic() + HUB_WAIT_S
    while time.monotonic() < deadline and not (stop is not None and stop.is_set()):
        if ready.exists():
            return True
        if kid.proc.poll() is not None:
            return False
        time.sleep(0.02)
    if stop is not None and stop.is_set():
        return False
    raise LaunchError(f"the {kid.name} did not listen in {HUB_WAIT_S:g} s")


class Observer:
    """Listens to the setup's statuses and vehicle state; judges the task from the vehicle."""

    def __init__(self, scn: Scenario, transport: TransportConfig) -> None:
        """`transport` joins as the read-only monitor role."""
        self.session = open_session(transport)
        k = transport.keys
        self.monitor = build_task_monitor(scn)
        self.rejects = Rejects()
        self.lock = threading.Lock()
        self.master_start_ns: int | None = None
        self.done_at_s: float | None = None
        self.master = subscribe_latest(
            self.session, k.master_status, record_decoder((MasterStatus,))
        )
        self.slave = subscribe_latest(self.session, k.slave_status, record_decoder((SlaveStatus,)))
        self.channel = subscribe_latest(
            self.session, k.channel_stats, record_decoder((ChannelStats,))
        )
        self.master_state = subscribe_latest(
            self.session, k.master_state, record_decoder((MasterState,))
        )
        # A group is scored by its centre, as in virtual time: each vehicles[0] state with
        # the newest of every other vehicle's (published on the same tick)
        self.fleet = Fleet(len(scn.fleet))
        self.state_subs = [
            self.session.declare_subscriber(
                k.slave_state if i == 0 else k.vehicle_state(i),
                functools.partial(self._on_state, i),
            )
            for i in range(len(scn.fleet))
        ]

    def _on_state(self, i: int, sample: zenoh.Sample) -> None:
        msg = decode_vehicle_state(sample.payload.to_bytes(), self.rejects)
        ms = self.master_state.get()
        if msg is None or ms is None:
            return
        with self.lock:
            self.fleet.put(i, msg.body)
            centre = self.fleet.centre()
            if i != 0 or centre is None:
                return
            if self.master_start_ns is None:
                self.master_start_ns = ms.send_time_ns - int(ms.body.t_s * 1e9)
            t = (msg.send_time_ns - self.master_start_ns) * 1e-9
            self.monitor.score(t, *centre)
            if self.done_at_s is None and self.monitor.done:
                self.done_at_s = t

    def on_their_pads(self, scn: Scenario) -> int:
        """How many of a group's vehicles rest on their own pads (their newest states)."""
        with self.lock:
            positions = [None if s is None else s.p_world_m for s in self.fleet.states]
        return vehicles_on_their_pads(scn, positions)

    def close(self) -> None:
        self.session.close()


def headless_metrics(obs: Observer, opt: RunOptions, wall_s: float) -> dict[str, object]:
    """The run's figures from the processes' final statuses, defined as in virtual time
    (`quadteleop.metrics.teleop_metrics`); the delays are the relay's."""
    m = obs.master.get()
    s = obs.slave.get()
    c = obs.channel.get()
    links = () if c is None else (c.body.q, c.body.y)

    def both(key: str, how: Callable[[list[float]], float]) -> float:
        vals = [v for d in links if isinstance(v := getattr(d, key), float)]
        return how(vals) if vals else math.nan

    with obs.lock:
        done = obs.done_at_s
        events = [(e.t_s, e.label) for e in obs.monitor.events]
    shared: dict[str, object] = {}
    if m is not None and s is not None:
        mb, sb = m.body, s.body
        shared = dict(
            teleop_metrics(
                master_monitors(mb),
                slave_monitors(sb),
                LinkCounts(mb.q_sent, sb.q_unique, sb.y_sent, mb.y_unique),
                reservoir_final_J=mb.energy_J,
                receptions=mb.receptions,
                modulated=mb.modulated,
                mass_estimate_kg=sb.mass_estimate_kg,
                method=opt.scenario.master.method,
            )
        )
    if m is not None and s is not None and c is not None:
        # Event times on the link's clock, as in virtual time (t = 0 when the relay started
        # forwarding: its outages' origin); one machine's monotonic clock relates the clocks.
        link_origin_ns = c.send_time_ns - c.body.link_time_s * 1e9
        for msg, keys in (
            (s, ("failsafe_hover_s", "failsafe_land_s", "failsafe_resume_s")),
            (m, ("feedback_stale_s", "feedback_resume_s")),
        ):
            offset = (msg.send_time_ns - msg.body.t_s * 1e9 - link_origin_ns) * 1e-9
            for key in keys:
                t = shared.get(key)
                if isinstance(t, float):
                    shared[key] = t + offset
    scn = opt.scenario
    group: dict[str, object] = {}
    if scn.vehicles:
        on_pads = obs.on_their_pads(scn)
        group = {
            "vehicles_on_their_pads": on_pads,
            "vehicles": len(scn.vehicles),
            "vehicle_distance_min_m": None if s is None else s.body.vehicle_distance_min_m,
            "formation_error_rms_m": None if s is None else s.body.formation_error_rms_m,
        }
        # a group's task lands each vehicle on its own pad, not only the formation's centre
        if on_pads < sum(1 for v in scn.vehicles if v.pad):
            done = None
    return {
        "scenario": scn.name,
        "channel": opt.channel if c is None else c.body.profile_name,
        "seed": opt.seed,
        "mode": "real-time",
        "task_completed": done is not None,
        "task_time_s": done,
        "goals_reached": len(events),
        **shared,
        **group,
        "delay_mean_ms": both("delay_mean_ms", lambda v: sum(v) / len(v)),
        "delay_std_ms": both("delay_std_ms", max),
        "delay_min_ms": both("delay_min_ms", min),
        "delay_max_ms": both("delay_max_ms", max),
        "master_timing": None if m is None else dataclasses.asdict(m.body.timing),
        "slave_timing": None if s is None else dataclasses.asdict(s.body.timing),
        "sim_time_s": math.nan if m is None else m.body.t_s,
        "wall_time_s": wall_s,
        "events": events,
    }


def master_monitors(st: MasterStatus) -> MasterMonitors:
    """The master tick's monitors as its status carries them."""
    return MasterMonitors(
        st.reservoir_min_J,
        st.operator_energy_J,
        st.operator_energy_min_J,
        st.max_force_N,
        st.q_sent,
        st.receptions,
        st.hand_clamped,
        st.force_limited,
        nan_if_none(st.feedback_stale_s),
        nan_if_none(st.feedback_resume_s),
        st.force_shortfall_J,
        math.nan,  # (the status does not carry the force jumps nor the ticks)
        0,
    )


def slave_monitors(st: SlaveStatus) -> SlaveMonitors:
    """The slave tick's monitors as its status carries them (the RMS as one tick's sum)."""
    rms = st.rms_tracking_error_m

    return SlaveMonitors(
        0.0 if rms is None else rms * rms,
        0 if rms is None else 1,
        math.inf if st.min_clearance_m is None else st.min_clearance_m,
        st.q_clamped,
        st.y_sent,
        nan_if_none(st.failsafe_hover_s),
        nan_if_none(st.failsafe_land_s),
        nan_if_none(st.failsafe_resume_s),
    )


def _log_stderr(line: str) -> None:
    print(line, file=sys.stderr, flush=True)


def run(opt: RunOptions, log: Callable[[str], None] = _log_stderr) -> int:
    """Run the setup until Ctrl-C (interactive) or the replay's end (headless).

    Raises LaunchError (one line) for a bad option or a taken port, before any child starts.
    """
    check_options(opt)
    private = Path(tempfile.mkdtemp(prefix="quadteleop-auth-"))  # mode 0700
    try:
        credentials = opt.credentials or create_credentials(private)
        return _run(opt, credentials, private, log)
    finally:
        shutil.rmtree(private, ignore_errors=True)


class _ReplayProgress:
    """A headless replay's progress on stderr, every PROGRESS_S: the master's time against the
    recording's length, the goals the vehicle reached, its altitude."""

    def __init__(self, opt: RunOptions, obs: Observer, log: Callable[[str], None]) -> None:
        self.obs, self.log = obs, log
        self.length_s = opt.replay_length_s
        self.next_s = time.monotonic() + PROGRESS_S

    def tick(self) -> None:
        now = time.monotonic()
        if now < self.next_s:
            return
        self.next_s = now + PROGRESS_S
        master = self.obs.master.get()
        if master is None:
            self.log("quadteleop: replay: waiting for the master")
            return
        t = master.body.t_s
        with self.obs.lock:
            reached = len(self.obs.monitor.events)
            goals = len(self.obs.monitor.goals)
        of = "" if math.isnan(self.length_s) else f" of {self.length_s:.0f} s"
        t = min(t, self.length_s)  # (the master holds the last target a little longer)
        self.log(f"quadteleop: replay: {t:.0f} s{of}, {reached} of {goals} goals reached")


PROGRESS_S = 5.0  # a headless replay's progress line, every this long, s


def _run(opt: RunOptions, credentials: Path, private: Path, log: Callable[[str], None]) -> int:
    kids = children(opt, credentials)
    sup = Supervisor(kids, log, note=private / "stop-note")
    reason = "quadteleop run was stopped (Ctrl-C or SIGTERM)"
    stop = threading.Event()
    previous = signal.signal(signal.SIGINT, lambda *_: stop.set())
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    obs: Observer | None = None
    recorder: tuple[zenoh.Session, SessionRecorder] | None = None
    status = 0
    t0 = time.monotonic()
    try:
        sup.start(ready_file=private / "hub-ready", stop=stop)
        if opt.headless:
            try:
                obs = Observer(opt.scenario, _monitor_transport(opt, credentials))
            except TransportError as exc:
                raise LaunchError(f"the headless monitor cannot join the setup: {exc}") from None
        if opt.record_mcap is not None:
            transport = _monitor_transport(opt, credentials)
            recorder = start_recorder(
                transport, opt.record_mcap, opt.scenario, "quadteleop run", "--record-mcap "
            )
            log(f"quadteleop: recording every stream into {opt.record_mcap}")
        progress = _ReplayProgress(opt, obs, log) if obs is not None else None
        while not stop.wait(0.1):
            if progress is not None:
                progress.tick()
            exited = sup.poll()
            if exited is not None:
                master = next(k for k in kids if k.name == "master")
                # poll() names the master only once it has started (and exited).
                if opt.headless and exited.startswith("master"):
                    assert master.proc is not None
                    if master.proc.poll() == 0:
                        break  # the replay is over
                log(f"quadteleop: {exited}; stopping the others")
                reason = f"{exited}"
                status = 1
                break
        if obs is not None:
            # The master's last status ("final") is published just before it exits.
            obs.master.wait_for(lambda m: m.body.final, timeout_s=2.0)
            obs.slave.wait(timeout_s=1.0, newer_than=obs.slave.version)
            metrics = headless_metrics(obs, opt, time.monotonic() - t0)
            print(json_dumps(metrics))
            if status == 0 and not stop.is_set():  # the replay ran to its end: does it stand?
                verdict = replay_verdict(metrics, len(obs.monitor.goals))
                log(f"quadteleop: {verdict.line}")
                status = verdict.status
    finally:
        try:
            if recorder is not None:
                close_recorder(*recorder, log)
        finally:
            sup.stop(reason)
        if obs is not None:
            obs.close()
        signal.signal(signal.SIGINT, previous)
    return status


def _monitor_transport(opt: RunOptions, credentials: Path) -> TransportConfig:
    """The setup's hub, joined as the read-only monitor (the judge, the recorder)."""
    return TransportConfig(
        connect=(f"tcp/127.0.0.1:{opt.zenoh_port}",),
        prefix=opt.prefix,
        security=Security(Role.MONITOR, credentials=credentials),
    )


def close_recorder(
    session: zenoh.Session, rec: SessionRecorder, log: Callable[[str], None]
) -> None:
    """Finish the recording and say what it holds (and what it dropped or why it stopped)."""
    rec.close()
    close_session(session)
    log(f"quadteleop: {recorder_summary(rec)}")
    if rec.failed is not None:
        log(f"quadteleop: the recording is incomplete: {rec.failed}")


def recorder_summary(rec: SessionRecorder) -> str:
    """One line: the messages written into the file, and those not, by cause."""
    c = rec.counts
    dropped = [
        f"{n} {why}"
        for n, why in (
            (c.rejected, "refused by the decoder"),
            (c.over_rate, "over their key's rate"),
            (c.overflow, "dropped with the writer behind"),
            (c.over_limit, "past the file's message limit"),
        )
        if n
    ]
    heard = "" if c.heard else " (heard nothing: a wrong --prefix, or --auth?)"
    return f"recorded {c.written} messages into {rec.path}{heard}" + (
        f"; not written: {', '.join(dropped)}" if dropped else ""
    )


def start_recorder(
    transport: TransportConfig, path: Path, scn: Scenario, source: str, option: str
) -> tuple[zenoh.Session, SessionRecorder]:
    """The session recorder into the new file `path` (the command line's `option`), on a
    read-only monitor session of its own; LaunchError (one line) when either cannot be."""
    try:
        session = open_session(transport)
    except TransportError as exc:
        raise LaunchError(f"the session recorder cannot join the setup: {exc}") from None
    try:
        rec = SessionRecorder(session, transport.keys, path, scn, source=source)
    except OSError as exc:
        close_session(session)
        raise LaunchError(f"{option}{path}: {exc.strerror}") from None
    return session, rec
