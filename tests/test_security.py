"""Security of a setup: credentials files, certificates, and the hub's enforcement measured
with real zenoh sessions on loopback (a hub listening as a peer, clients connecting to it,
scouting off, every session closed), as `channel.transport.zenoh_config` +
`channel.security.apply_security` build them.

Deliveries are judged without sleeps: a client's messages of one priority reach the hub and
leave it in order, so once a later sentinel has arrived, an earlier message that did not is
known to have been dropped."""

from __future__ import annotations

import argparse
import json
import os
import socket
import stat
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
import zenoh
from cryptography import x509
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

from channel.keys import check_prefix
from channel.security import (
    CONTROL_MAX_BYTES,
    PUBLISHES,
    RATE_LIMITS_HZ,
    TELEOP_MAX_BYTES,
    Role,
    Security,
    access_control,
    apply_security,
    create_credentials,
    downsampling,
    low_pass_filter,
    read_credentials,
)
from channel.transport import (
    TransportConfig,
    TransportError,
    declare_teleop_publisher,
    open_session,
    wait_for_subscribers,
    zenoh_config,
)
from channel.wire import encode_json
from core.modes import MAX_VEHICLES
from quadteleop.certs import HUB_ROLES, make_certs
from quadteleop.commands.certs import add_parser as add_certs_parser

pytestmark = pytest.mark.realtime  # a tier: `make test-fast` leaves it out

TIMEOUT_S = 5.0
PREFIX = "quadteleop/sectest"


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def key(suffix: str) -> str:
    return f"{PREFIX}/{suffix}"


class Inbox:
    """A subscriber callback recording (key, payload, arrival time); waits on an Event."""

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.items: list[tuple[str, bytes, float]] = []
        self.arrived = threading.Condition(self.lock)

    def __call__(self, sample: zenoh.Sample) -> None:
        item = (str(sample.key_expr), sample.payload.to_bytes(), time.monotonic())
        with self.lock:
            self.items.append(item)
            self.arrived.notify_all()

    def wait_for(self, payload: bytes, timeout_s: float = TIMEOUT_S) -> bool:
        with self.lock:
            return self.arrived.wait_for(
                lambda: any(p == payload for _, p, _ in self.items), timeout_s
            )

    def payloads(self, suffix: str) -> list[bytes]:
        with self.lock:
            return [p for k, p, _ in self.items if k == key(suffix)]


class Net:
    """One setup on loopback: `hub()` opens the listener, `client()` the others; all closed."""

    def __init__(self, scheme: str = "tcp", certs: dict[str, Path] | None = None) -> None:
        self.endpoint = f"{scheme}/127.0.0.1:{free_port()}"
        self.certs = certs
        self.sessions: list[zenoh.Session] = []

    def config(self, security: Security, *, cert: str | None = "role") -> zenoh.Config:
        hub = security.hub
        tls: dict[str, str | None] = {}
        if self.certs is not None:
            tls["tls_root_ca"] = str(self.certs["ca"])
            name = str(security.role) if cert == "role" else cert
            if name is not None:
                tls["tls_cert"] = str(self.certs[name])
                tls["tls_key"] = str(self.certs[f"{name}-key"])
        cfg = TransportConfig(
            listen=(self.endpoint,) if hub else (),
            connect=() if hub else (self.endpoint,),
            prefix=PREFIX,
            **tls,  # type: ignore[arg-type]
        )
        c = zenoh_config(cfg)
        apply_security(c, security, PREFIX)
        return c

    def open(self, config: zenoh.Config) -> zenoh.Session:
        session = zenoh.open(config)
        self.sessions.append(session)
        return session

    def hub(self, role: Role = Role.RELAY, **kw: object) -> zenoh.Session:
        return self.open(self.config(Security(role, hub=True, **kw)))  # type: ignore[arg-type]

    def client(self, role: Role, *, cert: str | None = "role", **kw: object) -> zenoh.Session:
        return self.open(self.config(Security(role, **kw), cert=cert))  # type: ignore[arg-type]

    def close(self) -> None:
        for s in reversed(self.sessions):
            s.close()


@pytest.fixture
def net() -> Iterator[Net]:
    n = Net()
    try:
        yield n
    finally:
        n.close()


