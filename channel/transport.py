"""Zenoh sessions, QoS and latest-wins subscriptions shared by every process.

One process of a setup listens as the hub, the others connect to it, with no discovery; the
streams and statuses are published DROP and not express, commands BLOCK; a subscription keeps
only the newest message. Sessions must be closed (`open_session` is a context manager).
Design: docs/design.md, "Transport" (the topology, and the measurements behind the QoS).
"""

from __future__ import annotations

import argparse
import errno
import ipaddress
import json
import math
import re
import secrets
import socket
import ssl
import sys
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Generic, TypeVar

import zenoh

from channel.keys import DEFAULT_PREFIX, Keys, check_prefix
from channel.messages import LatestReceiver, ReceiverStats, Sample
from channel.security import Role, Security, apply_security
from channel.wire import (
    JSON,
    MAX_MESSAGE_BYTES,
    VEC3_MESSAGE_SIZE,
    Kind,
    Reason,
    Rejects,
    VehicleState,
    decode_sample,
    encode_json,
    encode_vec3,
    encode_vehicle_state,
)

T = TypeVar("T")

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7448"  # next to zenohd's 7447, so a local router can coexist
PROTOCOLS = ("tcp", "udp", "tls", "quic")  # endpoint protocols accepted here

TELEOP_PRIORITY = zenoh.Priority.REAL_TIME
TELEOP_CONGESTION_CONTROL = zenoh.CongestionControl.DROP  # newest wins: see the module docstring
CONTROL_PRIORITY = zenoh.Priority.DATA
CONTROL_CONGESTION_CONTROL = zenoh.CongestionControl.BLOCK  # one-shot commands
STATUS_CONGESTION_CONTROL = zenoh.CongestionControl.DROP  # periodic: the next one replaces it
# Batches per priority queue of every link (zenoh's default 2, its maximum 16; allocated lazily,
# 64 KiB each, so some 20,000 samples of 48 bytes before a DROP stream loses one).
TX_QUEUE_BATCHES = 16
# zenoh.open in peer mode waits up to scouting/delay (default 500 ms) for the connect
# endpoints, and on loopback it often waits the whole delay although connected in 3 ms.
OPEN_WAIT_MS = 100

_ENDPOINT_HELP = f"expected <{'|'.join(PROTOCOLS)}>/<host>:<port>, e.g. {DEFAULT_ENDPOINT}"
_ENDPOINT = re.compile(r"(?P<proto>[^/]*)/(?P<addr>[^?#]*)(?P<meta>[?#].*)?")
_LABEL = r"[A-Za-z0-9](?:[A-Za-z0-9-]{0,61}[A-Za-z0-9])?"
_HOSTNAME = re.compile(rf"{_LABEL}(?:\.{_LABEL})*")
_RUST_LOCATION = re.compile(r" at /\S+?\.rs:\d+\.?")


def bind_problem(host: str, port: int) -> tuple[str, str] | None:
    """Why `port` cannot be listened on at `host`, or None if it can (bound once and freed).

    Returns (kind, text): kind "host" (the name does not resolve), "in use", or "other".
    SO_REUSEADDR as asyncio's and zenoh's listeners set it, so that TIME_WAIT counts as free.
    """
    try:
        infos = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM, flags=socket.AI_PASSIVE)
    except (socket.gaierror, UnicodeError) as exc:
        return "host", (exc.strerror if isinstance(exc, socket.gaierror) else None) or str(exc)
    family, _, _, _, address = infos[0]
    with socket.socket(family, socket.SOCK_STREAM) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind(address)
        except OSError as exc:
            kind = "in use" if exc.errno == errno.EADDRINUSE else "other"
            return kind, exc.strerror or str(exc)
    return None


class TransportError(RuntimeError):
    """Zenoh refused to open a session (port in use, unreachable TLS material, ...)."""


