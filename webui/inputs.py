"""Every GUI value is checked on the server before the UI loop uses it.

The bounds are kept here; a refused value resets its widget and is counted, and
`filter_gui_updates` refuses any update but a value's. Design: docs/design.md, "Web UI", "Inputs".
"""

from __future__ import annotations

import math
import threading
from collections import deque
from collections.abc import Callable, Sequence
from typing import TypeAlias

import viser
from viser import _messages as viser_messages
from viser.infra import ClientId, Message

from channel.logs import RateLimitedLog
from webui.guard import GuardError, shown
from webui.status import plain

TEXT_MAX = 200  # longest text value accepted

WidgetValue: TypeAlias = float | bool | str  # a number, a checkbox, a dropdown or a text
# A value widget: viser's number, checkbox, dropdown and text handles.
Widget: TypeAlias = (
    viser.GuiInputHandle[float] | viser.GuiInputHandle[bool] | viser.GuiInputHandle[str]
)
Note: TypeAlias = viser.GuiMarkdownHandle  # where a refusal is explained to the operator


def set_widget_value(handle: Widget, value: WidgetValue) -> None:
    """`handle.value = value`, for a `value` of the widget's own type.

    viser defines the `value` setter apart from its getter (a method in between), which mypy
    takes for a read-only property: the setter exists, and this is the one place it is used.
    """
    handle.value = value  # type: ignore[misc]


class Refusals:
    """Counts of refused GUI values by widget, the notes to show, the rate-limited log."""

    def __init__(self, log: Callable[[str], None] = print) -> None:
        self._lock = threading.Lock()
        self.by_widget: dict[str, int] = {}
        self.notes: deque[tuple[Note, str]] = deque(maxlen=64)  # (markdown handle, text)
        self._log = RateLimitedLog(log)

    def add(self, label: str, value: object, reason: str, note: Note | None = None) -> None:
        with self._lock:
            self.by_widget[label] = n = self.by_widget.get(label, 0) + 1
        text = f"{label} = {shown(value)}: {reason}"
        if note is not None:
            self.notes.append((note, text))
        self._log(f"webui: refused GUI value {text} ({n} refused for {label})")

    @property
    def total(self) -> int:
        with self._lock:
            return sum(self.by_widget.values())

    def counts(self) -> dict[str, int]:
        with self._lock:
            return dict(self.by_widget)

    def show_notes(self) -> None:
        """Write the pending notes to their markdown handles (called by the UI loop)."""
        while self.notes:
            note, text = self.notes.popleft()
            note.content = f"**refused** {plain(text, 120)}; the last good value is kept"


def number_reason(value: object, lo: float, hi: float) -> str | None:
    """Why `value` is no number in [lo, hi], or None."""
    if isinstance(value, bool) or not isinstance(value, int | float):
        return "not a number"
    if not math.isfinite(value):
        return "not finite"
    if not lo <= value <= hi:
        return f"outside [{lo:g}, {hi:g}]"
    return None


