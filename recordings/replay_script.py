"""A robot's recorded inputs: the requests it answered, in order, and the replies it received.

Replaying a robot against its own recorded inputs (as dora-rs replays a node) judges each
robot on its own outputs: float noise in one robot (another CPU rounds its teacher's CPMs
differently) cannot reach another robot, because every input comes from the recording.

Which request a reply answers is written by the requester (its `exchanges` metadata record:
request seq → replier and reply seq, or none). Recordings made before that record existed
are paired by order: the n-th reply of R on key K to D answers D's n-th request on K, which
holds for runs whose links lose nothing (no loss, no closed window, no duplicates).
"""

from __future__ import annotations

from collections import defaultdict
from dataclasses import dataclass, field

import msgpack

from protocol import keys
from recordings.mcap_io import EXCHANGES, INPUTS, Recorded, parse_exchanges, parse_inputs


@dataclass(frozen=True)
class Sent:
    """One recorded message with the envelope fields a script needs."""

    msg: Recorded
    kind: str
    src: str
    dst: str
    seq: int


@dataclass
class Script:
    """What robot `robot` must be fed to redo its part of the run."""

    robot: str
    inputs: list[Recorded] = field(default_factory=list)  # requests it answered, in order
    # its request seq -> the reply it received each time it sent it (None: no reply came)
    answers: dict[int, list[Recorded | None]] = field(default_factory=dict)
    paired_by_order: bool = False  # no exchanges record: pairing by order (lossless runs)


def envelope_of(r: Recorded) -> Sent:
    v = msgpack.unpackb(r.data, strict_map_key=False)
    if not isinstance(v, list) or len(v) != 9:
        raise ValueError(f"{r.topic}: not a protocol envelope")
    return Sent(r, str(v[1]), str(v[3]), str(v[4]), int(v[5]))


def _owner(topic: str) -> str:
    return keys.parse(topic)[1]


Exchanges = dict[int, list[tuple[str, int] | None]]


class Scripts:
    """Every robot's script, from one recording (messages and metadata)."""

    def __init__(self, messages: list[Recorded], metadata: dict[str, dict[str, str]]) -> None:
        self.sent = [envelope_of(r) for r in messages]
        self.by_id: dict[tuple[str, int], Sent] = {}
        for s in self.sent:
            first = self.by_id.setdefault((s.src, s.seq), s)
            if first.msg.data != s.msg.data:  # a duplicated request is the same bytes again
                raise ValueError(f"two different messages {s.src}#{s.seq} (a restarted "
                                 "robot?): this recording cannot be replayed robot by robot")
        self.exchanges: dict[str, Exchanges] = {
            name.split("/", 1)[1]: parse_exchanges(rec)
            for name, rec in metadata.items() if name.startswith(EXCHANGES + "/")}
        self._order = self._pair_by_order() if not self.exchanges else {}
        self.handled = {name.split("/", 1)[1]: parse_inputs(rec)
                        for name, rec in metadata.items() if name.startswith(INPUTS + "/")}

    def robots(self) -> list[str]:
        return sorted({s.src for s in self.sent})

    def answers_to(self, requester: str, seq: int) -> list[Sent | None]:
        """The reply `requester` received each time it sent request `seq` (None: none came)."""
        if requester in self.exchanges:
            return [self.by_id.get(r) if r is not None else None
                    for r in self.exchanges[requester].get(seq, [])]
        return self._order.get((requester, seq), [])

    def script(self, robot: str) -> Script:
        sc = Script(robot, paired_by_order=robot not in self.exchanges)
        if robot in self.handled:  # it wrote down what it handled: queries and publications
            sc.inputs = [self._message(robot, src, seq) for src, seq in self.handled[robot]]
            for s in self.by_id.values():
                if s.src == robot and _owner(s.msg.topic) not in (robot,):
                    sc.answers[s.seq] = [r.msg if r is not None else None
                                         for r in self.answers_to(robot, s.seq)]
            return sc
        asked: dict[tuple[str, int], Sent] = {}  # (replier, reply seq) -> what it answered
        for (src, seq), s in self.by_id.items():
            if src == robot or _owner(s.msg.topic) != robot:
                continue  # not a request to this robot
            for reply in self.answers_to(src, seq):
                if reply is not None and reply.src == robot:
                    asked[(reply.src, reply.seq)] = s
        mine = sorted((s for s in self.by_id.values() if s.src == robot), key=lambda s: s.seq)
        for s in mine:
            if _owner(s.msg.topic) == robot:  # a reply on our own key: feed its request
                request = asked.get((s.src, s.seq))
                if request is None:
                    raise ValueError(f"{robot}#{s.seq} answers a request the recording does "
                                     "not hold")
                sc.inputs.append(request.msg)
            else:  # our own request: hand it the replies we received
                sc.answers[s.seq] = [r.msg if r is not None else None
                                     for r in self.answers_to(robot, s.seq)]
        return sc

    def _message(self, robot: str, src: str, seq: int) -> Recorded:
        s = self.by_id.get((src, seq))
        if s is None:
            raise ValueError(f"{robot} handled {src}#{seq}, which the recording does not hold")
        return s.msg

    def _pair_by_order(self) -> dict[tuple[str, int], list[Sent | None]]:
        """(requester, seq) -> reply, pairing per (requester, key) in sequence order."""
        requests: dict[tuple[str, str], list[Sent]] = defaultdict(list)
        replies: dict[tuple[str, str], list[Sent]] = defaultdict(list)
        for s in sorted(self.sent, key=lambda s: (s.src, s.seq)):
            if _owner(s.msg.topic) == s.src:
                replies[(s.dst, s.msg.topic)].append(s)
            else:
                requests[(s.src, s.msg.topic)].append(s)
        out: dict[tuple[str, int], list[Sent | None]] = defaultdict(list)
        for k, reqs in requests.items():
            for req, rep in zip(reqs, replies.get(k, []), strict=False):
                out[(req.src, req.seq)].append(rep)
        return out