def check_endpoint(endpoint: str, role: str = "connect") -> str:
    """`endpoint` if it is ``<proto>/<host>:<port>[?metadata][#config]``, else a ValueError.

    `role` is "listen" or "connect": port 0 (any free port) makes sense only for listening.
    The error is one line and names the endpoint.
    """

    def bad(why: str) -> ValueError:
        return ValueError(f"bad zenoh {role} endpoint {endpoint!r}: {why}; {_ENDPOINT_HELP}")

    if not isinstance(endpoint, str):
        raise bad("not a string")
    m = _ENDPOINT.fullmatch(endpoint)
    if m is None:
        raise bad("no '/' between protocol and address")
    proto, addr = m["proto"], m["addr"]
    if proto not in PROTOCOLS:
        raise bad(f"unknown protocol {proto!r}")
    host, sep, port_text = addr.rpartition(":")
    if not sep or not host:
        raise bad("address must be <host>:<port>")
    if not (port_text.isascii() and port_text.isdigit()) or not 0 <= int(port_text) <= 65535:
        raise bad(f"port {port_text!r} is not in 0..65535")
    if int(port_text) == 0 and role != "listen":
        raise bad("port 0 is only meaningful for listen")
    if host.startswith("["):
        if not host.endswith("]"):
            raise bad(f"unclosed '[' in host {host!r}")
        try:
            ipaddress.IPv6Address(host[1:-1])
        except ValueError:
            raise bad(f"{host!r} is not an IPv6 address") from None
    elif not _HOSTNAME.fullmatch(host):
        raise bad(f"{host!r} is not a host name or IPv4 address")
    elif host.replace(".", "").isdigit():
        try:
            ipaddress.IPv4Address(host)
        except ValueError:
            raise bad(f"{host!r} is not an IPv4 address") from None
    return endpoint


@dataclass(frozen=True, slots=True)
class TransportConfig:
    """How one process joins the zenoh network of its setup.

    TLS: a process that listens on a ``tls/`` endpoint needs `tls_cert` and `tls_key` (its
    identity); one that connects to a ``tls/`` endpoint needs `tls_root_ca` (to verify the
    listener). Given all three, the process uses mutual TLS: it presents its certificate when
    connecting and demands one, signed by `tls_root_ca`, from whoever connects to it.
    """

    listen: tuple[str, ...] = ()  # endpoints this process listens on
    connect: tuple[str, ...] = ()  # endpoints this process connects to
    multicast_scouting: bool = False  # zenoh multicast discovery (off: explicit endpoints)
    gossip_scouting: bool = False  # zenoh gossip discovery (off: explicit endpoints)
    tls_root_ca: str | None = None  # PEM file of the CA that signed the peers' certificates
    tls_cert: str | None = None  # PEM file of this process's certificate
    tls_key: str | None = None  # PEM file of this process's private key
    prefix: str = DEFAULT_PREFIX  # key prefix of the setup (channel.keys)
    connect_wait_s: float = 10.0  # a client retries this long for its hub to come up, s
    security: Security | None = None  # role, credentials; None: an open setup (no auth)

    def __post_init__(self) -> None:
        for role in ("listen", "connect"):
            endpoints = getattr(self, role)
            if isinstance(endpoints, str) or not isinstance(endpoints, tuple):
                raise ValueError(f"{role} must be a tuple of endpoints, got {endpoints!r}")
            for e in endpoints:
                check_endpoint(e, role)
        check_prefix(self.prefix)
        if (self.tls_cert is None) != (self.tls_key is None):
            raise ValueError("tls_cert and tls_key go together (--tls-cert, --tls-key)")
        for e in self.listen:
            if e.startswith("tls/") and self.tls_cert is None:
                raise ValueError(
                    f"listen endpoint {e!r} needs tls_cert and tls_key (--tls-cert, --tls-key)"
                )
        for e in self.connect:
            if e.startswith("tls/") and self.tls_root_ca is None:
                raise ValueError(f"connect endpoint {e!r} needs tls_root_ca (--tls-root-ca)")

    @property
    def keys(self) -> Keys:
        """The key expressions of this setup."""
        return Keys(self.prefix)

    @property
    def mutual_tls(self) -> bool:
        """True when all three TLS files are given."""
        return None not in (self.tls_root_ca, self.tls_cert, self.tls_key)

    @classmethod
    def loopback_listener(cls, port: int, prefix: str = DEFAULT_PREFIX) -> TransportConfig:
        """The process every other one connects to, on tcp/127.0.0.1:`port`."""
        return cls(listen=(f"tcp/127.0.0.1:{port}",), prefix=prefix)

    @classmethod
    def loopback_connector(cls, port: int, prefix: str = DEFAULT_PREFIX) -> TransportConfig:
        """A process connecting to tcp/127.0.0.1:`port`."""
        return cls(connect=(f"tcp/127.0.0.1:{port}",), prefix=prefix)


