"""Zenoh credentials of a mission: a private CA, per-agent certificates, passwords.

Made with the ``cryptography`` library; the GCS ``gcs keys`` command calls
:func:`generate_zenoh_credentials` next to the MAVLink signing keys (those are
written by ``groundstation.keys`` through ``ffcommon.mavsign``). Layout::

    <keystore>/zenoh/ca.pem                 CA certificate (EC P-256, self-signed), 0600
    <keystore>/zenoh/ca.key                 CA private key (PKCS#8 PEM), 0600
    <keystore>/zenoh/agent_<id>/cert.pem    agent certificate, CN "agent-<id>", 0600
    <keystore>/zenoh/agent_<id>/key.pem     agent private key (PKCS#8 PEM), 0600
    <keystore>/zenoh/agent_<id>/password    user/password fallback: the agent's password, 0600
    <keystore>/zenoh/users.txt              "agent-<id>:<password>" per line (zenoh's dictionary), 0600

Every folder is 0700. A certificate is valid for server and client use
(mutual TLS between peers: the accepting side checks the connecting side's
certificate and vice versa); its subject alternative names hold the hosts
the agent listens on, so peers verify the name they connect to. The access
control of each session names its neighbours by the certificate's common
name (``cert_common_names``), so a peer with a valid certificate of another
agent still gets nothing it is not allowed.

On a real team the CA key stays on the ground station; only ``ca.pem`` and
the agent's own ``agent_<id>`` folder go to vehicle ``id``.
"""

from __future__ import annotations

import datetime
import ipaddress
import os
import secrets
import stat
from dataclasses import dataclass
from pathlib import Path

from cryptography import x509
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

from ffcommon.errors import FormflightError


class CredentialsError(FormflightError, ValueError):
    """A keystore file is missing, too open, or cannot be written.

    Attributes
    ----------
    path
        The file or folder at fault.
    problem
        What is wrong, in words.
    """

    def __init__(self, path: object, problem: str) -> None:
        self.path = str(path)
        self.problem = problem
        super().__init__(f"{self.path}: {problem}")


@dataclass(frozen=True)
class AgentCredentials:
    """Files and names one agent's zenoh session needs."""

    vehicle_id: int
    """System id of the agent."""
    common_name: str
    """Certificate common name and user name: ``agent-<id>``."""
    ca_certificate: Path
    """The mission CA certificate (PEM)."""
    certificate: Path
    """The agent's certificate (PEM)."""
    private_key: Path
    """The agent's private key (PEM, PKCS#8)."""
    password: str
    """The agent's password for user/password authentication."""
    users_file: Path
    """Dictionary of every agent's ``user:password`` (needed to check peers in user/password mode)."""


def agent_common_name(vehicle_id: int) -> str:
    """The common name and user name of agent ``vehicle_id``."""
    return f"agent-{vehicle_id}"


def zenoh_folder(keystore: Path) -> Path:
    """``<keystore>/zenoh``."""
    return Path(keystore) / "zenoh"


def _write_private(path: Path, data: bytes, force: bool) -> None:
    path.parent.mkdir(mode=0o700, parents=True, exist_ok=True)
    os.chmod(path.parent, 0o700)
    flags = os.O_WRONLY | os.O_CREAT | (os.O_TRUNC if force else os.O_EXCL)
    try:
        fd = os.open(path, flags, 0o600)
    except FileExistsError:
        raise CredentialsError(path, "exists; pass force=True (--force) to overwrite the keystore") from None
    except OSError as exc:
        raise CredentialsError(path, f"cannot write: {exc.strerror}") from None
    with os.fdopen(fd, "wb") as fh:
        fh.write(data)
    os.chmod(path, 0o600)


def _pem_key(key: ec.EllipticCurvePrivateKey) -> bytes:
    return key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                             serialization.NoEncryption())


def _name(common_name: str) -> x509.Name:
    return x509.Name([x509.NameAttribute(NameOID.ORGANIZATION_NAME, "formflight"),
                      x509.NameAttribute(NameOID.COMMON_NAME, common_name)])


def make_ca(common_name: str, valid_days: int) -> tuple[ec.EllipticCurvePrivateKey, x509.Certificate]:
    """A self-signed EC P-256 certificate authority."""
    key = ec.generate_private_key(ec.SECP256R1())
    now = datetime.datetime.now(datetime.timezone.utc)
    cert = (x509.CertificateBuilder()
            .subject_name(_name(common_name)).issuer_name(_name(common_name))
            .public_key(key.public_key()).serial_number(x509.random_serial_number())
            .not_valid_before(now - datetime.timedelta(days=1))
            .not_valid_after(now + datetime.timedelta(days=valid_days))
            .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
            .add_extension(x509.KeyUsage(digital_signature=True, key_cert_sign=True, crl_sign=True,
                                         content_commitment=False, key_encipherment=False,
                                         data_encipherment=False, key_agreement=False,
                                         encipher_only=False, decipher_only=False), critical=True)
            .add_extension(x509.SubjectKeyIdentifier.from_public_key(key.public_key()), critical=False)
            .sign(key, hashes.SHA256()))
    return key, cert


