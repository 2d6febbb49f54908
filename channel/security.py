"""Authentication, access control and message limits of a setup, as zenoh configuration.

The hub authenticates every client (user/password per role, or mutual TLS with the role as the
certificate's common name), lets each role publish only its own keys (`PUBLISHES`), and limits
message sizes and per-key rates. Threat model: README.md, "Security"; mechanisms:
docs/design.md, "Security mechanisms".
"""

from __future__ import annotations

import errno
import json
import os
import re
import secrets
import stat
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from enum import StrEnum
from pathlib import Path
from types import MappingProxyType

import zenoh

from channel.keys import VEHICLE_STATE_KEYS, check_prefix
from channel.wire import JSON, MAX_MESSAGE_BYTES, VEC3_MESSAGE, VEHICLE_STATE_MESSAGE


class Role(StrEnum):
    """The processes of a setup; with mutual TLS also their certificates' common names."""

    MASTER = "master"
    SLAVE = "slave"
    RELAY = "relay"
    WEBUI = "webui"
    MONITOR = "monitor"  # a read-only observer (recorders, the launcher's judge)
    PROBE = "probe"  # `quadteleop probe`: measures a link
    ECHO = "echo"  # `quadteleop probe --serve`: answers a probe


# The keys (relative to the prefix) each role publishes; the hub lets it publish no other.
PUBLISHES: Mapping[Role, tuple[str, ...]] = MappingProxyType(
    {
        Role.MASTER: ("master/q", "master/state", "master/status"),
        Role.SLAVE: ("slave/y", "slave/state", "slave/status", "slave/echo", *VEHICLE_STATE_KEYS),
        Role.RELAY: ("relay/q", "relay/y", "channel/stats", "relay/pong"),
        Role.WEBUI: ("master/hand", "master/control", "slave/control", "channel/profile"),
        Role.MONITOR: (),
        Role.PROBE: ("probe/ping",),
        Role.ECHO: ("probe/pong",),
    }
)

# Size limits (payload + attachment, bytes), on every process, both directions. The
# binary streams are at most VEHICLE_STATE_MESSAGE (153 B); master/state is JSON (496 B
# with every float at its longest repr), everything else JSON up to MAX_MESSAGE_BYTES.
TELEOP_KEYS = (
    "master/q",
    "slave/y",
    "relay/q",
    "relay/y",
    "master/hand",
    "slave/echo",
    "slave/state",
    *VEHICLE_STATE_KEYS,
    "probe/ping",
    "probe/pong",
    "relay/pong",
)
TELEOP_MAX_BYTES = 256
MASTER_STATE_MAX_BYTES = 1024
CONTROL_MAX_BYTES = MAX_MESSAGE_BYTES  # 24-byte header + 64 KiB of JSON
# zenoh's defragmentation limit per message (default 1 GiB), a bound on what a peer can
# make this process buffer before any filter sees the message.
RX_MAX_MESSAGE_BYTES = 128 * 1024
assert max(VEC3_MESSAGE.size, VEHICLE_STATE_MESSAGE.size) <= TELEOP_MAX_BYTES

# The hub's ingress rate limits, Hz. zenoh's downsampling passes a message only if at least
# 1/f has passed since the last one it passed on that key from that client: no burst
# allowance, and of a bunch the first passes, the newer ones are dropped. Measured (hub and
# sender in separate processes, loopback, 2 cores): a 500 Hz stream under 2 kHz lost 0 to
# 3.6 % (bunched arrivals; similar under 4 or 8 kHz), a 2 kHz stream under 2 kHz 38 %;
# without downsampling none. So the teleoperation streams (master/q, slave/y, relay/q,
# relay/y, slave/echo) are not limited here: an experiment's losses must be the ones the
# channel injects, and measured. Their receivers bound them instead, with a token bucket
# that allows bursts, checked before decoding (channel.transport.RateLimit). Likewise the
# link probe's pings and pongs (probe/ping, probe/pong, relay/pong): a probe measures the
# link, and the echo answers at most channel.echo.MAX_PROBE_RATE_HZ pings a second.
RATE_LIMITS_HZ: Mapping[str, float] = MappingProxyType(
    {
        "master/hand": 2000.0,  # 60 Hz from the web UI; latest wins, a lost one is harmless
        "slave/state": 240.0,  # 60 Hz
        **dict.fromkeys(VEHICLE_STATE_KEYS, 240.0),  # a group's other vehicles, 60 Hz each
        "master/state": 240.0,  # 60 Hz
        "master/status": 20.0,  # 2 Hz
        "slave/status": 20.0,
        "channel/stats": 20.0,
        "master/control": 20.0,  # commands are spaced >= 0.25 s (webui.app.CONTROL_GAP_S)
        "slave/control": 20.0,
        "channel/profile": 20.0,
    }
)