def _tls_file(path: str, field: str, what: str) -> str:
    p = Path(path)
    flag = "--" + field.replace("_", "-")
    if not p.exists():
        raise ValueError(f"{what} file not found: {path} ({field}, {flag})")
    if not p.is_file():
        raise ValueError(f"{flag} {path}: not a regular file ({what})")
    return str(p.resolve())


def _check_tls_material(ca: str | None, cert: str | None, key: str | None) -> None:
    """One line naming the option for a CA, certificate or key that TLS cannot use."""
    ctx = ssl.SSLContext(ssl.PROTOCOL_TLS_CLIENT)
    if ca is not None:
        try:
            ctx.load_verify_locations(cafile=ca)
        except (ssl.SSLError, OSError) as exc:
            why = getattr(exc, "reason", None) or exc
            raise ValueError(
                f"--tls-root-ca {ca}: not a usable PEM CA certificate ({why})"
            ) from None
    if cert is not None and key is not None:
        try:
            ctx.load_cert_chain(cert, key)
        except (ssl.SSLError, OSError) as exc:
            why = getattr(exc, "reason", None) or exc
            raise ValueError(
                f"--tls-cert {cert} / --tls-key {key}: not a usable PEM certificate and "
                f"matching private key ({why})"
            ) from None


def zenoh_config(cfg: TransportConfig) -> zenoh.Config:
    """The zenoh.Config of `cfg`: exactly the given endpoints, TLS files checked.

    The listen list replaces zenoh's peer default (every interface, a random port), so that
    a process opens no listener it was not asked for.
    """
    c = zenoh.Config()
    # A process that only connects is a client: its hub (a listening peer or a zenoh router)
    # routes for it. Two peers connected to a common peer hear nothing of each other (no
    # gossip), while clients of one hub reach every other client (measured, zenoh 1.10).
    c.insert_json5("mode", json.dumps("peer" if cfg.listen else "client"))
    c.insert_json5("listen/endpoints", json.dumps(list(cfg.listen)))
    c.insert_json5("connect/endpoints", json.dumps(list(cfg.connect)))
    c.insert_json5("scouting/multicast/enabled", json.dumps(cfg.multicast_scouting))
    c.insert_json5("scouting/gossip/enabled", json.dumps(cfg.gossip_scouting))
    c.insert_json5("scouting/delay", json.dumps(OPEN_WAIT_MS))
    for queue in ("control", "real_time", "data"):
        c.insert_json5(f"transport/link/tx/queue/size/{queue}", str(TX_QUEUE_BATCHES))
    tls = "transport/link/tls/"
    ca = cert = key = None
    if cfg.tls_root_ca is not None:
        ca = _tls_file(cfg.tls_root_ca, "tls_root_ca", "TLS root CA certificate")
    if cfg.tls_cert is not None and cfg.tls_key is not None:
        cert = _tls_file(cfg.tls_cert, "tls_cert", "TLS certificate")
        key = _tls_file(cfg.tls_key, "tls_key", "TLS private key")
    _check_tls_material(ca, cert, key)
    if ca is not None:
        c.insert_json5(tls + "root_ca_certificate", json.dumps(ca))
    if cert is not None and key is not None:
        for side in ("listen", "connect"):
            c.insert_json5(f"{tls}{side}_certificate", json.dumps(cert))
            c.insert_json5(f"{tls}{side}_private_key", json.dumps(key))
    if cfg.mutual_tls:
        c.insert_json5(tls + "enable_mtls", "true")
    if cfg.security is not None:
        sec = replace(cfg.security, hub=bool(cfg.listen), mutual_tls=cfg.mutual_tls)
        apply_security(c, sec, cfg.prefix)
    return c


def security_warnings(cfg: TransportConfig) -> list[str]:
    """What an operator must be told about how open this process's setup is."""
    out = []
    sec = cfg.security
    if cfg.listen and not cfg.mutual_tls and (sec is None or not sec.authenticated):
        where = ", ".join(cfg.listen)
        out.append(
            f"listening on {where} without authentication: any process that reaches it can "
            "join the setup and publish (give --auth FILE, or mutual TLS with --tls-cert, "
            "--tls-key and --tls-root-ca)"
        )
        if any(e.startswith("tls/") for e in cfg.listen):
            out.append(
                "TLS without client certificates encrypts, but it is no access control: "
                "anyone holding the CA certificate, which is no secret, can join"
            )
    return out


