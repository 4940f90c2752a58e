"""Who is who on the bus: a credential per identity derived from the fleet secret, and the
hubs' access control that lets each identity write only its own keys.

Every robot, every supervisor identity (`supervisor`, a sweep's `supervisor-j<j>`, the living
fleet's `clock`), each outsider and each hub authenticates as itself (Zenoh user/password,
a challenge-response: no password crosses a link). A robot process holds only its own
credential (`$FLEET_CREDENTIAL`), never the fleet secret, so it cannot become another robot.
The hub's access control (Zenoh ACL, default deny) then lets an identity

- put, reply, declare a queryable or a liveliness token only under its own keys
  `fleet/<run>/<identity>/...` (so only `clock` can tick, only `dsi0` can publish dsi0's
  statistics);
- query every robot's endpoints but `control`, which only supervisor identities may query
  (so nobody else can stop, evaluate or steer a robot);
- subscribe to everything of the fleet;

an outsider subscribes, queries the endpoints that only answer (not control, not an
aggregator's statistics) and may publish under `fleet/<run>/outsider/` alone, where every robot
refuses what it hears (not a member); a hub (another router of a mesh) forwards everything.
A message the hub refuses never reaches any robot; what reaches one is checked again there
(bus_sim.bus: the sender of a publication must be its key's robot and a member of the run).
"""

from __future__ import annotations

import contextlib
import hashlib
import hmac
import os
import secrets
import shutil
import tempfile
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from enum import StrEnum
from pathlib import Path

SECRET_ENV = "FLEET_SECRET"  # the fleet secret: operators and the supervisor hold it
CREDENTIAL_ENV = "FLEET_CREDENTIAL"  # one identity's credential, `user:password` (a robot's)
OUTSIDER = "outsider"  # the identity of a client outside the run: reads and queries only
HUB = "hub"  # the identity hubs of a mesh use with each other
# The common name of every hub's TLS certificate (signed by the fleet CA; its addresses are
# in the subject alternative names): a hub that connects to another is the client of that
# link, which Zenoh gives no user name, so the connecting hub knows the hub it reached by this
# name on the certificate it verified. A client never shows a certificate (no mutual TLS).
HUB_COMMON_NAME = "ccl-fleet hub"
_DERIVATION = b"ccl-fleet identity v1\x00"
# Zenoh key expressions: `**` never matches a chunk that starts with `@`, and an advanced
# publisher keeps its cache and liveliness token at `<key>/@adv/pub/<zid>/<eid>/_` (an
# advanced subscriber its token at `<pattern>/@adv/sub/...`), so each rule names both forms.
_ALL = ["put", "delete", "declare_subscriber", "query", "reply", "declare_queryable",
        "liveliness_token", "declare_liveliness_subscriber", "liveliness_query"]
_OWN = ["put", "delete", "reply", "declare_queryable", "liveliness_token"]
_OUTSIDER_OWN = ["put", "delete", "reply", "declare_queryable"]  # no token: never "alive"
_READ = ["declare_subscriber", "declare_liveliness_subscriber", "liveliness_query"]


class Role(StrEnum):
    ROBOT = "robot"
    SUPERVISOR = "supervisor"
    OUTSIDER = "outsider"
    HUB = "hub"


@dataclass(frozen=True)
class Credentials:
    """One identity's credential; its repr never shows the password."""

    user: str
    password: str = field(repr=False)

    @classmethod
    def parse(cls, text: str) -> Credentials:
        user, sep, password = text.partition(":")
        if not sep:
            raise ValueError(f"${CREDENTIAL_ENV} must be `identity:password`")
        return cls(user, password).check()

    def check(self) -> Credentials:
        if not self.user or ":" in self.user or "\n" in self.user + self.password \
                or not self.password:
            raise ValueError("a credential is a non-empty identity (no ':') and a non-empty "
                             "one-line password")
        return self

    def env(self) -> dict[str, str]:
        """The environment that hands this credential (and only it) to a process."""
        return {CREDENTIAL_ENV: f"{self.user}:{self.password}"}


@dataclass(frozen=True)
class FleetSecret:
    """The secret every identity's credential is derived from; never shown, never on disk."""

    value: str = field(repr=False)

    @classmethod
    def from_env(cls, env: Mapping[str, str] | None = None) -> FleetSecret | None:
        value = (os.environ if env is None else env).get(SECRET_ENV)
        return cls(value).check() if value else None

    @classmethod
    def random(cls) -> FleetSecret:
        return cls(secrets.token_urlsafe(24))

    def check(self) -> FleetSecret:
        if not self.value or "\n" in self.value:
            raise ValueError("the fleet secret must be non-empty and one line")
        return self

    def credentials(self, identity: str) -> Credentials:
        """`identity`'s credential: an HMAC of its name under the secret (one-way: holding
        one identity's credential tells nothing of another's, nor of the secret)."""
        digest = hmac.new(self.value.encode(), _DERIVATION + identity.encode(), hashlib.sha256)
        return Credentials(identity, digest.hexdigest()).check()


