"""kite-keystore: the certificate authority and the host identities of the secure mode.

- ``kite-keystore init DIR`` makes a CA: ``DIR/ca.key.pem`` and ``DIR/ca.cert.pem``.
- ``kite-keystore issue DIR HOST [--ip ADDRESS ...]`` makes ``DIR/HOST.key.pem`` and
  ``DIR/HOST.cert.pem``, signed by the CA in DIR, with the addresses as subject alternative
  names. One identity per host; every node on that host uses it.
- Keys are ECDSA P-256, certificates X.509 v3 signed with SHA-256, valid ``--days`` (365).
- Private keys are written unencrypted (nodes read them unattended), mode 0600: keep the CA key
  off the hosts, copy each host only its own key, its certificate and ``ca.cert.pem``.
- The Fast DDS TLS transport (``config/fastdds-secure.xml``) checks that the peer's certificate
  chains to ``ca.cert.pem``; it checks neither names nor addresses (README, "Secure mode").
- ``kite-keystore profile DIR HOST --listen ADDRESS:PORT [--peer ADDRESS:PORT ...]`` prints
  ``config/fastdds-secure.xml`` filled for one node of HOST: its listening endpoint, HOST's key
  and certificate and DIR's ``ca.cert.pem``, and as initial peers the suite's other nodes that
  this one dials (:func:`dials`: of each pair only one end dials).
- Nothing is overwritten: an existing file, a missing CA or a bad value is one error line and
  exit 1 (argparse's usage errors: 2).
"""

from __future__ import annotations

import argparse
import datetime
import ipaddress
import os
import re
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from cryptography import x509
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

from kite_ros.ros_env import config_dir

CA_KEY = "ca.key.pem"
CA_CERT = "ca.cert.pem"
SECURE_PROFILE = "fastdds-secure.xml"
DEFAULT_DAYS = 365
HOST_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]{0,62}")


class KeystoreError(Exception):
    """A keystore that cannot be made or used as asked; the message says why."""


def host_files(directory: Path, host: str) -> tuple[Path, Path]:
    """The key and certificate paths of ``host`` in ``directory``."""
    return directory / f"{host}.key.pem", directory / f"{host}.cert.pem"


def _name(common_name: str) -> x509.Name:
    return x509.Name([x509.NameAttribute(NameOID.ORGANIZATION_NAME, "kite_ros"),
                      x509.NameAttribute(NameOID.COMMON_NAME, common_name)])


def _write_new(path: Path, data: bytes, private: bool) -> None:
    """Write ``data`` to a file that must not exist yet (0600 for a private key)."""
    flags = os.O_WRONLY | os.O_CREAT | os.O_EXCL
    try:
        fd = os.open(path, flags, 0o600 if private else 0o644)
    except FileExistsError:
        raise KeystoreError(f"{path} exists already; not overwriting it") from None
    with os.fdopen(fd, "wb") as stream:
        stream.write(data)


def _key_pem(key: ec.EllipticCurvePrivateKey) -> bytes:
    return key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                             serialization.NoEncryption())


def _validity(days: int) -> tuple[datetime.datetime, datetime.datetime]:
    if not 1 <= days <= 36500:
        raise KeystoreError(f"--days must be in 1..36500, got {days}")
    now = datetime.datetime.now(datetime.timezone.utc)
    # An hour of slack for hosts whose clocks are a little behind the CA's.
    return now - datetime.timedelta(hours=1), now + datetime.timedelta(days=days)


def make_ca(directory: Path, name: str = "kite_ros CA", days: int = DEFAULT_DAYS) -> Path:
    """Create the CA's key and self-signed certificate in ``directory``; the certificate path."""
    not_before, not_after = _validity(days)
    directory.mkdir(parents=True, exist_ok=True)
    key = ec.generate_private_key(ec.SECP256R1())
    subject = _name(name)
    cert = (x509.CertificateBuilder().subject_name(subject).issuer_name(subject)
            .public_key(key.public_key()).serial_number(x509.random_serial_number())
            .not_valid_before(not_before).not_valid_after(not_after)
            .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
            .add_extension(x509.KeyUsage(digital_signature=False, content_commitment=False,
                                         key_encipherment=False, data_encipherment=False,
                                         key_agreement=False, key_cert_sign=True, crl_sign=True,
                                         encipher_only=False, decipher_only=False),
                           critical=True)
            .add_extension(x509.SubjectKeyIdentifier.from_public_key(key.public_key()),
                           critical=False)
            .sign(key, hashes.SHA256()))
    _write_new(directory / CA_KEY, _key_pem(key), private=True)
    _write_new(directory / CA_CERT, cert.public_bytes(serialization.Encoding.PEM), private=False)
    return directory / CA_CERT


