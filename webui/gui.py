"""The control panel: stylus, channel, gains, recording, live plots and status.

Callbacks only record intent; value inputs are read, through their checks, once settled; the
panel never names a path. Design: docs/design.md, "Web UI", "Threads" and "Inputs".
"""

from __future__ import annotations

import math
import re
import threading
from collections import deque
from collections.abc import Callable, Coroutine, Mapping
from dataclasses import dataclass
from typing import Any, Generic, Literal, TypeAlias, TypeVar

import numpy as np
import viser
import viser.uplot as uplot

from core.vec import Vec3
from webui.channel_form import CUSTOM, PRESETS, ChannelForm
from webui.focus import install_flight_keys
from webui.history import y_range
from webui.inputs import Checked, Note, Refusals, WidgetValue, set_widget_value
from webui.scene import CAMERAS
from webui.world import World

T = TypeVar("T")
Nudge: TypeAlias = tuple[str, int] | str  # (axis, +-1) one key step, or "centre"
Hotkey: TypeAlias = Literal["I", "K", "L", "J", "O", "U", "H", "P", "space"]
Callback: TypeAlias = Coroutine[Any, Any, None]  # what an async viser callback returns
SETTLE_S = 0.3  # a value input unchanged for this long is acted on
INTENT_QUEUE = 64  # pending key presses and clicks kept; older ones are dropped
PLOT_HEIGHT_PX = 112
PLOT_PANEL_WIDTH_PX = 330
# The control panel is docked on the right, so that the canvas (and the camera presets fitted
# to its aspect) is only the part of the window the panels leave free; the plots start folded
# into a rail on the left (a click opens them). At 1280 x 800 the scene had 611 px of width
# free (48 %) between the open plots and the floating panel, with the overview's east side
# under the panel.
CONTROL_PANEL_WIDTH_PX = 340
RECORD_BUTTONS = {"record": "record_start", "stop recording": "record_stop"}  # -> click
REPLAY_BUTTONS = {"replay": "replay_start", "stop replay": "replay_stop"}
SESSION_BUTTONS = {"record session": "session_start", "stop": "session_stop"}  # MCAP
SAFETY_BUTTONS = {"LAND": "land", "HOLD": "hold", "release": "release"}  # -> click
SAFETY_KEYS: dict[Hotkey, str] = {"space": "land", "P": "hold"}  # the vehicle's hotkeys
KEYS_HINT = (
    "**Keys fly the vehicle** from anywhere on the page, also right after a panel control "
    "(no need to click the scene): **I/K** north/south, **J/L** west/east, **U/O** up/down, "
    "**H** centre, **Space** LAND, **P** HOLD."
)
NO_RECORDINGS = "(no recordings yet)"  # the recordings dropdown before the master lists any
RECORDINGS_MAX = 50  # most recordings taken from the master's status
RECORDING_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.-]{0,120}\.csv")

# Widget bounds, kept here: a client can overwrite the widgets' own min and max.
BOUNDS: dict[str, tuple[float, float]] = {
    "step_mm": (1.0, 40.0),
    "delay_ms": (0.0, 2000.0),
    "jitter_ms": (0.0, 1000.0),
    "loss_pct": (0.0, 100.0),
    "burst": (1.0, 1000.0),
    "eta": (0.1, 100.0),
    "K": (1.0, 2000.0),
    "K1": (1.0, 2000.0),
    "B": (0.1, 100.0),
}

# Hotkeys of the browser stylus (viser's camera already uses W A S D Q E and the arrows).
KEYS: dict[Hotkey, Nudge] = {
    "I": ("north", +1),
    "K": ("north", -1),
    "L": ("east", +1),
    "J": ("east", -1),
    "O": ("down", +1),
    "U": ("down", -1),
    "H": "centre",
}
NUDGES: dict[str, tuple[str, int]] = {
    "N+": ("north", +1),
    "N-": ("north", -1),
    "E+": ("east", +1),
    "E-": ("east", -1),
    "up": ("down", -1),
    "down": ("down", +1),
}


