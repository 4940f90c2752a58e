"""The plan and the campus of a run as MCAP metadata records, so a recording explains itself.

`fleet.mcap` carries, beside the `fleet` record (scenario text, seed, run id), three records
whose values are str -> str maps (MCAP metadata):

- `plan`: {"format": "1", "json": <Plan as JSON>} — the robots (id, role, sessions, scenario
  index j) and the stage schedule (which teacher the student meets at which stage; which DSI
  node gets which session);
- `campus`: {"format": "1", "json": <Campus as JSON>} — the place classes (ids, centres and
  corners in the NCLT local frame, x north / y east, metres) and each robot's session
  trajectories, decimated and split at GPS gaps;
- `outcome`: {"status", "failures", "detail"} — how the run ended.

Nothing here imports the world or the fleet: a viewer or a third party can read a recording
with this module and `mcap` alone.
"""

from __future__ import annotations

import msgspec

FORMAT = "1"
PLAN, CAMPUS, OUTCOME = "plan", "campus", "outcome"
Point = tuple[float, float]  # (x north, y east), metres, NCLT local frame


class RobotPlan(msgspec.Struct, forbid_unknown_fields=True):
    """One robot process of the run."""

    id: str
    role: str  # student, teacher, dsi, aggregator
    sessions: list[str] = []  # NCLT dates it experienced (a DSI node may hold several)
    scenario: int = 0  # j of the paper's protocol (Sec. V-A)
    index: int = 0  # model id i: 0 = student, 1.. = teachers; DSI: 0 = aggregator, k+1 = node k


class StagePlan(msgspec.Struct, forbid_unknown_fields=True):
    """What happens at one stage of one fleet (`robot` is the stage's main actor)."""

    stage: int
    robot: str  # CCL: the student; DSI: the node that gets the session ("" = every robot)
    what: str  # e.g. "student0 meets teacher1"
    peer: str = ""  # CCL: the teacher met at this stage
    session: str = ""  # DSI: the session's date


class Plan(msgspec.Struct, forbid_unknown_fields=True):
    mode: str  # "ccl", "dsi" or "living"
    robots: list[RobotPlan]
    stages: list[StagePlan]
    inferred: bool = False  # True: rebuilt from the messages of an older recording

    def robot(self, rid: str) -> RobotPlan | None:
        return next((r for r in self.robots if r.id == rid), None)

    def stage_text(self, robot: str, stage: int) -> str | None:
        s = next((s for s in self.stages if s.stage == stage and s.robot in (robot, "")), None)
        return None if s is None else s.what


class Cell(msgspec.Struct, forbid_unknown_fields=True):
    """One place class: its id, its centre and (grid classes) the corners of its cell."""

    id: int
    centre: Point
    corners: list[Point] = []


class Track(msgspec.Struct, forbid_unknown_fields=True):
    """One robot's trajectory in one session: polylines, one per stretch without a gap."""

    robot: str
    session: str
    segments: list[list[Point]]


class Campus(msgspec.Struct, forbid_unknown_fields=True):
    partition: str  # e.g. "grid 10x10" or "S2 pattern 1 (class centroids)"
    cells: list[Cell]
    tracks: list[Track]
    frame: str = "NCLT local frame: x north (m), y east (m)"


class Outcome(msgspec.Struct, forbid_unknown_fields=True):
    status: str  # ok, failed, interrupted
    failures: int = 0
    detail: str = ""  # the first failure, one line


LEGACY_LIVING = "fleet"  # the living fleet's plan mode in recordings made before 2026-12-22

def to_records(plan: Plan, campus: Campus | None = None,
               outcome: Outcome | None = None) -> dict[str, dict[str, str]]:
    """The metadata records of a plan, a campus and an outcome (str -> str maps)."""
    out = {PLAN: {"format": FORMAT, "json": msgspec.json.encode(plan).decode()}}
    if campus is not None:
        out[CAMPUS] = {"format": FORMAT, "json": msgspec.json.encode(campus).decode()}
    if outcome is not None:
        out[OUTCOME] = {"status": outcome.status, "failures": str(outcome.failures),
                        "detail": outcome.detail}
    return out


def _decode(meta: dict[str, dict[str, str]], name: str, cls: type[msgspec.Struct]):
    rec = meta.get(name)
    if rec is None:
        return None
    if rec.get("format") != FORMAT:
        raise ValueError(f"metadata record {name!r} has format {rec.get('format')!r}, "
                         f"this version reads {FORMAT}")
    try:
        return msgspec.json.decode(rec["json"], type=cls)
    except (KeyError, msgspec.DecodeError, msgspec.ValidationError) as e:
        raise ValueError(f"metadata record {name!r} is not a valid {cls.__name__}: {e}") from None


def from_records(meta: dict[str, dict[str, str]]
                 ) -> tuple[Plan | None, Campus | None, Outcome | None]:
    """Read the records back; a record that is absent gives None, a broken one ValueError."""
    plan = _decode(meta, PLAN, Plan)
    if plan is not None and plan.mode == LEGACY_LIVING:
        plan.mode = "living"  # recorded before the living fleet's mode had its own name
    campus = _decode(meta, CAMPUS, Campus)
    outcome = None
    if OUTCOME in meta:
        o = meta[OUTCOME]
        try:
            outcome = Outcome(status=o["status"], failures=int(o.get("failures", "0")),
                              detail=o.get("detail", ""))
        except (KeyError, ValueError) as e:
            raise ValueError(f"metadata record 'outcome' is not valid: {e}") from None
    return plan, campus, outcome


def role_of(robot: str) -> str:
    """A robot's role from its id, for recordings without a plan (`j3-teacher1` -> teacher)."""
    base = robot.split("-", 1)[1] if robot[:1] == "j" and "-" in robot else robot
    for role in ("supervisor", "student", "teacher", "aggregator"):
        if base.startswith(role):
            return role
    return "dsi" if base.startswith("dsi") else "teacher"


def infer_plan(messages: list[tuple[str, str, str, int, dict]]) -> Plan:
    """A plan rebuilt from (kind, src, dst, stage, body) of an older recording's messages.

    Robots are every sender and receiver but the supervisor; the schedule comes from the
    supervisor's requests: `control.evaluate` (stage 0), `control.encounter` (teacher met) and
    `control.dsi_session` (a session handed to a DSI node).
    """
    robots: dict[str, RobotPlan] = {}
    stages: dict[tuple[int, str], StagePlan] = {}
    dsi = False
    for kind, src, dst, stage, body in messages:
        for r in (src, dst):
            if role_of(r) != "supervisor" and r not in robots:
                robots[r] = RobotPlan(id=r, role=role_of(r))
        if kind == "control.evaluate":
            stages.setdefault((stage, dst), StagePlan(stage, dst, f"{dst}: supervised training"))
        elif kind == "control.encounter":
            peer = str(body.get("teacher", ""))
            stages.setdefault((stage, dst), StagePlan(stage, dst, f"{dst} meets {peer}",
                                                      peer=peer))
        elif kind == "control.dsi_session":
            dsi = True
            date = str(body.get("date", ""))
            stages.setdefault((stage, dst), StagePlan(
                stage, dst, f"session {body.get('session')} ({date}) -> {dst}", session=date))
            if date and date not in robots[dst].sessions:
                robots[dst].sessions.append(date)
    dsi = dsi or any(r.role in ("dsi", "aggregator") for r in robots.values())
    return Plan(mode="dsi" if dsi else "ccl", robots=list(robots.values()),
                stages=sorted(stages.values(), key=lambda s: (s.stage, s.robot)), inferred=True)
