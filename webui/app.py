"""The web UI process: a viser 3D scene, the browser virtual stylus, controls and live plots.

One UI loop thread owns the scene and all publishing; the UI holds no control law. Usage:
README.md, "The web UI"; design: docs/design.md, "Web UI".
"""

from __future__ import annotations

import math
import os
import threading
import time
from collections import deque
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import ParamSpec, Protocol

import numpy as np
import viser
import zenoh

from channel.control import (
    ChannelStats,
    MasterCommand,
    MasterState,
    MasterStatus,
    OperatorFailsafe,
    Replay,
    ResetVehicle,
    SetAdaptation,
    SetCoupling,
    SetEta,
    SetProfile,
    SlaveCommand,
    SlaveStatus,
    StartRecording,
    StopRecording,
    StopReplay,
    record_decoder,
    to_json,
)
from channel.keys import Keys
from channel.logs import RateLimitedLog
from channel.transport import (
    Latest,
    StreamPublisher,
    TransportConfig,
    declare_control_publisher,
    declare_teleop_publisher,
    open_session,
    subscribe_latest,
)
from channel.wire import (
    Kind,
    Message,
    VehicleState,
    decode_vehicle_state,
)
from core.modes import Failsafe
from core.vec import Vec3
from link.profiles import profile_from_dict
from master.operator import TaskOperator
from webui.answers import Asked, answer, in_force_eta, in_force_gains, refusal_count
from webui.channel_form import (
    CUSTOM,
    PRESETS,
    ProfileDict,
    form_profile,
    preset_profile,
    profile_form,
)
from webui.fleet import Fleet
from webui.guard import Admission, GuardError, resolve_token
from webui.gui import (
    PLOT_STALE_S,
    PLOT_WINDOW_S,
    PLOTS,
    Panel,
    Settled,
    finite_vec3,
    plot_scales,
    recordings_list,
)
from webui.history import ChannelWindow, History, y_range
from webui.hud import GroupReadout, flight_started, hud_markdown, task_goals
from webui.inputs import Refusals, filter_gui_updates, set_widget_value
from webui.options import DEFAULT_SCENE_HZ, STOP_NOTE_ENV, STOP_NOTE_MAX
from webui.scene import (
    CAMERAS,
    WIDE_ASPECT,
    CameraView,
    ConsoleLayout,
    Scene,
    backed_off,
    camera_view,
    console_layout,
)
from webui.serve import WebUIError, is_loopback, start_viser
from webui.status import (
    FAILSAFE_NAMES,
    Link,
    Liveness,
    details_markdown,
    plain,
    status_markdown,
    stopped_markdown,
)
from webui.stylus import BrowserStylus
from webui.world import World, world_from_dict

P = ParamSpec("P")
FOLLOW_HZ = 10.0  # the follow camera's updates per second

CONTROL_GAP_S = 0.25  # least time between two commands to the same node, s
SAFETY_MODES = {
    "land": (Failsafe.LAND, "land now"),
    "hold": (Failsafe.HOVER, "hold where it is"),
    "release": (Failsafe.NOMINAL, "fly again (released)"),
}
STOPPED_SHOWN_S = 0.5  # the "setup stopped" text is sent this long before the server stops
FRAME_AFTER_S = 1.0  # a narrow screen's view is fitted this long after its camera reports
HISTORY_HZ = 20.0  # plotted samples per second (a 300 px plot needs no more)


@dataclass(frozen=True, slots=True)
class UiOptions:
    """Rates of the UI loop."""

    loop_hz: float = 60.0  # UI loop rate: intents in, hand targets out, Hz
    scene_hz: float = DEFAULT_SCENE_HZ  # most scene updates per second (vehicle and console)
    plot_hz: float = 4.0  # plot refreshes per second
    trail_hz: float = 10.0  # trail samples (and redraws) per second
    status_hz: float = 4.0  # status panel refreshes per second
    trail_points: int = 600  # longest trail kept (at trail_hz: a minute)


class _Outbox:
    """Commands to one node, sent no closer together than CONTROL_GAP_S."""

    def __init__(self, publisher: StreamPublisher) -> None:
        self.publisher = publisher
        self.queue: deque[MasterCommand | SlaveCommand] = deque(maxlen=16)
        self.last_s = -math.inf

    def send(self, now_s: float) -> None:
        if self.queue and now_s - self.last_s >= CONTROL_GAP_S:
            self.last_s = now_s
            self.publisher.put_json(to_json(self.queue.popleft()))  # popped first: a bad one goes


@dataclass(slots=True)
class _ReplayWatch:
    """A replay the panel asked the master for, followed in its statuses."""

    name: str
    started_s: float  # when it was asked, time.monotonic() s
    goals_before: int  # goals reached before it
    refusals: int  # the master's refusals then
    running: bool = False  # the master's status has said it replays
    stopping: bool = False  # the operator asked to stop it


