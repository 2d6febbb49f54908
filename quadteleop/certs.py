"""Certificates for mutual TLS between the processes of a setup (``quadteleop certs DIR``).

One private CA signs one certificate per role, the role's name as its common name; nothing is
ever overwritten. Design: docs/design.md, "Security mechanisms".
"""

from __future__ import annotations

import argparse
import datetime as dt
import errno
import ipaddress
import os
import re
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, TypeVar

if TYPE_CHECKING:  # imported where used: cryptography takes 55 ms to import, and the
    # command line builds this parser for every command
    from cryptography import x509
    from cryptography.hazmat.primitives.asymmetric import ec

from channel.security import Role

P = TypeVar("P", bound=argparse.ArgumentParser)  # the CLI's parser class

CA_NAME = "quadteleop CA"
DEFAULT_HOSTS = ("localhost", "127.0.0.1", "::1")  # always in every certificate
# Roles that may be a setup's hub (listen): only their certificates may serve TLS, so that a
# web UI's or monitor's certificate, which sits on the operator's desk, cannot pose as the
# hub (TLS clients check the server's certificate for serverAuth).
HUB_ROLES = frozenset({Role.MASTER, Role.SLAVE, Role.RELAY})
CLOCK_SKEW = dt.timedelta(minutes=5)  # certificates are valid from a little before now

_LABEL = r"[A-Za-z0-9](?:[A-Za-z0-9-]{0,61}[A-Za-z0-9])?"
_DNS_NAME = re.compile(rf"(?:\*\.)?{_LABEL}(?:\.{_LABEL})*")


def certificate_hosts(hosts: Sequence[str]) -> list[str]:
    """The hosts every certificate names, each once, in order: `hosts`, then DEFAULT_HOSTS
    (IP addresses in their canonical form, names in lower case); ValueError for a bad one."""
    return [key for key, _ in _host_names(hosts)]


def _subject_alt_names(hosts: Sequence[str]) -> list[x509.GeneralName]:
    return [name for _, name in _host_names(hosts)]


def _host_names(hosts: Sequence[str]) -> list[tuple[str, x509.GeneralName]]:
    from cryptography import x509

    names: list[tuple[str, x509.GeneralName]] = []
    seen: set[str] = set()
    for host in (*hosts, *DEFAULT_HOSTS):
        if not isinstance(host, str) or not host:
            raise ValueError(f"bad certificate host {host!r}: expected a host name or IP address")
        text = host[1:-1] if host.startswith("[") and host.endswith("]") else host
        try:
            ip = ipaddress.ip_address(text)
        except ValueError:
            if not _DNS_NAME.fullmatch(text) or len(text) > 253:
                raise ValueError(
                    f"bad certificate host {host!r}: expected a host name or IP address"
                ) from None
            key = text.lower()
            name: x509.GeneralName = x509.DNSName(key)
        else:
            key = str(ip)
            name = x509.IPAddress(ip)
        if key not in seen:
            seen.add(key)
            names.append((key, name))
    return names


def _write_new(path: Path, data: bytes, mode: int) -> None:
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_NOFOLLOW", 0), mode)
    try:
        os.fchmod(fd, mode)  # the umask may have removed bits of a 0o644 certificate
        os.write(fd, data)
    finally:
        os.close(fd)


def _key_pem(key: ec.EllipticCurvePrivateKey) -> bytes:
    from cryptography.hazmat.primitives import serialization

    return key.private_bytes(
        serialization.Encoding.PEM,
        serialization.PrivateFormat.PKCS8,
        serialization.NoEncryption(),
    )


def _name(common_name: str) -> x509.Name:
    from cryptography import x509
    from cryptography.x509.oid import NameOID

    return x509.Name(
        [
            x509.NameAttribute(NameOID.ORGANIZATION_NAME, "quadteleop"),
            x509.NameAttribute(NameOID.COMMON_NAME, common_name),
        ]
    )