def _diagnose_tls(cfg: TransportConfig) -> str | None:
    """Why a TLS connection to the hub fails, if a handshake of our own can tell."""
    for endpoint in cfg.connect:
        if not endpoint.startswith("tls/") or cfg.tls_root_ca is None:
            continue
        host, _, port = endpoint[4:].split("?")[0].split("#")[0].rpartition(":")
        host = host.strip("[]")
        ctx = ssl.create_default_context(cafile=cfg.tls_root_ca)
        if cfg.tls_cert and cfg.tls_key:
            ctx.load_cert_chain(cfg.tls_cert, cfg.tls_key)
        try:
            with socket.create_connection((host, int(port)), timeout=2.0) as raw:
                with ctx.wrap_socket(raw, server_hostname=host):
                    return None
        except ssl.SSLCertVerificationError as exc:
            return (
                f"TLS: the certificate of {endpoint} does not verify against --tls-root-ca "
                f"{cfg.tls_root_ca} ({exc.verify_message})"
            )
        except (ssl.SSLError, OSError, ValueError):
            return None
    return None


_open_sessions: dict[int, zenoh.Session] = {}
_open_sessions_lock = threading.Lock()
_exit_hook_installed = False


def _close_open_sessions() -> None:
    with _open_sessions_lock:
        sessions = list(_open_sessions.values())
        _open_sessions.clear()
    for s in sessions:
        s.close()


def _track(session: zenoh.Session) -> None:
    global _exit_hook_installed
    with _open_sessions_lock:
        for key in [k for k, s in _open_sessions.items() if s.is_closed()]:
            del _open_sessions[key]
        _open_sessions[id(session)] = session
        if not _exit_hook_installed:
            # atexit is too late: the interpreter joins non-daemon threads, zenoh's callback
            # threads among them, before atexit handlers run. This hook runs before the join.
            # A private CPython function (3.9+), hence absent from typeshed.
            threading._register_atexit(_close_open_sessions)  # type: ignore[attr-defined]
            _exit_hook_installed = True


def _one_line(e: BaseException) -> str:
    text = _RUST_LOCATION.sub("", str(e))
    return " ".join(text.split())


def open_session(cfg: TransportConfig) -> zenoh.Session:
    """Open a zenoh session for `cfg`; use it as ``with open_session(cfg) as session:``.

    Raises ValueError for a missing TLS file and TransportError (one line, zenoh's reason)
    when zenoh refuses, e.g. a listen port already in use.
    """
    # A client cannot open before its hub listens, and the hub may still be starting up:
    # retry for `connect_wait_s`.
    deadline = time.monotonic() + (0.0 if cfg.listen else cfg.connect_wait_s)
    tls_checked = False
    while True:
        try:
            session = zenoh.open(zenoh_config(cfg))
            break
        except zenoh.ZError as e:
            diagnosis = None if tls_checked else _diagnose_tls(cfg)
            tls_checked = True
            if diagnosis is not None:
                raise TransportError(f"cannot open zenoh session: {diagnosis}") from None
            if time.monotonic() < deadline:
                time.sleep(0.1)
                continue
            roles = [("listen", x) for x in cfg.listen] + [("connect", x) for x in cfg.connect]
            where = ", ".join(f"{role} {x}" for role, x in roles) or "no endpoints"
            hint = ""
            if cfg.connect and cfg.security is not None and cfg.security.authenticated:
                hint = " (is the hub up, and does it accept this process's credentials?)"
            elif cfg.connect and cfg.mutual_tls:
                hint = " (is the hub up, and does it accept this process's certificate?)"
            elif cfg.connect:
                hint = " (is the hub up? A hub that authenticates, as run's does, needs --auth)"
            raise TransportError(
                f"cannot open zenoh session ({where}): {_one_line(e)}{hint}"
            ) from None
    _track(session)
    for line in security_warnings(cfg):
        print(f"warning: {line}", file=sys.stderr, flush=True)
    return session


def close_session(session: zenoh.Session) -> None:
    """Close `session` (idempotent; undeclares its publishers and subscribers)."""
    session.close()
    with _open_sessions_lock:
        _open_sessions.pop(id(session), None)


def declare_teleop_publisher(
    session: zenoh.Session,
    key: str,
    *,
    priority: zenoh.Priority = TELEOP_PRIORITY,
    congestion_control: zenoh.CongestionControl = TELEOP_CONGESTION_CONTROL,
) -> zenoh.Publisher:
    """A publisher for a 1-2 kHz stream: real-time priority, DROP, batched only under
    back-pressure (see the module docstring)."""
    return session.declare_publisher(
        key, express=False, priority=priority, congestion_control=congestion_control
    )


