"""Start viser on exactly the host and port asked for, or fail with one line.

No 0.0.0.0 by default, no next free port, no "share" tunnel; the admission guard stands in
front before `start_viser` returns. Design: docs/design.md, "Web UI", "Serving".
"""

from __future__ import annotations

import contextlib
import io
import ipaddress
import logging
import sys

import viser

from channel.logs import RateLimitedLog
from channel.transport import bind_problem
from webui.guard import Admission, GuardError, install_guard

LOOPBACK_NAMES = ("localhost",)


class WebUIError(RuntimeError):
    """The web UI cannot start (port taken, bad host); its message is one line."""


def is_loopback(host: str) -> bool:
    """True if `host` only accepts connections from this machine."""
    if host in LOOPBACK_NAMES:
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def check_port_free(host: str, port: int) -> None:
    """Raise WebUIError unless `port` can be bound on `host` (as viser will bind it)."""
    if not 1 <= port <= 65535:
        raise WebUIError(f"port must be in 1..65535, got {port}")
    problem = bind_problem(host, port)
    if problem is None:
        return
    kind, why = problem
    if kind == "host":
        raise WebUIError(f"cannot listen on {host}: {why}")
    raise WebUIError(
        f"cannot listen on {host}:{port}: {why} (another web UI running? choose another --port)"
    )


class _OneLine(logging.Handler):
    """websockets' own log (a failed handshake, a handler that raised) as rate-limited lines.

    By default each is a 13-line traceback on stderr: a client sending undecodable or
    unknown messages could write hundreds of kilobytes a second.
    """

    def __init__(self) -> None:
        super().__init__(logging.WARNING)
        self._log = RateLimitedLog(lambda line: print(line, file=sys.stderr, flush=True))

    def emit(self, record: logging.LogRecord) -> None:
        why = f": {type(record.exc_info[1]).__name__}" if record.exc_info else ""
        self._log(f"webui: websocket: {record.getMessage():.120}{why}")


def quiet_websockets_log() -> None:
    """Route the websockets library's log through `_OneLine` (once per process)."""
    logger = logging.getLogger("websockets")
    if not any(isinstance(h, _OneLine) for h in logger.handlers):
        logger.addHandler(_OneLine())
        logger.propagate = False


def start_viser(host: str, port: int, label: str, admission: Admission) -> viser.ViserServer:
    """A running ViserServer bound to exactly `host`:`port`, guarded by `admission`, or
    WebUIError."""
    check_port_free(host, port)
    quiet_websockets_log()
    with contextlib.redirect_stdout(io.StringIO()):  # viser's banner: the URL without its token
        server = _NoShareServer(host=host, port=port, label=label, verbose=False)
    if server.get_port() != port:
        # Taken between the check and viser's bind: viser moved on to another port.
        taken = server.get_port()
        server.stop()
        raise WebUIError(
            f"cannot listen on {host}:{port}: address already in use "
            f"(viser fell back to {taken}; choose another --port)"
        )
    try:
        install_guard(server, admission)
    except GuardError as exc:
        server.stop()
        raise WebUIError(str(exc)) from None
    server.gui.configure_theme(show_share_button=False)
    return server


class _NoShareServer(viser.ViserServer):
    """A ViserServer that refuses share requests.

    viser's handler of a client's share request calls `self.request_share_url`: a page (or
    a crafted client) cannot open a tunnel to the internet."""

    def request_share_url(self, verbose: bool = True) -> None:
        return None

    def stop(self) -> None:
        with contextlib.redirect_stdout(io.StringIO()):  # "(viser) Server stopped"
            super().stop()
