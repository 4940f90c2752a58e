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
from dataclasses import dataclass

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
from agents.teacher_endpoints import TeacherEndpoints
from bus_sim.bus import AskResult
from bus_sim.link import LinkSession
from bus_sim.motion import Pose, Track, offset_s, predicted_window
from protocol import keys
from protocol import live as lv
from protocol import messages as m
from protocol.envelope import Envelope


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
    def endpoints(self) -> None:
        # A teacher from its current model. Not inline: queries are handled in arrival order
        # with the ticks and poses, so an answer comes from the model of the tick it was asked.
        TeacherEndpoints(lambda: teacher_view(self.student)).serve(self.bus, inline=False)
        self.bus.subscribe(keys.CLOCK, self.on_tick, {lv.TICK}, robot=lv.CLOCK_ROBOT)
        self.bus.subscribe(keys.POSE, self.on_pose, {lv.POSE})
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
        self.log("shutdown requested")

    # ------------------------------------------------------------------ a tick
    def on_tick(self, env: Envelope, tick: lv.Tick) -> None:
        if self.me not in tick.roster or tick.t <= self.t:
            return  # not (yet) in the simulation, or an old tick
        self.t, self.t_s, self.last = tick.t, tick.t_s, tick.last
        self.bus.stage = tick.t
        self.expect = set(tick.roster) - {self.me} - self.gone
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
        self.bus.publish(keys.POSE, body)
        self._maybe_meet()

    def on_pose(self, env: Envelope, body: lv.PoseReport) -> None:
        if env.src in self.gone or body.t < self.t:
            return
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
        me = _pose(have[self.me])
        for peer in sorted(self.expect):
            near = math.dist((me.x, me.y), (have[peer].x, have[peer].y)) <= self.p.range_m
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

    def _end(self, peer: str, why: str) -> None:
        o = self.open.pop(peer)
        self.ended_enc.append(lv.EncounterRecord(peer=peer, start_t=o.start_t, end_t=self.t,
                                                 start_s=o.start_s, end_s=self.t_s,
                                                 outcome=why))
        ex = self.exchange
        if ex is not None and ex.teacher == peer and ex.state != "matured":
            ex.window_end_s, ex.end_why = self.t_s, why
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
            encounters=self.ended_enc))
        self.ended_ex, self.ended_enc = [], []

    # ------------------------------------------------------------------ leaving
    def _presence_change(self, robot: str, alive: bool) -> None:
        """A robot of the simulation vanished (liveliness): its encounters end, the tick
        goes on without it; its unanswered request fails on its own (no reply)."""
        if alive or robot == self.me or robot in self.gone:
            return
        if robot not in self.expect and robot not in self.open:
            return
        self.gone.add(robot)
        self.expect.discard(robot)
        if robot in self.open:
            self._end(robot, "peer left")
        self._maybe_meet()
        self._maybe_status()


def _pose(p: lv.PoseReport) -> Pose:
    return Pose(p.x, p.y, p.heading, p.vx, p.vy)