def declare_control_publisher(session: zenoh.Session, key: str) -> zenoh.Publisher:
    """A publisher for low-rate JSON control and status: default priority, never dropped."""
    return session.declare_publisher(
        key, priority=CONTROL_PRIORITY, congestion_control=CONTROL_CONGESTION_CONTROL
    )


def declare_status_publisher(session: zenoh.Session, key: str) -> zenoh.Publisher:
    """A publisher for a periodic status or state: default priority, DROP (a real-time loop
    that publishes it never waits on the network; the next one replaces a lost one)."""
    return session.declare_publisher(
        key, priority=CONTROL_PRIORITY, congestion_control=STATUS_CONGESTION_CONTROL
    )


def wait_for_subscribers(publisher: zenoh.Publisher, timeout_s: float) -> bool:
    """Wait until some subscriber matches `publisher`; False on timeout.

    Messages put before a match reach nobody: a sender that must not lose its first messages
    (tests, one-shot commands) waits here first.
    """
    matched = threading.Event()
    listener = publisher.declare_matching_listener(
        lambda status: matched.set() if status.matching else None
    )
    try:
        # The listener first, then the current status: a match in between is not missed.
        # zenoh 1.10's stub says matching_status is a bool; it is a zenoh.MatchingStatus.
        if publisher.matching_status.matching:  # type: ignore[attr-defined]
            return True
        return matched.wait(timeout_s)
    finally:
        listener.undeclare()


def new_epoch() -> int:
    """A stream identity for a sender that starts: 32 random bits, never 0."""
    return secrets.randbelow((1 << 32) - 1) + 1


class StreamPublisher:
    """One stream's publisher and sequence counter: stamps, encodes and puts each message.

    Each publisher draws its own epoch (`new_epoch`) and numbers from 0, so a restarted sender
    is a new stream to its receivers (`channel.messages.LatestReceiver`).
    """

    __slots__ = ("publisher", "next_seq", "epoch")

    def __init__(
        self, publisher: zenoh.Publisher, first_seq: int = 0, epoch: int | None = None
    ) -> None:
        self.publisher = publisher
        self.next_seq = first_seq  # sequence number of the next message
        self.epoch = new_epoch() if epoch is None else epoch  # this stream's identity

    def _put(self, data: bytes) -> int:
        self.publisher.put(data)
        seq = self.next_seq
        self.next_seq = seq + 1
        return seq

    def put_vec3(self, kind: Kind, v: tuple[float, ...], send_time_ns: int | None = None) -> int:
        """Send a MASTER_Q, SLAVE_Y or HAND_TARGET sample; returns its sequence number."""
        t = time.monotonic_ns() if send_time_ns is None else send_time_ns
        return self._put(encode_vec3(kind, self.next_seq, t, v, self.epoch))

    def put_vehicle_state(self, state: VehicleState, send_time_ns: int | None = None) -> int:
        """Send a VEHICLE_STATE message; returns its sequence number."""
        t = time.monotonic_ns() if send_time_ns is None else send_time_ns
        return self._put(encode_vehicle_state(self.next_seq, t, state, self.epoch))

    def put_json(self, obj: Mapping[str, JSON], send_time_ns: int | None = None) -> int:
        """Send a JSON message; returns its sequence number."""
        t = time.monotonic_ns() if send_time_ns is None else send_time_ns
        return self._put(encode_json(self.next_seq, t, obj, self.epoch))


