"""Who may load the page and open the websocket: Host, Origin and token checks.

`install_guard` puts the check in front of viser's page and every websocket upgrade: the Host
one of the server's own names (against DNS rebinding), the Origin its own or an allowed one, the
token in the URL's path or query, never in a cookie. Refusals are HTTP 403, counted and logged.
Design: docs/design.md, "Web UI", "Admission" (the reasons, and the hook into viser).
"""

from __future__ import annotations

import asyncio
import gc
import hmac
import http
import os
import re
import secrets
import threading
from collections.abc import Awaitable, Callable, Mapping
from dataclasses import dataclass, field
from urllib.parse import parse_qs, parse_qsl, urlencode, urlsplit

import viser
import websockets.asyncio.server
from websockets.asyncio.server import ServerConnection
from websockets.http11 import Request, Response

from channel.logs import RateLimitedLog

TOKEN_ENV = "QUADTELEOP_WEBUI_TOKEN"
TOKEN_RE = re.compile(r"[A-Za-z0-9_.~-]{16,256}")  # URL- and cookie-safe, not guessable
DEFAULT_PORTS = {"http": 80, "https": 443}
PAGE_HEADERS = {
    "X-Frame-Options": "DENY",
    "Content-Security-Policy": "frame-ancestors 'none'",
    "X-Content-Type-Options": "nosniff",
    "Referrer-Policy": "no-referrer",
}
FORBIDDEN_TEXT = (
    "Forbidden: this web UI serves only its own origin (and --allow-origin ones), with its "
    "token where one is required: open the URL it printed.\n"
)


class GuardError(RuntimeError):
    """The admission guard cannot be set up (bad origin, bad token, viser changed)."""


def shown(value: object, limit: int = 60) -> str:
    """`value` for a log line or a note: repr, without control characters, bounded."""
    text = repr(value)
    text = "".join(c if c.isprintable() else "?" for c in text)
    return text if len(text) <= limit else text[: limit - 3] + "..."


# ---------------------------------------------------------------- names


def _url_host(host: str) -> str:
    return f"[{host}]" if ":" in host else host


def parse_host_header(value: str) -> tuple[str, int | None] | None:
    """(host, port or None) of a Host header, lowercased; None if malformed."""
    v = value.strip().lower()
    if not v or any(c.isspace() or c in "/?#@\\" for c in v):
        return None
    if v.startswith("["):
        end = v.find("]")
        if end < 0:
            return None
        host, rest = v[1:end], v[end + 1 :]
        if rest and not rest.startswith(":"):
            return None
        port_text = rest[1:] if rest else None
    else:
        host, sep, port_text = v.rpartition(":")
        if not sep:
            host, port_text = v, None
        elif ":" in host:
            return None  # an IPv6 address without brackets
    if not host:
        return None
    if port_text is None:
        return host, None
    if not port_text.isdigit() or not 0 < int(port_text) < 65536:
        return None
    return host, int(port_text)


def parse_origin(value: str) -> tuple[str, str, int] | None:
    """(scheme, host, port) of an origin (http or https, no path); None if malformed."""
    v = value.strip()
    try:
        parts = urlsplit(v)
        port = parts.port
    except ValueError:
        return None
    scheme = parts.scheme.lower()
    if scheme not in DEFAULT_PORTS or not parts.hostname:
        return None
    if parts.path not in ("", "/") or parts.query or parts.fragment or parts.username:
        return None
    return scheme, parts.hostname.lower(), port if port is not None else DEFAULT_PORTS[scheme]


def origin_text(origin: tuple[str, str, int]) -> str:
    scheme, host, port = origin
    return f"{scheme}://{_url_host(host)}:{port}"


def listen_names(host: str, port: int, loopback: bool) -> set[tuple[str, int | None]]:
    """The (host, port) pairs a Host header may name for a server on `host`:`port`."""
    hosts = ("127.0.0.1", "localhost", "::1") if loopback else (host.lower().strip("[]"),)
    names: set[tuple[str, int | None]] = {(h, port) for h in hosts}
    if port == DEFAULT_PORTS["http"]:
        names |= {(h, None) for h in hosts}
    return names


def resolve_token(environ: Mapping[str, str] | None = None) -> str:
    """The token: $QUADTELEOP_WEBUI_TOKEN if set, else a fresh random one."""
    env = os.environ if environ is None else environ
    token = env.get(TOKEN_ENV, "")
    if not token:
        return secrets.token_urlsafe(24)
    if not TOKEN_RE.fullmatch(token):
        raise GuardError(
            f"{TOKEN_ENV} must be 16 to 256 characters of A-Z a-z 0-9 _ . ~ - "
            "(e.g. python -c 'import secrets; print(secrets.token_urlsafe(24))')"
        )
    return token


# ---------------------------------------------------------------- admission


@dataclass(frozen=True, slots=True)
class Verdict:
    """What the guard decided about one request."""

    reason: str | None  # None: admitted; else the refusal's reason (a counter key)
    detail: str = ""  # for the log line
    redirect: str | None = None  # admitted page load to send to this URL (the token's path)
    path: str | None = None  # the path (and query) viser is given: the token's prefix cut off


