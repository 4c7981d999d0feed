"""A cluster's certificates: one CA, and one certificate per identity signed by it.

Made with the ``cryptography`` package (no ``openssl`` binary to find, and
the same on every machine). Keys are ECDSA P-256, which Zenoh's TLS
(rustls) accepts, written as PKCS#8 PEM readable by their owner only.

- ``ca.pem``: the CA certificate every side checks the other's against.
  The CA's private key is not kept: to add a host or an identity, make a
  new folder (``--force``) and copy it again.
- ``IDENTITY.pem`` / ``IDENTITY.key`` for each of
  :data:`common.wire.access.IDENTITIES`, the identity as the common name (the
  router's ACL reads it). Every certificate serves as a TLS client; the
  router's also as a server, for the hosts given (its subject alternative
  names: localhost and 127.0.0.1 always, then each ``--host``).
- ``IDENTITY.password`` for each identity, and ``passwords.txt``, the
  router's dictionary of them all: user/password where TLS cannot be had.
"""
from __future__ import annotations

import datetime as dt
import ipaddress
import os
import secrets
from pathlib import Path

from cryptography import x509
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

from common.wire.access import CA_FILE, IDENTITIES, CertFiles

LOCAL_HOSTS = ("localhost", "127.0.0.1")
CA_NAME = "labyrinth cluster CA"


class CertsError(ValueError):
    """Certificates that cannot be made as asked; the message says what to change."""


def _name(common_name: str) -> x509.Name:
    return x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, common_name)])


def _usage(*, ca: bool) -> x509.KeyUsage:
    return x509.KeyUsage(digital_signature=True, key_cert_sign=ca, crl_sign=ca, content_commitment=False,
                         key_encipherment=False, data_encipherment=False, key_agreement=False, encipher_only=False,
                         decipher_only=False)


def _host(value: str) -> x509.GeneralName:
    """A subject alternative name: an IP address as such, anything else as a DNS name."""
    try:
        return x509.IPAddress(ipaddress.ip_address(value))
    except ValueError:
        if not value or any(c in value for c in "/:* ") or value.startswith("."):
            raise CertsError(f"certs: --host {value!r} is neither an IP address nor a host name "
                             "(give the router's address as the roles connect to it, e.g. 192.168.1.10)") from None
        return x509.DNSName(value)


def _builder(subject: str, issuer: x509.Name, public_key, days: int) -> x509.CertificateBuilder:
    now = dt.datetime.now(dt.timezone.utc)
    return (x509.CertificateBuilder().subject_name(_name(subject)).issuer_name(issuer).public_key(public_key)
            .serial_number(x509.random_serial_number())
            .not_valid_before(now - dt.timedelta(minutes=5))  # clocks a little apart
            .not_valid_after(now + dt.timedelta(days=days)))


def _write(path: Path, data: bytes, *, private: bool = False) -> None:
    """``data`` into ``path``; a private key readable by its owner only from the moment it exists."""
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600 if private else 0o644)
    with os.fdopen(fd, "wb") as f:
        if private:
            os.fchmod(f.fileno(), 0o600)  # a file left by an earlier run keeps its mode otherwise
        f.write(data)


def make(out: Path, *, hosts: tuple[str, ...] = (), days: int = 365, force: bool = False) -> list[Path]:
    """Write the CA and every identity's certificate and key into ``out``; the files written."""
    if days < 1:
        raise CertsError(f"certs: --days {days} must be 1 or more")
    names = [_host(h) for h in dict.fromkeys((*LOCAL_HOSTS, *hosts))]
    if (out / CA_FILE).exists() and not force:
        raise CertsError(f"certs: {out} already holds certificates; pass --force to replace them all "
                         "(the old ones stop working: copy the new folder to every machine again)")
    out.mkdir(parents=True, exist_ok=True)
    ca_key = ec.generate_private_key(ec.SECP256R1())
    ca = (_builder(CA_NAME, _name(CA_NAME), ca_key.public_key(), days)
          .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
          .add_extension(_usage(ca=True), critical=True)
          .add_extension(x509.SubjectKeyIdentifier.from_public_key(ca_key.public_key()), critical=False)
          .sign(ca_key, hashes.SHA256()))
    written, passwords = [out / CA_FILE], {}
    _write(written[0], ca.public_bytes(serialization.Encoding.PEM))
    for identity in IDENTITIES:
        key = ec.generate_private_key(ec.SECP256R1())
        builder = (_builder(identity, ca.subject, key.public_key(), days)
                   .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
                   .add_extension(_usage(ca=False), critical=True)
                   .add_extension(x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH,
                                                         ExtendedKeyUsageOID.CLIENT_AUTH]), critical=False)
                   .add_extension(x509.AuthorityKeyIdentifier.from_issuer_public_key(ca_key.public_key()),
                                  critical=False))
        if identity == "router":
            builder = builder.add_extension(x509.SubjectAlternativeName(names), critical=False)
        files = CertFiles(out, identity)
        _write(files.cert, builder.sign(ca_key, hashes.SHA256()).public_bytes(serialization.Encoding.PEM))
        _write(files.key, key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                                            serialization.NoEncryption()), private=True)
        written += [files.cert, files.key]
        passwords[identity] = secrets.token_urlsafe(24)
        _write(files.password, passwords[identity].encode(), private=True)
        written.append(files.password)
    written.append(CertFiles(out, "router").passwords)
    _write(written[-1], "".join(f"{name}:{word}\n" for name, word in passwords.items()).encode(), private=True)
    return written