def _load_ca(directory: Path) -> tuple[ec.EllipticCurvePrivateKey, x509.Certificate]:
    try:
        key = serialization.load_pem_private_key((directory / CA_KEY).read_bytes(), None)
        cert = x509.load_pem_x509_certificate((directory / CA_CERT).read_bytes())
    except FileNotFoundError as error:
        raise KeystoreError(f"no CA in {directory} ({error.filename} is missing): "
                            f"run 'kite-keystore init {directory}' first") from None
    except ValueError as error:
        raise KeystoreError(f"the CA in {directory} does not load: {error}") from None
    if not isinstance(key, ec.EllipticCurvePrivateKey):
        raise KeystoreError(f"{directory / CA_KEY} is not an EC key")
    return key, cert


def issue(directory: Path, host: str, addresses: Sequence[str] = (),
          days: int = DEFAULT_DAYS) -> tuple[Path, Path]:
    """Issue ``host``'s key and certificate, signed by the CA in ``directory``; their paths.

    ``addresses`` (IPv4/IPv6) go into the certificate as subject alternative names, with the
    host name as a DNS name.
    """
    if not HOST_NAME.fullmatch(host) or host == "ca":
        raise KeystoreError(f"host name {host!r}: letters, digits, '.', '_', '-' (not 'ca')")
    try:
        ips = [ipaddress.ip_address(a) for a in addresses]
    except ValueError as error:
        raise KeystoreError(str(error)) from None
    not_before, not_after = _validity(days)
    ca_key, ca_cert = _load_ca(directory)
    key = ec.generate_private_key(ec.SECP256R1())
    names: list[x509.GeneralName] = [x509.DNSName(host), *(x509.IPAddress(ip) for ip in ips)]
    cert = (x509.CertificateBuilder().subject_name(_name(host)).issuer_name(ca_cert.subject)
            .public_key(key.public_key()).serial_number(x509.random_serial_number())
            .not_valid_before(not_before).not_valid_after(not_after)
            .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
            .add_extension(x509.KeyUsage(digital_signature=True, content_commitment=False,
                                         key_encipherment=False, data_encipherment=False,
                                         key_agreement=True, key_cert_sign=False,
                                         crl_sign=False, encipher_only=False,
                                         decipher_only=False), critical=True)
            # Each node is a TLS server (it listens) and a client (it connects to its peers).
            .add_extension(x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH,
                                                  ExtendedKeyUsageOID.CLIENT_AUTH]),
                           critical=False)
            .add_extension(x509.SubjectAlternativeName(names), critical=False)
            .add_extension(x509.AuthorityKeyIdentifier.from_issuer_public_key(
                ca_key.public_key()), critical=False)
            .sign(ca_key, hashes.SHA256()))
    key_path, cert_path = host_files(directory, host)
    _write_new(key_path, _key_pem(key), private=True)
    _write_new(cert_path, cert.public_bytes(serialization.Encoding.PEM), private=False)
    return key_path, cert_path


@dataclass(frozen=True)
class Endpoint:
    """Where one node of the secure mode listens: an IPv4 address and its own TCP port."""

    address: str
    port: int

    @classmethod
    def parse(cls, text: str) -> Endpoint:
        """``"10.0.0.1:7411"`` as an endpoint; :class:`KeystoreError` if it is not one."""
        address, _, port = text.rpartition(":")
        try:
            ipaddress.IPv4Address(address)
            number = int(port)
        except ValueError:
            raise KeystoreError(f"{text!r} is not ADDRESS:PORT (an IPv4 address)") from None
        if not 1 <= number <= 65535:
            raise KeystoreError(f"{text!r}: the port must be in 1..65535")
        return cls(address, number)

    def locator(self) -> str:
        """The endpoint as a Fast DDS ``tcpv4`` locator element."""
        return (f"<locator><tcpv4><address>{self.address}</address>"
                f"<physical_port>{self.port}</physical_port></tcpv4></locator>")


def dials(node: Endpoint, peer: Endpoint) -> bool:
    """Whether ``node`` opens the TCP connection to ``peer``.

    Of each pair the end with the lower port (the lower address on equal ports) dials, the
    higher one waits for it. Fast DDS follows this rule for the participants it discovers
    (``OpenOutputChannel`` of its TCP transport), but dials every initial peer. When both ends
    of a pair dial each other, the accepted channel replaces the outgoing one while that one's
    TLS handshake is still running, and the handshake goes on in freed memory: a segmentation
    fault in ``BIO_ctrl`` (seen here with Fast DDS 3.2, in 4 of 4 runs of ``test_secure.py``
    in a row; none in 8 runs with one dialler).
    """
    return ((peer.port, ipaddress.IPv4Address(peer.address))
            > (node.port, ipaddress.IPv4Address(node.address)))