class RecorderCounts(Protocol):
    """What the panel shows of a recorder's counts (sessions.mcap.RecorderCounts)."""

    @property
    def written(self) -> int: ...  # messages written
    @property
    def overflow(self) -> int: ...  # messages dropped, the writer behind


class SessionRecorder(Protocol):
    """A session recorder (sessions.mcap.SessionRecorder): records until closed."""

    @property
    def path(self) -> Path: ...
    @property
    def counts(self) -> RecorderCounts: ...
    @property
    def started_s(self) -> float: ...  # time.monotonic() at its start
    @property
    def failed(self) -> str | None: ...  # why writing stopped (a full disk), if it did
    def close(self) -> RecorderCounts: ...


# Starts a session recorder on the UI's zenoh session (OSError, one line, if it cannot).
StartRecorder = Callable[[zenoh.Session, Keys], SessionRecorder]


class WebUI:
    """The UI loop's state: subscriptions, publishers, the scene and the panel."""

    def __init__(
        self,
        server: viser.ViserServer,
        session: zenoh.Session,
        keys: Keys,
        world: World,
        options: UiOptions,
        log: Callable[[str], None],
        admission: Admission | None = None,
        refusals: Refusals | None = None,
        task_monitor: Callable[[], TaskOperator] | None = None,
        record_session: StartRecorder | None = None,
    ) -> None:
        self.server = server
        self.zenoh, self.keys = session, keys
        self.record_session = record_session  # the "record session" button (None: absent)
        self.session_rec: SessionRecorder | None = None
        self.world = world
        self.task_monitor = task_monitor  # a fresh monitor of the task (None: not tracked)
        self.task = task_monitor() if task_monitor is not None else None
        self.flight_t0: float | None = None  # the flight's start (its first motion), if begun
        self.last_master: MasterState | None = None
        self.camera_mode = "fixed"  # a preset of webui.scene.CAMERAS once one is chosen
        self.framed: set[int] = set()  # browsers whose first view was fitted to their screen
        self.first_report: dict[int, float] = {}  # when a browser's camera first reported
        self.camera_t = 0.0
        self.last_link: tuple[float, float] = (math.nan, math.nan)  # q: delay ms, loss
        self.options = options
        self.log = log
        self.admission = admission
        self.refusals = refusals if refusals is not None else Refusals(log)
        self.errors = 0  # intents that raised (caught: no GUI input ends the process)
        self._error_log = RateLimitedLog(log)
        self.layout: ConsoleLayout = console_layout(world)
        server.initial_camera.position = self.layout.camera_m
        server.initial_camera.look_at = self.layout.look_at_m
        self.scene = Scene(server, world, self.layout)
        if self.task is not None:
            self.scene.show_goal_tolerances(self.task.specs)
        self.panel = Panel(server, world, self.refusals)
        self.panel.watch_handle(self.scene.handle)
        self.stylus = BrowserStylus(world.workspace_radius_m, self.layout.scale)

        self.vehicle = subscribe_latest(session, keys.slave_state, decode_vehicle_state)
        # A group's other vehicles, each on its own key; the fleet holds every newest state
        self.others = [
            subscribe_latest(session, keys.vehicle_state(k), decode_vehicle_state)
            for k in range(1, world.vehicles)
        ]
        self.other_versions = [0] * len(self.others)
        self.fleet = Fleet(world.vehicles)
        self.master_state = subscribe_latest(
            session, keys.master_state, record_decoder((MasterState,))
        )
        self.master_status = subscribe_latest(
            session, keys.master_status, record_decoder((MasterStatus,))
        )
        self.slave_status = subscribe_latest(
            session, keys.slave_status, record_decoder((SlaveStatus,))
        )
        self.channel_stats = subscribe_latest(
            session, keys.channel_stats, record_decoder((ChannelStats,))
        )
        self.hand_pub = StreamPublisher(declare_teleop_publisher(session, keys.master_hand))
        self.profile_pub = StreamPublisher(declare_control_publisher(session, keys.channel_profile))
        self.to_master = _Outbox(
            StreamPublisher(declare_control_publisher(session, keys.master_control))
        )
        self.to_slave = _Outbox(
            StreamPublisher(declare_control_publisher(session, keys.slave_control))
        )

        p = self.panel
        self.preset = Settled(p.choice("preset"))
        self.form = Settled(p.channel_form())
        self.gains = Settled((p.number("K"), p.number("K1"), p.number("B")))
        self.eta = Settled(p.number("eta"))
        self.adapt = Settled(p.flag("adapt"))
        self.replay: _ReplayWatch | None = None  # the replay asked for, until it ends
        self.asked: dict[str, Asked] = {}  # "eta", "gains": sent, awaiting the node's answer
        self.recordings: tuple[str, ...] = ()  # the master's, newest first, as last listed
        self.sent_profile: ProfileDict | None = None  # last profile sent to the relay
        self.synced_profile: ProfileDict | None = None  # last relay profile shown

        fast = int(PLOT_WINDOW_S * HISTORY_HZ)
        self.master_hist = History(4, fast)  # felt force N, E, D (N), reservoir E (J)
        self.vehicle_hist = History(2, fast)  # mass estimate (kg), tracking error (mm)
        self.channel_hist = History(4, int(PLOT_WINDOW_S * 2.0) + 4)  # delay q, y (ms); loss q, y
        self.channel_window = ChannelWindow()
        self.plot_ranges: dict[str, tuple[float, float]] = {}  # each plot's y range, as sent
        self.trail: deque[tuple[float, float, float]] = deque(
            [world.start_m], maxlen=options.trail_points
        )
        self.versions = {"vehicle": 0, "master": 0, "stats": 0, "master_status": 0}
        self.liveness = {"master": Liveness(), "slave": Liveness(), "channel": Liveness()}
        self.last_vehicle: VehicleState | None = None
        self.vehicle_recv_s = -math.inf
        self.failsafe = -1
        self.spring_shown: tuple[Vec3, Vec3] | None = None  # (q, h) last drawn as the spring
        self.drag_ends = 0
        self.due = {"scene": 0.0, "plot": 0.0, "trail": 0.0, "status": 0.0, "hist": 0.0}
        self.scene_updates = 0  # vehicle redraws so far
        self.ticks = 0
        self.loop_hz = 0.0
        self._rate_t0 = time.monotonic()
        self._rate_ticks = 0

    def run(self, stop: threading.Event) -> None:
        """The UI loop, until `stop` is set."""
        period = 1.0 / self.options.loop_hz
        deadline = time.monotonic()
        while not stop.is_set():
            now = time.monotonic()
            with self.server.atomic():
                self.tick(now)
            deadline += period
            wait = deadline - time.monotonic()
            if wait < -period:
                deadline = time.monotonic()  # far behind (a stall): do not try to catch up
            elif wait > 0.0:
                stop.wait(wait)

    def tick(self, now: float) -> None:
        """One pass: intents in, hand out, state drawn, commands paced."""
        self.ticks += 1
        self._rate_ticks += 1
        if now - self._rate_t0 >= 1.0:
            self.loop_hz = self._rate_ticks / (now - self._rate_t0)
            self._rate_t0, self._rate_ticks = now, 0
        self._guarded("the stylus inputs", self._take_intents)
        if self.server.get_clients():
            self.hand_pub.put_vec3(Kind.HAND_TARGET, self.stylus.hand_m)
        self._guarded("the panel's values", self._controls, now)
        self._guarded("a command to the master", self.to_master.send, now)
        self._guarded("a command to the slave", self.to_slave.send, now)
        self._guarded("drawing", self._draw, now)  # its input comes from the network too
        self._guarded("a new browser's view", self._frame_new_clients)
        self.refusals.show_notes()

    def show_stopped(self, reason: str | None) -> None:
        """The panel says that the setup (or this UI) stopped, and why: a page whose server
        is gone keeps showing what it last received, and read "slave up" while reconnecting."""
        text = stopped_markdown(reason)
        with self.server.atomic():
            self.panel.status.content = text
            self.panel.hud.content = text
            with self.server.gui.add_modal("The setup stopped" if reason else "The web UI stopped"):
                self.server.gui.add_markdown(text)

    def _guarded(
        self, what: str, step: Callable[P, object], *args: P.args, **kwargs: P.kwargs
    ) -> None:
        """Run one intent; an exception is counted and logged, never raised into the loop."""
        try:
            step(*args, **kwargs)
        except Exception as exc:
            self.errors += 1
            self._error_log(
                f"webui: error in {what}, ignored: {type(exc).__name__}: {exc} "
                f"({self.errors} so far)"
            )

    def _take_intents(self) -> None:
        p, st = self.panel, self.stylus
        st.spring_back = p.flag("spring_back")
        st.step_m = p.number("step_mm") * 1e-3
        pos, active, ends = p.handle_intent.take()
        if pos is not None:
            st.drag_to(pos)
        if ends != self.drag_ends:
            self.drag_ends = ends
            if not active:
                st.release()
        while p.nudges:
            action = p.nudges.popleft()
            if isinstance(action, str):  # "centre", the one nudge that is no step
                st.centre()
            else:
                st.nudge(*action)
        while p.clicks:
            self._guarded("a click", self._click, p.clicks.popleft())
        if not st.dragging:
            want = st.handle_position()
            have = finite_vec3(self.scene.handle.position)
            if have is None or max(abs(want[i] - have[i]) for i in range(3)) > 1e-6:
                self.scene.handle.position = want

    def _click(self, name: str) -> None:
        p = self.panel
        if name == "centre":
            self.stylus.centre()
        elif name == "reset":
            self.to_slave.queue.append(ResetVehicle())
            self.trail.clear()
            self.flight_t0 = None  # a new flight: the timer and the goals restart
            if self.replay is not None:
                self.replay.goals_before = 0  # (of the new monitor)
            if self.task_monitor is not None:
                self.task = self.task_monitor()
        elif name.startswith("camera:") and name[7:] in CAMERAS:
            self.camera_mode = name[7:]
            self._aim_cameras(force=True)
            p.camera_note.content = f"camera: **{self.camera_mode}**"
        elif name in SAFETY_MODES:
            mode, said = SAFETY_MODES[name]
            # First in the queue: the operator's failsafe waits for no other command.
            self.to_slave.queue.appendleft(OperatorFailsafe(mode))
            p.safety_note.content = f"asked the vehicle to **{said}**"
        elif name == "record_start":
            self.to_master.queue.append(StartRecording())
            p.recording_note.content = "asked the master to record"
        elif name == "record_stop":
            self.to_master.queue.append(StopRecording())
            p.recording_note.content = "asked the master to stop recording"
        elif name == "replay_start":
            chosen = p.choice("recording")
            if chosen in self.recordings:
                self.to_master.queue.append(Replay(chosen))
                p.recording_note.content = f"asked the master to replay **{plain(chosen, 130)}**"
                refusals = self.master_status.get()
                self.replay = _ReplayWatch(
                    chosen,
                    time.monotonic(),
                    len(self.task.events) if self.task is not None else 0,
                    refusals.body.refusals if refusals is not None else 0,
                )
            else:
                p.recording_note.content = "no recording chosen (the master lists none yet)"
        elif name == "replay_stop":
            self.to_master.queue.append(StopReplay())
            p.recording_note.content = "asked the master to stop replaying"
            if self.replay is not None:
                self.replay.stopping = True
        elif name == "session_start":
            self._session_start()
        elif name == "session_stop":
            self.close_session_recording()

    def _session_start(self) -> None:
        p = self.panel
        if self.session_rec is not None:
            p.session_note.content = f"already recording **{self.session_rec.path.name}**"
            return
        if self.record_session is None:
            p.session_note.content = "**not available**: this web UI has no recordings directory"
            return
        try:
            self.session_rec = self.record_session(self.zenoh, self.keys)
        except OSError as exc:
            p.session_note.content = f"**not recording**: {plain(str(exc), 160)}"
            self.log(f"webui: session recording refused: {exc}")
            return
        self.log(f"webui: recording the session into {self.session_rec.path}")
        self._session_note()

    def _session_note(self) -> None:
        rec = self.session_rec
        if rec is None:
            return
        c = rec.counts
        age = time.monotonic() - rec.started_s
        self.panel.session_note.content = (
            f"recording **{plain(rec.path.name, 80)}**: {age:.0f} s, {c.written} messages"
            + (f", **{c.overflow} dropped**" if c.overflow else "")
            + (f", **writing stopped**: {plain(rec.failed, 120)}" if rec.failed else "")
        )

    def close_session_recording(self) -> None:
        """Stop the session recording, if one is going (the file is finished and closed)."""
        rec, self.session_rec = self.session_rec, None
        if rec is None:
            self.panel.session_note.content = "no session is being recorded"
            return
        c = rec.close()
        self.log(f"webui: recorded {c.written} messages into {rec.path}")
        if rec.failed:
            self.log(f"webui: the recording is incomplete: {rec.failed}")
        self.panel.session_note.content = (
            f"wrote **{plain(rec.path.name, 80)}**: {c.written} messages"
            + (f", **incomplete**: {plain(rec.failed, 120)}" if rec.failed else "")
            + f" (`quadteleop report {plain(rec.path.name, 80)}`)"
        )

    def _aim_cameras(self, force: bool = False) -> None:
        """Every connected browser's camera to the preset (follow: at most FOLLOW_HZ)."""
        now = time.monotonic()
        if not force and (self.camera_mode != "follow" or now - self.camera_t < 1.0 / FOLLOW_HZ):
            return
        self.camera_t = now
        x = self._followed()
        for client in self.server.get_clients().values():
            view = camera_view(self.world, self.camera_mode, x, _aspect(client))
            client.camera.position = view.position_m
            client.camera.look_at = view.look_at_m

    def _followed(self) -> Vec3 | None:
        """What the follow camera and the trail follow: the vehicles' centre (one vehicle:
        the vehicle itself)."""
        centre = self.fleet.centre()
        return None if centre is None else centre[0]

    def _frame_new_clients(self) -> None:
        """A browser on a narrow screen gets its first view fitted to it (`backed_off`:
        farther, and upright lifted above viser's bottom sheet), once, FRAME_AFTER_S after
        its camera first reports."""
        clients = self.server.get_clients()
        self.framed &= set(clients)  # (those gone)
        self.first_report = {c: t for c, t in self.first_report.items() if c in clients}
        now = time.monotonic()
        for cid, client in clients.items():
            if cid in self.framed:
                continue
            aspect = _aspect(client)
            if not math.isfinite(aspect):
                continue  # its camera has not reported yet
            # Once its page has settled (a camera set at once is overwritten by the page's
            # own start-up, measured): FRAME_AFTER_S after the first report.
            first = self.first_report.setdefault(cid, now)
            if now - first < FRAME_AFTER_S:
                continue
            self.framed.add(cid)
            del self.first_report[cid]
            if aspect < WIDE_ASPECT:
                mode = self.camera_mode if self.camera_mode in CAMERAS else None
                x = self._followed()
                view = (
                    camera_view(self.world, mode, x, aspect)
                    if mode is not None
                    else backed_off(CameraView(self.layout.camera_m, self.layout.look_at_m), aspect)
                )
                client.camera.position = view.position_m
                client.camera.look_at = view.look_at_m

    def _controls(self, now: float) -> None:
        p = self.panel
        if self.gains.poll((p.number("K"), p.number("K1"), p.number("B")), now):
            K, K1, B = self.gains.sent
            self.to_master.queue.append(SetCoupling(K, K1, B))
            before = refusal_count(_json_of(self.master_status))
            self.asked["gains"] = Asked(SetCoupling.tag, (K, K1, B), before, now)
        if self.eta.poll(p.number("eta"), now):
            self.to_slave.queue.append(SetEta(self.eta.sent))
            before = refusal_count(_json_of(self.slave_status))
            self.asked["eta"] = Asked(SetEta.tag, (self.eta.sent,), before, now)
        if self.adapt.poll(p.flag("adapt"), now):
            self.to_slave.queue.append(SetAdaptation(self.adapt.sent))
        if self.preset.poll(p.choice("preset"), now):
            name = self.preset.sent
            if name in PRESETS:
                profile = preset_profile(name)
                p.show_channel_form(profile_form(profile))
                self.form.assume(p.channel_form())
                self._send_profile(profile)
            else:
                self._send_form()
        elif self.form.poll(p.channel_form(), now):
            set_widget_value(p.preset, CUSTOM)
            p.inputs["preset"].assume(CUSTOM)
            self.preset.assume(CUSTOM)
            self._send_form()

    def _answers(self, now: float) -> None:
        """The nodes' answers to the gains sent, next to the fields: a refused value is said
        with the node's reason, and its fields go back to the values in force."""
        p = self.panel
        for key, asked in list(self.asked.items()):
            fields: tuple[str, ...]
            if key == "eta":
                node, fields, status = "slave", ("eta",), _json_of(self.slave_status)
                in_force = in_force_eta(status)
            else:
                node, fields, status = "master", ("K", "K1", "B"), _json_of(self.master_status)
                in_force = in_force_gains(status)
            verdict = answer(asked, status, in_force, now)
            if verdict is None:
                continue
            what = ", ".join(f"{f} = {v:g}" for f, v in zip(fields, asked.value, strict=True))
            if verdict[0] == "no answer":  # said once; the answer is still awaited
                self.asked[key] = replace(asked, late=True)
                p.gains_note.content = f"**no answer** from the {node} to {plain(what, 80)} yet"
                continue
            del self.asked[key]
            if verdict[0] == "taken":
                p.gains_note.content = f"{node} runs {plain(what, 80)}"
            else:
                kept = "unknown"
                if in_force is not None:
                    for f, v in zip(fields, in_force, strict=True):
                        set_widget_value(p.inputs[f].handle, v)
                        p.inputs[f].assume(v)
                    if key == "eta":
                        self.eta.assume(in_force[0])
                    else:
                        self.gains.assume((in_force[0], in_force[1], in_force[2]))
                    kept = ", ".join(f"{f} = {v:g}" for f, v in zip(fields, in_force, strict=True))
                p.gains_note.content = (
                    f"**{node} refused {plain(what, 80)}**: {plain(verdict[1], 200)}; "
                    f"in force: **{plain(kept, 80)}**"
                )

    def _send_form(self) -> None:
        try:
            profile = form_profile(self.panel.channel_form())
        except ValueError as exc:
            self.panel.channel_note.content = f"**not applied**: {exc}"
            return
        self._send_profile(profile)

    def _send_profile(self, profile: ProfileDict) -> None:
        # The form's dict has been read by profile_from_dict already (channel_form.py).
        self.profile_pub.put_json(to_json(SetProfile(profile_from_dict(profile, "channel"))))
        self.sent_profile = profile
        self.panel.channel_note.content = f"sent **{plain(profile['name'])}** to the relay"

    def _sync_channel_fields(self, profile: ProfileDict) -> None:
        """Show the relay's running profile, unless it is the one this UI just sent."""
        if profile == self.synced_profile:
            return
        self.synced_profile = dict(profile)
        p = self.panel
        name = profile.get("name")
        if profile == self.sent_profile:
            p.channel_note.content = f"relay runs **{plain(name)}** (as sent)"
            return
        form = profile_form(dict(profile))  # raises on a malformed profile: nothing changes
        shown = name if name in PRESETS and profile == preset_profile(name) else CUSTOM
        set_widget_value(p.preset, shown)
        p.inputs["preset"].assume(shown)
        self.preset.assume(shown)
        p.show_channel_form(form)
        self.form.assume(p.channel_form())
        p.channel_note.content = f"relay runs **{plain(name)}**"

    def _draw(self, now: float) -> None:
        o, due = self.options, self.due
        vmsg, v_recv_ns, vv = self.vehicle.get_stamped()
        new_vehicle = vmsg if vv != self.versions["vehicle"] else None
        mmsg, _, mv = self.master_state.get_stamped()
        new_master = mmsg if mv != self.versions["master"] else None
        if now >= due["scene"] and (new_vehicle is not None or new_master is not None):
            due["scene"] = max(due["scene"] + 1.0 / o.scene_hz, now - 0.5 / o.scene_hz)
            sample = now >= due["hist"]
            if sample:
                due["hist"] = max(due["hist"] + 1.0 / HISTORY_HZ, now - 0.5 / HISTORY_HZ)
            for k, slot in enumerate(self.others):  # (before vehicles[0]: its centre is whole)
                omsg, _, ov = slot.get_stamped()
                if omsg is not None and ov != self.other_versions[k]:
                    self.other_versions[k] = ov
                    self.fleet.put(k + 1, omsg.body)
                    self.scene.show_vehicle(omsg.body, k + 1)
            if new_vehicle is not None:
                self.versions["vehicle"] = vv
                self._show_vehicle(new_vehicle, v_recv_ns, now, sample)
            if new_master is not None:
                self.versions["master"] = mv
                self._show_master(new_master.body, now, sample)
        q = mmsg.body.q_m if mmsg is not None else None
        spring = (q or (0.0, 0.0, 0.0), self.stylus.hand_m)
        if spring != self.spring_shown:
            self.spring_shown = spring
            self.scene.show_spring(*spring)
        smsg, _, sv = self.channel_stats.get_stamped()
        if sv != self.versions["stats"] and smsg is not None:
            self.versions["stats"] = sv
            self._guarded("the relay's stats", self._channel, smsg.body, now)
        msmsg, _, msv = self.master_status.get_stamped()
        if msv != self.versions["master_status"] and msmsg is not None:
            self.versions["master_status"] = msv
            self._guarded("the master's recordings", self._recordings, msmsg.body)
            self._guarded("the replay's progress", self._replay_progress, msmsg.body)
        if now >= due["trail"]:
            due["trail"] = now + 1.0 / o.trail_hz
            p_now = self._followed()
            if p_now is not None:
                p = p_now
                last = self.trail[-1] if self.trail else None
                if last is None or max(abs(p[i] - last[i]) for i in range(3)) > 0.005:
                    self.trail.append(p)
                    self.scene.show_trail(np.array(self.trail))
        if now >= due["plot"]:
            due["plot"] = now + 1.0 / o.plot_hz
            self._guarded("the plots", self._plots, now)
        if now >= due["status"]:
            due["status"] = now + 1.0 / o.status_hz
            self._guarded("the status panel", self._status, now)
            self._guarded("the nodes' answers", self._answers, now)
            self._session_note()

    def _replay_progress(self, body: MasterStatus) -> None:
        """The recording note follows a replay the panel asked for: running, then finished
        (and what it did: its length, the goals reached meanwhile), stopped, or refused."""
        w = self.replay
        if w is None:
            return
        note = self.panel.recording_note
        name = plain(w.name, 130)
        r = body.refused
        if body.refusals > w.refusals and r is not None and r.cmd == Replay.tag:
            note.content = f"**the master refused the replay** of {name}: {plain(r.reason, 160)}"
            self.replay = None
        elif body.replay_done is False and not w.running:
            w.running = True
            note.content = f"replaying **{name}**"
        elif w.running and body.replay_done is not False:
            took = time.monotonic() - w.started_s
            events = self.task.events[w.goals_before :] if self.task is not None else ()
            reached = ", ".join(plain(e.label, 40) for e in events) or "none"
            # (the master drops a UI replay once done: its status says none, not done)
            how = "stopped" if w.stopping else "finished"
            note.content = (
                f"replay of **{name}** {how} after {took:.0f} s (the browser's hand flies "
                f"again); goals reached meanwhile: {reached}"
            )
            self.replay = None

    def _recordings(self, body: MasterStatus) -> None:
        """The dropdown follows the master's list of recordings (a malformed list is ignored)."""
        names = recordings_list(list(body.recordings))
        if names is not None and names != self.recordings:
            self.recordings = names
            self.panel.show_recordings(names)

    def _show_vehicle(
        self, msg: Message[VehicleState], recv_ns: int, now: float, sample: bool
    ) -> None:
        s = msg.body
        self.last_vehicle = s
        self.vehicle_recv_s = recv_ns * 1e-9
        self.fleet.put(0, s)
        self._aim_cameras()
        # scored by the vehicles' centre, as in virtual time (one vehicle: the vehicle)
        centre = self.fleet.centre()
        if centre is not None:
            p, v = centre
            if self.flight_t0 is None and flight_started(v):
                self.flight_t0 = now
            if self.task is not None and self.flight_t0 is not None:
                self.task.score(now - self.flight_t0, p, v)
            self.scene.show_centre(p)
        self.scene.show_vehicle(s)
        self.scene_updates += 1
        if s.failsafe != self.failsafe:
            self.failsafe = s.failsafe
            self.scene.show_failsafe(s.failsafe, FAILSAFE_NAMES.get(s.failsafe, str(s.failsafe)))
        if sample:
            self.vehicle_hist.push(now, (s.mass_estimate_kg, 1e3 * s.tracking_error_m))

    def _show_master(self, body: MasterState, now: float, sample: bool) -> None:
        q, f, e = body.q_m, body.force_N, body.energy_J
        self.last_master = body
        self.scene.show_master(q, f)
        if sample:
            self.master_hist.push(now, (f[0], f[1], f[2], e))

    def _channel(self, stats: ChannelStats, now: float) -> None:
        if stats.profile is not None:
            self._sync_channel_fields(stats.profile.to_dict())
        w = self.channel_window.update(to_json(stats))
        if w:
            nan = math.nan
            q, y = w.get("q"), w.get("y")
            if q is not None:
                self.last_link = (q.delay_ms, q.loss_rate)
            self.channel_hist.push(
                now,
                (
                    q.delay_ms if q else nan,
                    y.delay_ms if y else nan,
                    100.0 * q.loss_rate if q else nan,
                    100.0 * y.loss_rate if y else nan,
                ),
            )

    def _plots(self, now: float) -> None:
        """Each plot: the last PLOT_WINDOW_S of its history on a fixed x axis, its y range
        (changed only when the data leave it), and "no data for N s" in its title."""
        w, g = PLOT_WINDOW_S, self._guarded
        t, fn, fe, fd, e = self.master_hist.series(now, w)
        g("the force plot", self._plot, "force", self.master_hist, now, (t, fn, fe, fd))
        g("the reservoir plot", self._plot, "energy", self.master_hist, now, (t, e))
        t, m, err = self.vehicle_hist.series(now, w)
        g("the mass plot", self._plot, "mass", self.vehicle_hist, now, (t, m))
        g("the error plot", self._plot, "error", self.vehicle_hist, now, (t, err))
        t, dq, dy, lq, ly = self.channel_hist.series(now, w)
        g("the delay plot", self._plot, "delay", self.channel_hist, now, (t, dq, dy))
        g("the loss plot", self._plot, "loss", self.channel_hist, now, (t, lq, ly))

    def _plot(self, key: str, hist: History, now: float, data: tuple[np.ndarray, ...]) -> None:
        plot, spec = self.panel.plots[key], PLOTS[key]
        plot.data = data
        y = y_range(data[1:], spec.min_span, spec.floor, self.plot_ranges.get(key))
        if y != self.plot_ranges.get(key):
            self.plot_ranges[key] = y
            plot.scales = plot_scales(y)
        age = now - hist.newest_s()
        title = spec.title if age < PLOT_STALE_S else (
            f"{spec.title}: no data" + (f" for {age:.0f} s" if math.isfinite(age) else "")
        )  # fmt: skip
        if plot.title != title:
            plot.title = title

    def _status(self, now: float) -> None:
        now_ns = time.monotonic_ns()

        def link(
            name: str,
            slot: Latest[Message[MasterStatus]]
            | Latest[Message[SlaveStatus]]
            | Latest[Message[ChannelStats]],
        ) -> Link:
            msg, recv_ns, version = slot.get_stamped()
            if msg is None:
                return Link(None, math.inf)
            return self.liveness[name].link(to_json(msg.body), (now_ns - recv_ns) * 1e-9, version)

        m = self.last_master
        centre = self.fleet.centre()
        x, vel = centre if centre is not None else (None, None)
        group = None
        if self.world.vehicles > 1:
            smsg = self.slave_status.get()
            sb = smsg.body if smsg is not None else None
            group = GroupReadout(
                vehicles=self.world.vehicles,
                distance_now_m=self.fleet.least_distance_m(),
                distance_least_m=None if sb is None else sb.vehicle_distance_min_m,
                formation_rms_m=None if sb is None else sb.formation_error_rms_m,
                clearance_m=self.fleet.least_clearance_m(self.world.obstacles),
            )
        task = self.task
        goals = None
        if task is not None:
            goals = task_goals(
                [g.label for g in task.goals], [e.t_s for e in task.events], task.specs
            )
        self.panel.hud.content = hud_markdown(
            x=x,
            v=vel,
            obstacles=self.world.obstacles,
            force_N=m.force_N if m is not None else None,
            energy_J=m.energy_J if m is not None else None,
            delay_ms=self.last_link[0],
            loss=self.last_link[1],
            timer_s=None if self.flight_t0 is None else now - self.flight_t0,
            goals=goals,
            group=group,
        )
        v_age = now - self.vehicle_recv_s if self.last_vehicle is not None else math.inf
        links = (
            link("master", self.master_status),
            link("slave", self.slave_status),
            link("channel", self.channel_stats),
        )
        self.panel.status.content = status_markdown(
            *links,
            v_age,
            self.last_vehicle.failsafe if self.last_vehicle is not None else None,
            ui_refused=self.admission.counts() if self.admission is not None else None,
            gui_refused=self.refusals.counts(),
        )
        self.panel.status_details.content = details_markdown(
            *links, len(self.server.get_clients()), self.loop_hz
        )