@pytest.fixture(scope="module")
def creds(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return create_credentials(tmp_path_factory.mktemp("creds") / "setup")


@pytest.fixture(scope="module")
def certs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    return make_certs(tmp_path_factory.mktemp("certs") / "tls", ["hub.example.org", "10.0.0.7"])


def subscribe_all(session: zenoh.Session) -> Inbox:
    inbox = Inbox()
    session.declare_subscriber(key("**"), inbox)
    return inbox


def publisher(session: zenoh.Session, suffix: str) -> zenoh.Publisher:
    pub = declare_teleop_publisher(session, key(suffix))
    assert wait_for_subscribers(pub, TIMEOUT_S), f"no subscriber matched {suffix}"
    return pub


# ---------------------------------------------------------------- credentials files


def test_credentials_file_is_private_and_never_overwritten(tmp_path: Path) -> None:
    path = create_credentials(tmp_path / "new" / "dir")
    assert stat.S_IMODE(path.stat().st_mode) == 0o600
    assert stat.S_IMODE(path.parent.stat().st_mode) == 0o700
    c = read_credentials(path)
    assert set(c) == set(Role) and len(c) == 7
    users = {u for u, _ in c.values()}
    passwords = {p for _, p in c.values()}
    assert len(users) == 7 and len(passwords) == 7
    for role, (user, password) in c.items():
        assert user.startswith(f"{role}.") and len(user) > len(role) + 12
        assert len(password) >= 40 and ":" not in password
        assert password not in repr(c)
    assert read_credentials(create_credentials(tmp_path / "other")) != c  # random each time
    before = path.read_bytes()
    with pytest.raises(FileExistsError, match="refusing to overwrite"):
        create_credentials(path.parent)
    assert path.read_bytes() == before


def test_credentials_file_defects_are_one_line_errors_naming_the_file(tmp_path: Path) -> None:
    good = read_credentials(create_credentials(tmp_path / "good"))
    user, password = good[Role.MASTER]

    def bad(text: str, mode: int = 0o600) -> str:
        p = tmp_path / f"bad{len(list(tmp_path.iterdir()))}"
        p.write_text(text)
        p.chmod(mode)
        with pytest.raises(ValueError) as e:
            read_credentials(p)
        msg = str(e.value)
        assert "\n" not in msg and str(p) in msg and password not in msg
        return msg

    line = f"{user}:{password}\n"
    assert "group or others" in bad(line, 0o640)
    assert "group or others" in bad(line, 0o604)
    assert "not <role>.<id>:<password>" in bad(f"{user} {password}\n")
    assert "not <role>.<id>:<password>" in bad(f"{user}:{password}:x\n")
    assert "unknown role 'pilot'" in bad(f"pilot.{user.split('.')[1]}:{password}\n")
    assert "second entry for role master" in bad(line + line)
    assert "no credentials" in bad("\n\n")
    with pytest.raises(ValueError, match="cannot open") as e:
        read_credentials(tmp_path / "missing")
    assert str(tmp_path / "missing") in str(e.value)
    only = tmp_path / "only-master"
    only.write_text(line)
    only.chmod(0o600)
    assert dict(read_credentials(only)) == {Role.MASTER: (user, password)}  # a subset is fine
    with pytest.raises(ValueError, match="no entry for role slave"):
        apply_security(zenoh.Config(), Security(Role.SLAVE, credentials=only), PREFIX)


def test_security_and_config_sections() -> None:
    assert Security("webui").role is Role.WEBUI  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="unknown role 'pilot'"):
        Security("pilot")  # type: ignore[arg-type]
    assert not Security(Role.MASTER).authenticated
    assert Security(Role.MASTER, mutual_tls=True).authenticated
    published = [k for keys in PUBLISHES.values() for k in keys]
    # 17 keys, and a group's other vehicles' states (the slave's: channel.keys)
    assert len(published) == len(set(published)) == 17 + MAX_VEHICLES - 1
    assert PUBLISHES[Role.MONITOR] == ()
    assert not {"relay/q", "relay/y", "master/q", "slave/y"} & set(RATE_LIMITS_HZ)
    unlimited = {"relay/q", "relay/y", "master/q", "slave/y", "slave/echo", "probe/ping",
                 "probe/pong", "relay/pong"}  # fmt: skip
    assert set(RATE_LIMITS_HZ) == set(published) - unlimited
    acl = access_control(PREFIX, None, mutual_tls=True)
    assert acl["default_permission"] == "deny"
    subjects = {s["id"]: s for s in acl["subjects"]}
    assert subjects["role-webui"] == {"id": "role-webui", "cert_common_names": ["webui"]}
    assert not any(p["id"] == "publish-monitor" for p in acl["policies"])
    sections = {"low_pass_filter": low_pass_filter(PREFIX), "downsampling": downsampling(PREFIX)}
    sections["access_control"] = acl
    for name, section in sections.items():
        zenoh.Config().insert_json5(name, json.dumps(section))  # zenoh accepts each
    with pytest.raises(ValueError, match="bad key prefix"):
        apply_security(zenoh.Config(), Security(Role.MASTER), "quadteleop/*")
    check_prefix(PREFIX)