def own_credentials(identity: str, env: Mapping[str, str] | None = None) -> Credentials | None:
    """A process's credential as `identity`: `$FLEET_CREDENTIAL` if it is that identity's,
    else derived from `$FLEET_SECRET`; None when neither is set (a hub without access control,
    as in-process tests use). ValueError when `$FLEET_CREDENTIAL` is another identity's."""
    env = os.environ if env is None else env
    given = env.get(CREDENTIAL_ENV)
    if given:
        creds = Credentials.parse(given)
        if creds.user != identity:
            raise ValueError(f"${CREDENTIAL_ENV} is {creds.user!r}'s credential, not "
                             f"{identity!r}'s")
        return creds
    secret = FleetSecret.from_env(env)
    return secret.credentials(identity) if secret is not None else None


def _own(identity: str) -> list[str]:
    return [f"fleet/*/{identity}/**", f"fleet/*/{identity}/**/@adv/**"]


def access_control(identities: Mapping[str, Role], robot_queries: list[str],
                   outsider_queries: list[str]) -> dict:
    """The hubs' Zenoh ACL for these identities (default deny): robots may query the
    endpoints `robot_queries`, outsiders `outsider_queries`, supervisors every endpoint."""
    fleet_keys = ["fleet/**", "fleet/**/@adv/**"]

    def queries(endpoints: list[str]) -> list[str]:
        return [f"fleet/*/*/{e}" for e in endpoints] + ["fleet/**/@adv/**"]

    rules = [
        {"id": "egress", "messages": _ALL, "flows": ["egress"], "permission": "allow",
         "key_exprs": fleet_keys},
        {"id": "read", "messages": _READ, "flows": ["ingress"], "permission": "allow",
         "key_exprs": fleet_keys},
        {"id": "detect-subscribers", "messages": ["liveliness_token"], "flows": ["ingress"],
         "permission": "allow", "key_exprs": ["fleet/**/@adv/sub/**"]},
        {"id": "query", "messages": ["query"], "flows": ["ingress"], "permission": "allow",
         "key_exprs": queries(robot_queries)},
        {"id": "query-answers", "messages": ["query"], "flows": ["ingress"],
         "permission": "allow", "key_exprs": queries(outsider_queries)},
        {"id": "query-control", "messages": ["query"], "flows": ["ingress"],
         "permission": "allow", "key_exprs": fleet_keys},
        {"id": "forward", "messages": _ALL, "flows": ["ingress"], "permission": "allow",
         "key_exprs": fleet_keys},
    ]
    by_role = {r: sorted(i for i, role in identities.items() if role == r) for r in Role}
    subjects = [{"id": f"role-{r}", "usernames": ids} for r, ids in by_role.items() if ids]
    subjects.append({"id": "hub-certificate", "cert_common_names": [HUB_COMMON_NAME]})
    grants = {Role.ROBOT: ["egress", "read", "detect-subscribers", "query"],
              Role.SUPERVISOR: ["egress", "read", "detect-subscribers", "query-control"],
              Role.OUTSIDER: ["egress", "read", "detect-subscribers", "query-answers"],
              Role.HUB: ["egress", "forward"]}
    policies = [{"rules": grants[r], "subjects": [f"role-{r}"]} for r, ids in by_role.items()
                if ids]
    policies.append({"rules": grants[Role.HUB], "subjects": ["hub-certificate"]})
    for identity, role in sorted(identities.items()):
        if role in (Role.ROBOT, Role.SUPERVISOR, Role.OUTSIDER):
            own = _OUTSIDER_OWN if role == Role.OUTSIDER else _OWN
            rules.append({"id": f"own-{identity}", "messages": own, "flows": ["ingress"],
                          "permission": "allow", "key_exprs": _own(identity)})
            subjects.append({"id": f"id-{identity}", "usernames": [identity]})
            policies.append({"rules": [f"own-{identity}"], "subjects": [f"id-{identity}"]})
    return {"enabled": True, "default_permission": "deny", "rules": rules,
            "subjects": subjects, "policies": policies}


@contextlib.contextmanager
def user_dictionary(secret: FleetSecret, identities: Mapping[str, Role]) -> Iterator[str]:
    """Zenoh reads its user dictionary from a file: a private one (0600, in a private folder)
    that lives only while the router starts, one line per identity; it never stays on disk."""
    private = tempfile.mkdtemp(prefix="fleet-auth-")
    try:
        users = Path(private) / "users.txt"
        fd = os.open(users, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
        with os.fdopen(fd, "w") as fh:
            for identity in sorted(identities):
                c = secret.credentials(identity)
                fh.write(f"{c.user}:{c.password}\n")
        yield str(users)
    finally:
        shutil.rmtree(private, ignore_errors=True)