# The hub never waits on one client's link (issue 19): every put it sends on leaves as DROP,
# whatever its publisher chose, so a client that reads slowly or never loses its own samples
# and stalls nobody else (channel.transport's docstring, README.md "Security"). Messages that
# zenoh sends BLOCK regardless (declarations) close a link that has not taken one for
# HUB_WAIT_BEFORE_CLOSE_US (zenoh's default 5 s): below the slave's 1.5 s hover.
HUB_WAIT_BEFORE_CLOSE_US = 500_000
# Admission on the hub: a connection that has not finished zenoh's handshake within
# HUB_ACCEPT_TIMEOUT_MS is closed (zenoh's default 10 s), at most HUB_ACCEPT_PENDING at once
# (default 100; more are closed at once), so idle connections on tcp/ drain at pending /
# timeout a second. On tls/ they never reach this stage: zenoh 1.10's TLS listener pauses
# 100 ms after every failed TLS handshake (a constant of its build), so N idle connections
# keep new processes out for N / 10 s after they close (README.md, "Security", says what to do).
HUB_ACCEPT_TIMEOUT_MS = 2000
HUB_ACCEPT_PENDING = 1000

CREDENTIALS_FILE = "credentials"
_TOKEN = r"[A-Za-z0-9_-]"  # secrets.token_urlsafe's alphabet: no ':', no whitespace
_LINE = re.compile(rf"(?P<role>[a-z]+)\.{_TOKEN}{{8,}}:(?P<password>{_TOKEN}{{16,}})")
_DATA_MESSAGES = ["put", "delete", "query", "reply"]


@dataclass(frozen=True)
class Credentials(Mapping[Role, tuple[str, str]]):
    """Role -> (user, password), read from `path` (passwords never appear in the repr)."""

    path: Path
    entries: Mapping[Role, tuple[str, str]] = field(repr=False)

    def __getitem__(self, role: Role) -> tuple[str, str]:
        return self.entries[role]

    def __iter__(self) -> Iterator[Role]:
        return iter(self.entries)

    def __len__(self) -> int:
        return len(self.entries)

    def user(self, role: Role) -> str:
        """The user name of `role`."""
        return self.entries[role][0]


def create_credentials(directory: Path) -> Path:
    """Write a new credentials file into `directory` (created 0o700); returns its path.

    One line per role, ``<role>.<random id>:<password>`` (secrets.token_urlsafe), which is
    also the "user:password" dictionary format zenoh reads, so the hub uses this very file
    as its ``transport/auth/usrpwd/dictionary_file``. The file is created 0o600 with
    O_EXCL: an existing one is never replaced (FileExistsError).
    """
    directory = Path(directory)
    directory.mkdir(mode=0o700, parents=True, exist_ok=True)
    path = directory / CREDENTIALS_FILE
    text = "".join(
        f"{role}.{secrets.token_urlsafe(12)}:{secrets.token_urlsafe(32)}\n" for role in Role
    )
    flags = os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_NOFOLLOW", 0)
    try:
        fd = os.open(path, flags, 0o600)
    except FileExistsError:
        raise FileExistsError(
            errno.EEXIST, "credentials file exists; refusing to overwrite it", str(path)
        ) from None
    try:
        os.fchmod(fd, 0o600)
        os.write(fd, text.encode("ascii"))
    finally:
        os.close(fd)
    return path


def read_credentials(path: Path) -> Credentials:
    """The credentials in `path`; a one-line ValueError naming the file for any defect.

    Like ssh with its keys, a file that is not a regular file of this user, or that group
    or others may read or write, is refused. A file may hold a subset of the roles (a
    client's host needs only its own line); each role at most once.
    """
    path = Path(path)
    where = f"credentials file {path}"
    try:
        fd = os.open(path, os.O_RDONLY | getattr(os, "O_NOFOLLOW", 0))
    except OSError as e:
        raise ValueError(f"{where}: cannot open: {e.strerror or e}") from None
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            raise ValueError(f"{where} is not a regular file")
        geteuid = getattr(os, "geteuid", None)
        if geteuid is not None and st.st_uid != geteuid():
            raise ValueError(f"{where} belongs to uid {st.st_uid}, not to this user")
        mode = stat.S_IMODE(st.st_mode)
        if mode & 0o077:
            raise ValueError(
                f"{where} is accessible by group or others (mode {mode:#o}); chmod 600 {path}"
            )
        data = b""
        while chunk := os.read(fd, 65536):
            data += chunk
            if len(data) > 65536:
                raise ValueError(f"{where} is too large for a credentials file")
    except OSError as e:
        raise ValueError(f"{where}: cannot read: {e.strerror or e}") from None
    finally:
        os.close(fd)
    try:
        text = data.decode("ascii")
    except UnicodeDecodeError:
        raise ValueError(f"{where} is not ASCII text") from None
    entries: dict[Role, tuple[str, str]] = {}
    for n, line in enumerate(text.splitlines(), 1):
        if not line.strip():
            continue
        m = _LINE.fullmatch(line)
        if m is None:  # never echo the line: it may hold a password
            raise ValueError(f"{where}: line {n} is not <role>.<id>:<password>")
        try:
            role = Role(m["role"])
        except ValueError:
            raise ValueError(f"{where}: line {n}: unknown role {m['role']!r}") from None
        if role in entries:
            raise ValueError(f"{where}: line {n}: a second entry for role {role}")
        user, _, password = line.partition(":")
        entries[role] = (user, password)
    if not entries:
        raise ValueError(f"{where} holds no credentials")
    return Credentials(path, MappingProxyType(entries))