# ---------------------------------------------------------------- certificates


def test_make_certs_files_names_and_usages(certs: dict[str, Path]) -> None:
    stems = {"ca", "ca-key"} | {s for r in Role for s in (str(r), f"{r}-key")}
    assert set(certs) == stems
    for stem, path in certs.items():
        want = 0o600 if stem.endswith("-key") else 0o644
        assert stat.S_IMODE(path.stat().st_mode) == want, path
    ca = x509.load_pem_x509_certificate(certs["ca"].read_bytes())
    assert ca.extensions.get_extension_for_class(x509.BasicConstraints).value.ca
    for role in Role:
        cert = x509.load_pem_x509_certificate(certs[str(role)].read_bytes())
        assert cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)[0].value == role
        assert cert.issuer == ca.subject
        cert.verify_directly_issued_by(ca)
        eku = cert.extensions.get_extension_for_class(x509.ExtendedKeyUsage).value
        usages = {ExtendedKeyUsageOID.CLIENT_AUTH}
        if role in HUB_ROLES:
            usages.add(ExtendedKeyUsageOID.SERVER_AUTH)
        assert set(eku) == usages
        san = cert.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
        assert set(san.get_values_for_type(x509.DNSName)) == {"hub.example.org", "localhost"}
        assert {str(ip) for ip in san.get_values_for_type(x509.IPAddress)} == {
            "10.0.0.7",
            "127.0.0.1",
            "::1",
        }


def test_make_certs_refuses_to_overwrite_and_bad_input(tmp_path: Path) -> None:
    (tmp_path / "webui-key.pem").write_text("mine")
    with pytest.raises(FileExistsError, match="refusing to overwrite") as e:
        make_certs(tmp_path, [])
    assert "webui-key.pem" in str(e.value) and "\n" not in str(e.value)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["webui-key.pem"]  # nothing written
    with pytest.raises(ValueError, match="bad certificate host 'a b'"):
        make_certs(tmp_path / "x", ["a b"])
    with pytest.raises(ValueError, match="days"):
        make_certs(tmp_path / "x", [], days=0)
    assert not (tmp_path / "x").exists()


