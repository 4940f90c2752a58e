"""Living-fleet robot: drives its session in virtual time, meets robots in radio range, and is
both student and teacher (paper Sec. III, with every robot a traveller and a teacher).

Per clock tick t (a `clock.tick` publication): distil an answer that arrived in time (before
anyone can ask this tick, so every answer of tick t comes from the tick-t model), move, publish
the pose; once every robot of the tick's roster has published its pose, update the
encounters (in range <= `range_m`), let the encounter policy pick whom to ask (one exchange at
a time, once per encounter) and ask asynchronously — while waiting, the robot keeps answering
the robots that ask it; when its own answer is in, publish the status. An answer counts only
if it arrives over the link (virtual time: latency + bytes / bandwidth, retries) before the
two robots leave each other's range.
"""

from __future__ import annotations

import math
import queue
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from agents.budget import fit_budget
from agents.learning.ccl.config import derive_seed, model_inputs
from agents.learning.ccl.encounter import EncounterSpec
from agents.learning.ccl.memory import MemoryRule
from agents.learning.ccl.wire import WireEncoding
from agents.learning.mlp import evaluate
from agents.peer_config import PeerParams
from agents.peer_exchange import (
    Request,
    finish_exchange,
    own_student,
    plan_exchange,
    teacher_view,
)
from agents.peer_policy import Candidate, choose
from agents.peer_world import features, shared_world
from agents.robot import Robot
from agents.teacher_endpoints import PROGRAM_SHARE, TeacherEndpoints, advertised
from bus_sim.bus import AskResult
from bus_sim.link import LinkSession
from bus_sim.motion import Pose, Track, offset_s, predicted_window
from protocol import cells, keys
from protocol import live as lv
from protocol import messages as m
from protocol.envelope import Envelope
from protocol.status import StrategyInfo


@dataclass
class _Open:
    """An encounter in progress: in range of `peer` since tick `start_t`."""

    start_t: int
    start_s: float
    asked: bool = False


@dataclass
class _Exchange:
    """This robot's one exchange: asking -> arrived (over the link) -> matured (in time)."""

    teacher: str
    asked_t: int
    asked_s: float
    spec: EncounterSpec
    classes: m.ClassesReply
    hops: dict[int, int]  # how the teacher's pose said it knows each of its classes
    sent: Request
    link: LinkSession
    state: str = "asking"
    answer: m.Body | None = None
    arrived_s: float = -1.0
    window_end_s: float | None = None  # the encounter ended then (the answer must beat it)
    end_why: str = ""
    bytes: int = 0
    messages: int = 0


