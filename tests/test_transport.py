"""Zenoh transport: real peers on loopback (own port per test, no mocks), QoS, latest-wins,
session closing and prompt process exit, configuration errors as one-line ValueErrors."""

import argparse
import os
import shutil
import signal
import socket
import subprocess
import sys
import textwrap
from collections.abc import Iterator
from pathlib import Path

import pytest
import zenoh

from channel.keys import DEFAULT_PREFIX, Keys, check_prefix, session_prefix
from channel.messages import LatestReceiver, Sample
from channel.security import Role, Security
from channel.transport import (
    DEFAULT_ENDPOINT,
    TELEOP_CONGESTION_CONTROL,
    TELEOP_PRIORITY,
    Latest,
    StreamPublisher,
    TransportConfig,
    TransportError,
    add_transport_args,
    check_endpoint,
    close_session,
    declare_teleop_publisher,
    open_session,
    subscribe_latest,
    subscribe_samples,
    transport_config_from_args,
    wait_for_subscribers,
)
from channel.wire import Kind, Reason, Rejects, decode_sample, encode_master_q, encode_slave_y

pytestmark = pytest.mark.realtime  # a tier: `make test-fast` leaves it out

ROOT = Path(__file__).resolve().parents[1]
TIMEOUT_S = 5.0


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def port() -> int:
    return free_port()


@pytest.fixture
def pair(port: int) -> Iterator[tuple[zenoh.Session, zenoh.Session, Keys]]:
    """A listening and a connecting session on tcp/127.0.0.1:<free port>, both closed after."""
    prefix = session_prefix(f"test{port}")
    a = open_session(TransportConfig.loopback_listener(port, prefix))
    try:
        b = open_session(TransportConfig.loopback_connector(port, prefix))
        try:
            yield a, b, Keys(prefix)
        finally:
            close_session(b)
    finally:
        close_session(a)


def test_master_q_samples_cross_between_two_sessions(pair) -> None:
    listener, connector, keys = pair
    q_in = subscribe_samples(listener, keys.master_q, Kind.MASTER_Q, LatestReceiver())
    pub = StreamPublisher(declare_teleop_publisher(connector, keys.master_q))
    assert pub.publisher.priority == TELEOP_PRIORITY == zenoh.Priority.REAL_TIME
    assert pub.publisher.congestion_control == TELEOP_CONGESTION_CONTROL
    assert wait_for_subscribers(pub.publisher, TIMEOUT_S)
    n = 300
    for k in range(n):
        assert pub.put_vec3(Kind.MASTER_Q, (0.001 * k, -0.002 * k, 0.5)) == k
    assert q_in.wait_for(lambda s: s.seq == n - 1, TIMEOUT_S)
    newest = q_in.get()
    assert newest is not None and newest.values == (0.001 * (n - 1), -0.002 * (n - 1), 0.5)
    stats = q_in.stats()
    assert stats is not None
    # BLOCK loses nothing on loopback: every sample arrived, in order, none rejected.
    assert (stats.unique, stats.accepted, stats.stale, stats.duplicate) == (n, n, 0, 0)
    assert stats.loss_rate == 0.0 and q_in.rejects.total == 0
    assert 0.0 < stats.delay.min_s and stats.delay.mean_s < 1.0


