"""Hosts for multi-host tests: network namespaces on this machine, linked by veth pairs.

Only addresses from 198.18.0.0/15 (the benchmarking range), only inside namespaces made here;
`Hosts.delete` removes every namespace (and with it its veth ends) — call it in a `finally`.
Processes started with `Hosts.popen` are stopped (SIGTERM, then SIGKILL) before that.
"""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import time
from dataclasses import dataclass, field


def cannot_make_namespaces() -> str | None:
    """Why this process cannot build namespaces (None: it can)."""
    if shutil.which("ip") is None:
        return "the `ip` command (iproute2) is not installed"
    if os.geteuid() != 0:
        return "network namespaces need root (ip netns add); run the suite as root"
    return None


def _ip(*args: str) -> None:
    proc = subprocess.run(["ip", *args], capture_output=True, text=True, timeout=30)
    if proc.returncode != 0:
        raise OSError(f"ip {' '.join(args)}: {proc.stderr.strip()}")


@dataclass
class Link:
    """A veth pair between two hosts; `addr[h]` is host h's address on it."""

    ends: dict[str, str]  # host -> its interface name
    addr: dict[str, str]  # host -> its address


@dataclass
class Hosts:
    """Namespaces named `<prefix><host>`, in a star around the first host."""

    prefix: str
    names: list[str]
    links: dict[frozenset[str], Link] = field(default_factory=dict)
    procs: list[subprocess.Popen] = field(default_factory=list)
    made: list[str] = field(default_factory=list)

    @classmethod
    def star(cls, names: list[str]) -> Hosts:
        """names[0] linked to each other host: link k is 198.18.k.0/30 (.1 centre, .2 leaf)."""
        hosts = cls(prefix=f"cf{os.getpid() % 100000}", names=names)
        try:
            for h in names:
                _ip("netns", "add", hosts.ns(h))
                hosts.made.append(h)
                _ip("-n", hosts.ns(h), "link", "set", "lo", "up")
            centre = names[0]
            for k, leaf in enumerate(names[1:], start=1):
                a, b = f"{hosts.prefix}{centre}{leaf}", f"{hosts.prefix}{leaf}{centre}"
                _ip("link", "add", a, "type", "veth", "peer", "name", b)
                link = Link({centre: a, leaf: b},
                            {centre: f"198.18.{k}.1", leaf: f"198.18.{k}.2"})
                for h in (centre, leaf):
                    _ip("link", "set", link.ends[h], "netns", hosts.ns(h))
                    _ip("-n", hosts.ns(h), "addr", "add", f"{link.addr[h]}/30", "dev",
                        link.ends[h])
                    _ip("-n", hosts.ns(h), "link", "set", link.ends[h], "up")
                hosts.links[frozenset((centre, leaf))] = link
        except BaseException:
            hosts.delete()
            raise
        return hosts

    def ns(self, host: str) -> str:
        return f"{self.prefix}{host}"

    def addr(self, host: str, peer: str) -> str:
        """`host`'s address on its link to `peer`."""
        return self.links[frozenset((host, peer))].addr[host]

    def popen(self, host: str, argv: list[str], **kw: object) -> subprocess.Popen:
        """Start a process on `host` (its own process group, stopped by `delete`)."""
        p = subprocess.Popen(["ip", "netns", "exec", self.ns(host), *argv],
                             start_new_session=True, **kw)  # type: ignore[call-overload]
        self.procs.append(p)
        return p

    def run(self, host: str, argv: list[str], timeout: float = 120,
            **kw: object) -> subprocess.CompletedProcess:
        return subprocess.run(["ip", "netns", "exec", self.ns(host), *argv], timeout=timeout,
                              capture_output=True, text=True, **kw)  # type: ignore[call-overload]

    def set_link(self, a: str, b: str, up: bool) -> None:
        """Cut (or heal) the link between a and b, on a's side."""
        _ip("-n", self.ns(a), "link", "set", self.links[frozenset((a, b))].ends[a],
            "up" if up else "down")

    def stop_all(self) -> None:
        """SIGTERM every process started here (its group), then SIGKILL what is left."""
        for p in self.procs:
            if p.poll() is None:
                _killpg(p, signal.SIGTERM)
        deadline = time.monotonic() + 15
        for p in self.procs:
            try:
                p.wait(timeout=max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                _killpg(p, signal.SIGKILL)
                p.wait(timeout=10)

    def delete(self) -> None:
        """Stop every process, delete every namespace made (their veth ends go with them)."""
        try:
            self.stop_all()
        finally:
            for h in self.made:
                subprocess.run(["ip", "netns", "del", self.ns(h)], capture_output=True,
                               timeout=30)
            self.made.clear()


def _killpg(p: subprocess.Popen, sig: int) -> None:
    try:
        os.killpg(p.pid, sig)
    except (ProcessLookupError, PermissionError):
        pass
