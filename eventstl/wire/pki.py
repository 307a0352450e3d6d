"""The lab's certificates: one CA, one key and certificate per identity (X.509, no Zenoh).

A lab PKI directory holds `ca.pem` (the CA certificate everyone trusts), `ca.key` (the CA key,
only on the machine that made it), and for every identity `NAME.pem` and `NAME.key`. The
certificate's common name is the identity (Zenoh's access control matches it), and its
organisational unit is the identity's role, so the base station learns every identity and its
role from the certificates alone. Keys are ECDSA P-256, written 0600. The names and roles
themselves are data in wire/identity.py, for everything that needs no X.509.
"""

from __future__ import annotations

import datetime
import ipaddress
import os
from collections.abc import Iterable, Sequence
from pathlib import Path

from cryptography import x509
from cryptography.exceptions import InvalidSignature
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

from eventstl.spec.errors import MissionError
from eventstl.wire.identity import BASE_IDENTITY, CA_NAME, Identity, Role
from eventstl.wire.keys import check_chunk

DEFAULT_BASE_HOSTS = ("localhost", "127.0.0.1")
CA_VALID_DAYS = 3650
IDENTITY_VALID_DAYS = 825
"""Identity certificates last about two years and three months (the CA ten years)."""
_BACKDATE = datetime.timedelta(minutes=5)
"""Certificates start 5 min in the past, so a robot whose clock lags a little accepts them."""


def _now() -> datetime.datetime:
    return datetime.datetime.now(datetime.timezone.utc)


def _write_private(path: Path, data: bytes) -> None:
    """Write a key readable by its owner only (0600), replacing any old file."""
    path.unlink(missing_ok=True)
    descriptor = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(descriptor, "wb") as stream:
        stream.write(data)


def _key_pem(key: ec.EllipticCurvePrivateKey) -> bytes:
    return key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                             serialization.NoEncryption())


def _san(host: str) -> x509.GeneralName:
    try:
        return x509.IPAddress(ipaddress.ip_address(host))
    except ValueError:
        return x509.DNSName(host)


def _read_certificate(path: Path) -> x509.Certificate:
    try:
        return x509.load_pem_x509_certificate(path.read_bytes())
    except OSError as error:
        raise MissionError(f"cannot read the certificate: {error.strerror}", str(path)) from None
    except ValueError:
        raise MissionError("not a PEM certificate", str(path)) from None


def _read_key(path: Path) -> ec.EllipticCurvePrivateKey:
    try:
        key = serialization.load_pem_private_key(path.read_bytes(), password=None)
    except OSError as error:
        raise MissionError(f"cannot read the key: {error.strerror}", str(path)) from None
    except (ValueError, TypeError):
        raise MissionError("not an unencrypted PEM private key", str(path)) from None
    if not isinstance(key, ec.EllipticCurvePrivateKey):
        raise MissionError("not an ECDSA key (eventstl pki makes P-256 keys)", str(path))
    return key


def init_ca(directory: str | Path) -> None:
    """Create `ca.key` and `ca.pem` in `directory` (made if missing); refuse to overwrite."""
    directory = Path(directory)
    if (directory / f"{CA_NAME}.pem").exists() or (directory / f"{CA_NAME}.key").exists():
        raise MissionError("already holds a CA (ca.pem/ca.key): issue identities with "
                           "`eventstl pki issue`, or choose another directory", str(directory))
    directory.mkdir(parents=True, exist_ok=True)
    key = ec.generate_private_key(ec.SECP256R1())
    name = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, "eventstl lab CA")])
    now = _now()
    certificate = (
        x509.CertificateBuilder()
        .subject_name(name)
        .issuer_name(name)
        .public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(now - _BACKDATE)
        .not_valid_after(now + datetime.timedelta(days=CA_VALID_DAYS))
        .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
        .add_extension(x509.KeyUsage(
            digital_signature=False, content_commitment=False, key_encipherment=False,
            data_encipherment=False, key_agreement=False, key_cert_sign=True, crl_sign=True,
            encipher_only=False, decipher_only=False), critical=True)
        .add_extension(x509.SubjectKeyIdentifier.from_public_key(key.public_key()),
                       critical=False)
        .sign(key, hashes.SHA256())
    )
    _write_private(directory / f"{CA_NAME}.key", _key_pem(key))
    (directory / f"{CA_NAME}.pem").write_bytes(certificate.public_bytes(serialization.Encoding.PEM))