@dataclass
class Admission:
    """The admission rules of one server, and the counts of what they refused."""

    host: str
    port: int
    loopback: bool
    token: str
    require_token: bool
    allow_origins: tuple[str, ...] = ()
    log: Callable[[str], None] = print
    refused: dict[str, int] = field(default_factory=dict)  # refusals by reason
    admitted: dict[str, int] = field(default_factory=dict)  # admissions, by how
    _origins: set[tuple[str, str, int]] = field(default_factory=set, init=False)
    _names: set[tuple[str, int | None]] = field(default_factory=set, init=False)
    _lock: threading.Lock = field(default_factory=threading.Lock, init=False)
    _rate_log: RateLimitedLog | None = field(default=None, init=False)

    def __post_init__(self) -> None:
        if not TOKEN_RE.fullmatch(self.token):
            raise GuardError("the web UI token must be 16 to 256 URL-safe characters")
        self._names = listen_names(self.host, self.port, self.loopback)
        for url in self.allow_origins:
            o = parse_origin(url)
            if o is None:
                raise GuardError(f"--allow-origin {url!r}: expected http(s)://HOST[:PORT], no path")
            self._origins.add(o)
            self._names.add((o[1], o[2]))
            if o[2] == DEFAULT_PORTS[o[0]]:
                self._names.add((o[1], None))
        self._rate_log = RateLimitedLog(self.log)

    @property
    def cookie_name(self) -> str:
        """The token cookie's name in earlier versions, which is now only ever expired."""
        return f"quadteleop-token-{self.port}"

    def url(self, shown_host: str | None = None) -> str:
        """The URL to open, with the token when one is required."""
        base = f"http://{_url_host(shown_host or self.host)}:{self.port}/"
        return f"{base}?token={self.token}" if self.require_token else base

    def refused_total(self) -> int:
        with self._lock:
            return sum(self.refused.values())

    def counts(self) -> dict[str, int]:
        with self._lock:
            return dict(self.refused)

    def _token_ok(self, candidate: str | None) -> bool:
        if not candidate:
            return False
        return hmac.compare_digest(candidate.encode("utf-8"), self.token.encode("utf-8"))

    def _cookie_token(self, request: Request) -> str | None:
        for header in request.headers.get_all("Cookie"):
            for part in header.split(";"):
                name, sep, value = part.strip().partition("=")
                if sep and name == self.cookie_name:
                    return value.strip().strip('"')
        return None

    def check(self, request: Request) -> Verdict:
        """Admit or refuse one request (an HTTP GET or a websocket upgrade)."""
        upgrade = request.headers.get("Upgrade", "").lower() == "websocket"
        hosts = request.headers.get_all("Host")
        if len(hosts) != 1:
            return Verdict("host", f"{len(hosts)} Host headers")
        host = parse_host_header(hosts[0])
        if host is None or host not in self._names:
            return Verdict("host", f"Host {shown(hosts[0])} is not a name of this server")
        origins = request.headers.get_all("Origin")
        if len(origins) > 1:
            return Verdict("origin", "several Origin headers")
        origin = parse_origin(origins[0]) if origins else None
        if origins:
            same = origin == ("http", host[0], host[1] if host[1] is not None else 80)
            if origin is None or not (same or origin in self._origins):
                return Verdict("origin", f"Origin {shown(origins[0])} is not allowed")
        parts = urlsplit(request.path)
        query_tokens = parse_qs(parts.query).get("token", [])
        by_query = bool(query_tokens) and self._token_ok(query_tokens[0])
        first, slash, rest = parts.path[1:].partition("/")
        by_path = self._token_ok(first)
        has_token = by_query or by_path
        if query_tokens and not by_query:
            return Verdict("token", "wrong token")
        if self.require_token and not has_token:
            return Verdict("token", "no token (open the URL the web UI printed)")
        if upgrade and not origins and not has_token:
            return Verdict("no-origin", "a websocket without Origin and without the token")
        how = "query" if by_query else "path" if by_path else "open"
        if not upgrade and (by_query or not slash and by_path):
            # A page: to the token's path, whence the browser sends the token to this UI only.
            # Relative, so that a proxy serving the UI under a path of its own keeps it.
            tail = rest if by_path else parts.path[1:]
            up = "../" * parts.path[1:].count("/") or "./"
            query = urlencode([kv for kv in parse_qsl(parts.query, True) if kv[0] != "token"])
            location = f"{up}{self.token}/{tail}" + (f"?{query}" if query else "")
            return Verdict(None, how, redirect=location)
        if by_path:  # viser serves its files from /: cut the token's prefix off
            return Verdict(None, how, path=f"/{rest}" + (f"?{parts.query}" if parts.query else ""))
        return Verdict(None, how)

    def note(self, verdict: Verdict, peer: object, upgrade: bool) -> None:
        """Count a verdict; log a refusal (rate-limited)."""
        with self._lock:
            if verdict.reason is None:
                self.admitted[verdict.detail] = self.admitted.get(verdict.detail, 0) + 1
                return
            self.refused[verdict.reason] = n = self.refused.get(verdict.reason, 0) + 1
        what = "websocket" if upgrade else "HTTP request"
        peer_text = peer[0] if isinstance(peer, tuple) and peer else shown(peer)
        assert self._rate_log is not None
        self._rate_log(
            f"webui: refused {what} from {peer_text}: {verdict.detail} "
            f"({verdict.reason} refusals: {n})"
        )

    def has_old_cookie(self, request: Request) -> bool:
        """Whether `request` carries the token cookie an earlier version set."""
        return self._cookie_token(request) is not None

    def expired_cookie_header(self) -> str:
        """A Set-Cookie value that removes that cookie from the browser."""
        return f"{self.cookie_name}=; Path=/; Max-Age=0; HttpOnly; SameSite=Strict"

    def process_request(self, inner: ProcessRequest | None) -> ProcessRequest:
        """A websockets `process_request` that checks first, then calls `inner`."""
        return _Guarded(self, inner)


