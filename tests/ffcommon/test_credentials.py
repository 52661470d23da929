"""Zenoh credentials: a CA, per-agent certificates that chain to it, private files."""

from __future__ import annotations

import ipaddress
import os
import stat

import pytest
from cryptography import x509
from cryptography.hazmat.primitives import serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

from ffcommon.credentials import (CredentialsError, agent_common_name, generate_zenoh_credentials,
                                  load_agent_credentials, zenoh_folder)
from ffcommon.errors import FormflightError


@pytest.fixture(scope="module")
def keystore(tmp_path_factory):
    ks = tmp_path_factory.mktemp("ks") / "keys"
    generate_zenoh_credentials(ks, (1, 2, 3), hosts=("127.0.0.1", "drone.local"))
    return ks


def _mode(path) -> int:
    return stat.S_IMODE(os.stat(path).st_mode)


def test_layout_and_private_permissions(keystore):
    z = zenoh_folder(keystore)
    files = [z / "ca.pem", z / "ca.key", z / "users.txt"] + [z / f"agent_{i}" / n for i in (1, 2, 3)
                                                             for n in ("cert.pem", "key.pem", "password")]
    for f in files:
        assert f.is_file() and _mode(f) == 0o600, f
    for d in [keystore, z] + [z / f"agent_{i}" for i in (1, 2, 3)]:
        assert _mode(d) == 0o700, d


def test_certificates_chain_to_the_ca_with_agent_names(keystore):
    z = zenoh_folder(keystore)
    ca = x509.load_pem_x509_certificate((z / "ca.pem").read_bytes())
    assert ca.extensions.get_extension_for_class(x509.BasicConstraints).value.ca
    for i in (1, 2, 3):
        cert = x509.load_pem_x509_certificate((z / f"agent_{i}" / "cert.pem").read_bytes())
        assert cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)[0].value == agent_common_name(i) == f"agent-{i}"
        assert cert.issuer == ca.subject
        cert.verify_directly_issued_by(ca)  # raises if the signature does not check
        assert not cert.extensions.get_extension_for_class(x509.BasicConstraints).value.ca
        eku = cert.extensions.get_extension_for_class(x509.ExtendedKeyUsage).value
        assert ExtendedKeyUsageOID.SERVER_AUTH in eku and ExtendedKeyUsageOID.CLIENT_AUTH in eku
        san = cert.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
        assert ipaddress.ip_address("127.0.0.1") in san.get_values_for_type(x509.IPAddress)
        assert "drone.local" in san.get_values_for_type(x509.DNSName)
        key = serialization.load_pem_private_key((z / f"agent_{i}" / "key.pem").read_bytes(), None)
        assert isinstance(key, ec.EllipticCurvePrivateKey)
        assert key.public_key().public_numbers() == cert.public_key().public_numbers()


def test_passwords_are_distinct_and_in_the_dictionary(keystore):
    creds = [load_agent_credentials(keystore, i) for i in (1, 2, 3)]
    assert len({c.password for c in creds}) == 3 and all(len(c.password) == 32 for c in creds)
    lines = (zenoh_folder(keystore) / "users.txt").read_text().split()
    assert lines == [f"agent-{c.vehicle_id}:{c.password}" for c in creds]


def test_refuses_to_overwrite_without_force(keystore):
    with pytest.raises(CredentialsError, match="exists"):
        generate_zenoh_credentials(keystore, (1,))
    assert issubclass(CredentialsError, FormflightError)


def test_force_regenerates(tmp_path):
    generate_zenoh_credentials(tmp_path / "k", (1,))
    before = (zenoh_folder(tmp_path / "k") / "ca.pem").read_bytes()
    generate_zenoh_credentials(tmp_path / "k", (1,), force=True)
    assert (zenoh_folder(tmp_path / "k") / "ca.pem").read_bytes() != before


def test_load_rejects_missing_and_open_files(tmp_path):
    with pytest.raises(CredentialsError, match="missing"):
        load_agent_credentials(tmp_path / "nothing", 1)
    generate_zenoh_credentials(tmp_path / "k", (1,))
    key = zenoh_folder(tmp_path / "k") / "agent_1" / "key.pem"
    os.chmod(key, 0o644)
    with pytest.raises(CredentialsError, match="chmod 600"):
        load_agent_credentials(tmp_path / "k", 1)