class HandleIntent:
    """The drag handle's newest pose and gesture count, written by viser's callback."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._position: Vec3 | None = None  # newest pose not yet taken (console frame, m)
        self._active = False  # a gesture is under way
        self._ends = 0  # gestures ended so far
        self.updates = 0  # pose updates received so far

    def record(self, phase: str, position: Vec3) -> None:
        """A pose from viser's callback; the caller has checked it is finite."""
        with self._lock:
            self._position = position
            self.updates += 1
            if phase == "start":
                self._active = True
            elif phase == "end":
                self._active = False
                self._ends += 1

    def take(self) -> tuple[Vec3 | None, bool, int]:
        """(pose since the last take or None, gesture active, gestures ended)."""
        with self._lock:
            p, self._position = self._position, None
            return p, self._active, self._ends


class Settled(Generic[T]):
    """Acts on a polled value once it has stayed the same for SETTLE_S."""

    def __init__(self, value: T) -> None:
        self.sent = value  # the value last acted on (or assumed)
        self._seen = value
        self._since = 0.0

    def poll(self, value: T, now_s: float) -> bool:
        """True once when `value` has changed from `sent` and settled; it becomes `sent`."""
        if value != self._seen:
            self._seen, self._since = value, now_s
        if self._seen != self.sent and now_s - self._since >= SETTLE_S:
            self.sent = self._seen
            return True
        return False

    def assume(self, value: T) -> None:
        """The UI itself set the input to `value`: nothing to act on."""
        self.sent = self._seen = value


@dataclass(frozen=True, slots=True)
class PlotSpec:
    """One live plot."""

    title: str
    labels: tuple[str, ...]  # one per series
    colors: tuple[str, ...]
    min_span: float  # the y axis spans at least this (noise at rest stays flat)
    floor: float | None = None  # and never goes below this


PLOTS = {
    "force": PlotSpec(
        "felt force (N)", ("north", "east", "down"), ("#d62728", "#2ca02c", "#1f77b4"), 1.0
    ),
    "energy": PlotSpec("PSPM reservoir E (J)", ("E",), ("#9467bd",), 0.2, 0.0),
    "mass": PlotSpec("mass estimate (kg)", ("m hat",), ("#8c564b",), 0.2, 0.0),
    "error": PlotSpec("tracking error |x - x_d| (mm)", ("error",), ("#ff7f0e",), 10.0, 0.0),
    "delay": PlotSpec("realised delay (ms)", ("q", "y"), ("#1f77b4", "#d62728"), 20.0, 0.0),
    "loss": PlotSpec("realised loss (%)", ("q", "y"), ("#1f77b4", "#d62728"), 100.0, 0.0),
}
PLOT_WINDOW_S = 30.0  # the plots' x axis: the last this many seconds, fixed
PLOT_STALE_S = 2.0  # a plot whose newest sample is older says so in its title


def plot_scales(y: tuple[float, float]) -> dict[str, uplot.Scale]:
    """A live plot's scales: x the last PLOT_WINDOW_S seconds, y the range `y`."""
    return {
        "x": uplot.Scale(time=False, auto=False, range=(-PLOT_WINDOW_S, 0.0)),
        "y": uplot.Scale(auto=False, range=y),
    }


def recordings_list(value: object) -> tuple[str, ...] | None:
    """The master's "recordings" (names, newest first) if well formed, else None."""
    if not isinstance(value, list) or len(value) > RECORDINGS_MAX:
        return None
    if not all(isinstance(v, str) and RECORDING_NAME.fullmatch(v) for v in value):
        return None
    return tuple(dict.fromkeys(value))  # no duplicates: a dropdown needs distinct options


def finite_vec3(v: Any) -> Vec3 | None:
    """Three finite floats from `v` (a viser pose), or None.

    `v` is Any on purpose: whatever a browser sent, unchecked; anything that does not index
    into three floats is refused here."""
    try:
        if len(v) != 3:
            return None
        x = (float(v[0]), float(v[1]), float(v[2]))
    except (TypeError, ValueError, OverflowError):
        return None
    return x if all(math.isfinite(c) for c in x) else None