# What websockets calls with each opening handshake (`Server.process_request`).
ProcessRequest = Callable[[ServerConnection, Request], Awaitable[Response | None] | Response | None]


class _Guarded:
    """`Admission.process_request`: the admission's checks, then websockets' own handler."""

    def __init__(self, admission: Admission, inner: ProcessRequest | None) -> None:
        self.quadteleop_guard = admission  # how install_guard and guard_of recognise it
        self.inner = inner

    async def __call__(self, connection: ServerConnection, request: Request) -> Response | None:
        admission = self.quadteleop_guard
        upgrade = request.headers.get("Upgrade", "").lower() == "websocket"
        try:
            verdict = admission.check(request)
        except Exception as exc:  # a malformed request: refuse, never serve it
            verdict = Verdict("malformed", f"{type(exc).__name__}")
        admission.note(verdict, getattr(connection, "remote_address", None), upgrade)
        if verdict.reason is not None:
            return connection.respond(http.HTTPStatus.FORBIDDEN, FORBIDDEN_TEXT)
        # viser accepts 50 MiB messages (for its renders); a browser sends this UI a few
        # kB at a time, and each accepted megabyte costs several in the process for good.
        protocol = getattr(connection, "protocol", None)
        if protocol is not None and hasattr(protocol, "max_message_size"):
            protocol.max_message_size = MAX_CLIENT_MESSAGE_BYTES
        response: Response | None
        if verdict.redirect is not None:
            response = connection.respond(http.HTTPStatus.SEE_OTHER, "")
            response.headers["Location"] = verdict.redirect
            response.headers["Cache-Control"] = "no-store"
        else:
            if verdict.path is not None:
                request = Request(verdict.path, request.headers)
            response = await self._inner(connection, request)
        if isinstance(response, Response):
            for name, value in PAGE_HEADERS.items():
                response.headers[name] = value
            if admission.has_old_cookie(request):
                response.headers["Set-Cookie"] = admission.expired_cookie_header()
        return response

    async def _inner(self, connection: ServerConnection, request: Request) -> Response | None:
        response = self.inner(connection, request) if self.inner is not None else None
        if isinstance(response, Awaitable):  # a coroutine or a future: as websockets does
            response = await response
        return response


MAX_CLIENT_MESSAGE_BYTES = 256 * 1024  # largest websocket message taken from a browser


def _servers_of(loop: asyncio.AbstractEventLoop) -> list[websockets.asyncio.server.Server]:
    return [
        o
        for o in gc.get_objects()
        if isinstance(o, websockets.asyncio.server.Server) and o.loop is loop
    ]


def install_guard(server: viser.ViserServer, admission: Admission) -> None:
    """Put `admission` in front of viser's HTTP handler and websocket upgrades."""
    ws = server._websock_server  # viser.infra.WebsockServer
    loop = ws._background_event_loop
    found = _servers_of(loop) if loop is not None else []
    if loop is None or len(found) != 1:
        raise GuardError(
            f"cannot guard viser's web server (found {len(found)} websockets servers on its "
            f"loop; viser {viser.__version__} may have changed how it serves)"
        )
    target = found[0]

    async def swap() -> None:
        # On viser's loop, so that no connection starts its handshake half-way through:
        # the ones already accepted (before the guard) are closed; clients reconnect.
        if not hasattr(target.process_request, "quadteleop_guard"):
            target.process_request = admission.process_request(target.process_request)
        for connection in list(target.handlers):
            connection.transport.abort()

    asyncio.run_coroutine_threadsafe(swap(), loop).result(timeout=10.0)


def guard_of(server: viser.ViserServer) -> Admission | None:
    """The admission guard in front of `server` (None if there is none): for tests."""
    loop = server._websock_server._background_event_loop
    for s in _servers_of(loop) if loop is not None else []:
        guard = getattr(s.process_request, "quadteleop_guard", None)
        if isinstance(guard, Admission):
            return guard
    return None


def counts_text(counts: Mapping[str, int]) -> str:
    """ "3 (origin 2, host 1)" """
    total = sum(counts.values())
    parts = ", ".join(f"{k} {v}" for k, v in sorted(counts.items(), key=lambda kv: -kv[1]))
    return f"{total} ({parts})" if parts else "0"
