"""``flexbridge certs``: a certificate authority and the certificates of the security profile.

``init`` makes the CA (``ca.pem``, ``ca.key``) in a folder; ``issue ROLE ID`` makes
``<role>.<id>.pem`` and ``<role>.<id>.key`` signed by it, with the common name
``<role>.<id>`` that the access rules bind to (:func:`flexbridge.common.security.cert_name`)
and the host names and addresses the certificate answers for (``--host``: a slave's or a
router's, which the connecting side checks). ``list`` shows what a folder holds. Keys are
ECDSA P-256, written 0600; nothing is ever overwritten. The crypto is the ``cryptography``
package's: this module only chooses names, lifetimes and extensions.

Keep ``ca.key`` off the machines that run flexbridge: only the CA signs, and a process
needs only ``ca.pem``, its own ``.pem`` and its own ``.key``.
"""

from __future__ import annotations

import argparse
import datetime
import ipaddress
import os
from collections.abc import Sequence
from pathlib import Path

from cryptography import x509
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

from flexbridge.common.args import error
from flexbridge.common.security import CA_FILE, CERT_ROLES, cert_name

CA_KEY_FILE = "ca.key"
CA_DAYS = 3650
LEAF_DAYS = 825
DEFAULT_HOSTS = ("localhost", "127.0.0.1", "::1")


class CertError(Exception):
    """A folder or a file that cannot be used, with the reason."""


def _now() -> datetime.datetime:
    return datetime.datetime.now(datetime.UTC)


def _name(common_name: str) -> x509.Name:
    return x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, common_name)])


def _usage(*, ca: bool) -> x509.KeyUsage:
    return x509.KeyUsage(
        digital_signature=True,
        content_commitment=False,
        key_encipherment=False,
        data_encipherment=False,
        key_agreement=False,
        key_cert_sign=ca,
        crl_sign=ca,
        encipher_only=False,
        decipher_only=False,
    )


def _write_private(path: Path, data: bytes) -> None:
    """Create ``path`` 0600 (never replacing a file) and write ``data``."""
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, "wb") as f:
        f.write(data)


def _write_public(path: Path, data: bytes) -> None:
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
    with os.fdopen(fd, "wb") as f:
        f.write(data)


def _key_bytes(key: ec.EllipticCurvePrivateKey) -> bytes:
    return key.private_bytes(
        serialization.Encoding.PEM,
        serialization.PrivateFormat.PKCS8,
        serialization.NoEncryption(),
    )


def _refuse_existing(*paths: Path) -> None:
    there = [str(p) for p in paths if p.exists()]
    if there:
        raise CertError(f"{there[0]} exists: certs never overwrites a file (remove it first)")


def _builder(
    subject: x509.Name, issuer: x509.Name, key: ec.EllipticCurvePrivateKey, days: int, *, ca: bool
) -> x509.CertificateBuilder:
    """What every certificate here has: names, key, serial, lifetime, usage."""
    now = _now()
    return (
        x509.CertificateBuilder()
        .subject_name(subject)
        .issuer_name(issuer)
        .public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(now - datetime.timedelta(minutes=5))
        .not_valid_after(now + datetime.timedelta(days=days))
        .add_extension(x509.BasicConstraints(ca=ca, path_length=0 if ca else None), critical=True)
        .add_extension(_usage(ca=ca), critical=True)
    )


def _write_pair(
    cert_path: Path, key_path: Path, cert: x509.Certificate, key: ec.EllipticCurvePrivateKey
) -> None:
    _write_private(key_path, _key_bytes(key))
    _write_public(cert_path, cert.public_bytes(serialization.Encoding.PEM))


def init_ca(folder: Path, name: str = "flexbridge CA") -> Path:
    """Make a CA in ``folder``; returns the certificate's path.

    Raises:
        CertError: the CA's files exist already.
    """
    folder.mkdir(parents=True, exist_ok=True)
    cert_path, key_path = folder / CA_FILE, folder / CA_KEY_FILE
    _refuse_existing(cert_path, key_path)
    key = ec.generate_private_key(ec.SECP256R1())
    cert = (
        _builder(_name(name), _name(name), key, CA_DAYS, ca=True)
        .add_extension(x509.SubjectKeyIdentifier.from_public_key(key.public_key()), critical=False)
        .sign(key, hashes.SHA256())
    )
    _write_pair(cert_path, key_path, cert, key)
    return cert_path


def _load_ca(folder: Path) -> tuple[x509.Certificate, ec.EllipticCurvePrivateKey]:
    cert_path, key_path = folder / CA_FILE, folder / CA_KEY_FILE
    if not cert_path.is_file() or not key_path.is_file():
        raise CertError(f"{folder}: no CA here (run 'flexbridge certs init --dir {folder}')")
    cert = x509.load_pem_x509_certificate(cert_path.read_bytes())
    key = serialization.load_pem_private_key(key_path.read_bytes(), password=None)
    if not isinstance(key, ec.EllipticCurvePrivateKey):
        raise CertError(f"{key_path}: not an EC key made by flexbridge certs")
    return cert, key


