"""Privacy audit of a recording, from the recording alone: what crossed the bus.

Checks every message of a fleet.mcap:
- it decodes under the strict schema of a registered kind (no unknown kinds, no extra
  fields), so nothing but the protocol's declared fields ever crossed — in particular no
  model weights: no kind carries them;
- dense x rows (real-valued inputs) travel only in answers to the programs that produce
  them: US (synthetic uniform queries) and the declared oracles Replay and Mixup;
- explicit queries (`cpm.query`, the student's own samples) travel only in encounters whose
  strategy is the declared oracle Prior.
It keeps the dense rows of non-oracle answers (`Audit.dense_by_teacher`): the check that
none equals a robot's private data must rebuild the world, so it lives above the rooms it
needs (fleet.replay.privacy).

DSI (Appendix A: "no raw data is ever shared"): every statistics message, chunked ones
reassembled, is read. With the recorded scenario's `allow_raw = false` no raw statistics
(feature rows) may cross at all; and no dense message may carry one sample's statistics
(count 1: R = x xᵀ, Q = x yᵀ) nor, with one-hot targets, a class backed by one sample (its
column of Q *is* that sample's feature row; yy = diag(YᵀY) counts a class's samples). The
messages' Q columns and raw rows are kept (`Audit.dsi_columns`, `dsi_raw`) for the check
against the nodes' rebuilt private frames.
"""

from __future__ import annotations

import tomllib
from collections import Counter
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from mcap.reader import make_reader

from protocol import dsi, pseudo
from protocol import stats as wire
from protocol.ccl import CPM_QUERY, PROGRAM_QUERY, PSEUDO_REPLY
from protocol.chunks import Reassembler
from protocol.envelope import ProtocolError, decode
from protocol.messages import ENCOUNTER, REGISTRY
from recordings.mcap_io import Recorded, iter_fleet
from recordings.replay import Recording

ORACLES = {"replay", "mixup", "prior"}
DENSE_PROGRAMS = {"us", "replay", "mixup"}


@dataclass
class Audit:
    messages: int = 0
    kinds: Counter = field(default_factory=Counter)
    dense_rows: Counter = field(default_factory=Counter)  # strategy -> dense x rows received
    query_rows: int = 0  # explicit (Prior) query rows sent
    violations: list[str] = field(default_factory=list)
    # (teacher, strategy) -> dense x rows of its non-oracle answers, to compare with its data
    dense_by_teacher: dict[tuple[str, str], list[np.ndarray]] = field(default_factory=dict)
    # DSI: statistics messages by encoding, raw feature rows, what the world check needs
    dsi_messages: Counter = field(default_factory=Counter)  # "dense" / "raw" -> messages
    dsi_chunked: int = 0  # messages that travelled in chunks (each reassembled here)
    dsi_raw_rows: int = 0
    dsi_allow_raw: bool | None = None  # the recorded scenario's [dsi] allow_raw
    dsi_columns: dict[tuple[str, int], tuple[np.ndarray, np.ndarray, int]] = field(
        default_factory=dict)  # (node, seq) -> (Q [D, C], yy [C], count)
    dsi_raw: dict[tuple[str, int], np.ndarray] = field(default_factory=dict)  # -> X rows
    dsi_units: list[tuple[str, int, int]] = field(default_factory=list)  # (node, session, shard)
    dsi_max_cosine: float | None = None  # the world check: a Q column vs a node's own frames


def _rows(block: pseudo.PseudoBlock) -> np.ndarray:
    x, _ = pseudo.decode_pseudo(block)
    return np.asarray(x, np.float32)


def audit_recording(rec: Recording) -> Audit:
    """The checks that need nothing but the recording."""
    return audit_messages(rec.messages, rec.metadata.get("scenario", ""))


def _dsi_settings(scenario_text: str) -> tuple[bool, bool]:
    """(allow_raw, one-hot targets) of the recorded scenario's [dsi] table (the defaults of
    agents.dsi_config when absent)."""
    try:
        d = tomllib.loads(scenario_text).get("dsi", {})
    except tomllib.TOMLDecodeError:
        d = {}
    return bool(d.get("allow_raw", False)), d.get("labels", "truth") == "truth"


