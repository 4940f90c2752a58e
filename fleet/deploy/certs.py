"""TLS certificates for hubs: a fleet CA and a certificate per hub (the `cryptography` package).

`fleet hub --tls-dir DIR` keeps the fleet's CA in DIR (`ca.pem`, and its signing key
`ca.key`, mode 0600: whoever holds it can make hubs the fleet trusts) and issues the hub a
certificate for the addresses it listens on (`hub-<address>.pem` / `.key`). Robots and other
hubs verify hubs with `ca.pem` alone. Users who run their own PKI pass --tls-cert, --tls-key
and --tls-ca instead.
"""

from __future__ import annotations

import datetime
import ipaddress
import os
from pathlib import Path

from cryptography import x509
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

from bus_sim.identity import HUB_COMMON_NAME
from bus_sim.zenoh_mesh import Tls

CA_DAYS = 3650
HUB_DAYS = 825  # the longest validity TLS clients commonly accept for a leaf certificate


def _write(path: Path, data: bytes, private: bool) -> None:
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600 if private else 0o644)
    with os.fdopen(fd, "wb") as fh:
        fh.write(data)


def _key_pem(key: ec.EllipticCurvePrivateKey) -> bytes:
    return key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                             serialization.NoEncryption())


def _now() -> datetime.datetime:
    return datetime.datetime.now(datetime.UTC)


def ensure_ca(folder: Path) -> tuple[x509.Certificate, ec.EllipticCurvePrivateKey]:
    """The fleet CA in `folder` (made on first use)."""
    folder.mkdir(parents=True, exist_ok=True)
    cert_path, key_path = folder / "ca.pem", folder / "ca.key"
    if cert_path.exists() and key_path.exists():
        cert = x509.load_pem_x509_certificate(cert_path.read_bytes())
        key = serialization.load_pem_private_key(key_path.read_bytes(), password=None)
        if not isinstance(key, ec.EllipticCurvePrivateKey):
            raise ValueError(f"{key_path} is not an EC private key made by fleet hub")
        return cert, key
    if cert_path.exists() or key_path.exists():
        raise ValueError(f"{folder} holds only one of ca.pem and ca.key: restore the other or "
                         "use an empty folder")
    key = ec.generate_private_key(ec.SECP256R1())
    name = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, "ccl-fleet CA")])
    usage = x509.KeyUsage(digital_signature=True, key_cert_sign=True, crl_sign=True,
                          content_commitment=False, key_encipherment=False,
                          data_encipherment=False, key_agreement=False, encipher_only=False,
                          decipher_only=False)
    cert = (x509.CertificateBuilder().subject_name(name).issuer_name(name)
            .public_key(key.public_key()).serial_number(x509.random_serial_number())
            .not_valid_before(_now() - datetime.timedelta(minutes=5))
            .not_valid_after(_now() + datetime.timedelta(days=CA_DAYS))
            .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
            .add_extension(usage, critical=True)
            .sign(key, hashes.SHA256()))
    _write(key_path, _key_pem(key), private=True)
    _write(cert_path, cert.public_bytes(serialization.Encoding.PEM), private=False)
    return cert, key


def _san(host: str) -> x509.GeneralName:
    try:
        return x509.IPAddress(ipaddress.ip_address(host.strip("[]")))
    except ValueError:
        return x509.DNSName(host)


def hub_certificate(folder: Path, hosts: list[str]) -> Tls:
    """A certificate for a hub listening on `hosts` (addresses or names), signed by the
    fleet CA of `folder`; returns the TLS files to configure the hub with."""
    ca_cert, ca_key = ensure_ca(folder)
    hosts = list(dict.fromkeys(hosts))
    key = ec.generate_private_key(ec.SECP256R1())
    cert = (x509.CertificateBuilder()
            .subject_name(x509.Name([x509.NameAttribute(NameOID.COMMON_NAME,
                                                        HUB_COMMON_NAME)]))
            .issuer_name(ca_cert.subject).public_key(key.public_key())
            .serial_number(x509.random_serial_number())
            .not_valid_before(_now() - datetime.timedelta(minutes=5))
            .not_valid_after(_now() + datetime.timedelta(days=HUB_DAYS))
            .add_extension(x509.SubjectAlternativeName([_san(h) for h in hosts]),
                           critical=False)
            .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
            # A hub is a TLS server to robots and a TLS client of the hubs it connects to.
            .add_extension(x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH,
                                                  ExtendedKeyUsageOID.CLIENT_AUTH]),
                           critical=False)
            .sign(ca_key, hashes.SHA256()))
    stem = "hub-" + "_".join(h.strip("[]").replace(":", "-") for h in hosts)[:100]
    cert_path, key_path = folder / f"{stem}.pem", folder / f"{stem}.key"
    # The chain: the hub's certificate, then the CA's.
    _write(cert_path, cert.public_bytes(serialization.Encoding.PEM)
           + ca_cert.public_bytes(serialization.Encoding.PEM), private=False)
    _write(key_path, _key_pem(key), private=True)
    return Tls(ca=str(folder / "ca.pem"), cert=str(cert_path), key=str(key_path))