def _san(hosts: Sequence[str]) -> x509.SubjectAlternativeName:
    names: list[x509.GeneralName] = []
    for h in dict.fromkeys(hosts):  # each once, in order
        try:
            names.append(x509.IPAddress(ipaddress.ip_address(h)))
        except ValueError:
            names.append(x509.DNSName(h))
    return x509.SubjectAlternativeName(names)


def issue(folder: Path, role: str, ident: str, hosts: Sequence[str] = DEFAULT_HOSTS) -> Path:
    """Issue the certificate of ``<role>.<ident>`` from the CA in ``folder``.

    Raises:
        CertError: no CA in the folder, or the certificate's files exist.
        ValueError: an unknown role or an invalid id.
    """
    common_name = cert_name(role, ident)
    ca_cert, ca_key = _load_ca(folder)
    cert_path, key_path = folder / f"{common_name}.pem", folder / f"{common_name}.key"
    _refuse_existing(cert_path, key_path)
    key = ec.generate_private_key(ec.SECP256R1())
    cert = (
        _builder(_name(common_name), ca_cert.subject, key, LEAF_DAYS, ca=False)
        .add_extension(
            x509.ExtendedKeyUsage(
                [ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH]
            ),
            critical=False,
        )
        .add_extension(_san(hosts), critical=False)
        .add_extension(
            x509.AuthorityKeyIdentifier.from_issuer_public_key(ca_key.public_key()),
            critical=False,
        )
        .sign(ca_key, hashes.SHA256())
    )
    _write_pair(cert_path, key_path, cert, key)
    return cert_path


def describe(folder: Path) -> list[str]:
    """One line per certificate in ``folder``: file, common name, hosts, expiry."""
    lines = []
    for path in sorted(folder.glob("*.pem")):
        try:
            cert = x509.load_pem_x509_certificate(path.read_bytes())
        except ValueError:
            lines.append(f"{path.name}: not a PEM certificate")
            continue
        cn = cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)
        try:
            san = cert.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
            hosts = ", ".join(str(v.value) for v in san)
        except x509.ExtensionNotFound:
            hosts = "-"
        expiry = cert.not_valid_after_utc.date().isoformat()
        name = str(cn[0].value) if cn else "?"
        lines.append(f"{path.name}: {name}; hosts {hosts}; until {expiry}")
    return lines


def build_parser(prog: str) -> argparse.ArgumentParser:
    """The command line of ``flexbridge certs``."""
    parser = argparse.ArgumentParser(
        prog=prog,
        description="Make the CA and the certificates of the security profile.",
        epilog="Example: certs init --dir certs; certs issue --dir certs slave lap1 "
        "--host pi.local; certs issue --dir certs master m1",
    )
    sub = parser.add_subparsers(dest="action", required=True, metavar="ACTION")
    init = sub.add_parser("init", help="make a CA (ca.pem, ca.key 0600)")
    init.add_argument("--dir", required=True, help="the folder")
    init.add_argument("--name", default="flexbridge CA", help="the CA's common name")
    iss = sub.add_parser("issue", help="issue <role>.<id>.pem and .key from the folder's CA")
    iss.add_argument("--dir", required=True, help="the folder with the CA")
    iss.add_argument("role", choices=CERT_ROLES)
    iss.add_argument("id", help="the instrument id (slave), master id, or a name")
    iss.add_argument(
        "--host",
        action="append",
        help="a host name or address the certificate answers for, beside localhost, "
        "127.0.0.1 and ::1, which it always names (repeatable); a slave's or router's must "
        "include the one others connect to",
    )
    lst = sub.add_parser("list", help="the certificates in a folder")
    lst.add_argument("--dir", required=True)
    return parser


def main(argv: Sequence[str] | None = None, prog: str = "flexbridge certs") -> int:
    """Entry point of ``flexbridge certs``."""
    args = build_parser(prog).parse_args(argv)
    folder = Path(args.dir)
    try:
        if args.action == "init":
            print(f"CA: {init_ca(folder, args.name)} (keep {folder / CA_KEY_FILE} offline)")
        elif args.action == "issue":
            # the loopback names are kept beside any --host: a tool on the machine itself
            # (ctl, monitor, doctor) connects to tls/127.0.0.1 and checks them too
            path = issue(folder, args.role, args.id, [*DEFAULT_HOSTS, *(args.host or ())])
            print(f"{cert_name(args.role, args.id)}: {path} and {path.with_suffix('.key')}")
        else:
            if not folder.is_dir():
                raise CertError(f"{folder}: no such folder")
            for line in describe(folder):
                print(line)
    except (CertError, ValueError, OSError) as e:
        return error(prog, e, 2)
    return 0
