"""``labyrinth certs``: a CA and one certificate per identity, the identity as common name, the router's for its hosts;
one password per identity and the router's dictionary of them."""
from __future__ import annotations

import ipaddress
import stat

from cryptography import x509
from cryptography.x509.oid import NameOID

from common.wire.access import IDENTITIES, CertFiles
from deploy.cli import main


def _load(path) -> x509.Certificate:
    return x509.load_pem_x509_certificate(path.read_bytes())


def test_certs_makes_one_certificate_per_identity_signed_by_the_ca(tmp_path, capsys):
    out = tmp_path / "certs"
    assert main(["certs", "--out", str(out), "--host", "10.0.0.5", "--host", "head.lan", "--days", "30"]) == 0
    assert "labyrinth router --listen tls/0.0.0.0:7447 --certs" in capsys.readouterr().out
    ca = _load(out / "ca.pem")
    for identity in IDENTITIES:
        files = CertFiles(out, identity)
        cert = _load(files.cert)
        assert cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)[0].value == identity
        cert.verify_directly_issued_by(ca)
        assert not cert.extensions.get_extension_for_class(x509.BasicConstraints).value.ca
        assert stat.S_IMODE(files.key.stat().st_mode) == 0o600, f"{files.key} is readable by others"
        assert (cert.not_valid_after_utc - cert.not_valid_before_utc).days == 30
        assert stat.S_IMODE(files.password.stat().st_mode) == 0o600 and len(files.password.read_text()) >= 32
    lines = (out / "passwords.txt").read_text().splitlines()  # the router's: identity:password
    assert lines == [f"{i}:{CertFiles(out, i).password.read_text()}" for i in IDENTITIES]
    assert stat.S_IMODE((out / "passwords.txt").stat().st_mode) == 0o600
    names = _load(out / "router.pem").extensions.get_extension_for_class(x509.SubjectAlternativeName).value
    assert names.get_values_for_type(x509.DNSName) == ["localhost", "head.lan"]
    assert names.get_values_for_type(x509.IPAddress) == [ipaddress.ip_address("127.0.0.1"),
                                                          ipaddress.ip_address("10.0.0.5")]


def test_certs_keeps_a_folder_it_made_unless_forced_and_refuses_a_bad_host(tmp_path, capsys):
    out = tmp_path / "certs"
    assert main(["certs", "--out", str(out)]) == 0
    before = (out / "ca.pem").read_bytes()
    assert main(["certs", "--out", str(out)]) == 2
    assert "already holds certificates; pass --force" in capsys.readouterr().err
    assert (out / "ca.pem").read_bytes() == before
    assert main(["certs", "--out", str(out), "--force"]) == 0
    assert (out / "ca.pem").read_bytes() != before
    assert main(["certs", "--out", str(tmp_path / "other"), "--host", "tcp/10.0.0.5:7447"]) == 2
    assert "is neither an IP address nor a host name" in capsys.readouterr().err