def audit_messages(messages: Iterable[Recorded], scenario_text: str) -> Audit:
    """The checks that need nothing but the recording, message by message (a recording of
    gigabytes is read once, never held)."""
    out = Audit()
    strategy_of: dict[tuple[str, str], str] = {}  # (student, teacher) -> last program
    encounter_of: dict[str, str] = {}  # student -> strategy of its current encounter
    allow_raw, one_hot = _dsi_settings(scenario_text)
    out.dsi_allow_raw = allow_raw
    chunks: dict[tuple[int, int], Reassembler] = {}
    for m in messages:
        out.messages += 1
        try:
            env, body = decode(m.data, max_bytes=len(m.data))
        except ProtocolError as e:
            out.violations.append(f"{m.topic}: undecodable message ({e.code})")
            continue
        out.kinds[env.kind] += 1
        if env.kind not in REGISTRY:
            out.violations.append(f"{m.topic}: unregistered kind {env.kind}")
        if env.kind == ENCOUNTER:
            encounter_of[env.dst] = body.strategy
        elif env.kind == PROGRAM_QUERY:
            strategy_of[(env.src, env.dst)] = body.request.strategy
        elif env.kind == CPM_QUERY:
            out.query_rows += body.queries.n
            if encounter_of.get(env.src) != "prior":
                out.violations.append(f"{m.topic}: explicit queries outside a Prior encounter")
        elif env.kind == PSEUDO_REPLY:
            strategy = strategy_of.get((env.dst, env.src), "?")
            n_dense = body.pseudo.dense.n
            if n_dense:
                out.dense_rows[strategy] += n_dense
                if strategy not in DENSE_PROGRAMS:
                    out.violations.append(f"{m.topic}: {n_dense} dense rows in a {strategy} "
                                          "answer")
                if strategy not in ORACLES:
                    out.dense_by_teacher.setdefault((env.src, strategy), []).append(
                        _rows(body.pseudo.dense))
        elif env.kind == dsi.SESSION:
            out.dsi_units.append((env.dst, body.session, body.shard))
        elif env.kind in dsi.STATS_KINDS:
            if isinstance(body, dsi.DenseChunk | dsi.RawChunk):
                r = chunks.setdefault((body.dim, body.classes),
                                      Reassembler(body.dim, body.classes))
                try:
                    done = r.add(env.src, body)
                except wire.StatsValidationError as e:
                    out.violations.append(f"{m.topic}: a chunked message that does not "
                                          f"reassemble ({e})")
                    continue
                if done.body is None:
                    continue
                out.dsi_chunked += 1
                body = done.body
            _dsi_message(out, m.topic, env.src, body, allow_raw, one_hot)
    for r in chunks.values():
        for src, msg, have, total in r.pending():
            out.violations.append(f"{src}: statistics message {msg} never completed ({have} "
                                  f"of {total} chunks in the recording)")
    return out


def _dsi_message(out: Audit, topic: str, src: str, body: wire.StatsBody, allow_raw: bool,
                 one_hot: bool) -> None:
    """One whole statistics message: raw rows, or what its dense sums reveal."""
    key = (src, body.seq)
    if isinstance(body, wire.StatsRaw):
        out.dsi_messages["raw"] += 1
        out.dsi_raw_rows += body.count
        dec = wire.decode_stats(body, check_psd=False)
        out.dsi_raw[key] = np.asarray(dec.X, np.float32)
        if not allow_raw:
            out.violations.append(f"{topic}: {src}'s statistics #{body.seq} are {body.count} "
                                  "raw feature rows, and the scenario says allow_raw = false")
        return
    out.dsi_messages["dense"] += 1
    try:
        _, Q, yy, count = wire.dense_arrays(body)
    except wire.StatsValidationError as e:
        out.violations.append(f"{topic}: {src}'s statistics #{body.seq} do not decode ({e})")
        return
    out.dsi_columns[key] = (Q.copy(), yy.copy(), count)
    if allow_raw:
        return  # the scenario lets rows leave anyway; nothing to promise
    if count == 1:
        out.violations.append(f"{topic}: {src}'s statistics #{body.seq} are those of one "
                              "sample (R = x xᵀ, Q = x yᵀ give the sample)")
    elif one_hot and np.any(yy == 1.0):
        lone = [int(c) for c in np.flatnonzero(yy == 1.0)]
        out.violations.append(f"{topic}: {src}'s statistics #{body.seq}: class(es) {lone} "
                              "backed by one sample, whose Q column is its feature row")


def _scenario_text(path: str | Path) -> str:
    with open(path, "rb") as fh:
        for md in make_reader(fh).iter_metadata():
            if md.name == "fleet":
                return dict(md.metadata).get("scenario", "")
    return ""


def audit(path: str | Path) -> Audit:
    """Audit a fleet.mcap from the recording alone (streamed)."""
    return audit_messages(iter_fleet(path), _scenario_text(path))
