"""The flight keys fly the vehicle whatever panel control was used last.

The page's hotkeys are viser commands (`add_command(hotkey=...)`); viser's client binds
them with Mantine's `useHotkeys`, which ignores every key whose target is an INPUT, a
TEXTAREA, a SELECT or a contentEditable element. A panel control keeps the keyboard focus
once used: a dropdown (Mantine's searchable Select is a text input), a number field, a
checkbox. So after choosing a channel profile with the mouse, I/J/K/L went into the
dropdown's search ("paper-500msiii") and the vehicle did not move; after a click on a
button, Space (LAND) also clicked that button again.

viser offers no hook on its key handling, so the page gets a small key handler of its own
(sent once through viser's `RunJavascriptMessage`, as viser itself sends plotly.js; it stays
in the messages every new or reconnecting client receives, and installs itself once per
page). In the capture phase, before any control sees it, a flight key (no Ctrl, Alt or Meta)
whose target is a focused control is taken from that control: the event is cancelled, the
control blurred, and the same key dispatched again from the page's body, where viser's
hotkeys take it. Only a text being edited keeps its keys: a textarea, a contentEditable
element, a text input that is neither a number field nor a closed dropdown (an open
dropdown's search, the command palette's).

Nothing is timed. Disabling the dropdown for a moment after a choice (so that the browser
drops its focus) depends on the page rendering the disabled state: viser's client applies
the server's messages in its render loop, and a page slow to render (swiftshader, a busy
machine) takes "disabled" and "enabled" in one batch, never disabled in between.
"""

from __future__ import annotations

import json
from collections.abc import Iterable

import viser
from viser import _messages as viser_messages

SCRIPT_FLAG = "__quadteleopFlightKeys"  # set on `window` once the handler is installed

_SCRIPT = """
(() => {
  if (window.%(flag)s) return;
  window.%(flag)s = true;
  const keys = new Set(%(keys)s);
  const textTypes = new Set(["text", "search", "email", "password", "url", "tel"]);
  const editing = (el) => {
    if (el.isContentEditable || el.tagName === "TEXTAREA") return true;
    if (el.tagName !== "INPUT" || el.readOnly || el.disabled) return false;
    if (!textTypes.has((el.getAttribute("type") || "text").toLowerCase())) return false;
    if (el.inputMode === "decimal" || el.inputMode === "numeric") return false;
    if (el.getAttribute("role") === "combobox") {
      return el.getAttribute("aria-expanded") === "true";
    }
    return true;
  };
  window.addEventListener("keydown", (e) => {
    if (!e.isTrusted || e.ctrlKey || e.altKey || e.metaKey || e.shiftKey) return;
    if (e.isComposing) return;
    if (!keys.has(e.key.toLowerCase())) return;
    const el = e.target;
    if (!(el instanceof HTMLElement) || el === document.body) return;
    if (el === document.documentElement || el.tagName === "CANVAS" || editing(el)) return;
    e.preventDefault();
    e.stopImmediatePropagation();
    el.blur();
    document.body.dispatchEvent(new KeyboardEvent("keydown", {
      key: e.key, code: e.code, repeat: e.repeat,
      bubbles: true, cancelable: true,
    }));
  }, true);
})();
"""


def event_key(hotkey: str) -> str:
    """The KeyboardEvent.key, lowercased, of a viser hotkey ("I" -> "i", "space" -> " ")."""
    return " " if hotkey.lower() == "space" else hotkey.lower()


def flight_keys_script(hotkeys: Iterable[str]) -> str:
    """The page's key handler for `hotkeys` (viser hotkey names)."""
    keys = sorted({event_key(k) for k in hotkeys})
    return _SCRIPT % {"flag": SCRIPT_FLAG, "keys": json.dumps(keys)}


def install_flight_keys(server: viser.ViserServer, hotkeys: Iterable[str]) -> None:
    """Send the key handler to every client of `server`, present and future."""
    server.gui._websock_interface.queue_message(
        viser_messages.RunJavascriptMessage(source=flight_keys_script(hotkeys))
    )