class PeerRobot(Robot):
    """One robot of the living fleet (role `peer`, docs/fleet.md)."""

    def setup(self) -> None:
        c = self.cfg
        self.me = c.robot
        self.p = PeerParams.model_validate(c.params)
        world = shared_world(c.world, c.seed)
        self.C = world.num_classes
        self.exp = c.learning.experiment_config()
        track = Track.of_session(world.session(c.session))
        self.track = Track.of_session(world.session(c.session),
                                      offset_s(track.duration, self.p.replica, self.p.replicas))
        X, y = features(world, c.session)
        rule = (MemoryRule(self.p.memory_per_class, self.p.anchor, self.p.provenance)
                if self.p.learner == "memory" else None)
        self.student = own_student(X, y, self.C, seed=c.seed, index=c.index, cfg=self.exp,
                                   strategy=self.p.strategy, memory=rule)
        Xt, yt = features(world, world.test_date)
        self.test_X, self.test_y = model_inputs(Xt, self.exp), np.asarray(yt, np.int64)
        self._evaluate()
        self.t, self.t_s, self.last = -1, 0.0, False
        self.expect: set[str] = set()
        self.gone: set[str] = set()
        self.poses: dict[int, dict[str, lv.PoseReport]] = {}
        self.met_t = self.status_t = -1
        self.open: dict[str, _Open] = {}
        self.asked_s: dict[str, float] = {}  # peer -> when this robot last asked it
        self.exchange: _Exchange | None = None
        self.asks = 0
        self.kt_bytes = 0
        self.ended_ex: list[lv.ExchangeRecord] = []
        self.ended_enc: list[lv.EncounterRecord] = []
        self._presence: queue.SimpleQueue[tuple[str, bool]] = queue.SimpleQueue()
        self.log(f"session {c.session} from {self.track.offset_s:.0f} s, classes "
                 f"{self.student.known.tolist()}, top-1 {self.acc:.3f}")

    def _evaluate(self) -> None:
        self.acc, self.macro = evaluate(self.student.model, self.test_X, self.test_y)

    # ------------------------------------------------------------------ the bus
    def strategies(self) -> list[StrategyInfo]:
        return advertised()  # it teaches whoever asks

    def endpoints(self) -> None:
        # A teacher from its current model. Not inline: queries are handled in arrival order
        # with the ticks and poses, so an answer comes from the model of the tick it was asked.
        TeacherEndpoints(lambda: teacher_view(self.student),
                         deadline_s=self.cfg.timeouts.query_s * PROGRAM_SHARE,
                         ).serve(self.bus, inline=False)
        self.bus.subscribe(keys.CLOCK, self.on_tick, {lv.TICK}, robot=lv.CLOCK_ROBOT)
        self._discovery_start()
        self.bus.watch_alive(lambda robot, alive: self._presence.put((robot, alive)))

    def run(self) -> None:
        """Robot.run, also handling presence changes on the robot's own thread."""
        self.setup()
        self.log("ready")
        self.register()
        self.bus.declare_alive()
        while not self._stop:
            self.bus.spin_once(timeout=0.2)
            while not self._presence.empty():
                self._presence_change(*self._presence.get())
        self.bus.ledger.extra["discovery"] = self.discovery_record()
        self.log("shutdown requested")

    # ------------------------------------------------------------------ a tick
    def on_tick(self, env: Envelope, tick: lv.Tick) -> None:
        if self.me not in tick.roster or tick.t <= self.t:
            return  # not (yet) in the simulation, or an old tick
        self._settle_vanished(tick)
        if self.t >= 0 and tick.t > self.t + 1:
            self._rejoin(tick)
        elif self.t >= 0:
            self._left_roster(tick)
        self.t, self.t_s, self.last = tick.t, tick.t_s, tick.last
        self.bus.stage = tick.t
        self.listed = dict(zip(tick.roster, tick.cells, strict=True))
        self.expect = self._neighbours(tick)
        self.poses = {k: v for k, v in self.poses.items() if k >= tick.t}
        ex = self.exchange
        if ex is not None and ex.state == "arrived" and ex.arrived_s < tick.t_s:
            ex.state = "matured"  # it arrived before this tick: whatever the range is now
        self._apply()  # distil before anyone can ask this tick
        pose = self.track.pose(tick.t_s)
        hops = self.student.hops()
        body = lv.PoseReport(t=tick.t, x=pose.x, y=pose.y, heading=pose.heading, vx=pose.vx,
                             vy=pose.vy, classes=list(hops), num_classes=self.C,
                             hops=list(hops.values()))
        self.poses.setdefault(tick.t, {})[self.me] = body
        self._publish_pose(body)
        self._maybe_meet()

    def on_pose(self, env: Envelope, body: lv.PoseReport) -> None:
        self._count_pose(body.t)
        if body.t < self.t or (env.src in self.gone and body.t == self.t):
            return  # (a pose of a tick ahead is kept: a robot that left may come back then)
        self.poses.setdefault(body.t, {})[env.src] = body
        if len(self.poses) > 4:  # waiting to join: keep only the newest ticks
            self.poses = {k: self.poses[k] for k in sorted(self.poses)[-2:]}
        if body.t == self.t:
            self._maybe_meet()

    def _maybe_meet(self) -> None:
        have = self.poses.get(self.t, {})
        if self.t < 0 or self.met_t == self.t or not self.expect <= have.keys():
            return
        self.met_t = self.t
        self._moved()
        me = _pose(have[self.me])
        for peer in sorted(self._in_view()):
            near = peer in have and math.dist((me.x, me.y),
                                              (have[peer].x, have[peer].y)) <= self.p.range_m
            if peer in self.open and not near:
                self._end(peer, "out of range")
            elif peer not in self.open and near:
                self.open[peer] = _Open(self.t, self.t_s)
        if self.last:
            for peer in sorted(self.open):
                self._end(peer, "end of simulation")
        if self.exchange is not None:
            self._judge(self.exchange)
        if self.last:
            self._apply()
        elif self.exchange is None:
            self._decide(me, have)
        self._maybe_status()

    # ------------------------------------------------------------------ who is near
    def _discovery_start(self) -> None:
        """Subscribe to the poses: every robot's (discovery "all"), or on spatial keys
        (docs/fleet.md, "Poses on spatial keys") every robot's until this robot's first tick,
        then those of the cells around it, moved as it drives (_moved)."""
        self.spatial = self.p.discovery == "spatial"
        self.side = self.p.range_m / self.p.cells_per_range  # of a grid cell, m
        self.roster_now: set[str] | None = None  # this tick's roster (spatial)
        self.last_roster: set[str] | None = None  # the last tick's roster
        self.first_t = -1  # the first tick this robot took part in
        self.missed = 0  # ticks of the fleet it missed, cut off from the clock's host
        # peers that vanished while this robot was between ticks: their encounters end when
        # the next tick says whether it was they who left or this robot (_settle_vanished)
        self.vanished: set[str] = set()
        self.listed: dict[str, str] = {}  # robot -> its cell this tick, as the tick lists it
        self.following: set[str] = set()  # the key expressions of our pose subscription
        self._reached: dict[float, set[cells.Cell]] = {}  # virtual time -> _reach
        self.coming: set[str] = set()  # ... that the next tick's poses need
        # Pose messages handled per tick, bounded: the ticks still open (this one, the last,
        # those ahead) by tick; every older one folded into a histogram (messages -> ticks),
        # which is all results.json needs (median, mean, max, total: discovery.summarize).
        self.pose_counts: dict[int, int] = {}  # tick -> pose messages handled of that tick
        self.pose_hist: Counter[int] = Counter()
        self._fold_next = 0  # the first tick not folded yet
        self.stale_poses = 0  # of a tick folded already (none while the clock orders ticks)
        self.near_sum = self.near_ticks = 0  # the robots that could be in range, per tick
        self.refused_poses = 0
        self.learning_s, self._timing = 0.0, 0
        # Learning time, measured around the two steps that learn (distil, plan a query).
        self._apply = self._timed(self._apply)  # type: ignore[method-assign]
        self._ask = self._timed(self._ask)  # type: ignore[method-assign]
        if self.spatial:
            self._follow({keys.pose_pattern(self.cfg.run)})
        else:
            self.bus.subscribe(keys.POSE, self.on_pose, {lv.POSE})

    def _timed(self, step: Callable[..., Any]) -> Callable[..., Any]:
        def timed(*args: Any) -> Any:
            self._timing += 1
            t0 = time.perf_counter()
            try:
                return step(*args)
            finally:
                self._timing -= 1
                if not self._timing:  # the outermost only: an ask can end in an apply
                    self.learning_s += time.perf_counter() - t0
        return timed

    def _count_pose(self, t: int) -> None:
        if t < self._fold_next:
            self.stale_poses += 1
            return
        self.pose_counts[t] = self.pose_counts.get(t, 0) + 1
        if self.first_t < 0 and len(self.pose_counts) > 4:  # waiting to join: the newest
            self.pose_counts = {k: self.pose_counts[k] for k in sorted(self.pose_counts)[-2:]}

    def _fold(self, t: int) -> None:
        """At tick t: the ticks before t - 1 are done (the clock started t once every robot
        had reported t - 1, each after publishing its pose of t - 1): into the histogram."""
        if self._fold_next < self.first_t:  # ticks before its first are not its own
            self.pose_counts = {k: v for k, v in self.pose_counts.items() if k >= self.first_t}
            self._fold_next = self.first_t
        while self._fold_next < t - 1:
            self.pose_hist[self.pose_counts.pop(self._fold_next, 0)] += 1
            self._fold_next += 1

    def _cell(self, t_s: float) -> cells.Cell:
        pose = self.track.pose(t_s)
        return cells.cell_of(pose.x, pose.y, self.side)

    def _reach(self, t_s: float) -> set[cells.Cell]:
        """The cells where a robot in range of this one at virtual time `t_s` can be (each
        tick's asked for three times: kept for the ticks ahead)."""
        got = self._reached.get(t_s)
        if got is None:
            pose = self.track.pose(t_s)
            got = cells.reach(pose.x, pose.y, self.p.range_m, self.side)
            self._reached = {k: v for k, v in self._reached.items() if k >= self.t_s}
            self._reached[t_s] = got
        return got

    def _neighbours(self, tick: lv.Tick) -> set[str]:
        """The robots whose poses this tick waits for: the roster (discovery "all"); on
        spatial keys, those the tick lists in a cell this robot's radio disc touches (each
        said so in its status of the last tick: the only ones that can be in range), and
        those it lists `new` (their pose goes to everyone). On its own first tick a robot
        hears everyone."""
        roster = set(tick.roster)
        if self.first_t < 0:
            self.first_t = tick.t
        if self.last_roster is not None:  # back in the roster after it left: alive again
            self.gone -= roster - self.last_roster
        self.last_roster = roster
        self._fold(tick.t)
        if not self.spatial:
            return roster - {self.me} - self.gone
        before, self.roster_now = self.roster_now, roster
        if before is None:
            return roster - {self.me} - self.gone
        if self.coming:  # every pose of the last tick is in (the clock waited for it)
            self._follow(self.coming)
        mine = {cells.chunk(c) for c in self._reach(tick.t_s)} | {cells.NEW}
        return {r for r, c in self.listed.items() if c in mine} - {self.me} - self.gone

    def _in_view(self) -> set[str]:
        """The robots to compare with this tick: those waited for, and on spatial keys the
        open encounters whose peer left the neighbourhood (so out of range)."""
        if not self.spatial or self.roster_now is None:
            return self.expect
        return self.expect | {p for p in self.open if p in self.roster_now}

    def _in_roster(self, robot: str) -> bool:
        """On spatial keys a robot of the roster not waited for now may be next tick (it
        drives near): its leaving counts too."""
        return self.spatial and self.roster_now is not None and robot in self.roster_now

    def _publish_pose(self, body: lv.PoseReport) -> None:
        if not self.spatial:
            self.bus.publish(keys.POSE, body)
            return
        # On the key of the cell the tick lists for it (what its last status said), or on
        # `new` where it lists none: the robots that wait for it listen exactly there.
        here = self.listed.get(self.me, cells.NEW)
        now = cells.chunk(cells.cell_of(body.x, body.y, self.side))
        if here != cells.NEW and here != now:
            raise RuntimeError(f"{self.me}: tick {body.t} in cell {now}, not {here} as said "
                               "last tick (the clock's tick_s is not the scenario's?)")
        self.bus.publish(keys.POSE, body,
                         key=keys.pose_key(self.cfg.run, self.me, here,
                                           cells.chunk(self._cell((body.t + 1) *
                                                                  self.p.tick_s))))

    def on_pose_at(self, env: Envelope, body: lv.PoseReport, key: str) -> None:
        """A pose on spatial keys: its key's cell must be where the pose is (else it is
        refused, changing nothing). Whom to wait for comes with the tick, not the key."""
        try:
            _, _, _, _, here, nxt = key.split("/")
            keys.check_pose_tail(here, nxt)
            if here != cells.NEW and cells.parse_chunk(here) != cells.cell_of(
                    body.x, body.y, self.side):
                raise ValueError(f"pose at ({body.x:g}, {body.y:g}) on the key of cell {here}")
        except ValueError as err:
            self.refused_poses += 1
            if self.refused_poses == 1:
                self.log(f"pose from {env.src} refused: {err}"[:300])
            return
        self.on_pose(env, body)

    def _moved(self) -> None:
        """Once a tick's poses are in: note the neighbourhood, and subscribe to what the next
        tick's poses need (before this robot reports this tick, so before the clock can
        start the next: none of them is missed). What only this tick needed goes when the
        next begins (_neighbours): poses of this tick the robot did not wait for (where
        robots drive next) may still be on their way until then."""
        self.near_sum += len(self.expect)
        self.near_ticks += 1
        if not self.spatial or self.last:
            return
        run = self.cfg.run
        # The poses of the next tick: those published where this robot can reach, and those
        # on `new`. One family of key expressions, none intersecting another (docs/
        # benchmarks.md, "Why finer cells stall the hub"): whom to wait for comes with the
        # tick (each robot's status says where it drives next; the clock lists it).
        self.coming = ({keys.pose_pattern(run, now=cells.NEW)}
                       | {keys.pose_pattern(run, now=cells.chunk(c))
                          for c in self._reach((self.t + 1) * self.p.tick_s)})
        self._follow(self.following | self.coming)

    def _follow(self, patterns: set[str]) -> None:
        if patterns != self.following:
            self.bus.follow(keys.POSE, self.on_pose_at, {lv.POSE}, patterns)
            self.following = set(patterns)

    def discovery_record(self) -> dict[str, Any]:
        """What discovery cost this robot (its ledger's `discovery`, results.json's
        living.discovery): pose messages handled per tick it took part in, the robots it
        waited for, and its wall time (learning, waiting, bus work)."""
        first = max(self.first_t, 0)
        w = self.bus.work
        learning = w["query_s"] + self.learning_s  # answering as a teacher, distilling, asking
        hist = self.pose_hist + Counter(self.pose_counts.get(t, 0)  # the ticks still open
                                        for t in range(max(first, self._fold_next), self.t + 1))
        return {"mode": self.p.discovery, "first_t": first, "last_t": self.t,
                "poses": sorted([n, k] for n, k in hist.items() if k),
                "stale": self.stale_poses, "missed": self.missed,
                "neighbours": [self.near_sum, self.near_ticks], "refused": self.refused_poses,
                "tick_s": self.p.tick_s,
                "wall_s": {"learning": round(learning, 4), "waiting": round(w["idle_s"], 4),
                           "bus": round(max(0.0, w["sample_s"] + w["reply_s"]
                                            - self.learning_s), 4)}}

    def _end(self, peer: str, why: str, end_t: int | None = None,
             end_s: float | None = None) -> None:
        o = self.open.pop(peer)
        end_t = self.t if end_t is None else end_t
        end_s = self.t_s if end_s is None else end_s
        self.ended_enc.append(lv.EncounterRecord(peer=peer, start_t=o.start_t, end_t=end_t,
                                                 start_s=o.start_s, end_s=end_s,
                                                 outcome=why))
        ex = self.exchange
        if ex is not None and ex.teacher == peer and ex.state != "matured":
            ex.window_end_s, ex.end_why = end_s, why
            self._judge(ex)

    def _judge(self, ex: _Exchange) -> None:
        """An answer that arrived counts if it beat the end of the encounter's window."""
        if ex.state == "asking":
            return  # still on its way (in real time): judged when it comes
        if ex.window_end_s is not None:
            if ex.state == "arrived" and ex.arrived_s < ex.window_end_s:
                ex.state = "matured"
            elif ex.state == "arrived":
                self._fail(ex, f"window closed ({ex.end_why}) before the answer arrived")
        elif ex.state == "arrived" and ex.arrived_s <= self.t_s:
            ex.state = "matured"

    # ------------------------------------------------------------------ asking
    def _decide(self, me: Pose, have: dict[str, lv.PoseReport]) -> None:
        again = self.p.reask_s
        cands = [Candidate(peer, math.dist((me.x, me.y), (have[peer].x, have[peer].y)),
                           frozenset(have[peer].classes))
                 for peer, o in sorted(self.open.items())
                 if not o.asked and (again <= 0 or peer not in self.asked_s
                                     or self.t_s - self.asked_s[peer] >= again)]
        peer = choose(self.p.policy, self.me, self.p.traveller,
                      frozenset(self.student.known.tolist()), cands)
        if peer is None:
            return
        self.open[peer].asked = True
        self.asked_s[peer] = self.t_s
        self._ask(peer, me, have[peer])

    def _ask(self, peer: str, me: Pose, theirs: lv.PoseReport) -> None:
        c, p = self.cfg, self.p
        self.asks += 1
        spec = EncounterSpec(p.strategy, p.n, WireEncoding(x_dense=p.x_dense, p=p.p_enc,
                                                           p_k=p.p_k),
                             seed=c.seed, scenario=c.index, stage=self.asks)
        classes = m.ClassesReply(classes=list(theirs.classes), num_classes=theirs.num_classes)
        spec_link = m.Link(**p.link.model_dump())
        link = LinkSession(spec_link, seed=derive_seed(c.seed, c.index, self.asks, "queries"))
        fit = None
        if p.budget_aware:
            window = predicted_window(me, _pose(theirs), p.range_m, p.max_window_s)
            probe = LinkSession(m.Link(**p.link.model_dump(), window_s=max(window, 1e-9)), 0)
            e = m.Encounter(teacher=peer, stage=1, strategy=p.strategy, n=p.n, p_enc=p.p_enc,
                            x_dense=p.x_dense, p_k=p.p_k, link=None, budget_aware=True,
                            duplicate=False)

            def fit(n: int, p_enc: str, teacher_classes: int) -> tuple[int, str]:
                return fit_budget(probe, p.strategy, n, p_enc, teacher_classes,
                                  len(self.student.known), self.C, e, self.exp.rr_k)
        try:
            sent = plan_exchange(self.student, classes, spec, self.exp, fit)
        except ValueError as err:
            self.ended_ex.append(self._record(peer, self.t, -1.0, f"not asked: {err}"[:200],
                                              p.n, p.p_enc))
            return
        hops = dict(zip(theirs.classes, theirs.hops, strict=True))
        self.exchange = _Exchange(peer, self.t, self.t_s, spec, classes, hops, sent, link)
        self.bus.ask(peer, sent.endpoint, sent.body, timeout=c.timeouts.query_s,
                     accept={sent.answer_kind, m.ERROR}, link=link, on_done=self._answered)

    def _answered(self, res: AskResult) -> None:
        ex = self.exchange
        assert ex is not None
        ex.bytes, ex.messages = res.bytes, res.messages
        self.kt_bytes += res.bytes
        if res.error is not None:
            self._fail(ex, f"{type(res.error).__name__}: {res.error}"[:200])
        else:
            ex.answer, ex.state = res.body, "arrived"
            ex.arrived_s = ex.asked_s + ex.link.t  # the link's own virtual clock
            self._judge(ex)
            if self.last:
                self._apply()
        self._maybe_status()

    def _apply(self) -> None:
        """Distil a matured answer (the encounter's second pass) and re-evaluate."""
        ex = self.exchange
        if ex is None or ex.state != "matured" or ex.answer is None:
            return
        try:
            res = finish_exchange(self.student, ex.classes, ex.sent, ex.answer, ex.spec,
                                  self.exp, ex.hops)
        except ValueError as err:
            self._fail(ex, f"bad answer: {err}"[:200])
            return
        if res.student is not self.student:  # a memory that learnt nothing keeps its model
            self.student = res.student
            self._evaluate()
        self.ended_ex.append(self._record(ex.teacher, ex.asked_t, ex.arrived_s, "learned",
                                          *self._used(ex), res.pseudo_samples, ex))
        self.exchange = None

    def _fail(self, ex: _Exchange, outcome: str) -> None:
        self.ended_ex.append(self._record(ex.teacher, ex.asked_t, ex.arrived_s, outcome,
                                          *self._used(ex), 0, ex))
        self.exchange = None

    def _used(self, ex: _Exchange) -> tuple[int, str]:
        return ex.sent.fitted or (ex.spec.n, ex.spec.enc.p)

    def _record(self, teacher: str, asked_t: int, arrived_s: float, outcome: str, n: int,
                p_enc: str, pseudo: int = 0, ex: _Exchange | None = None) -> lv.ExchangeRecord:
        return lv.ExchangeRecord(teacher=teacher, asked_t=asked_t, arrived_s=arrived_s,
                                 ended_t=self.t, outcome=outcome, strategy=self.p.strategy,
                                 n_used=n, p_enc_used=p_enc, pseudo_samples=pseudo,
                                 bytes=ex.bytes if ex else 0, messages=ex.messages if ex else 0)

    def _maybe_status(self) -> None:
        """Done with this tick once the poses are in and our own answer came back."""
        if self.status_t == self.t or self.met_t != self.t:
            return
        if self.exchange is not None and self.exchange.state == "asking":
            return
        self.status_t = self.t
        self.bus.publish(keys.REPORT, lv.StatusReport(
            t=self.t, accuracy=self.acc, macro_accuracy=self.macro,
            classes=self.student.known.tolist(), num_classes=self.C, kt_bytes=self.kt_bytes,
            sent_bytes=self.bus.ledger.sent["bytes"], exchanges=self.ended_ex,
            encounters=self.ended_enc,
            # (all-to-all too: the same bytes either way, docs/fleet.md)
            next_cell=cells.chunk(self._cell((self.t + 1) * self.p.tick_s))))
        self.ended_ex, self.ended_enc = [], []

    # ------------------------------------------------------------------ leaving
    def _presence_change(self, robot: str, alive: bool) -> None:
        """A robot of the simulation vanished (liveliness): its encounters end, the tick
        goes on without it; its unanswered request fails on its own (no reply)."""
        if alive or robot == self.me or robot in self.gone:
            return
        if robot not in self.expect and robot not in self.open and not self._in_roster(robot):
            return
        self.gone.add(robot)
        self.expect.discard(robot)
        between = self.status_t == self.t >= 0  # reported this tick, the next not yet here
        if between and self.spatial:
            # It cannot tell whether the peer left or it is itself cut off from the clock's
            # host (docs/fleet.md, "Across hosts"): until the next tick it hears every pose,
            # so that if the clock takes it back after a cut it hears everyone then.
            self._follow(self.following | {keys.pose_pattern(self.cfg.run)})
        if robot in self.open:
            if between:  # the next tick says how it ends (_settle_vanished)
                self.vanished.add(robot)
            else:
                self._end(robot, "peer left")
        self._maybe_meet()
        self._maybe_status()

    def _settle_vanished(self, tick: lv.Tick) -> None:
        """The encounters whose peer vanished between ticks end `peer left` at the tick after
        the one this robot had reported: both were in it, in range (else it would have
        ended), so that is the first tick the encounter misses — whether the peer left or
        this robot was cut off from the clock's host (_rejoin); the robots on either side of
        a cut say the same tick, whenever each learns of it."""
        for peer in sorted(self.vanished):
            if peer in self.open:
                self._end(peer, "peer left", self.t + 1, (self.t + 1) * self.p.tick_s)
        self.vanished.clear()

    def _left_roster(self, tick: lv.Tick) -> None:
        """An encounter whose peer the clock dropped from this tick's roster ends `peer
        left` at this tick, its first missed, even if the peer's token has not vanished here
        yet: what the robot learns first, the tick or the token, must not move the tick (a
        robot that meets nobody this tick reports it before a late token is handled)."""
        roster = set(tick.roster)
        for peer in sorted(p for p in self.open if p not in roster):
            self._end(peer, "peer left", tick.t, tick.t_s)

    def _rejoin(self, tick: lv.Tick) -> None:
        """Back in the fleet after missing ticks (its host was cut off from the clock's): it
        resumes at its pose of this tick with what it knew, heard by everyone as a robot new
        in the roster (it reported no status of the last tick, so the tick lists it `new` and
        its pose goes to `.../pose/new/...`), hearing everyone itself as on a first tick; the
        ticks it missed count in no figure of its own."""
        self.gone -= set(tick.roster)
        self.missed += tick.t - self.t - 1
        self.log(f"back at tick {tick.t} after missing {tick.t - self.t - 1} ticks")
        self._fold(self.t + 2)  # every tick it took part in
        self.pose_counts = {k: v for k, v in self.pose_counts.items() if k >= tick.t}
        self._fold_next = tick.t
        self.roster_now, self.coming = None, set()


def _pose(p: lv.PoseReport) -> Pose:
    return Pose(p.x, p.y, p.heading, p.vx, p.vy)