class Panel:
    """The GUI handles, and the queues their callbacks fill."""

    def __init__(
        self, server: viser.ViserServer, world: World, refusals: Refusals | None = None
    ) -> None:
        gui = self._gui = server.gui
        self.refusals = refusals if refusals is not None else Refusals()
        self.handle_intent = HandleIntent()
        self.nudges: deque[Nudge] = deque(maxlen=INTENT_QUEUE)
        self.clicks: deque[str] = deque(maxlen=INTENT_QUEUE)

        with gui.add_folder("Flight"):
            self.hud = gui.add_markdown("waiting for the vehicle...")
            gui.add_markdown(KEYS_HINT)
        with gui.add_folder("Status"):
            self.status = gui.add_markdown("waiting for the first messages...")
            with gui.add_folder("loop timing, channel measures", expand_by_default=False):
                self.status_details = gui.add_markdown("-")
        with gui.add_folder("Vehicle"):
            self.safety = gui.add_button_group("vehicle", tuple(SAFETY_BUTTONS))
            self.safety_note = gui.add_markdown(
                "**LAND** (key **Space**): descend and land now. **HOLD** (key **P**): the "
                "vehicle stops where it is. Both last until **release**."
            )
        with gui.add_folder("View"):
            self.camera = gui.add_button_group("camera", CAMERAS)
            self.camera_note = gui.add_markdown(
                "**overview**: every pad; **follow**: behind the vehicle; **top-down**: north up."
            )
        with gui.add_folder("Browser stylus"):
            gui.add_markdown(
                "Drag the gizmo in the console (left of the start). Keys: **I/K** north/south, "
                "**J/L** west/east, **U/O** up/down, **H** centre."
            )
            self.nudge = gui.add_button_group("nudge", tuple(NUDGES))
            self.centre = gui.add_button("centre the hand")
            self.spring_back = gui.add_checkbox("centre on release", True)
            self.step_mm = self._number("key step (mm)", "step_mm", 10.0, 1.0)
            self.stylus_note = gui.add_markdown("")
        with gui.add_folder("Channel"):
            self.preset = gui.add_dropdown("profile", (*PRESETS, CUSTOM), initial_value=CUSTOM)
            self.delay_ms = self._number("delay (ms)", "delay_ms", 0.0, 0.1)
            self.jitter_ms = self._number("jitter (ms)", "jitter_ms", 0.0, 0.1)
            self.loss_pct = self._number("loss (%)", "loss_pct", 0.0, 0.01)
            self.burst = self._number("burst (samples)", "burst", 1.0, 0.1)
            self.channel_note = gui.add_markdown("the relay's profile shows here once it reports")
        with gui.add_folder("Gains"):
            self.eta = self._number("eta (1/s)", "eta", world.eta, 0.1)
            self.K = self._number("K (N/m)", "K", world.K, 1.0)
            self.K1 = self._number("K1 (N/m)", "K1", world.K1, 1.0)
            self.B = self._number("B (N s/m)", "B", world.B, 0.1)
            self.adapt = gui.add_checkbox("mass adaptation", world.adapt)
            self.reset = gui.add_button("reset the vehicle")
            self.gains_note = gui.add_markdown("")
        with gui.add_folder("Operator recording"):
            self.record = gui.add_button_group("operator", tuple(RECORD_BUTTONS))
            self.recording = gui.add_dropdown("recordings", (NO_RECORDINGS,))
            self.replay = gui.add_button_group("replay", tuple(REPLAY_BUTTONS))
            self.recording_note = gui.add_markdown(
                "The master records under a name of its own, in its recordings directory."
            )
        with gui.add_folder("Session recording (MCAP)"):
            self.session_rec = gui.add_button_group("session", tuple(SESSION_BUTTONS))
            self.session_note = gui.add_markdown(
                "Every stream, with its send and receive times, into a new MCAP file "
                "(open it in Foxglove; `quadteleop report FILE.mcap`)."
            )
        r = self.refusals
        self.inputs: dict[str, Checked] = {
            "spring_back": Checked(self.spring_back, r, self.stylus_note, boolean=True),
            "step_mm": Checked(self.step_mm, r, self.stylus_note, bounds=BOUNDS["step_mm"]),
            "preset": Checked(self.preset, r, self.channel_note, options=(*PRESETS, CUSTOM)),
            **{
                key: Checked(getattr(self, key), r, self.channel_note, bounds=BOUNDS[key])
                for key in ("delay_ms", "jitter_ms", "loss_pct", "burst")
            },
            **{
                key: Checked(getattr(self, key), r, self.gains_note, bounds=BOUNDS[key])
                for key in ("eta", "K", "K1", "B")
            },
            "adapt": Checked(self.adapt, r, self.gains_note, boolean=True),
            "recording": Checked(self.recording, r, self.recording_note, options=(NO_RECORDINGS,)),
        }
        self.plots: dict[str, viser.GuiUplotHandle] = {}
        self.plot_panel = gui.add_panel()
        with self.plot_panel.add_tab("Live plots, last 30 s"):
            for key, spec in PLOTS.items():
                self.plots[key] = gui.add_uplot(
                    data=(np.zeros(1),) + tuple(np.zeros(1) for _ in spec.labels),
                    series=(
                        uplot.Series(label="t (s)"),
                        *(
                            uplot.Series(label=lab, stroke=col, width=1.5)
                            for lab, col in zip(spec.labels, spec.colors, strict=True)
                        ),
                    ),
                    title=spec.title,
                    scales=plot_scales(y_range((), spec.min_span, spec.floor)),
                    # the series' names, not their values under a cursor ("--" without one)
                    legend=uplot.Legend(show=True, live=False),
                    height=PLOT_HEIGHT_PX,
                )
        self.plot_panel.dock_left()
        self.plot_panel.set_width(PLOT_PANEL_WIDTH_PX)
        self.plot_panel.minimize()
        gui.main_panel.dock_right()
        gui.main_panel.set_width(CONTROL_PANEL_WIDTH_PX)

        for key, action in KEYS.items():
            cmd = server.gui.add_command(f"stylus: {key}", hotkey=key)
            cmd.on_trigger(self._queue_nudge(action))

        async def on_nudge(event: viser.GuiEvent[viser.GuiButtonGroupHandle]) -> None:
            if event.client_id is not None and self._option(event, NUDGES, self.stylus_note):
                self.nudges.append(NUDGES[event.target.value])

        self.nudge.on_click(on_nudge)
        self._click(self.centre, "centre")
        self._click(self.reset, "reset")

        async def on_record(event: viser.GuiEvent[viser.GuiButtonGroupHandle]) -> None:
            if self._option(event, RECORD_BUTTONS, self.recording_note):
                self.clicks.append(RECORD_BUTTONS[event.target.value])

        async def on_replay(event: viser.GuiEvent[viser.GuiButtonGroupHandle]) -> None:
            if self._option(event, REPLAY_BUTTONS, self.recording_note):
                self.clicks.append(REPLAY_BUTTONS[event.target.value])

        async def on_session(event: viser.GuiEvent[viser.GuiButtonGroupHandle]) -> None:
            if self._option(event, SESSION_BUTTONS, self.session_note):
                self.clicks.append(SESSION_BUTTONS[event.target.value])

        self.record.on_click(on_record)
        self.replay.on_click(on_replay)
        self.session_rec.on_click(on_session)

        async def on_safety(event: viser.GuiEvent[viser.GuiButtonGroupHandle]) -> None:
            if self._option(event, SAFETY_BUTTONS, self.safety_note):
                self.clicks.appendleft(SAFETY_BUTTONS[event.target.value])  # before the rest

        self.safety.on_click(on_safety)

        async def on_camera(event: viser.GuiEvent[viser.GuiButtonGroupHandle]) -> None:
            options = {c: c for c in CAMERAS}
            if self._option(event, options, self.camera_note):
                self.clicks.append(f"camera:{event.target.value}")

        self.camera.on_click(on_camera)
        for key, name in SAFETY_KEYS.items():
            cmd = server.gui.add_command(f"vehicle: {name}", hotkey=key)
            cmd.on_trigger(self._queue_click(name))
        # The focused control (a dropdown, a number field) would keep these keys otherwise.
        install_flight_keys(server, (*KEYS, *SAFETY_KEYS))

    def _number(
        self, label: str, key: str, value: float, step: float
    ) -> viser.GuiNumberHandle[float]:
        lo, hi = BOUNDS[key]
        return self._gui.add_number(label, value, min=lo, max=hi, step=step)

    def _option(
        self,
        event: viser.GuiEvent[viser.GuiButtonGroupHandle],
        options: Mapping[str, object],
        note: Note,
    ) -> bool:
        """True if a button group's clicked value is one of its options; else refused."""
        value = event.target.value
        if isinstance(value, str) and value in options:
            return True
        self.refusals.add(str(event.target.label), value, "not one of the buttons", note)
        return False

    def value(self, key: str) -> WidgetValue:
        """The checked value of input `key` (see `inputs`)."""
        return self.inputs[key].read()

    def number(self, key: str) -> float:
        """The checked value of number input `key`."""
        return self.inputs[key].number()

    def flag(self, key: str) -> bool:
        """The checked value of checkbox `key`."""
        return self.inputs[key].flag()

    def choice(self, key: str) -> str:
        """The checked value of dropdown `key`."""
        return self.inputs[key].choice()

    def _queue_nudge(self, action: Nudge) -> Callable[[viser.CommandEvent], Callback]:
        async def on_trigger(_event: viser.CommandEvent) -> None:
            self.nudges.append(action)

        return on_trigger

    def _queue_click(self, name: str) -> Callable[[viser.CommandEvent], Callback]:
        async def on_trigger(_event: viser.CommandEvent) -> None:
            self.clicks.appendleft(name)  # the vehicle's keys go before anything queued

        return on_trigger

    def _click(self, button: viser.GuiButtonHandle, name: str) -> None:
        async def on_click(_event: viser.GuiEvent[viser.GuiButtonHandle]) -> None:
            self.clicks.append(name)

        button.on_click(on_click)

    def watch_handle(self, handle: viser.TransformControlsHandle) -> None:
        """Record the drag handle's gestures into `handle_intent`."""

        async def on_update(event: viser.TransformControlsEvent) -> None:
            p = finite_vec3(event.target.position)
            if p is None:
                self.refusals.add("stylus handle", event.target.position, "not 3 finite numbers")
                return
            self.handle_intent.record(str(event.phase), p)

        handle.on_update(on_update)

    def channel_form(self) -> ChannelForm:
        """The channel fields as they are now (checked)."""
        return ChannelForm(
            self.number("delay_ms"),
            self.number("jitter_ms"),
            self.number("loss_pct"),
            self.number("burst"),
        )

    def show_channel_form(self, form: ChannelForm) -> None:
        """Set the channel fields (rounded to what the fields show, within their bounds)."""
        for key, v, digits in (
            ("delay_ms", form.delay_mean_ms, 1),
            ("jitter_ms", form.jitter_ms, 1),
            ("loss_pct", form.loss_pct, 2),
            ("burst", form.burst, 1),
        ):
            lo, hi = BOUNDS[key]
            if not math.isfinite(v):
                v = hi if v > 0 else lo
            shown = round(min(max(v, lo), hi), digits)
            set_widget_value(self.inputs[key].handle, shown)
            self.inputs[key].assume(shown)

    def show_recordings(self, names: tuple[str, ...]) -> None:
        """The master's recordings as the dropdown's options (newest first)."""
        options = names or (NO_RECORDINGS,)
        if options != self.inputs["recording"].options:
            self.inputs["recording"].set_options(options)