def issue(directory: str | Path, name: str, role: Role,
          hosts: Sequence[str] = DEFAULT_BASE_HOSTS) -> Identity:
    """Issue `name`'s key and certificate with the CA of `directory` (replacing old ones).

    Every certificate may serve and connect (TLS server and client use); `hosts` (DNS names
    or IP addresses) go into the subject alternative names, which clients check against the
    address they connect to: they matter for the base station, the one that listens.
    """
    directory = Path(directory)
    check_chunk(name, "identity")
    if name == CA_NAME:
        raise MissionError(f"{CA_NAME!r} is the CA's own file name; choose another identity")
    if (role is Role.BASE) != (name == BASE_IDENTITY):
        raise MissionError(f"the base station's identity is {BASE_IDENTITY!r} and only it has "
                           f"role base (got {name!r} with role {role.value})")
    ca_key = _read_key(directory / f"{CA_NAME}.key")
    ca_certificate = _read_certificate(directory / f"{CA_NAME}.pem")
    key = ec.generate_private_key(ec.SECP256R1())
    now = _now()
    names = [name, *hosts] if role is Role.BASE else [name]
    certificate = (
        x509.CertificateBuilder()
        .subject_name(x509.Name([
            x509.NameAttribute(NameOID.COMMON_NAME, name),
            x509.NameAttribute(NameOID.ORGANIZATIONAL_UNIT_NAME, role.value),
        ]))
        .issuer_name(ca_certificate.subject)
        .public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(now - _BACKDATE)
        .not_valid_after(min(now + datetime.timedelta(days=IDENTITY_VALID_DAYS),
                             ca_certificate.not_valid_after_utc))
        .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
        .add_extension(x509.KeyUsage(
            digital_signature=True, content_commitment=False, key_encipherment=False,
            data_encipherment=False, key_agreement=False, key_cert_sign=False, crl_sign=False,
            encipher_only=False, decipher_only=False), critical=True)
        .add_extension(x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH,
                                              ExtendedKeyUsageOID.CLIENT_AUTH]), critical=False)
        .add_extension(x509.SubjectAlternativeName([_san(host) for host in dict.fromkeys(names)]),
                       critical=False)
        .add_extension(x509.AuthorityKeyIdentifier.from_issuer_public_key(ca_key.public_key()),
                       critical=False)
        .sign(ca_key, hashes.SHA256())
    )
    identity = Identity(name, role, directory / f"{name}.pem", directory / f"{name}.key")
    _write_private(identity.key, _key_pem(key))
    identity.certificate.write_bytes(certificate.public_bytes(serialization.Encoding.PEM))
    return identity


def init_lab(directory: str | Path, robots: Iterable[str], operators: Iterable[str] = (),
             observers: Iterable[str] = (), mocap: Iterable[str] = (),
             hosts: Sequence[str] = DEFAULT_BASE_HOSTS) -> list[Identity]:
    """A new CA in `directory` and the base station's and every named identity's certificate."""
    wanted = [(BASE_IDENTITY, Role.BASE)]
    for role, names in ((Role.ROBOT, robots), (Role.OPERATOR, operators),
                        (Role.OBSERVER, observers), (Role.MOCAP, mocap)):
        wanted.extend((name, role) for name in names)
    seen: dict[str, Role] = {}
    for name, role in wanted:
        check_chunk(name, "identity")
        if name in seen:
            raise MissionError(f"identity {name!r} is given twice ({seen[name].value} and "
                               f"{role.value}): every identity has one role")
        seen[name] = role
    init_ca(directory)
    return [issue(directory, name, role, hosts) for name, role in wanted]


def _role_of(certificate: x509.Certificate, path: Path) -> Role:
    units = certificate.subject.get_attributes_for_oid(NameOID.ORGANIZATIONAL_UNIT_NAME)
    try:
        return Role(units[0].value if units else None)
    except ValueError:
        raise MissionError("certificate has no eventstl role (organisational unit robot, "
                           "operator, observer, mocap or base)", str(path)) from None


def _common_name(certificate: x509.Certificate) -> str | None:
    names = certificate.subject.get_attributes_for_oid(NameOID.COMMON_NAME)
    return str(names[0].value) if names else None


def _signed_by(certificate: x509.Certificate, ca: x509.Certificate) -> bool:
    try:
        certificate.verify_directly_issued_by(ca)
    except (ValueError, TypeError, InvalidSignature):
        return False
    return True


def identities(directory: str | Path) -> list[Identity]:
    """Every identity whose certificate in `directory` the directory's CA signed, by name.

    The base station builds its access control from these: removing a `NAME.pem` from its
    directory takes every right away from NAME. Certificates of another CA are skipped.
    """
    directory = Path(directory)
    ca = _read_certificate(directory / f"{CA_NAME}.pem")
    found = []
    for path in sorted(directory.glob("*.pem")):
        if path.stem == CA_NAME:
            continue
        certificate = _read_certificate(path)
        name = _common_name(certificate)
        if name != path.stem or not _signed_by(certificate, ca):
            continue
        found.append(Identity(name, _role_of(certificate, path), path, path.with_suffix(".key")))
    return found


def load_identity(directory: str | Path, name: str) -> Identity:
    """The identity `name` of `directory` with its key, checked against the directory's CA."""
    directory = Path(directory)
    check_chunk(name, "identity")
    ca_path = directory / f"{CA_NAME}.pem"
    if not ca_path.is_file():
        raise MissionError("no ca.pem: not a lab PKI directory (make one with "
                           "`eventstl pki init`)", str(directory))
    path = directory / f"{name}.pem"
    if not path.is_file():
        raise MissionError(f"no certificate for identity {name!r} (issue one with "
                           f"`eventstl pki issue {directory} {name} --role ...`)", str(path))
    certificate = _read_certificate(path)
    if not _signed_by(certificate, _read_certificate(ca_path)):
        raise MissionError("this certificate is not signed by the directory's ca.pem",
                           str(path))
    if _common_name(certificate) != name:
        raise MissionError(f"this certificate's common name is {_common_name(certificate)!r}, "
                           f"not {name!r}", str(path))
    key_path = path.with_suffix(".key")
    key = _read_key(key_path)
    if key.public_key() != certificate.public_key():
        raise MissionError(f"this key does not belong to {path.name}", str(key_path))
    return Identity(name, _role_of(certificate, path), path, key_path)
