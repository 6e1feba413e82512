"""TLS for `exostride serve --tls`: a self-signed certificate in the data directory, and pairing.

The certificate is made once (EC P-256, 825 days) with subject alternative names for localhost, the
host name, loopback and the machine's LAN addresses, and reused while it is valid and names every
address asked for. A tablet pairs by scanning the QR code the terminal prints (the URL, with the
certificate's SHA-256 fingerprint in the fragment, which never reaches the server) and checking the
same fingerprint in its browser's certificate details before trusting it (docs/safety.md).
"""

from __future__ import annotations

import contextlib
import ipaddress
import socket
from dataclasses import dataclass
from datetime import UTC, datetime, timedelta
from pathlib import Path

from cryptography import x509
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import NameOID

CERT_NAME, KEY_NAME = "tls-cert.pem", "tls-key.pem"
VALIDITY_DAYS = 825
RENEW_BEFORE = timedelta(days=30)
IpAddress = ipaddress.IPv4Address | ipaddress.IPv6Address


@dataclass(frozen=True)
class Certificate:
    certfile: Path
    keyfile: Path
    fingerprint_sha256: str  # colon-separated upper-case hex, as browsers show it
    dns_names: tuple[str, ...]
    ip_addresses: tuple[str, ...]
    generated: bool


def lan_addresses() -> list[IpAddress]:
    """This machine's non-loopback addresses: the host name's, and the one a default route uses
    (found by a UDP connect, which sends nothing)."""
    found: set[IpAddress] = set()
    with contextlib.suppress(OSError):
        for info in socket.getaddrinfo(socket.gethostname(), None):
            found.add(ipaddress.ip_address(str(info[4][0]).split("%")[0]))
    with contextlib.suppress(OSError), socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        probe.connect(("192.0.2.1", 9))  # TEST-NET-1: never routed, nothing is sent
        found.add(ipaddress.ip_address(probe.getsockname()[0]))
    return sorted((a for a in found if not a.is_loopback and not a.is_unspecified), key=str)


def wanted_names(bind_host: str) -> tuple[list[str], list[IpAddress]]:
    """DNS names and IP addresses the certificate should carry for a server bound to ``bind_host``."""
    dns = {"localhost", socket.gethostname().lower()}
    ips: set[IpAddress] = {ipaddress.ip_address("127.0.0.1"), ipaddress.ip_address("::1"), *lan_addresses()}
    try:
        bound = ipaddress.ip_address(bind_host)
        if not bound.is_unspecified:
            ips.add(bound)
    except ValueError:
        if bind_host:
            dns.add(bind_host.lower())
    return sorted(d for d in dns if d), sorted(ips, key=str)


def fingerprint(cert: x509.Certificate) -> str:
    return cert.fingerprint(hashes.SHA256()).hex(":").upper()


def _generate(certfile: Path, keyfile: Path, dns: list[str], ips: list[IpAddress]) -> None:
    key = ec.generate_private_key(ec.SECP256R1())
    name = x509.Name(
        [
            x509.NameAttribute(NameOID.ORGANIZATION_NAME, "ExoStride"),
            x509.NameAttribute(NameOID.COMMON_NAME, dns[0] if dns else "localhost"),
        ]
    )
    now = datetime.now(UTC)
    cert = (
        x509.CertificateBuilder()
        .subject_name(name)
        .issuer_name(name)
        .public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(now - timedelta(minutes=5))
        .not_valid_after(now + timedelta(days=VALIDITY_DAYS))
        .add_extension(
            x509.SubjectAlternativeName([*map(x509.DNSName, dns), *map(x509.IPAddress, ips)]), critical=False
        )
        .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
        .add_extension(
            x509.KeyUsage(
                digital_signature=True,
                content_commitment=False,
                key_encipherment=False,
                data_encipherment=False,
                key_agreement=False,
                key_cert_sign=True,
                crl_sign=False,
                encipher_only=False,
                decipher_only=False,
            ),
            critical=True,
        )
        .add_extension(x509.ExtendedKeyUsage([x509.oid.ExtendedKeyUsageOID.SERVER_AUTH]), critical=False)
        .add_extension(x509.SubjectKeyIdentifier.from_public_key(key.public_key()), critical=False)
        .add_extension(x509.AuthorityKeyIdentifier.from_issuer_public_key(key.public_key()), critical=False)
        .sign(key, hashes.SHA256())
    )
    keyfile.parent.mkdir(parents=True, exist_ok=True)
    keyfile.touch(mode=0o600, exist_ok=True)
    keyfile.chmod(0o600)
    keyfile.write_bytes(
        key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8, serialization.NoEncryption())
    )
    certfile.write_bytes(cert.public_bytes(serialization.Encoding.PEM))