def make_certs(directory: Path, hosts: Sequence[str], days: int = 365) -> dict[str, Path]:
    """Write a CA and one certificate per role into `directory`; returns the files written.

    The result maps each file's stem to its path: "ca", "ca-key", and for each role
    "<role>" and "<role>-key" (e.g. "webui" -> DIR/webui.pem). `hosts` are added, with
    localhost, 127.0.0.1 and ::1, to every certificate's subjectAltNames (IP addresses as
    such, anything else as a DNS name). The directory is created 0o700 if missing. A
    ValueError for a bad host or `days`, FileExistsError (nothing written) if any of the
    files exists.
    """
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes, serialization
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import ExtendedKeyUsageOID

    if isinstance(hosts, str):
        raise ValueError(f"hosts must be a sequence of host names, got the string {hosts!r}")
    if isinstance(days, bool) or not isinstance(days, int) or not 1 <= days <= 36500:
        raise ValueError(f"days must be an integer in 1..36500, got {days!r}")
    sans = x509.SubjectAlternativeName(_subject_alt_names(hosts))
    directory = Path(directory)
    stems = ["ca", "ca-key"] + [s for r in Role for s in (str(r), f"{r}-key")]
    paths = {stem: directory / f"{stem}.pem" for stem in stems}
    for path in paths.values():
        if path.exists() or path.is_symlink():
            raise FileExistsError(errno.EEXIST, "exists; refusing to overwrite it", str(path))
    directory.mkdir(mode=0o700, parents=True, exist_ok=True)

    now = dt.datetime.now(dt.UTC)
    not_before, not_after = now - CLOCK_SKEW, now + dt.timedelta(days=days)
    ca_key = ec.generate_private_key(ec.SECP256R1())
    ca_ski = x509.SubjectKeyIdentifier.from_public_key(ca_key.public_key())
    ca_cert = (
        x509.CertificateBuilder()
        .subject_name(_name(CA_NAME))
        .issuer_name(_name(CA_NAME))
        .public_key(ca_key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(not_before)
        .not_valid_after(not_after)
        .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
        .add_extension(
            x509.KeyUsage(
                digital_signature=False,
                content_commitment=False,
                key_encipherment=False,
                data_encipherment=False,
                key_agreement=False,
                key_cert_sign=True,
                crl_sign=True,
                encipher_only=False,
                decipher_only=False,
            ),
            critical=True,
        )
        .add_extension(ca_ski, critical=False)
        .sign(ca_key, hashes.SHA256())
    )
    files: list[tuple[str, bytes, int]] = [
        ("ca", ca_cert.public_bytes(serialization.Encoding.PEM), 0o644),
        ("ca-key", _key_pem(ca_key), 0o600),
    ]
    for role in Role:
        key = ec.generate_private_key(ec.SECP256R1())
        cert = (
            x509.CertificateBuilder()
            .subject_name(_name(str(role)))
            .issuer_name(ca_cert.subject)
            .public_key(key.public_key())
            .serial_number(x509.random_serial_number())
            .not_valid_before(not_before)
            .not_valid_after(not_after)
            .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
            .add_extension(
                x509.KeyUsage(
                    digital_signature=True,
                    content_commitment=False,
                    key_encipherment=False,
                    data_encipherment=False,
                    key_agreement=False,
                    key_cert_sign=False,
                    crl_sign=False,
                    encipher_only=False,
                    decipher_only=False,
                ),
                critical=True,
            )
            .add_extension(
                x509.ExtendedKeyUsage(
                    [ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH]
                    if role in HUB_ROLES
                    else [ExtendedKeyUsageOID.CLIENT_AUTH]
                ),
                critical=False,
            )
            .add_extension(sans, critical=False)
            .add_extension(
                x509.SubjectKeyIdentifier.from_public_key(key.public_key()), critical=False
            )
            .add_extension(
                x509.AuthorityKeyIdentifier.from_issuer_subject_key_identifier(ca_ski),
                critical=False,
            )
            .sign(ca_key, hashes.SHA256())
        )
        files.append((str(role), cert.public_bytes(serialization.Encoding.PEM), 0o644))
        files.append((f"{role}-key", _key_pem(key), 0o600))
    for stem, data, mode in files:
        _write_new(paths[stem], data, mode)
    return paths