@dataclass(frozen=True)
class Security:
    """What one process needs to join a secured setup.

    `credentials`: the credentials file (user/password authentication); `hub`: this process
    listens and enforces access control and rate limits on its clients; `mutual_tls`: the
    setup uses mutual TLS (the TLS files themselves are the transport's business,
    `channel.transport.TransportConfig`), so the hub knows each client by its certificate's
    common name, which must be the role's name (`quadteleop.certs`). With both, a client
    must present the password and the certificate of the same role. `limit_sizes` and
    `limit_rates` (the hub's downsampling) can be turned off for measurements.
    """

    role: Role
    credentials: Path | None = None
    hub: bool = False
    mutual_tls: bool = False
    limit_sizes: bool = True
    limit_rates: bool = True

    def __post_init__(self) -> None:
        try:
            object.__setattr__(self, "role", Role(self.role))
        except ValueError:
            roles = ", ".join(Role)
            raise ValueError(f"unknown role {self.role!r}; expected one of {roles}") from None
        if self.credentials is not None:
            object.__setattr__(self, "credentials", Path(self.credentials))

    @property
    def authenticated(self) -> bool:
        """True when clients are told apart (user/password or mutual TLS)."""
        return self.credentials is not None or self.mutual_tls


def access_control(
    prefix: str,
    credentials: Credentials | None,
    mutual_tls: bool,
    hub_role: Role | None = None,
) -> dict[str, JSON]:
    """The hub's ``access_control`` section (deny by default).

    `hub_role`, the hub's own role, publishes from inside the hub: no client may publish as
    it (a client presenting that role's credentials may still subscribe), so that, with the
    relay as the hub, nobody can inject into relay/q or relay/y at all.

    Each role's subject is its user name (with `credentials`) and/or its certificate's
    common name (with `mutual_tls`), both required when both are given. A role may put
    (ingress) only on its `PUBLISHES` keys; every role may declare subscribers on, and
    receive (egress put) every key of, ``<prefix>/**``. Subscriber declarations must pass
    both ways: the hub forwards them to the clients, whose publishers need them for
    matching (`channel.transport.wait_for_subscribers`). Without either, clients cannot be
    told apart: everyone (an empty subject) may then publish and subscribe within the
    prefix, and nothing outside it.
    """
    check_prefix(prefix)
    everything = f"{prefix}/**"
    rules: list[dict[str, JSON]] = [
        {
            "id": "subscribe",
            "messages": ["declare_subscriber"],
            "flows": ["ingress", "egress"],
            "permission": "allow",
            "key_exprs": [everything],
        },
        {
            "id": "receive",
            "messages": ["put"],
            "flows": ["egress"],
            "permission": "allow",
            "key_exprs": [everything],
        },
    ]
    if credentials is None and not mutual_tls:
        rules.append(
            {
                "id": "publish",
                "messages": ["put"],
                "flows": ["ingress"],
                "permission": "allow",
                "key_exprs": [everything],
            }
        )
        subjects: list[dict[str, JSON]] = [{"id": "anyone"}]
        policies: list[dict[str, JSON]] = [
            {"id": "anyone", "rules": ["subscribe", "receive", "publish"], "subjects": ["anyone"]}
        ]
    else:
        roles = [r for r in Role if credentials is None or r in credentials]
        subjects = []
        policies = []
        for role in roles:
            subject: dict[str, JSON] = {"id": f"role-{role}"}
            if credentials is not None:
                subject["usernames"] = [credentials.user(role)]
            if mutual_tls:
                subject["cert_common_names"] = [str(role)]
            subjects.append(subject)
            if PUBLISHES[role] and role != hub_role:
                rules.append(
                    {
                        "id": f"publish-{role}",
                        "messages": ["put"],
                        "flows": ["ingress"],
                        "permission": "allow",
                        "key_exprs": [f"{prefix}/{k}" for k in PUBLISHES[role]],
                    }
                )
                policies.append(
                    {
                        "id": f"publish-{role}",
                        "rules": [f"publish-{role}"],
                        "subjects": [f"role-{role}"],
                    }
                )
        policies.append(
            {
                "id": "everyone",
                "rules": ["subscribe", "receive"],
                "subjects": [f"role-{role}" for role in roles],  # the ids of `subjects`
            }
        )
    return {
        "enabled": True,
        "default_permission": "deny",
        "rules": rules,
        "subjects": subjects,
        "policies": policies,
    }