def _names(cert: x509.Certificate) -> tuple[list[str], list[IpAddress]]:
    try:
        san = cert.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
    except x509.ExtensionNotFound:
        return [], []
    ips = [
        a
        for a in san.get_values_for_type(x509.IPAddress)
        if isinstance(a, ipaddress.IPv4Address | ipaddress.IPv6Address)
    ]
    return list(san.get_values_for_type(x509.DNSName)), ips


def load(certfile: Path, keyfile: Path, generated: bool = False) -> Certificate:
    """Read a PEM certificate (and check its key file is there); raises ValueError naming the file."""
    for path in (certfile, keyfile):
        if not path.is_file():
            raise ValueError(f"TLS file not found: {path}")
    try:
        cert = x509.load_pem_x509_certificate(certfile.read_bytes())
    except ValueError as exc:
        raise ValueError(f"{certfile} is not a PEM certificate: {exc}") from exc
    dns, ips = _names(cert)
    return Certificate(certfile, keyfile, fingerprint(cert), tuple(dns), tuple(map(str, ips)), generated)


def ensure_self_signed(data_dir: Path, bind_host: str) -> Certificate:
    """The data directory's certificate, made now if absent, expiring, or missing an address."""
    certfile, keyfile = data_dir / CERT_NAME, data_dir / KEY_NAME
    dns, ips = wanted_names(bind_host)
    if certfile.is_file() and keyfile.is_file():
        with contextlib.suppress(ValueError):
            cert = x509.load_pem_x509_certificate(certfile.read_bytes())
            have_dns, have_ips = _names(cert)
            fresh = cert.not_valid_after_utc - datetime.now(UTC) > RENEW_BEFORE
            if fresh and set(dns) <= set(have_dns) and set(ips) <= set(have_ips):
                return load(certfile, keyfile)
    _generate(certfile, keyfile, dns, ips)
    return load(certfile, keyfile, generated=True)


def is_loopback(host: str) -> bool:
    """Whether binding ``host`` keeps the server on this machine."""
    if host.lower() == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def pairing_url(host: str, port: int) -> str:
    """The address a tablet should open: the LAN address when bound to all interfaces."""
    shown = host
    if host in ("0.0.0.0", "::", ""):
        lan = [a for a in lan_addresses() if a.version == 4]
        shown = str(lan[0]) if lan else socket.gethostname()
    if ":" in shown:
        shown = f"[{shown}]"
    return f"https://{shown}:{port}/"


def pairing_text(url: str, cert: Certificate) -> str:
    """The QR code (terminal blocks) of the URL with the fingerprint, then both in text."""
    import io

    import segno

    qr = segno.make(f"{url}#cert-sha256={cert.fingerprint_sha256.replace(':', '')}", error="m")
    out = io.StringIO()
    qr.terminal(out, compact=True, border=2)
    return (
        f"{out.getvalue()}"
        f"Open on the tablet: {url}\n"
        f"Certificate SHA-256 fingerprint (check it in the browser before trusting it):\n  {cert.fingerprint_sha256}\n"
        f"Certificate: {cert.certfile}{' (new)' if cert.generated else ''}\n"
    )
