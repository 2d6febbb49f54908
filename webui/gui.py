"""The control panel: stylus, channel, gains, recording, live plots and status.

viser runs GUI callbacks on its event loop or in a thread pool, so callbacks here only record
intent: a drag pose in `HandleIntent`, a key press or a button click appended to a bounded
queue. Value inputs (numbers, checkboxes, dropdowns) need no callback at all: the UI loop
reads their values and acts once a value has settled (`Settled`), so that typing "50" sends
one profile, not "5" and then "50".
"""

from __future__ import annotations

import threading
from collections import deque
from dataclasses import dataclass

import numpy as np
import viser
import viser.uplot as uplot

from webui.channel_form import CUSTOM, PRESETS, ChannelForm
from webui.world import World

Vec3 = tuple[float, float, float]
SETTLE_S = 0.3  # a value input unchanged for this long is acted on
INTENT_QUEUE = 64  # pending key presses and clicks kept; older ones are dropped
PLOT_HEIGHT_PX = 112
PLOT_PANEL_WIDTH_PX = 330

# Hotkeys of the browser stylus (viser's camera already uses W A S D Q E and the arrows).
KEYS: dict[str, tuple[str, int] | str] = {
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


class Settled:
    """Acts on a polled value once it has stayed the same for SETTLE_S."""

    def __init__(self, value: object) -> None:
        self.sent = value  # the value last acted on (or assumed)
        self._seen = value
        self._since = 0.0

    def poll(self, value: object, now_s: float) -> bool:
        """True once when `value` has changed from `sent` and settled; it becomes `sent`."""
        if value != self._seen:
            self._seen, self._since = value, now_s
        if self._seen != self.sent and now_s - self._since >= SETTLE_S:
            self.sent = self._seen
            return True
        return False

    def assume(self, value: object) -> None:
        """The UI itself set the input to `value`: nothing to act on."""
        self.sent = self._seen = value


@dataclass(frozen=True, slots=True)
class PlotSpec:
    """One live plot."""

    title: str
    labels: tuple[str, ...]  # one per series
    colors: tuple[str, ...]


PLOTS = {
    "force": PlotSpec(
        "felt force (N)", ("north", "east", "down"), ("#d62728", "#2ca02c", "#1f77b4")
    ),
    "energy": PlotSpec("PSPM reservoir E (J)", ("E",), ("#9467bd",)),
    "mass": PlotSpec("mass estimate (kg)", ("m hat",), ("#8c564b",)),
    "error": PlotSpec("tracking error |x - x_d| (mm)", ("error",), ("#ff7f0e",)),
    "delay": PlotSpec("realised delay (ms)", ("q", "y"), ("#1f77b4", "#d62728")),
    "loss": PlotSpec("realised loss (%)", ("q", "y"), ("#1f77b4", "#d62728")),
}


class Panel:
    """The GUI handles, and the queues their callbacks fill."""

    def __init__(self, server: viser.ViserServer, world: World) -> None:
        gui = server.gui
        self.handle_intent = HandleIntent()
        self.nudges: deque[tuple[str, int] | str] = deque(maxlen=INTENT_QUEUE)
        self.clicks: deque[str] = deque(maxlen=INTENT_QUEUE)

        with gui.add_folder("Status"):
            self.status = gui.add_markdown("waiting for the first messages...")
        with gui.add_folder("Browser stylus"):
            gui.add_markdown(
                "Drag the gizmo in the console (left of the start). Keys: **I/K** north/south, "
                "**J/L** west/east, **U/O** up/down, **H** centre."
            )
            self.nudge = gui.add_button_group("nudge", tuple(NUDGES))
            self.centre = gui.add_button("centre the hand")
            self.spring_back = gui.add_checkbox("centre on release", True)
            self.step_mm = gui.add_number("key step (mm)", 10.0, min=1.0, max=40.0, step=1.0)
        with gui.add_folder("Channel"):
            self.preset = gui.add_dropdown("profile", (*PRESETS, CUSTOM), initial_value=CUSTOM)
            self.delay_ms = gui.add_number("delay (ms)", 0.0, min=0.0, max=2000.0, step=0.1)
            self.jitter_ms = gui.add_number("jitter (ms)", 0.0, min=0.0, max=1000.0, step=0.1)
            self.loss_pct = gui.add_number("loss (%)", 0.0, min=0.0, max=100.0, step=0.01)
            self.burst = gui.add_number("burst (samples)", 1.0, min=1.0, max=1000.0, step=0.1)
            self.channel_note = gui.add_markdown("the relay's profile shows here once it reports")
        with gui.add_folder("Gains"):
            self.eta = gui.add_number("eta (1/s)", world.eta, min=0.1, max=100.0, step=0.1)
            self.K = gui.add_number("K (N/m)", world.K, min=1.0, max=2000.0, step=1.0)
            self.K1 = gui.add_number("K1 (N/m)", world.K1, min=1.0, max=2000.0, step=1.0)
            self.B = gui.add_number("B (N s/m)", world.B, min=0.1, max=100.0, step=0.1)
            self.adapt = gui.add_checkbox("mass adaptation", world.adapt)
            self.reset = gui.add_button("reset the vehicle")
        with gui.add_folder("Operator recording"):
            self.record_path = gui.add_text("file", "out/webui-recording.csv")
            self.record = gui.add_button_group("record", ("start", "stop"))
            self.replay = gui.add_button_group("replay", ("start", "stop"))
            gui.add_markdown("The path is the master process' (relative to its directory).")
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
                    scales={"x": uplot.Scale(time=False)},
                    height=PLOT_HEIGHT_PX,
                )
        self.plot_panel.dock_left()
        self.plot_panel.set_width(PLOT_PANEL_WIDTH_PX)

        for key, action in KEYS.items():
            cmd = server.gui.add_command(f"stylus: {key}", hotkey=key)  # type: ignore[arg-type]
            cmd.on_trigger(self._queue_nudge(action))

        async def on_nudge(event) -> None:
            if event.client_id is not None:
                self.nudges.append(NUDGES[event.target.value])

        self.nudge.on_click(on_nudge)
        self._click(self.centre, "centre")
        self._click(self.reset, "reset")

        async def on_record(event) -> None:
            self.clicks.append(f"record_{event.target.value}")

        async def on_replay(event) -> None:
            self.clicks.append(f"replay_{event.target.value}")

        self.record.on_click(on_record)
        self.replay.on_click(on_replay)

    def _queue_nudge(self, action: tuple[str, int] | str):
        async def on_trigger(_event) -> None:
            self.nudges.append(action)

        return on_trigger

    def _click(self, button: viser.GuiButtonHandle, name: str) -> None:
        async def on_click(_event) -> None:
            self.clicks.append(name)

        button.on_click(on_click)

    def watch_handle(self, handle: viser.TransformControlsHandle) -> None:
        """Record the drag handle's gestures into `handle_intent`."""

        async def on_update(event) -> None:
            p = event.target.position
            self.handle_intent.record(event.phase, (float(p[0]), float(p[1]), float(p[2])))

        handle.on_update(on_update)

    def channel_form(self) -> ChannelForm:
        """The channel fields as they are now."""
        return ChannelForm(
            float(self.delay_ms.value),
            float(self.jitter_ms.value),
            float(self.loss_pct.value),
            float(self.burst.value),
        )

    def show_channel_form(self, form: ChannelForm) -> None:
        """Set the channel fields (rounded to what the fields show)."""
        self.delay_ms.value = round(form.delay_mean_ms, 1)
        self.jitter_ms.value = round(form.jitter_ms, 1)
        self.loss_pct.value = round(form.loss_pct, 2)
        self.burst.value = round(min(form.burst, 1000.0), 1)
