"""A swarm's identities: one certificate authority and a key and certificate per node.

`issue_swarm(out_dir, swarm=..., followers=N)` writes into `out_dir`:

    ca.pem                      the swarm's CA certificate (every node trusts it, and only it)
    ca.key                      the CA's private key: keep it off the UAVs
    leader.pem, leader.key      the leader's certificate and key (common name `leader`)
    follower-N.pem, .key        one per follower 1..N (common name `follower-N`)
    router.pem, router.key      the router's, for a swarm with one
    replayer.pem, .key          `skyseg-edge replay`'s (common name `replayer`), unless
                                `replayer=False`: a swarm that allows no replay issues none

Keys are ECDSA P-256, written readable by their owner only (0600). Each certificate names the
addresses its node listens on (subject alternative names): loopback by default, more with
`hosts={"follower-1": ["10.77.0.21"]}`. `identity_files(dir, node)` says which files a node
uses. The certificates are what Zenoh's mutual TLS verifies (docs/security.md).
"""

from __future__ import annotations

import datetime
import ipaddress
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import NamedTuple

CA_NAME = "ca"
ROUTER = "router"
#: The identity `skyseg-edge replay --secure` connects with (its rows: transport/access.py).
REPLAYER = "replayer"
#: Every certificate names these, so nodes on one host can reach each other.
LOOPBACK_HOSTS = ("127.0.0.1", "localhost")
DEFAULT_VALID_DAYS = 30


class IdentityFiles(NamedTuple):
    """The files of one node's identity: the CA it trusts, its private key, its certificate."""

    ca_certificate: Path
    private_key: Path
    certificate: Path


def identity_files(directory: str | os.PathLike, node: str) -> IdentityFiles:
    """Where the identity of `node` (`leader`, `follower-3`, `router`) lies in `directory`."""
    directory = Path(directory)
    return IdentityFiles(directory / f"{CA_NAME}.pem", directory / f"{node}.key", directory / f"{node}.pem")


def _write(path: Path, data: bytes, *, private: bool) -> None:
    """Write `data` to `path`, readable only by its owner if `private` (never world-readable
    even for a moment: the file is created with its final mode)."""
    flags = os.O_WRONLY | os.O_CREAT | os.O_TRUNC
    fd = os.open(path, flags, 0o600 if private else 0o644)
    with os.fdopen(fd, "wb") as file:
        file.write(data)
    os.chmod(path, 0o600 if private else 0o644)


def _subject_names(hosts: Sequence[str]):
    from cryptography import x509

    names = []
    for host in dict.fromkeys(hosts):
        try:
            names.append(x509.IPAddress(ipaddress.ip_address(host)))
        except ValueError:
            names.append(x509.DNSName(host))
    return x509.SubjectAlternativeName(names)


def issue_swarm(out_dir: str | os.PathLike, *, swarm: str, followers: int,
                hosts: Mapping[str, Sequence[str]] | None = None, valid_days: int = DEFAULT_VALID_DAYS,
                replayer: bool = True) -> list[str]:
    """A fresh CA and an identity for the leader, followers 1..`followers`, a router and (with
    `replayer`) the replayer, in `out_dir` (module docstring); the names issued."""
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes, serialization
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import NameOID

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    now = datetime.datetime.now(datetime.timezone.utc)
    valid_from, valid_to = now - datetime.timedelta(minutes=5), now + datetime.timedelta(days=valid_days)

    def name(common_name: str) -> x509.Name:
        return x509.Name([x509.NameAttribute(NameOID.ORGANIZATION_NAME, f"skyseg swarm {swarm}"),
                          x509.NameAttribute(NameOID.COMMON_NAME, common_name)])

    def pem_key(key) -> bytes:
        return key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                                 serialization.NoEncryption())

    ca_key = ec.generate_private_key(ec.SECP256R1())
    ca_certificate = (
        x509.CertificateBuilder().subject_name(name(f"{swarm} CA")).issuer_name(name(f"{swarm} CA"))
        .public_key(ca_key.public_key()).serial_number(x509.random_serial_number())
        .not_valid_before(valid_from).not_valid_after(valid_to)
        .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
        .add_extension(x509.KeyUsage(digital_signature=False, content_commitment=False, key_encipherment=False,
                                     data_encipherment=False, key_agreement=False, key_cert_sign=True,
                                     crl_sign=True, encipher_only=False, decipher_only=False), critical=True)
        .sign(ca_key, hashes.SHA256())
    )
    ca_files = identity_files(out, CA_NAME)
    _write(ca_files.private_key, pem_key(ca_key), private=True)
    _write(ca_files.ca_certificate, ca_certificate.public_bytes(serialization.Encoding.PEM), private=False)

    nodes = ["leader", *(f"follower-{i}" for i in range(1, followers + 1)), ROUTER, *([REPLAYER] if replayer else [])]
    for node in nodes:
        key = ec.generate_private_key(ec.SECP256R1())
        certificate = (
            x509.CertificateBuilder().subject_name(name(node)).issuer_name(ca_certificate.subject)
            .public_key(key.public_key()).serial_number(x509.random_serial_number())
            .not_valid_before(valid_from).not_valid_after(valid_to)
            .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
            .add_extension(_subject_names([*LOOPBACK_HOSTS, *(hosts or {}).get(node, ())]), critical=False)
            .sign(ca_key, hashes.SHA256())
        )
        files = identity_files(out, node)
        _write(files.private_key, pem_key(key), private=True)
        _write(files.certificate, certificate.public_bytes(serialization.Encoding.PEM), private=False)
    return nodes