def test_certs_subcommand(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    parser = argparse.ArgumentParser(prog="quadteleop")
    add_certs_parser(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(["certs", str(tmp_path / "d"), "--host", "lab", "--days", "30"])
    assert args.host == ["lab"] and args.days == 30
    assert args.handler(args) == 0
    assert (tmp_path / "d" / "master.pem").exists()
    assert "ca-key.pem" in capsys.readouterr().out
    cert = x509.load_pem_x509_certificate((tmp_path / "d" / "relay.pem").read_bytes())
    lifetime = cert.not_valid_after_utc - cert.not_valid_before_utc
    assert 30 * 86400 <= lifetime.total_seconds() <= 30 * 86400 + 3600


# ---------------------------------------------------------------- user/password on the wire


def test_usrpwd_right_credentials_deliver(net: Net, creds: Path) -> None:
    net.hub(credentials=creds)
    inbox = subscribe_all(net.client(Role.SLAVE, credentials=creds))
    master = net.client(Role.MASTER, credentials=creds)
    publisher(master, "master/q").put(b"q-from-master")
    assert inbox.wait_for(b"q-from-master")


def test_usrpwd_no_or_wrong_credentials_cannot_open(net: Net, creds: Path, tmp_path: Path) -> None:
    net.hub(credentials=creds)
    other = read_credentials(create_credentials(tmp_path))  # another setup's file
    user, _ = read_credentials(creds)[Role.MASTER]
    attempts = {
        "none": {},
        "wrong password": {"user": user, "password": other[Role.MASTER][1]},
        "unknown user": dict(zip(("user", "password"), other[Role.MASTER], strict=True)),
    }
    for name, auth in attempts.items():
        c = net.config(Security(Role.MASTER), cert=None)
        for k, v in auth.items():
            c.insert_json5(f"transport/auth/usrpwd/{k}", json.dumps(v))
        t0 = time.monotonic()
        with pytest.raises(zenoh.ZError, match="Unable to connect to any of"):
            net.open(c)
        assert time.monotonic() - t0 < 2.0, name  # refused during the handshake, at once
    # Through the project's opener: it retries for connect_wait_s, then one line.
    cfg = TransportConfig(connect=(net.endpoint,), prefix=PREFIX, connect_wait_s=0.3)
    with pytest.raises(TransportError, match=r"^cannot open zenoh session \(connect tcp/"):
        open_session(cfg)


# ---------------------------------------------------------------- access control


def test_acl_each_role_publishes_only_its_keys(net: Net, creds: Path) -> None:
    net.hub(credentials=creds)
    inbox = subscribe_all(net.client(Role.SLAVE, credentials=creds))
    webui = net.client(Role.WEBUI, credentials=creds)
    # One priority (the teleop publishers'), so the hub handles them in this order.
    forged, hand = publisher(webui, "master/q"), publisher(webui, "master/hand")
    vehicle = publisher(webui, "slave/vehicles/1/state")  # a group's vehicle: the slave's
    declare_teleop_publisher(webui, "quadteleop/elsewhere/master/q").put(b"outside")
    declare_teleop_publisher(webui, key("master/q/deeper")).put(b"deeper")
    forged.put(b"forged-q")
    vehicle.put(b"forged-vehicle")
    hand.put(b"hand")
    assert inbox.wait_for(b"hand")
    assert inbox.payloads("master/hand") == [b"hand"]
    assert inbox.payloads("master/q") == inbox.payloads("master/q/deeper") == []
    assert inbox.payloads("slave/vehicles/1/state") == []
    master = net.client(Role.MASTER, credentials=creds)
    publisher(master, "master/q").put(b"q-from-master")
    assert inbox.wait_for(b"q-from-master")
    slave = net.client(Role.SLAVE, credentials=creds)
    publisher(slave, "slave/vehicles/15/state").put(b"vehicle-from-slave")
    assert inbox.wait_for(b"vehicle-from-slave")
    # The monitor may publish nothing; no sentinel of its own can pass, so a timed wait.
    monitor = net.client(Role.MONITOR, credentials=creds)
    for suffix in ("master/q", "master/hand", "monitor/anything"):
        declare_teleop_publisher(monitor, key(suffix)).put(b"monitor")
    assert not inbox.wait_for(b"monitor", 0.3)


def test_acl_subscriptions_wider_than_the_prefix_receive_nothing(net: Net, creds: Path) -> None:
    hub = net.hub(credentials=creds)
    wide = Inbox()
    net.client(Role.MONITOR, credentials=creds).declare_subscriber("quadteleop/**", wide)
    inbox = subscribe_all(net.client(Role.MONITOR, credentials=creds))
    pub = publisher(net.client(Role.MASTER, credentials=creds), "master/q")
    pub.put(b"q")
    hub.put("quadteleop/elsewhere/hub", b"hub-outside")  # not sent on: egress is P/** only
    hub.put(key("relay/q"), b"hub-inside")  # the hub's own publications are not filtered
    assert inbox.wait_for(b"q") and inbox.wait_for(b"hub-inside")
    assert not wide.wait_for(b"q", 0.3)  # another client: a timed wait
    assert not wide.items


# ---------------------------------------------------------------- mutual TLS


def test_mtls_certificate_common_name_is_the_role(certs: dict[str, Path]) -> None:
    net = Net("tls", certs)
    try:
        net.hub(mutual_tls=True)
        inbox = subscribe_all(net.client(Role.SLAVE, mutual_tls=True))
        webui = net.client(Role.WEBUI, mutual_tls=True)
        forged, hand = publisher(webui, "master/q"), publisher(webui, "master/hand")
        forged.put(b"forged-q")
        hand.put(b"hand")
        assert inbox.wait_for(b"hand")
        assert inbox.payloads("master/q") == []
        # The webui's certificate with the master's role in its config: still the webui.
        impostor = net.client(Role.MASTER, cert="webui", mutual_tls=True)
        publisher(impostor, "master/q").put(b"impostor-q")
        publisher(impostor, "master/hand").put(b"impostor-hand")
        assert inbox.wait_for(b"impostor-hand")
        assert inbox.payloads("master/q") == []
        t0 = time.monotonic()
        with pytest.raises(zenoh.ZError, match="Unable to connect to any of"):
            net.client(Role.MASTER, cert=None, mutual_tls=True)  # no client certificate
        assert time.monotonic() - t0 < 2.0
    finally:
        net.close()


@pytest.mark.parametrize("impostor", [Role.WEBUI, Role.MONITOR])
def test_an_operator_desk_certificate_cannot_pose_as_the_hub(
    certs: dict[str, Path], impostor: Role
) -> None:
    """The web UI's and monitor's certificates have no serverAuth: a rogue hub holding one
    (they sit on the operator's desk) is refused by every client; a hub role's is taken."""
    net = Net("tls", certs)
    try:
        net.hub(impostor, mutual_tls=True)
        with pytest.raises(zenoh.ZError, match="Unable to connect to any of"):
            net.client(Role.MASTER, mutual_tls=True)
    finally:
        net.close()
    net = Net("tls", certs)
    try:
        net.hub(Role.SLAVE, mutual_tls=True)
        net.client(Role.MASTER, mutual_tls=True)
    finally:
        net.close()


def test_mtls_and_usrpwd_must_name_the_same_role(certs: dict[str, Path], creds: Path) -> None:
    net = Net("tls", certs)
    try:
        net.hub(mutual_tls=True, credentials=creds)
        inbox = subscribe_all(net.client(Role.SLAVE, mutual_tls=True, credentials=creds))
        # master's password, webui's certificate: matches no subject, so nothing passes
        # either way.
        mixed = net.client(Role.MASTER, cert="webui", mutual_tls=True, credentials=creds)
        mixed_inbox = subscribe_all(mixed)
        declare_teleop_publisher(mixed, key("master/q")).put(b"mixed-q")
        declare_teleop_publisher(mixed, key("master/hand")).put(b"mixed-hand")
        master = net.client(Role.MASTER, mutual_tls=True, credentials=creds)
        q = publisher(master, "master/q")
        q.put(b"q")
        assert inbox.wait_for(b"q")
        assert inbox.payloads("master/q") == [b"q"] and inbox.payloads("master/hand") == []
        # It hears only its own puts (delivered locally), not the master's: a timed wait, as
        # nothing at all reaches it to serve as a sentinel.
        assert not mixed_inbox.wait_for(b"q", 0.3)
        assert sorted(p for _, p, _ in mixed_inbox.items) == [b"mixed-hand", b"mixed-q"]
    finally:
        net.close()


# ---------------------------------------------------------------- size and rate limits


@pytest.mark.parametrize("enforcer", ["hub", "sender"])
def test_size_limits(net: Net, creds: Path, enforcer: str) -> None:
    """An oversized message is dropped by the hub (the clients unlimited), or by the sender's
    own limits (the hub unlimited); the session carries on."""
    at_hub = enforcer == "hub"
    net.hub(credentials=creds, limit_sizes=at_hub, limit_rates=False)
    inbox = subscribe_all(net.client(Role.SLAVE, credentials=creds, limit_sizes=False))
    master = net.client(Role.MASTER, credentials=creds, limit_sizes=not at_hub)
    q = publisher(master, "master/q")
    q.put(bytes(8 * 1024 * 1024))
    q.put(bytes(TELEOP_MAX_BYTES + 1))
    q.put(b"q" * 44)
    state = declare_teleop_publisher(master, key("master/state"))
    v = (-1.2345678901234567e-05,) * 3
    longest = {"t": 123456.78901234567, "q": v, "hand": v, "force_N": v}
    longest |= {"hand_force_N": v, "ybar": v, "energy_J": v[0]}
    state.put(encode_json(0, 0, longest))  # the master's state at its longest: 496 bytes
    status = declare_teleop_publisher(master, key("master/status"))
    status.put(bytes(CONTROL_MAX_BYTES + 1))
    status.put(b"s" * CONTROL_MAX_BYTES)
    q.put(b"end")
    assert inbox.wait_for(b"end", 10.0)
    assert inbox.payloads("master/q") == [b"q" * 44, b"end"]
    assert len(inbox.payloads("master/state")) == 1
    assert inbox.payloads("master/status") == [b"s" * CONTROL_MAX_BYTES]


def test_rate_limit_flood(net: Net, creds: Path, capsys: pytest.CaptureFixture[str]) -> None:
    hz = RATE_LIMITS_HZ["master/hand"]
    net.hub(Role.SLAVE, credentials=creds)  # the relay is a client, as across machines
    inbox = subscribe_all(net.client(Role.MASTER, credentials=creds))
    webui = net.client(Role.WEBUI, credentials=creds)
    hand = publisher(webui, "master/hand")
    payload = b"h" * 48
    t0 = time.monotonic()
    for _ in range(20_000):
        hand.put(payload)
    t_sent = time.monotonic() - t0
    deadline = time.monotonic() + TIMEOUT_S
    got_end = False
    while not got_end and time.monotonic() < deadline:  # a sentinel that the limit lets by
        hand.put(b"end")
        got_end = inbox.wait_for(b"end", 0.005)
    assert got_end
    with inbox.lock:
        times = [t for k, p, t in inbox.items if k == key("master/hand") and p == payload]
    n = len(times)
    span = times[-1] - t0
    # zenoh passes a message only 1/hz after the last one it passed: at most hz * span + 1
    # between the first put and the last arrival.
    assert 10 <= n <= hz * span + 2, (n, span)
    with capsys.disabled():
        print(
            f"\nflood: 20000 puts in {t_sent:.3f} s, {n} delivered over {span:.3f} s "
            f"({n / span:.0f} Hz; limit {hz:.0f} Hz)"
        )
    # relay/q is not limited: the relay's bunched deliveries all pass.
    relay = net.client(Role.RELAY, credentials=creds)
    rq = publisher(relay, "relay/q")
    for i in range(2000):
        rq.put(i.to_bytes(4, "little"))
    assert inbox.wait_for((1999).to_bytes(4, "little"))
    assert len(inbox.payloads("relay/q")) == 2000


def test_nobody_publishes_as_the_hub_role(net: Net, creds: Path) -> None:
    """With the relay as the hub (quadteleop run), its credentials let no client inject."""
    net.hub(Role.RELAY, credentials=creds)
    inbox = subscribe_all(net.client(Role.SLAVE, credentials=creds))
    thief = net.client(Role.RELAY, credentials=creds)
    rq = publisher(thief, "relay/q")
    master = publisher(net.client(Role.MASTER, credentials=creds), "master/q")
    rq.put(b"forged")
    master.put(b"sentinel")
    assert inbox.wait_for(b"sentinel")
    assert not inbox.wait_for(b"forged", 0.5)  # another client: no ordering, so a margin
    assert inbox.payloads("relay/q") == []


def test_no_authentication_still_confines_to_the_prefix(net: Net) -> None:
    net.hub()
    inbox = subscribe_all(net.client(Role.SLAVE))
    webui = net.client(Role.WEBUI)
    declare_teleop_publisher(webui, "quadteleop/other/master/q").put(b"outside")
    publisher(webui, "master/q").put(b"anyone-q")  # no identities: no per-role rules
    assert inbox.wait_for(b"anyone-q")
    assert len(inbox.items) == 1


def test_shared_memory_is_off(creds: Path) -> None:
    c = zenoh.Config()
    apply_security(c, Security(Role.RELAY, hub=True, credentials=creds), PREFIX)
    assert json.loads(c.get_json("transport/shared_memory/enabled")) is False
    assert json.loads(c.get_json("transport/auth/usrpwd/dictionary_file")) == str(creds)
    assert json.loads(c.get_json("access_control/default_permission")) == "deny"
    assert os.fspath(creds).endswith("credentials")