def test_latest_wins_keeps_the_newest_and_counts_rejects(pair) -> None:
    listener, connector, keys = pair
    ordered = subscribe_samples(listener, keys.master_q, Kind.MASTER_Q, LatestReceiver())
    arrival = subscribe_samples(listener, keys.master_q, Kind.MASTER_Q)
    pub = declare_teleop_publisher(connector, keys.master_q)
    assert wait_for_subscribers(pub, TIMEOUT_S)
    for k in range(50):
        pub.put(encode_master_q(k, k, (0.0, 0.0, 0.01 * k)))
    pub.put(encode_master_q(10, 10, (0.9, 0.9, 0.0)))  # seq 10 again, as if duplicated late
    pub.put(encode_master_q(51, 51, (float("nan"), 0.0, 0.0)))  # garbage
    pub.put(b"not a message")
    assert ordered.wait_received(53, TIMEOUT_S) and arrival.wait_received(53, TIMEOUT_S)
    assert ordered.get() == Sample(49, 49e-9, (0.0, 0.0, 0.49))  # the stale one did not win
    assert arrival.get() == Sample(10, 10e-9, (0.9, 0.9, 0.0))  # plain slot: last arrival
    stats = ordered.stats()
    assert stats is not None and (stats.accepted, stats.duplicate) == (50, 1)
    for slot in (ordered, arrival):
        assert slot.rejects[Reason.NONFINITE] == 1 and slot.rejects[Reason.SHORT] == 1
    value, recv_time_ns, version = ordered.get_stamped()
    assert value == ordered.get() and recv_time_ns > 0 and version == 50
    ordered.undeclare()
    arrival.undeclare()


def test_offer_is_the_callback_without_zenoh() -> None:
    slot: Latest[Sample] = Latest(lambda d, r: decode_sample(d, Kind.SLAVE_Y, r))
    assert slot.get() is None and not slot.wait(0.0)
    assert slot.offer(encode_slave_y(3, 1, (0.1, 0.2, 0.3)), 10)
    assert not slot.offer(encode_master_q(4, 1, (0.1, 0.2, 0.3)), 11)
    assert slot.get_stamped() == (Sample(3, 1e-9, (0.1, 0.2, 0.3)), 10, 1)
    assert slot.received == 2 and slot.rejects.as_dict() == {"wrong_kind": 1}


CHILD_EXCHANGE = textwrap.dedent(
    """
    import sys
    from channel.keys import Keys
    from channel.transport import (
        StreamPublisher, TransportConfig, declare_teleop_publisher, open_session,
        subscribe_samples, wait_for_subscribers,
    )
    from channel.wire import Kind

    port, prefix, n = int(sys.argv[1]), sys.argv[2], int(sys.argv[3])
    keys = Keys(prefix)
    with open_session(TransportConfig.loopback_connector(port, prefix)) as session:
        y = subscribe_samples(session, keys.slave_y, Kind.SLAVE_Y)
        q = StreamPublisher(declare_teleop_publisher(session, keys.master_q))
        assert wait_for_subscribers(q.publisher, 5.0), "no subscriber for q"
        for k in range(n):
            q.put_vec3(Kind.MASTER_Q, (0.001 * k, 0.0, 0.0))
        ok = y.wait_for(lambda s: s.values == (0.001 * (n - 1), 0.0, 0.0), 5.0)
        print("echoed" if ok else "no echo", y.received, flush=True)
    print("closed", flush=True)
    """
)

CHILD_NO_CLOSE = textwrap.dedent(
    """
    import sys
    from channel.transport import TransportConfig, open_session
    session = open_session(TransportConfig.loopback_connector(int(sys.argv[1])))
    session.declare_subscriber("quadteleop/default/slave/y", lambda sample: None)
    print("leaving without close", flush=True)
    """
)