class Latest(Generic[T]):
    """Latest-wins slot filled by a zenoh subscriber callback: one value, never a queue.

    Each payload is decoded (`decode(data, rejects)`, which returns None for a rejected
    one) and, if valid, replaces the value held. With a `receiver`, values must be `Sample`s
    and only those the receiver accepts (newer than every earlier one) replace the value, so
    a stale sample reordered by the channel cannot hide a newer one; the receiver's delay
    and loss statistics then describe the stream. Thread-safe: the callback writes under a
    lock, readers copy under it.
    """

    def __init__(
        self,
        decode: Callable[[bytes, Rejects], T | None],
        receiver: LatestReceiver | None = None,
        *,
        max_rate_hz: float | None = None,
        max_bytes: int = MAX_MESSAGE_BYTES,
    ) -> None:
        self._decode = decode
        self._receiver = receiver
        self._limit = None if max_rate_hz is None else RateLimit(max_rate_hz)
        self._max_bytes = max_bytes
        self._cond = threading.Condition(threading.Lock())
        self._value: T | None = None
        self._recv_time_ns = 0
        self._version = 0  # number of values stored so far
        self.rejects = Rejects()  # payloads the decoder refused, by reason
        self.received = 0  # payloads that arrived, valid or not
        self.subscriber: zenoh.Subscriber[None] | None = None  # set by subscribe_latest

    def on_sample(self, sample: zenoh.Sample) -> bool:
        """The zenoh callback: over-long or over-rate payloads are dropped before decoding.
        True if the sample is now the value held."""
        payload = sample.payload
        if len(payload) > self._max_bytes:
            with self._cond:
                self.received += 1
                self.rejects.add(Reason.SIZE)
            return False
        return self.offer(payload.to_bytes(), time.monotonic_ns())

    def offer(self, data: bytes, recv_time_ns: int) -> bool:
        """Decode `data`, arrived at `recv_time_ns`; True if it is now the value held."""
        with self._cond:
            self.received += 1
            self._cond.notify_all()
            limit = self._limit
            if limit is not None and not limit.allow(recv_time_ns * 1e-9):
                self.rejects.add(Reason.RATE)
                return False
            value = self._decode(data, self.rejects)
            if value is None:
                return False
            rx = self._receiver
            if rx is not None:
                if not isinstance(value, Sample):  # a receiver judges Samples only
                    raise TypeError(f"a LatestReceiver needs Samples, got {type(value).__name__}")
                if not rx.accept(value, recv_time_ns * 1e-9):
                    return False
            self._value = value
            self._recv_time_ns = recv_time_ns
            self._version += 1
            return True

    @property
    def version(self) -> int:
        """How many values have been stored; a reader compares it with its last read."""
        return self._version

    def get(self) -> T | None:
        """The newest value (None before the first)."""
        with self._cond:
            return self._value

    def get_stamped(self) -> tuple[T | None, int, int]:
        """(newest value, its receive time in monotonic ns, version), read together."""
        with self._cond:
            return self._value, self._recv_time_ns, self._version

    def wait(self, timeout_s: float, newer_than: int = 0) -> bool:
        """Wait until `version` exceeds `newer_than`; False on timeout."""
        with self._cond:
            return self._cond.wait_for(lambda: self._version > newer_than, timeout_s)

    def wait_for(self, predicate: Callable[[T], bool], timeout_s: float) -> bool:
        """Wait until the value held satisfies `predicate`; False on timeout."""
        with self._cond:
            return self._cond.wait_for(
                lambda: self._value is not None and predicate(self._value), timeout_s
            )

    def wait_received(self, count: int, timeout_s: float) -> bool:
        """Wait until `count` payloads have arrived (valid or not); False on timeout."""
        with self._cond:
            return self._cond.wait_for(lambda: self.received >= count, timeout_s)

    def stats(self) -> ReceiverStats | None:
        """The receiver's statistics (None without a receiver)."""
        with self._cond:
            return None if self._receiver is None else self._receiver.stats()

    def reject_counts(self) -> dict[str, int]:
        """Everything this stream dropped, by reason: the wire's and the receiver's."""
        with self._cond:
            out = self.rejects.as_dict()
            rx = self._receiver
            if rx is not None:
                for name in ("stale", "duplicate", "jumped", "foreign"):
                    n = getattr(rx, name)
                    if n:
                        out[name] = n
                if rx.switches:
                    out["stream_switches"] = rx.switches
            return out

    def reset_receiver(self, receiver: LatestReceiver) -> None:
        """Start judging freshness anew (e.g. a sender restarted and numbers from scratch)."""
        with self._cond:
            self._receiver = receiver

    def undeclare(self) -> None:
        """Stop receiving (closing the session does it too)."""
        if self.subscriber is not None:
            self.subscriber.undeclare()
            self.subscriber = None


def subscribe_latest(
    session: zenoh.Session,
    key: str,
    decode: Callable[[bytes, Rejects], T | None],
    receiver: LatestReceiver | None = None,
    *,
    max_rate_hz: float | None = None,
    max_bytes: int = MAX_MESSAGE_BYTES,
) -> Latest[T]:
    """Subscribe `key` into a new `Latest` slot (see there); it lives until undeclared.

    zenoh keeps a callback subscriber alive even when its Python object is dropped, so the
    slot holds it for `Latest.undeclare`.
    """
    slot = Latest(decode, receiver, max_rate_hz=max_rate_hz, max_bytes=max_bytes)
    slot.subscriber = session.declare_subscriber(key, slot.on_sample)
    return slot