def low_pass_filter(prefix: str) -> list[dict[str, JSON]]:
    """The ``low_pass_filter`` section: size limits by key, both flows, every process.

    zenoh applies the smallest limit among the filters whose key expression includes the
    message's key; messages over it are dropped silently (the session stays up).
    """
    check_prefix(prefix)
    common = {"flows": ["ingress", "egress"], "messages": list(_DATA_MESSAGES)}
    return [
        {
            "id": "teleop",
            **common,
            "key_exprs": [f"{prefix}/{k}" for k in TELEOP_KEYS],
            "size_limit": TELEOP_MAX_BYTES,
        },
        {
            "id": "master-state",
            **common,
            "key_exprs": [f"{prefix}/master/state"],
            "size_limit": MASTER_STATE_MAX_BYTES,
        },
        {"id": "any", **common, "key_exprs": ["**"], "size_limit": CONTROL_MAX_BYTES},
    ]


def downsampling(prefix: str) -> list[dict[str, JSON]]:
    """The hub's ``downsampling`` section: `RATE_LIMITS_HZ` on the puts it receives."""
    check_prefix(prefix)
    return [
        {
            "id": "hub-ingress",
            "flows": ["ingress"],
            "messages": ["put"],
            "rules": [
                {"key_expr": f"{prefix}/{k}", "freq": hz} for k, hz in RATE_LIMITS_HZ.items()
            ],
        }
    ]


def hub_egress_qos(prefix: str) -> list[dict[str, JSON]]:
    """The hub's ``qos/network`` section: every put it sends on in the prefix leaves as DROP."""
    check_prefix(prefix)
    return [
        {
            "id": "hub-egress-drop",
            "messages": ["put", "delete"],
            "flows": ["egress"],
            "key_exprs": [f"{prefix}/**"],
            "overwrite": {"congestion_control": "drop"},
        }
    ]


def apply_security(config: zenoh.Config, security: Security, prefix: str) -> None:
    """Insert `security` for the setup under `prefix` into `config`.

    Every process: its user and password if the credentials file has its role (required of
    a client), the size limits (`low_pass_filter`, ``transport/link/rx/max_message_size``)
    and shared memory off (measured: with it on, zenoh hands large payloads over in shared
    memory, past the defragmentation limit). The hub also: the credentials file as its
    user/password dictionary, `access_control`, `downsampling`, `hub_egress_qos` and the
    admission limits (``HUB_*``). Raises ValueError (one
    line) for a bad prefix or credentials file.
    """
    check_prefix(prefix)
    credentials = None
    if security.credentials is not None:
        credentials = read_credentials(security.credentials)
        if security.role in credentials:
            user, password = credentials[security.role]
            config.insert_json5("transport/auth/usrpwd/user", json.dumps(user))
            config.insert_json5("transport/auth/usrpwd/password", json.dumps(password))
        elif not security.hub:
            raise ValueError(
                f"credentials file {security.credentials} has no entry for role {security.role}"
            )
    config.insert_json5("transport/shared_memory/enabled", "false")
    if security.limit_sizes:
        config.insert_json5("low_pass_filter", json.dumps(low_pass_filter(prefix)))
        config.insert_json5("transport/link/rx/max_message_size", str(RX_MAX_MESSAGE_BYTES))
    if not security.hub:
        return
    if security.credentials is not None:
        config.insert_json5(
            "transport/auth/usrpwd/dictionary_file", json.dumps(str(security.credentials))
        )
    acl = access_control(prefix, credentials, security.mutual_tls, security.role)
    config.insert_json5("access_control", json.dumps(acl))
    config.insert_json5("qos/network", json.dumps(hub_egress_qos(prefix)))
    block = "transport/link/tx/queue/congestion_control/block/wait_before_close"
    config.insert_json5(block, str(HUB_WAIT_BEFORE_CLOSE_US))
    config.insert_json5("transport/unicast/accept_timeout", str(HUB_ACCEPT_TIMEOUT_MS))
    config.insert_json5("transport/unicast/accept_pending", str(HUB_ACCEPT_PENDING))
    if security.limit_rates:
        config.insert_json5("downsampling", json.dumps(downsampling(prefix)))
