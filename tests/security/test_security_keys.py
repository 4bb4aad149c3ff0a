"""Key material: modes, sizes, certificate chain and CNs; the keys CLI."""

from __future__ import annotations

import os
import stat

import pytest
from cryptography import x509
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import NameOID

from comms.__main__ import main as comms_main
from comms.security import KeyMaterialError, load_signing_key, parse_sysids
from comms.security.keygen import KeyLayout
from security_fixtures import keydir  # noqa: F401 (pytest fixtures)


def _mode(p) -> int:
    return stat.S_IMODE(os.stat(p).st_mode)


def test_init_writes_private_files_0600_and_a_32_byte_key(keydir):
    lay = KeyLayout(keydir)
    assert lay.signing_key.stat().st_size == 32
    assert _mode(lay.signing_key) == 0o600
    assert _mode(lay.ca_key) == 0o600
    assert _mode(keydir) == 0o700
    for cn in ("gcs", "sim", "agent1", "agent5", "vehicle3"):
        assert _mode(lay.key(cn)) == 0o600
        assert lay.cert(cn).exists()
    assert load_signing_key(lay.signing_key) == lay.signing_key.read_bytes()


def test_node_certificates_chain_to_the_ca_and_carry_the_cn(keydir):
    lay = KeyLayout(keydir)
    ca = x509.load_pem_x509_certificate(lay.ca_cert.read_bytes())
    assert ca.extensions.get_extension_for_class(x509.BasicConstraints).value.ca
    for cn in ("gcs", "agent2"):
        cert = x509.load_pem_x509_certificate(lay.cert(cn).read_bytes())
        assert cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)[0].value == cn
        assert cert.issuer == ca.subject
        ca.public_key().verify(cert.signature, cert.tbs_certificate_bytes, ec.ECDSA(cert.signature_hash_algorithm))
        assert not cert.extensions.get_extension_for_class(x509.BasicConstraints).value.ca


def test_signing_key_loader_refuses_readable_or_wrong_size(tmp_path):
    p = tmp_path / "k"
    p.write_bytes(b"\x01" * 32)
    os.chmod(p, 0o644)
    with pytest.raises(KeyMaterialError, match="chmod 600"):
        load_signing_key(p)
    os.chmod(p, 0o600)
    assert load_signing_key(p) == b"\x01" * 32
    p.write_bytes(b"\x01" * 31)
    with pytest.raises(KeyMaterialError, match="32 raw bytes"):
        load_signing_key(p)
    p.write_text("ab" * 32 + "\n")
    assert load_signing_key(p) == b"\xab" * 32


def test_parse_sysids():
    assert parse_sysids("1-3,7") == (1, 2, 3, 7)
    for bad in ("", "0-2", "3-1", "a", "1-300"):
        with pytest.raises(KeyMaterialError):
            parse_sysids(bad)


def test_keys_cli_writes_and_refuses_to_overwrite(tmp_path, capsys):
    out = tmp_path / "k"
    assert comms_main(["keys", "init", "--out", str(out), "--agents", "1-2"]) == 0
    assert (out / "agent2.pem").exists() and not (out / "agent3.pem").exists()
    key = (out / "mavlink.key").read_bytes()
    assert comms_main(["keys", "init", "--out", str(out), "--agents", "1-2"]) == 2
    err = capsys.readouterr().err
    assert "exists" in err and "Traceback" not in err
    assert (out / "mavlink.key").read_bytes() == key
    assert comms_main(["keys", "init", "--out", str(tmp_path / "x"), "--agents", "0-2"]) == 2
    assert "1..254" in capsys.readouterr().err
