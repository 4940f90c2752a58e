"""Key expressions: every key is `fleet/<run>/<robot>/<endpoint>`, so fleets never overlap."""

from __future__ import annotations

import re

from protocol import cells

ROOT = "fleet"

# Endpoints a robot serves (queryables) or declares (liveliness).
ALIVE = "alive"  # liveliness token, declared once the robot is ready
STARTING = "starting"  # liveliness token while it prepares (trains): seen, not serving yet
CONTROL = "control"  # supervisor -> robot: evaluate, encounter, shutdown
CLASSES = "classes"  # student -> teacher: which classes do you know
CPM = "cpm"  # student -> teacher: explicit queries answered with class probability maps
PROGRAM = "program"  # student -> teacher: declarative query programs answered with pseudo-samples
STATS = "stats"  # DSI: node -> aggregator statistics (star); peer -> node queries (p2p)
MODEL = "model"  # DSI: the current W of the aggregator (star) or of a node (p2p)
STATUS = "status"  # anyone -> robot: who are you (role, session, plan); outside the run's books
# Living fleet (publications): the world clock's ticks, each robot's pose and report per tick.
CLOCK = "clock"
POSE = "pose"
REPORT = "report"

ENDPOINTS = (ALIVE, STARTING, CONTROL, CLASSES, CPM, PROGRAM, STATS, MODEL, STATUS, CLOCK, POSE,
             REPORT)

ID_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_\-]{0,63}$")

# The receiver of a publication: every subscriber (not a robot id any robot may take).
EVERYONE = "everyone"
# The supervisor identities: the supervisor, a sweep's driver of each scenario j, the living
# fleet's world clock, and the operator (`fleet down`: a supervisor's rights, no run's member,
# so what it asks stays out of every run's books). Only they may query a robot's control
# endpoint (the hubs' access control enforces it, bus_sim.identity; robots check it again).
SUPERVISOR = "supervisor"
CLOCK_ROBOT = "clock"  # the world clock's identity (it publishes on its CLOCK endpoint)
OPERATOR = "operator"
_SUPERVISOR_RE = re.compile(r"^supervisor(-j\d{1,2})?$")


def is_supervisor(identity: str) -> bool:
    """Whether `identity` is one of the supervisor identities."""
    return identity in (CLOCK_ROBOT, OPERATOR) or bool(_SUPERVISOR_RE.match(identity))


def check_id(value: str, what: str = "id") -> str:
    """Return `value` if it is a valid run or robot id (no key-expression wildcards or slashes)."""
    if not isinstance(value, str) or not ID_RE.match(value):
        raise ValueError(
            f"invalid {what} {value!r}: use 1-64 characters of letters, digits, '_' or '-', "
            "starting with a letter or digit"
        )
    return value


def key(run: str, robot: str, endpoint: str) -> str:
    """The concrete key of one robot's endpoint in one run."""
    check_id(run, "run id")
    check_id(robot, "robot id")
    if endpoint not in ENDPOINTS:
        raise ValueError(f"unknown endpoint {endpoint!r}; known: {', '.join(ENDPOINTS)}")
    return f"{ROOT}/{run}/{robot}/{endpoint}"


def pose_key(run: str, robot: str, now: str, nxt: str) -> str:
    """A pose on spatial keys: `fleet/<run>/<robot>/pose/<now>/<next>`, the cells (protocol.cells)
    of the robot at this tick (`new` on its first tick) and at the next. The robot's id stays
    in the key: only that robot may publish there (bus_sim.identity), and a receiver checks
    that the sender is the key's robot."""
    check_pose_tail(now, nxt)
    return f"{key(run, robot, POSE)}/{now}/{nxt}"


def pose_pattern(run: str, now: str = "*", nxt: str = "*") -> str:
    """Key expression of every robot's poses whose cells match `now` / `next` (`*`: any)."""
    check_id(run, "run id")
    for c in (now, nxt):
        if c != "*" and c != cells.NEW and not cells.is_chunk(c):
            raise ValueError(f"not a cell chunk or '*': {c!r}")
    return f"{ROOT}/{run}/*/{POSE}/{now}/{nxt}"


def check_pose_tail(now: str, nxt: str) -> None:
    """ValueError unless `now` is a cell chunk or `new` and `nxt` a cell chunk."""
    if not (now == cells.NEW or cells.is_chunk(now)) or not cells.is_chunk(nxt):
        raise ValueError(f"a pose key ends in <cell now or new>/<cell next>, not {now!r}/{nxt!r}")


def pattern(run: str, robot: str, endpoint: str) -> str:
    """Key expression of one endpoint of one robot, or of every robot with `robot = "*"`."""
    check_id(run, "run id")
    if robot != "*":
        check_id(robot, "robot id")
    if endpoint not in ENDPOINTS:
        raise ValueError(f"unknown endpoint {endpoint!r}; known: {', '.join(ENDPOINTS)}")
    return f"{ROOT}/{run}/{robot}/{endpoint}"


def matches(expr: str, k: str) -> bool:
    """Whether concrete key `k` matches a key expression of `pattern` (single `*` chunks)."""
    a, b = expr.split("/"), str(k).split("/")
    return len(a) == len(b) and all(x in ("*", y) for x, y in zip(a, b, strict=True))


def alive_pattern(run: str, endpoint: str = ALIVE) -> str:
    """Key expression matching every liveliness token of a run (with STARTING: those of its
    robots still preparing)."""
    check_id(run, "run id")
    return f"{ROOT}/{run}/*/{_liveliness(endpoint)}"


def alive_all(endpoint: str = ALIVE) -> str:
    """Key expression matching every robot's liveliness token, in every run."""
    return f"{ROOT}/*/*/{_liveliness(endpoint)}"


def _liveliness(endpoint: str) -> str:
    if endpoint not in (ALIVE, STARTING):
        raise ValueError(f"{endpoint!r} is no liveliness endpoint ({ALIVE}, {STARTING})")
    return endpoint


def parse(k: str) -> tuple[str, str, str]:
    """Split a concrete key into (run, robot, endpoint); raise ValueError if it is not ours
    (a pose on spatial keys, `pose_key`, is one of ours too)."""
    parts = str(k).split("/")
    if len(parts) == 6 and parts[3] == POSE:
        check_pose_tail(parts[4], parts[5])
        parts = parts[:4]
    if len(parts) != 4 or parts[0] != ROOT:
        raise ValueError(f"not a fleet key: {k!r}")
    _, run, robot, endpoint = parts
    check_id(run, "run id")
    check_id(robot, "robot id")
    if endpoint not in ENDPOINTS:
        raise ValueError(f"unknown endpoint in key {k!r}")
    return run, robot, endpoint