def _json_of(
    slot: Latest[Message[MasterStatus]] | Latest[Message[SlaveStatus]],
) -> Mapping[str, object] | None:
    """A node's newest status as JSON (None before the first)."""
    msg = slot.get()
    return None if msg is None else to_json(msg.body)


def read_stop_note() -> str | None:
    """Why the launcher stopped the UI ($QUADTELEOP_STOP_NOTE names the file), or None."""
    path = os.environ.get(STOP_NOTE_ENV)
    if not path:
        return None
    try:
        with open(path, encoding="utf-8", errors="replace") as f:
            text = f.read(STOP_NOTE_MAX).strip()
    except OSError:
        return None
    return text.splitlines()[0] if text else None


def _aspect(client: viser.ClientHandle) -> float:
    """A browser's screen width / height (nan until its camera has reported)."""
    try:
        a = float(client.camera.aspect)
    except (AssertionError, AttributeError, RuntimeError, TypeError, ValueError, ZeroDivisionError):
        return math.nan  # (viser asserts that the camera has reported)
    return a if math.isfinite(a) and a > 0.0 else math.nan


def _json_vec3(v: object) -> Vec3 | None:
    """`v` as a 3-vector if it is a JSON list of three finite numbers, else None."""
    if not isinstance(v, list | tuple) or len(v) != 3:
        return None
    x, y, z = v
    if not all(isinstance(c, int | float) and math.isfinite(c) for c in (x, y, z)):
        return None
    return float(x), float(y), float(z)