def fill_profile(node: Endpoint, dialled: Sequence[Endpoint], ca: Path, cert: Path,
                 key: Path) -> str:
    """``config/fastdds-secure.xml`` for ``node`` with these TLS files, dialling ``dialled``.

    With nobody to dial the list of initial peers is left out: an empty one is an XML error, on
    which Fast DDS drops the whole profile and runs the node on its default UDP transport, in
    the clear (its log says ``Error parsing participant profile``).
    """
    text = (config_dir() / SECURE_PROFILE).read_text()
    if dialled:
        peers = "\n            ".join(peer.locator() for peer in dialled)
        text = text.replace("@PEERS@", peers)
    else:
        text = re.sub(r"\s*<initialPeersList>\s*@PEERS@\s*</initialPeersList>", "", text)
    values = {"@SELF@": node.address, "@PORT@": str(node.port), "@CA@": str(ca),
              "@CERT@": str(cert), "@KEY@": str(key)}
    for placeholder, value in values.items():
        text = text.replace(placeholder, value)
    return text


def secure_profile(directory: Path, host: str, node: Endpoint,
                   suite: Sequence[Endpoint]) -> str:
    """The secure profile of ``node`` on ``host``.

    ``host``'s identity and the CA of ``directory``, and as initial peers the nodes of
    ``suite`` it :func:`dials`.
    """
    key, cert = host_files(directory, host)
    for path in (directory / CA_CERT, key, cert):
        if not path.is_file():
            raise KeystoreError(f"{path} does not exist (kite-keystore init / issue)")
    dialled = [peer for peer in suite if peer != node and dials(node, peer)]
    return fill_profile(node, dialled, (directory / CA_CERT).resolve(), cert.resolve(),
                        key.resolve())


def parse_args(argv: Sequence[str] | None = None) -> argparse.Namespace:
    """The command line: ``init``, ``issue`` or ``profile`` (the module docstring)."""
    parser = argparse.ArgumentParser(
        prog="kite-keystore", description="CA and host certificates for the secure mode "
        "(Fast DDS TCP with mutual TLS, config/fastdds-secure.xml)")
    commands = parser.add_subparsers(dest="command", required=True)
    init = commands.add_parser("init", help="create the CA (ca.key.pem, ca.cert.pem) in DIR")
    init.add_argument("directory", type=Path, metavar="DIR")
    init.add_argument("--name", default="kite_ros CA", help="the CA's common name")
    init.add_argument("--days", type=int, default=DEFAULT_DAYS, help="validity (days)")
    host = commands.add_parser("issue", help="issue HOST.key.pem and HOST.cert.pem from DIR's CA")
    host.add_argument("directory", type=Path, metavar="DIR")
    host.add_argument("host", metavar="HOST")
    host.add_argument("--ip", action="append", default=[], metavar="ADDRESS",
                      help="an address of the host (repeatable)")
    host.add_argument("--days", type=int, default=DEFAULT_DAYS, help="validity (days)")
    profile = commands.add_parser("profile", help="print the Fast DDS secure profile of one "
                                  "node of HOST (FASTDDS_DEFAULT_PROFILES_FILE)")
    profile.add_argument("directory", type=Path, metavar="DIR")
    profile.add_argument("host", metavar="HOST")
    profile.add_argument("--listen", required=True, metavar="ADDRESS:PORT",
                         help="where this node listens (HOST's address, a port of its own)")
    profile.add_argument("--peer", action="append", default=[], metavar="ADDRESS:PORT",
                         help="where another node of the suite listens (repeatable)")
    return parser.parse_args(argv)


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``kite-keystore``; prints the files it wrote, returns the exit code."""
    args = parse_args(argv)
    try:
        if args.command == "init":
            print(make_ca(args.directory, args.name, args.days))
        elif args.command == "profile":
            node = Endpoint.parse(args.listen)
            suite = [Endpoint.parse(peer) for peer in args.peer]
            print(secure_profile(args.directory, args.host, node, suite), end="")
        else:
            for path in issue(args.directory, args.host, args.ip, args.days):
                print(path)
    except KeystoreError as error:
        print(f"kite-keystore: error: {error}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