def make_agent_certificate(ca_key: ec.EllipticCurvePrivateKey, ca_cert: x509.Certificate, common_name: str,
                           hosts: tuple[str, ...], valid_days: int
                           ) -> tuple[ec.EllipticCurvePrivateKey, x509.Certificate]:
    """An EC P-256 leaf certificate for ``common_name`` signed by the CA, for server and client auth."""
    key = ec.generate_private_key(ec.SECP256R1())
    now = datetime.datetime.now(datetime.timezone.utc)
    names: list[x509.GeneralName] = [x509.DNSName(common_name), x509.DNSName("localhost")]
    for h in hosts:
        try:
            names.append(x509.IPAddress(ipaddress.ip_address(h)))
        except ValueError:
            names.append(x509.DNSName(h))
    cert = (x509.CertificateBuilder()
            .subject_name(_name(common_name)).issuer_name(ca_cert.subject)
            .public_key(key.public_key()).serial_number(x509.random_serial_number())
            .not_valid_before(now - datetime.timedelta(days=1))
            .not_valid_after(now + datetime.timedelta(days=valid_days))
            .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
            .add_extension(x509.KeyUsage(digital_signature=True, key_cert_sign=False, crl_sign=False,
                                         content_commitment=False, key_encipherment=False,
                                         data_encipherment=False, key_agreement=False,
                                         encipher_only=False, decipher_only=False), critical=True)
            .add_extension(x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH,
                                                  ExtendedKeyUsageOID.CLIENT_AUTH]), critical=False)
            .add_extension(x509.SubjectAlternativeName(names), critical=False)
            .add_extension(x509.AuthorityKeyIdentifier.from_issuer_public_key(ca_key.public_key()), critical=False)
            .sign(ca_key, hashes.SHA256()))
    return key, cert


def generate_zenoh_credentials(keystore: Path, vehicle_ids: tuple[int, ...] | list[int], *,
                               hosts: tuple[str, ...] = ("127.0.0.1",), force: bool = False,
                               valid_days: int = 365, ca_name: str = "formflight mission CA"
                               ) -> list[AgentCredentials]:
    """Create the CA, every agent's certificate and key, and the passwords.

    Parameters
    ----------
    keystore
        The mission keystore folder (``mission.security.keystore``).
    vehicle_ids
        System ids of the team.
    hosts
        IP addresses / host names the agents listen on (subject alternative names).
    force
        Overwrite existing files; otherwise an existing file is an error.
    valid_days
        Validity of every certificate (days).
    ca_name
        Common name of the CA.

    Raises
    ------
    CredentialsError
        A file exists (without ``force``) or cannot be written.
    """
    folder = zenoh_folder(keystore)
    ca_key, ca_cert = make_ca(ca_name, valid_days)
    _write_private(folder / "ca.key", _pem_key(ca_key), force)
    _write_private(folder / "ca.pem", ca_cert.public_bytes(serialization.Encoding.PEM), force)
    lines = []
    for vid in vehicle_ids:
        cn = agent_common_name(vid)
        key, cert = make_agent_certificate(ca_key, ca_cert, cn, tuple(hosts), valid_days)
        sub = folder / f"agent_{vid}"
        _write_private(sub / "key.pem", _pem_key(key), force)
        _write_private(sub / "cert.pem", cert.public_bytes(serialization.Encoding.PEM), force)
        password = secrets.token_hex(16)
        _write_private(sub / "password", (password + "\n").encode("ascii"), force)
        lines.append(f"{cn}:{password}\n")
    _write_private(folder / "users.txt", "".join(lines).encode("ascii"), force)
    os.chmod(Path(keystore), 0o700)
    return [load_agent_credentials(keystore, vid) for vid in vehicle_ids]


def _check_private(path: Path) -> None:
    try:
        mode = path.stat().st_mode
    except FileNotFoundError:
        raise CredentialsError(path, "missing (generate the keystore with `gcs keys MISSION`)") from None
    if mode & (stat.S_IRWXG | stat.S_IRWXO):
        raise CredentialsError(path, f"accessible by group/others (mode {stat.S_IMODE(mode):o}); chmod 600 it")


def load_agent_credentials(keystore: Path, vehicle_id: int) -> AgentCredentials:
    """The credential files of agent ``vehicle_id``, checked to exist and be private.

    Raises
    ------
    CredentialsError
        A file is missing or readable by group/others.
    """
    folder = zenoh_folder(keystore)
    sub = folder / f"agent_{vehicle_id}"
    files = (folder / "ca.pem", sub / "cert.pem", sub / "key.pem", sub / "password", folder / "users.txt")
    for f in files:
        _check_private(f)
    password = (sub / "password").read_text(encoding="ascii").strip()
    return AgentCredentials(vehicle_id, agent_common_name(vehicle_id), files[0], files[1], files[2],
                            password, files[4])
