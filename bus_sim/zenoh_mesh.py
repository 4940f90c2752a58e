"""Zenoh configurations beyond one box: hubs that mesh router to router, TLS, any address.

`zenoh_config` keeps the one-box fleet on loopback; a fleet across machines names its
endpoints explicitly: `tcp/ADDR:PORT` or `tls/ADDR:PORT`, an IPv4 address or a host name,
never a wildcard (a hub listens on the interface the fleet uses, not on every interface).
Multicast scouting stays off; robots and tools are clients of one hub; hubs are routers that
`connect` to other hubs and authenticate to them with the fleet's credential, as robots do.
"""

from __future__ import annotations

import ipaddress
import json
import re
import socket
from dataclasses import dataclass
from pathlib import Path

import zenoh
from cryptography import x509
from cryptography.hazmat.primitives import serialization

from bus_sim.identity import Credentials
from bus_sim.zenoh_config import _auth, _base, free_port

DEFAULT_PORT = 7447  # zenoh's own default
_ENDPOINT = re.compile(r"^(tcp|tls)/(\[[0-9A-Fa-f:.]+\]|[A-Za-z0-9.\-]+):(\d{1,5})$")


class EndpointError(ValueError):
    """An endpoint the fleet will not use; the message says why."""


def parse_endpoint(ep: str) -> tuple[str, str, int]:
    """`tcp/198.18.0.1:7447` -> ("tcp", "198.18.0.1", 7447), or EndpointError."""
    m = _ENDPOINT.match(ep or "")
    if m is None:
        raise EndpointError(f"endpoint {ep!r} is not tcp/ADDRESS:PORT or tls/ADDRESS:PORT")
    proto, host, port = m[1], m[2], int(m[3])
    if port > 65535:
        raise EndpointError(f"endpoint {ep!r}: port {port} is over 65535")
    return proto, host, port


def check_listen(ep: str) -> str:
    """An endpoint a hub may listen on: explicit address (no 0.0.0.0 / ::), a real port."""
    proto, host, port = parse_endpoint(ep)
    try:
        address = ipaddress.ip_address(host.strip("[]"))
    except ValueError:
        address = None  # a host name
    if address is not None and address.is_unspecified:
        raise EndpointError(f"endpoint {ep!r} listens on every interface; name the address "
                            "of the interface the fleet uses")
    if port == 0:  # zenoh does not report the port it picked: pick one ourselves
        return f"{proto}/{host}:{free_port_on(host)}"
    return ep


def check_connect(ep: str) -> str:
    """An endpoint to connect to: explicit address and port."""
    _, _, port = parse_endpoint(ep)
    if port == 0:
        raise EndpointError(f"endpoint {ep!r}: port 0 cannot be connected to")
    return ep


def free_port_on(host: str) -> int:
    """A free TCP port on `host` (loopback: the one-box helper)."""
    if host.startswith("127."):
        return free_port()
    with socket.socket(socket.AF_INET6 if ":" in host else socket.AF_INET) as s:
        s.bind((host.strip("[]"), 0))
        return int(s.getsockname()[1])


MAX_PEM_BYTES = 1 << 20  # a TLS file of ours is a few KB

@dataclass(frozen=True)
class Tls:
    """TLS files: `ca` verifies the hubs we connect to; a listening hub also has its
    certificate chain and private key (PEM)."""

    ca: str
    cert: str = ""
    key: str = ""

    def check(self, *, listening: bool) -> Tls:
        files = [("root CA", self.ca)]
        if listening:
            files += [("certificate", self.cert), ("private key", self.key)]
        for what, path in files:
            if not path:
                raise EndpointError(f"tls: the {what} file is not given")
            if not Path(path).is_file():
                raise EndpointError(f"tls: {what} file {path} does not exist")
            _check_pem(what, Path(path))
        return self