def run_child(code: str, *args: str, timeout_s: float = 10.0) -> subprocess.CompletedProcess:
    """Run `python -c code args`; a child that has not exited in time gets SIGINT, then KILL."""
    child = subprocess.Popen(
        [sys.executable, "-c", code, *args],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env={**os.environ, "PYTHONPATH": str(ROOT)},
    )
    try:
        out, err = child.communicate(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        child.send_signal(signal.SIGINT)
        try:
            out, err = child.communicate(timeout=2.0)
        except subprocess.TimeoutExpired:
            child.kill()
            out, err = child.communicate()
        pytest.fail(f"child did not exit within {timeout_s} s:\n{out}\n{err}")
    return subprocess.CompletedProcess(child.args, child.returncode, out, err)


def test_a_child_process_exchanges_q_and_y_then_closes_and_exits(port: int) -> None:
    prefix = session_prefix(f"test{port}")
    keys = Keys(prefix)
    n = 200
    with open_session(TransportConfig.loopback_listener(port, prefix)) as session:
        y_pub = declare_teleop_publisher(session, keys.slave_y)
        q_seen = LatestReceiver()
        rejects = Rejects()

        def echo(sample: zenoh.Sample) -> None:  # the slave's role: y = q, same sequence
            q = decode_sample(sample.payload.to_bytes(), Kind.MASTER_Q, rejects)
            if q is not None:
                q_seen.accept(q, 0.0)
                y_pub.put(encode_slave_y(q.seq, round(q.send_time_s * 1e9), q.values))

        session.declare_subscriber(keys.master_q, echo)
        done = run_child(CHILD_EXCHANGE, str(port), prefix, str(n))
    assert done.returncode == 0, done.stderr
    assert done.stdout.split("\n")[0].startswith("echoed"), done.stdout
    assert done.stdout.split("\n")[1] == "closed"
    assert q_seen.unique == n and rejects.total == 0


def test_a_child_that_forgets_to_close_still_exits(port: int) -> None:
    # zenoh's callback threads are non-daemon: without open_session's exit hook this hangs.
    with open_session(TransportConfig.loopback_listener(port)):
        done = run_child(CHILD_NO_CLOSE, str(port), timeout_s=10.0)
    assert done.returncode == 0, done.stderr
    assert done.stdout == "leaving without close\n"


def test_sessions_close_and_refuse_further_use(port: int) -> None:
    with open_session(TransportConfig.loopback_listener(port)) as session:
        pub = declare_teleop_publisher(session, "quadteleop/default/master/q")
    assert session.is_closed()
    with pytest.raises(zenoh.ZError):
        pub.put(b"late")
    close_session(session)  # idempotent


@pytest.mark.parametrize(
    ("endpoint", "role"),
    [
        ("tcp/127.0.0.1", "connect"),
        ("tcp127.0.0.1:7448", "connect"),
        ("foo/127.0.0.1:7448", "listen"),
        ("tcp/127.0.0.1:70000", "listen"),
        ("tcp/127.0.0.1:port", "connect"),
        ("tcp/127.0.0.1:\u00b2", "connect"),
        ("tcp/:7448", "connect"),
        ("tcp/999.1.1.1:7448", "connect"),
        ("tcp/[::1:7448", "listen"),
        ("tcp/[::g]:7448", "listen"),
        ("tcp/bad_host!:7448", "connect"),
        ("tcp/127.0.0.1:0", "connect"),
        ("", "listen"),
    ],
)
def test_a_bad_endpoint_is_a_one_line_value_error_naming_it(endpoint: str, role: str) -> None:
    with pytest.raises(ValueError) as err:
        TransportConfig(**{role: (endpoint,)})
    message = str(err.value)
    assert repr(endpoint) in message and "\n" not in message and role in message


@pytest.mark.parametrize(
    ("endpoint", "role"),
    [
        ("tcp/127.0.0.1:0", "listen"),
        ("tcp/localhost:7448", "connect"),
        ("udp/10.0.0.2:7448", "connect"),
        ("tcp/[::1]:7448", "listen"),
        ("tcp/192.168.0.1:7448#iface=eth0", "connect"),
    ],
)
def test_good_endpoints_pass(endpoint: str, role: str) -> None:
    assert check_endpoint(endpoint, role) == endpoint


def test_endpoints_must_be_a_tuple() -> None:
    with pytest.raises(ValueError, match="tuple"):
        TransportConfig(connect="tcp/127.0.0.1:7448")  # type: ignore[arg-type]


def test_tls_endpoints_need_their_files_named(tmp_path: Path, port: int) -> None:
    with pytest.raises(ValueError, match="needs tls_cert and tls_key"):
        TransportConfig(listen=(f"tls/127.0.0.1:{port}",))
    with pytest.raises(ValueError, match="needs tls_root_ca"):
        TransportConfig(connect=(f"tls/127.0.0.1:{port}",))
    with pytest.raises(ValueError, match="go together"):
        TransportConfig(tls_cert="a.pem")
    cert = tmp_path / "cert.pem"
    cert.write_text("not really a certificate\n")
    missing = tmp_path / "missing-key.pem"
    cfg = TransportConfig(
        listen=(f"tls/127.0.0.1:{port}",), tls_cert=str(cert), tls_key=str(missing)
    )
    with pytest.raises(ValueError) as err:
        open_session(cfg)
    assert str(missing) in str(err.value) and "\n" not in str(err.value)
    assert "tls_key" in str(err.value)


def make_certificates(d: Path) -> tuple[Path, Path, Path]:
    """A CA and a node certificate for 127.0.0.1 / localhost, by openssl (EC P-256)."""

    def openssl(*args: str) -> None:
        subprocess.run(["openssl", *args], cwd=d, check=True, capture_output=True, timeout=30)

    ec = ("-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes")
    days = ("-days", "2")
    openssl("req", "-x509", *ec, "-keyout", "ca.key", "-out", "ca.pem", *days, "-subj", "/CN=qt-ca")
    openssl("req", *ec, "-keyout", "node.key", "-out", "node.csr", "-subj", "/CN=localhost")
    (d / "ext.cnf").write_text(
        "subjectAltName=IP:127.0.0.1,DNS:localhost\nbasicConstraints=CA:FALSE\n"
        "extendedKeyUsage=serverAuth,clientAuth\n"
    )
    ca = ("-CA", "ca.pem", "-CAkey", "ca.key", "-CAcreateserial")
    openssl(
        "x509", "-req", "-in", "node.csr", *ca, "-out", "node.pem", *days, "-extfile", "ext.cnf"
    )
    return d / "ca.pem", d / "node.pem", d / "node.key"


@pytest.mark.skipif(shutil.which("openssl") is None, reason="needs the openssl command")
@pytest.mark.parametrize("mutual", [False, True])
def test_samples_cross_over_tls(tmp_path: Path, port: int, mutual: bool) -> None:
    ca, cert, key = (str(p) for p in make_certificates(tmp_path))
    endpoint = f"tls/127.0.0.1:{port}"
    server = TransportConfig(listen=(endpoint,), tls_root_ca=ca, tls_cert=cert, tls_key=key)
    if mutual:
        client = TransportConfig(connect=(endpoint,), tls_root_ca=ca, tls_cert=cert, tls_key=key)
    else:
        server = TransportConfig(listen=(endpoint,), tls_cert=cert, tls_key=key)
        client = TransportConfig(connect=(endpoint,), tls_root_ca=ca)
    assert server.mutual_tls == client.mutual_tls == mutual
    with open_session(server) as a, open_session(client) as b:
        q_in = subscribe_latest(a, "qt/tls/q", lambda d, r: decode_sample(d, Kind.MASTER_Q, r))
        pub = declare_teleop_publisher(b, "qt/tls/q")
        assert wait_for_subscribers(pub, TIMEOUT_S)
        pub.put(encode_master_q(1, 2, (0.3, 0.2, 0.1)))
        assert q_in.wait(TIMEOUT_S)
        assert q_in.get() == Sample(1, 2e-9, (0.3, 0.2, 0.1))


def test_a_port_in_use_is_a_one_line_transport_error(port: int) -> None:
    with socket.socket() as s:
        s.bind(("127.0.0.1", port))
        s.listen()
        with pytest.raises(TransportError) as err:
            open_session(TransportConfig.loopback_listener(port))
    message = str(err.value)
    assert f"tcp/127.0.0.1:{port}" in message and "\n" not in message and ".rs:" not in message


def test_transport_arguments_round_trip() -> None:
    parser = argparse.ArgumentParser()
    add_transport_args(parser)
    ns = parser.parse_args(
        ["--listen", "tcp/127.0.0.1:7500", "--connect", "tcp/127.0.0.1:7501"]
        + ["--connect", "tcp/10.0.0.2:7448", "--prefix", "quadteleop/lab2"]
    )
    cfg = transport_config_from_args(ns, Role.MASTER)
    assert cfg == TransportConfig(
        listen=("tcp/127.0.0.1:7500",),
        connect=("tcp/127.0.0.1:7501", "tcp/10.0.0.2:7448"),
        prefix="quadteleop/lab2",
        security=Security(Role.MASTER),
    )
    assert cfg.keys.master_q == "quadteleop/lab2/master/q"
    default = transport_config_from_args(parser.parse_args([]), Role.MASTER)
    assert default == TransportConfig(
        connect=(DEFAULT_ENDPOINT,), prefix=DEFAULT_PREFIX, security=Security(Role.MASTER)
    )
    with pytest.raises(ValueError, match="--auth nowhere.json: no such credentials file"):
        transport_config_from_args(parser.parse_args(["--auth", "nowhere.json"]), Role.SLAVE)
    tls = parser.parse_args(
        ["--tls-root-ca", "ca.pem", "--tls-cert", "c.pem", "--tls-key", "k.pem"]
    )
    cfg = transport_config_from_args(tls, Role.MASTER)
    assert (cfg.tls_root_ca, cfg.tls_cert, cfg.tls_key) == ("ca.pem", "c.pem", "k.pem")
    with pytest.raises(ValueError, match="bad zenoh listen endpoint 'tcp/x'"):
        transport_config_from_args(parser.parse_args(["--listen", "tcp/x"]), Role.MASTER)


def test_keys_live_under_one_prefix() -> None:
    keys = Keys(session_prefix("lab2"))
    names = [
        "master_q", "slave_y", "relay_q", "relay_y", "slave_state", "master_hand",
        "master_status", "slave_status", "channel_profile", "channel_stats",
    ]  # fmt: skip
    values = [getattr(keys, n) for n in names]
    assert len(set(values)) == len(values)
    assert all(v.startswith("quadteleop/lab2/") for v in values)
    assert (keys.master_q, keys.relay_y) == ("quadteleop/lab2/master/q", "quadteleop/lab2/relay/y")
    assert keys.slave_q_in(via_relay=True) == keys.relay_q
    assert keys.slave_q_in(via_relay=False) == keys.master_q
    assert keys.master_y_in(via_relay=True) == keys.relay_y
    assert keys.master_y_in(via_relay=False) == keys.slave_y
    assert keys.everything == "quadteleop/lab2/**"
    assert Keys().prefix == DEFAULT_PREFIX


BAD_PREFIXES = ["", "/quadteleop", "quadteleop/", "a//b", "a/*", "a/**", "a/$b", "a b", "a/b#c"]


@pytest.mark.parametrize("prefix", BAD_PREFIXES)
def test_bad_prefixes_are_refused(prefix: str) -> None:
    with pytest.raises(ValueError) as err:
        check_prefix(prefix)
    assert "\n" not in str(err.value)
    with pytest.raises(ValueError):
        TransportConfig(prefix=prefix)


def test_unusable_tls_material_is_one_line_naming_the_option(tmp_path) -> None:
    from channel.transport import zenoh_config
    from quadteleop.certs import make_certs

    certs = make_certs(tmp_path / "tls", [])
    garbage = tmp_path / "garbage.pem"
    garbage.write_text("not a certificate\n")
    ep = "tls/127.0.0.1:7448"
    cases = [
        (dict(tls_root_ca=str(garbage)), "--tls-root-ca"),
        (
            dict(tls_root_ca=str(certs["ca"]), tls_cert=str(certs["master"]),
                 tls_key=str(certs["slave-key"])),
            "--tls-cert",
        ),
        (
            dict(tls_root_ca=str(certs["ca"]), tls_cert=str(tmp_path),
                 tls_key=str(certs["master-key"])),
            "not a regular file",
        ),
    ]  # fmt: skip
    for kw, needle in cases:
        with pytest.raises(ValueError) as err:
            zenoh_config(TransportConfig(connect=(ep,), **kw))
        assert needle in str(err.value) and "\n" not in str(err.value), str(err.value)
