"""The flight keys fly the vehicle whatever panel control was used last.

A key handler sent to the page takes a flight key from a focused control and dispatches it
again from the page's body. Design: docs/design.md, "Web UI", "Keys".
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