def _check_pem(what: str, path: Path) -> None:
    """A TLS file must be what it is given as (PEM certificates, or a PEM private key),
    checked here: zenoh would only fail to open, with the same words as for a wrong hub."""
    try:
        with path.open("rb") as fh:
            data = fh.read(MAX_PEM_BYTES + 1)
    except OSError as e:
        raise EndpointError(f"tls: {what} file {path}: {e.strerror}") from None
    if len(data) > MAX_PEM_BYTES:
        raise EndpointError(f"tls: {what} file {path} is over {MAX_PEM_BYTES} bytes: not PEM")
    try:
        if what == "private key":
            serialization.load_pem_private_key(data, password=None)
        else:
            x509.load_pem_x509_certificates(data)
    except (ValueError, TypeError):
        kind = "an unencrypted PEM private key" if what == "private key" else \
            "PEM certificates"
        raise EndpointError(f"tls: {what} file {path} is not {kind}") from None


def _tls(cfg: zenoh.Config, tls: Tls | None, *, listening: bool) -> None:
    if tls is None:
        return
    tls.check(listening=listening)
    cfg.insert_json5("transport/link/tls/root_ca_certificate",
                     json.dumps(str(Path(tls.ca).resolve())))
    if listening:
        cfg.insert_json5("transport/link/tls/listen_certificate",
                         json.dumps(str(Path(tls.cert).resolve())))
        cfg.insert_json5("transport/link/tls/listen_private_key",
                         json.dumps(str(Path(tls.key).resolve())))


def _needs_tls(endpoints: list[str], tls: Tls | None) -> None:
    if tls is None and any(e.startswith("tls/") for e in endpoints):
        raise EndpointError("a tls/ endpoint needs TLS files (--tls-ca, and for a hub "
                            "--tls-cert/--tls-key or --tls-dir)")


def _endpoints(cfg: zenoh.Config, listen: list[str], connect: list[str]) -> None:
    cfg.insert_json5("listen/endpoints", json.dumps(listen))
    cfg.insert_json5("connect/endpoints", json.dumps(connect))


def router_config(listen: list[str], connect: list[str], credentials: Credentials,
                  dictionary_file: str, tls: Tls | None = None,
                  acl: dict | None = None) -> zenoh.Config:
    """A hub: a router listening on `listen`, meshed with the hubs at `connect`; it admits
    the users of `dictionary_file`, lets each do what `acl` allows (bus_sim.identity) and
    proves `credentials` (the hub identity's) to the hubs it connects to."""
    listen = [check_listen(e) for e in listen]
    connect = [check_connect(e) for e in connect]
    if not listen:
        raise EndpointError("a hub needs at least one --listen endpoint")
    _needs_tls(listen + connect, tls)
    cfg = _base("router", [], [])  # the one-box settings (scouting off, lease), then ours
    _endpoints(cfg, listen, connect)
    _auth(cfg, credentials)
    cfg.insert_json5("transport/auth/usrpwd/dictionary_file", json.dumps(dictionary_file))
    if acl is not None:
        cfg.insert_json5("access_control", json.dumps(acl))
    _tls(cfg, tls, listening=any(e.startswith("tls/") for e in listen))
    return cfg


def client_config(hub: str, credentials: Credentials | None, *, tls_ca: str = "",
                  timeout_ms: int = 10_000) -> zenoh.Config:
    """A robot or a tool: a client of one hub (it listens on nothing)."""
    hub = check_connect(hub)
    tls = Tls(tls_ca) if tls_ca else None
    _needs_tls([hub], tls)
    cfg = _base("client", [], [])
    _endpoints(cfg, [], [hub])
    # Keep retrying the hub for a while at start-up instead of failing at once.
    cfg.insert_json5("connect/timeout_ms", str(timeout_ms))
    if credentials is not None:
        _auth(cfg, credentials)
    _tls(cfg, tls, listening=False)
    return cfg


def open_session(config: zenoh.Config, what: str, *, listening: bool = False) -> zenoh.Session:
    """zenoh.open, with zenoh's one message for every refusal turned into ours: a client
    cannot tell a missing hub from a refused credential; a hub that cannot open failed to
    listen (its TLS files were checked before)."""
    try:
        return zenoh.open(config)
    except zenoh.ZError as e:
        said = str(e).split(" at ")[0]
        if listening:
            raise ConnectionError(f"{what}: could not listen: {said} (the address is taken, "
                                  "or not one of this machine's)") from None
        raise ConnectionError(f"{what}: {said} (no hub there, a wrong credential, or a TLS "
                              "certificate it does not accept: zenoh does not say which)") \
            from None


DEFAULT_LISTEN = f"tcp/127.0.0.1:{DEFAULT_PORT}"