class Checked:
    """One value widget, read through its own bounds; keeps its last good value."""

    def __init__(
        self,
        handle: Widget,
        refusals: Refusals,
        note: Note,
        *,
        bounds: tuple[float, float] | None = None,
        options: Sequence[str] | None = None,
        boolean: bool = False,
        max_len: int | None = None,
    ) -> None:
        self.handle = handle
        self.label = str(handle.label)
        self.refusals = refusals
        self.note = note
        self.bounds = bounds
        self.options: tuple[str, ...] | None = tuple(options) if options is not None else None
        self.boolean = boolean
        self.max_len = max_len
        self.good: WidgetValue = handle.value
        if self.reason(self.good) is not None:
            raise ValueError(f"{self.label}: initial value {self.good!r} is out of its bounds")

    def reason(self, value: object) -> str | None:
        """Why `value` is refused, or None if it is good."""
        if self.bounds is not None:
            return number_reason(value, *self.bounds)
        if self.options is not None:
            if not isinstance(value, str) or value not in self.options:
                return "not one of the options"
            return None
        if self.boolean:
            return None if isinstance(value, bool) else "not true or false"
        if self.max_len is not None:
            if not isinstance(value, str):
                return "not a text"
            if len(value) > self.max_len:
                return f"longer than {self.max_len} characters"
            if not value.isprintable():
                return "control characters"
        return None

    def read(self) -> WidgetValue:
        """The widget's value if good; else the last good value (the widget reset to it)."""
        value = self.handle.value
        if value is self.good or (type(value) is type(self.good) and value == self.good):
            return self.good
        why = self.reason(value)
        if why is None:
            self.good = value
            return value
        self.refusals.add(self.label, value, why, self.note)
        try:
            set_widget_value(self.handle, self.good)
        except Exception:  # the widget cannot be reset (viser refused): keep reading good
            pass
        return self.good

    def number(self) -> float:
        """`read` of a number widget (bounds given): a finite float within them."""
        value = self.read()
        if self.bounds is None or isinstance(value, bool | str):
            raise TypeError(f"{self.label}: not a number widget")
        return float(value)

    def flag(self) -> bool:
        """`read` of a checkbox (boolean=True)."""
        value = self.read()
        if not (self.boolean and isinstance(value, bool)):
            raise TypeError(f"{self.label}: not a checkbox")
        return value

    def choice(self) -> str:
        """`read` of a dropdown (options given): one of its options."""
        value = self.read()
        if self.options is None or not isinstance(value, str):
            raise TypeError(f"{self.label}: not a dropdown")
        return value

    def assume(self, value: WidgetValue) -> None:
        """The UI itself set the widget to `value` (which must be good)."""
        if self.reason(value) is None:
            self.good = value

    def set_options(self, options: Sequence[str]) -> None:
        """New options for a dropdown (the UI's own, e.g. from the master's status)."""
        handle = self.handle
        if not isinstance(handle, viser.GuiDropdownHandle):
            raise TypeError(f"{self.label}: not a dropdown")
        self.options = tuple(options)
        handle.options = self.options
        self.assume(self.handle.value)
        if self.good not in self.options:
            self.good = self.options[0]


def _same_kind(current: object, new: object) -> bool:
    """`new` has the JSON type of the widget's `current` value (numbers: int or float)."""
    if isinstance(current, bool):
        return isinstance(new, bool)
    if isinstance(current, int | float):
        return isinstance(new, int | float) and not isinstance(new, bool)
    if isinstance(current, str):
        return isinstance(new, str)
    if isinstance(current, tuple | list):
        return (
            isinstance(new, tuple | list)
            and len(new) == len(current)
            and all(_same_kind(c, n) for c, n in zip(current, new, strict=True))
        )
    return True


def filter_gui_updates(server: viser.ViserServer, refusals: Refusals) -> None:
    """Refuse, before viser applies it, any GUI update other than a plain value."""
    ws = server._websock_server
    handlers = ws._incoming_handlers.get(viser_messages.GuiUpdateMessage, [])
    original = server.gui._handle_gui_updates
    i = next((k for k, h in enumerate(handlers) if h == original), None)
    if i is None:
        raise GuardError(
            f"cannot filter viser's GUI updates (viser {viser.__version__} may have changed "
            "how it registers them)"
        )
    labels: dict[str, str] = {}

    def label_of(uuid: object) -> str:
        if not isinstance(uuid, str):
            return "?"
        if uuid not in labels:
            handle = server.gui._gui_input_handle_from_uuid.get(uuid)
            labels[uuid] = str(getattr(handle, "label", "?")) if handle is not None else "?"
        return labels[uuid]

    async def filtered(client_id: ClientId, message: Message) -> None:
        if not isinstance(message, viser_messages.GuiUpdateMessage):
            return  # never: viser hands this list GuiUpdateMessages only
        updates = message.updates
        if not isinstance(updates, dict) or set(updates) != {"value"}:
            keys = sorted(map(str, updates)) if isinstance(updates, dict) else updates
            refusals.add(label_of(message.uuid), keys, "only a value may be set")
            return
        uuid = message.uuid
        handle = server.gui._gui_input_handle_from_uuid.get(uuid) if isinstance(uuid, str) else None
        if handle is not None and not _same_kind(handle.value, updates["value"]):
            # viser would cast "12" to 12.0 and true to 1.0: a mistyped value is refused.
            refusals.add(label_of(uuid), updates["value"], "wrong type")
            return
        try:
            await original(client_id, message)
        except Exception as exc:  # viser could not cast it: the widget keeps its value
            refusals.add(label_of(message.uuid), updates["value"], f"{type(exc).__name__}")

    handlers[i] = filtered