def run_webui(
    world: Mapping[str, object],
    transport: TransportConfig,
    host: str,
    port: int,
    stop: threading.Event,
    log: Callable[[str], None] = print,
    *,
    options: UiOptions | None = None,
    allow_origins: Sequence[str] = (),
    task_monitor: Callable[[], TaskOperator] | None = None,
    require_token: bool = True,
    record_session: StartRecorder | None = None,
) -> None:
    """Serve the web UI on http://`host`:`port` until `stop` is set.

    `world` is `scenario_to_dict(Scenario)` (see `webui.world`). Raises WebUIError (one
    line) when the port is taken, an origin in `allow_origins` is malformed or the token in
    $QUADTELEOP_WEBUI_TOKEN is unusable; ValueError for a bad world, TransportError when
    zenoh refuses.

    Only pages of this server's own origin, and of the `allow_origins` (e.g. a reverse
    proxy's https://ui.example), may load the page and open the websocket (`webui.guard`).
    The page and the websocket require the token ($QUADTELEOP_WEBUI_TOKEN, else a random
    one) in the URL, which the log line shows: other users of this machine are not trusted
    either. `require_token=False` is allowed on loopback only. Listening beyond loopback
    also logs a warning.
    """
    w = world_from_dict(world)
    loopback = is_loopback(host)
    if not (require_token or loopback):
        raise WebUIError(f"--no-token is for loopback only; {host} is not")
    try:
        admission = Admission(
            host,
            port,
            loopback,
            resolve_token(),
            require_token=require_token,
            allow_origins=tuple(allow_origins),
            log=log,
        )
    except GuardError as exc:
        raise WebUIError(str(exc)) from None
    if not loopback:
        log(
            f"webui: warning: listening on {host}:{port}, not loopback: anyone who reaches "
            "this address with the token can fly the vehicle; a browser must reach it by "
            "this address, or by a name given with --allow-origin"
        )
    refusals = Refusals(log)
    server = start_viser(host, port, label=f"quadteleop: {w.name}", admission=admission)
    try:
        try:
            filter_gui_updates(server, refusals)
        except GuardError as exc:
            raise WebUIError(str(exc)) from None
        session = open_session(transport)
        try:
            ui = WebUI(server, session, transport.keys, w, options or UiOptions(), log,
                       admission, refusals, task_monitor, record_session)  # fmt: skip
            log(f"webui: open {admission.url()} (scene in NED, up = -z)")
            t0 = time.monotonic()
            try:
                ui.run(stop)
            finally:
                if ui.session_rec is not None:
                    ui.close_session_recording()
                ui.show_stopped(read_stop_note())
                time.sleep(STOPPED_SHOWN_S)  # (for the browsers to receive it)
            dt = time.monotonic() - t0
            log(
                f"webui: {ui.scene_updates} scene updates in {dt:.1f} s "
                f"({ui.scene_updates / dt if dt > 0 else 0.0:.1f} Hz), "
                f"{ui.panel.handle_intent.updates} drag updates; refused "
                f"{admission.refused_total()} connections, {refusals.total} GUI values"
            )
        finally:
            session.close()
    finally:
        server.stop()


__all__ = ["UiOptions", "WebUIError", "run_webui"]