def subscribe_samples(
    session: zenoh.Session,
    key: str,
    kind: Kind,
    receiver: LatestReceiver | None = None,
    *,
    max_rate_hz: float | None = None,
) -> Latest[Sample]:
    """Subscribe a MASTER_Q, SLAVE_Y or HAND_TARGET stream into a latest-wins slot."""

    def decode(data: bytes, rejects: Rejects) -> Sample | None:
        return decode_sample(data, kind, rejects)

    return subscribe_latest(
        session, key, decode, receiver, max_rate_hz=max_rate_hz, max_bytes=VEC3_MESSAGE_SIZE
    )


class RateLimit:
    """Token bucket: at most `rate_hz` events per second on average, bursts of `burst`.

    The callbacks that feed the real-time loops check it before decoding, so that a flood
    costs a comparison per message, not a decode (and, further on, nothing in the loop).
    """

    __slots__ = ("rate_hz", "burst", "_tokens", "_t_s")

    def __init__(self, rate_hz: float, burst: float | None = None) -> None:
        if not (math.isfinite(rate_hz) and rate_hz > 0):
            raise ValueError(f"rate_hz must be a finite number > 0, got {rate_hz!r}")
        self.rate_hz = rate_hz
        self.burst = max(1.0, rate_hz * 0.1) if burst is None else burst
        self._tokens = self.burst
        self._t_s = -math.inf

    def allow(self, now_s: float) -> bool:
        """Take one token at `now_s` (monotonic s); False when the bucket is empty."""
        tokens = min(self.burst, self._tokens + (now_s - self._t_s) * self.rate_hz)
        self._t_s = now_s
        if tokens >= 1.0:
            self._tokens = tokens - 1.0
            return True
        self._tokens = tokens
        return False


def add_transport_args(parser: argparse.ArgumentParser) -> None:
    """Add --listen, --connect (repeatable), --prefix and the --tls-* options to `parser`."""
    g = parser.add_argument_group("zenoh transport")
    g.add_argument(
        "--listen",
        action="append",
        default=[],
        metavar="ENDPOINT",
        help="zenoh endpoint to listen on, e.g. tcp/127.0.0.1:7448 (repeatable)",
    )
    g.add_argument(
        "--connect",
        action="append",
        default=[],
        metavar="ENDPOINT",
        help=f"zenoh endpoint to connect to (repeatable; default {DEFAULT_ENDPOINT} "
        "when neither --listen nor --connect is given)",
    )
    g.add_argument(
        "--prefix",
        default=DEFAULT_PREFIX,
        help=f"key prefix of this setup, e.g. quadteleop/lab2 (default {DEFAULT_PREFIX})",
    )
    g.add_argument(
        "--auth",
        type=Path,
        metavar="FILE",
        help="credentials file of the setup (quadteleop run makes one per run): "
        "user/password authentication, and on the hub access control per role",
    )
    g.add_argument("--tls-root-ca", metavar="PEM", help="CA certificate that signed the peers'")
    g.add_argument("--tls-cert", metavar="PEM", help="this process's TLS certificate")
    g.add_argument("--tls-key", metavar="PEM", help="this process's TLS private key")


def transport_config_from_args(ns: argparse.Namespace, role: Role) -> TransportConfig:
    """The TransportConfig of `role` from `add_transport_args` options (ValueError if bad).

    With --auth, or with mutual TLS, the process joins as `role` (and a hub enforces each
    role's access); the size limits of `channel.security` apply in every case.
    """
    listen = tuple(ns.listen or ())
    connect = tuple(ns.connect or ())
    if not listen and not connect:
        connect = (DEFAULT_ENDPOINT,)
    auth = getattr(ns, "auth", None)
    if auth is not None and not Path(auth).is_file():
        raise ValueError(f"--auth {auth}: no such credentials file")
    return TransportConfig(
        listen=listen,
        connect=connect,
        tls_root_ca=ns.tls_root_ca,
        tls_cert=ns.tls_cert,
        tls_key=ns.tls_key,
        prefix=ns.prefix,
        security=Security(role, credentials=auth),
    )
