"""An outsider's client, written from docs/protocol.md alone, against a `fleet robot` teacher on
a `fleet hub`: it connects, queries, is refused in protocol terms, the teacher keeps serving;
`fleet status` lists the teacher, a second one with its id is refused, `fleet down` ends it.

On purpose this file imports no project module: only zenoh, msgpack and the standard
library, with the constants docs/protocol.md gives (the fleet itself runs as `fleet`
commands, in processes of their own);
its client comes from tests/helpers/plain_zenoh.py, which imports zenoh alone.
"""

from __future__ import annotations

import json
import os
import re
import secrets
import signal
import subprocess
import sys
import time
from pathlib import Path

import msgpack
import pytest
import zenoh

from tests.helpers.paths import ROOT
from tests.helpers.plain_zenoh import client, credential, free_port, kill_leftovers

pytestmark = [pytest.mark.process, pytest.mark.timeout(300)]

DOC = (ROOT / "docs" / "protocol.md").read_text()
ME = "my-client"


def fleet(*args: str) -> list[str]:
    return [sys.executable, "-m", "fleet.cli.main", *args]


def doc_fields(kind: str) -> list[str]:
    """The body fields of `kind` as its row of the docs' message table names them."""
    row = next(ln for ln in DOC.splitlines() if ln.startswith(f"| `{kind}` |"))
    return re.findall(r"`(\w+): ", row.split("|")[2])


class Asker:
    """Requests as the docs' envelope: [v, kind, run, src, dst, seq, stage, t, body]."""

    def __init__(self, session: zenoh.Session, run: str) -> None:
        self.s, self.run, self.seq, self.sent = session, run, 0, 0

    def raw(self, robot: str, endpoint: str, payload: bytes) -> list:
        self.sent += 1
        replies = [r for r in self.s.get(f"fleet/{self.run}/{robot}/{endpoint}",
                                          payload=payload, timeout=20) if r.ok is not None]
        assert len(replies) == 1, f"{endpoint}: {len(replies)} replies, the docs say one"
        reply = msgpack.unpackb(replies[0].ok.payload.to_bytes(), strict_map_key=False)
        body = reply[8]
        shown = (f"{body['code']}: {body['detail'][:90]}" if reply[1] == "error"
                 else ", ".join(sorted(body))[:90])
        print(f"  -> {robot}/{endpoint}: {reply[1]} dst={reply[4]} seq={reply[5]} "
              f"stage={reply[6]} [{shown}]")  # the transcript (pytest -s)
        return reply

    def ask(self, robot: str, endpoint: str, kind: str, body: dict, *, seq: int | None = None,
            stage: int = 1) -> list:
        env = [1, kind, self.run, ME, robot, self.seq if seq is None else seq, stage,
               time.time_ns(), body]
        self.seq += 1
        return self.raw(robot, endpoint, msgpack.packb(env))


def scenario(tmp: Path) -> Path:
    """The quickstart with a narrow MLP (seconds to train)."""
    text = (ROOT / "scenarios" / "quickstart.toml").read_text()
    for old, new in (("hidden = 4096", "hidden = 256"), ("n = 10 ", "n = 2 ")):
        assert text.count(old) == 1, old
        text = text.replace(old, new)
    path = tmp / "svc.toml"
    path.write_text(text)
    return path


def test_an_outsider_client_from_the_docs_alone(tmp_path):
    secret = "outsider-test-" + secrets.token_hex(8)
    env = {**os.environ, "FLEET_SECRET": secret}
    run = "svc-" + secrets.token_hex(4)
    hub = f"tcp/127.0.0.1:{free_port()}"
    procs: list[subprocess.Popen] = []
    try:
        hub_proc = subprocess.Popen(fleet("hub", "--listen", hub), env=env, text=True,
                                    stdout=subprocess.PIPE, stderr=subprocess.PIPE)
        procs.append(hub_proc)
        line = hub_proc.stdout.readline()
        # One line: the endpoint, the user, where the credential comes from; never the secret.
        assert hub in line and "identities" in line and "$FLEET_SECRET" in line, line
        assert secret not in line
        sc = scenario(tmp_path)
        teacher = subprocess.Popen(
            fleet("robot", str(sc), "--id", "teacher1", "--run", run, "--connect", hub,
                  "--out", str(tmp_path / "t1")),
            env=env, stdout=subprocess.DEVNULL, stderr=open(tmp_path / "t1.err", "w"))
        procs.append(teacher)
        outsider = credential("outsider", env)  # all a third party is given
        s = client(hub, outsider)
        try:
            deadline = time.monotonic() + 180
            while not [r for r in s.liveliness().get(f"fleet/{run}/teacher1/alive", timeout=2)
                       if r.ok is not None]:
                assert teacher.poll() is None, (tmp_path / "t1.err").read_text()[-2000:]
                assert time.monotonic() < deadline, "teacher1 never declared its token"
                time.sleep(0.3)
            a = Asker(s, run)
            _talk_to_the_teacher(a, run)
            _run_the_docs_example(hub, run, {**os.environ, "FLEET_CREDENTIAL": outsider})
            a.sent += 1  # the example's request
            # fleet status lists it, with role and run.
            st = subprocess.run(fleet("status", "--connect", hub, "--json"), env=env,
                                capture_output=True, text=True, timeout=60)
            assert st.returncode == 0, st.stderr
            rows = json.loads(st.stdout)["robots"]
            assert [(r["id"], r["role"], r["run"]) for r in rows] == [("teacher1", "teacher",
                                                                       run)]
            a.sent += 1  # its status query
            # A second teacher1 is refused; the first keeps serving.
            dup = subprocess.run(fleet("robot", str(sc), "--id", "teacher1", "--run", run,
                                       "--connect", hub, "--out", str(tmp_path / "t1b")),
                                 env=env, capture_output=True, text=True, timeout=60)
            assert dup.returncode == 2 and "already serves" in dup.stderr, dup.stderr
            assert a.ask("teacher1", "classes", "classes.query", {})[1] == "classes.reply"
        finally:
            s.close()
        down = subprocess.run(fleet("down", "--connect", hub, "--run", run), env=env,
                              capture_output=True, text=True, timeout=120)
        assert down.returncode == 0 and "teacher1 (teacher" in down.stdout, down.stderr
        assert teacher.wait(timeout=30) == 0
        a.sent += 2  # fleet down: a status query, then control.shutdown
        # Everything above came from outside the run: kept apart from its books.
        ledger = json.loads((tmp_path / "t1" / "robots" / "teacher1.ledger.json").read_text())
        assert ledger["sent"]["messages"] == ledger["received"]["messages"] == 0
        assert a.sent == 14
        assert ledger["outside"]["received"]["messages"] == a.sent
        assert ledger["outside"]["sent"]["messages"] == a.sent
        hub_proc.send_signal(signal.SIGINT)
        assert hub_proc.wait(timeout=30) == 0
    finally:
        kill_leftovers(procs)


def _talk_to_the_teacher(a: Asker, run: str) -> None:
    v, kind, r, src, dst, seq, stage, t, body = a.ask("teacher1", "classes", "classes.query",
                                                     {})
    assert (v, kind, r, src, dst, stage) == (1, "classes.reply", run, "teacher1", ME, 1)
    assert sorted(body) == sorted(doc_fields("classes.reply"))
    assert len(body["classes"]) == 10 and seq == 0  # replies to outsiders count from 0
    req = {"request": {"strategy": "rr", "n": 3, "seed": 1}, "x_dense": "f16", "p_enc": "f16",
           "p_k": 10}
    reply = a.ask("teacher1", "program", "program.query", req)
    body = reply[8]
    assert reply[1] == "program.pseudo" and sorted(body) == sorted(doc_fields("program.pseudo"))
    khot = body["pseudo"]["khot"]
    # docs: x_enc "khot": per row k indices of b = ceil(log2 C) bits, row padded to bytes;
    # p_enc f16: C float16 per row.
    C, n, k = body["pseudo"]["C"], khot["n"], khot["k"]
    b = (C - 1).bit_length()
    assert n == 30 and body["pseudo"]["khot_counts"] == [3] * 10
    assert len(khot["x"]) == n * ((k * b + 7) // 8) and len(khot["p"]) == n * C * 2
    status = a.ask("teacher1", "status", "status.query", {})
    assert status[1] == "status.reply" and sorted(status[8]) == sorted(doc_fields(
        "status.reply"))
    assert (status[8]["role"], status[8]["run"], status[8]["robot"]) == ("teacher", run,
                                                                         "teacher1")
    # Refusals, each a typed error in protocol terms; none stops the teacher.
    def error(reply: list, code: str, *words: str) -> None:
        assert reply[1] == "error" and reply[8]["code"] == code, reply
        assert all(w in reply[8]["detail"] for w in words), reply[8]["detail"]

    # Control is the supervisors': the hub drops an outsider's query, which meets nobody.
    assert not [r for r in a.s.get(f"fleet/{run}/teacher1/control", timeout=3)]
    no_enc = a.ask("teacher1", "program", "program.query",
                   {"request": {"strategy": "rr", "n": 3}})
    error(no_enc, "invalid_body", "x_dense")
    error(a.ask("teacher1", "program", "program.query",
                {**req, "request": {"strategy": "rr", "n": -1}}), "invalid_body", "'n'")
    bad_seq = a.ask("teacher1", "classes", "classes.query", {}, seq=-1, stage=2)
    error(bad_seq, "malformed", "seq")
    assert (bad_seq[4], bad_seq[6]) == (ME, 2)  # dst and stage read from the request
    garbage = a.raw("teacher1", "classes", b"\x93not an envelope")
    error(garbage, "malformed")
    assert (garbage[4], garbage[6]) == ("unknown", 0)  # as the docs say
    dense_k = {"queries": {"n": 1, "C": C, "k": 3, "x_enc": "f16", "x": bytes(2 * C)},
               "p_enc": "f16", "p_k": 10}
    error(a.ask("teacher1", "cpm", "cpm.query", dense_k), "invalid_body", "k must be 0")
    assert a.ask("teacher1", "classes", "classes.query", {})[1] == "classes.reply"


def _run_the_docs_example(hub: str, run: str, env: dict[str, str]) -> None:
    """The docs' plain-Python block, verbatim but for its HUB and RUN lines."""
    block = DOC.split("With plain Python", 1)[1].split("```python\n", 1)[1].split("```", 1)[0]
    code = re.sub(r'^HUB = .*$', f'HUB = "{hub}"', block, count=1, flags=re.M)
    code = re.sub(r'^RUN = .*$', f'RUN = "{run}"', code, count=1, flags=re.M)
    assert code != block
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True,
                         text=True, timeout=120)
    assert out.returncode == 0, out.stderr[-2000:]
    assert re.fullmatch(r"program\.pseudo \[[\d, ]+\] 100 k-hot pseudo-samples\n", out.stdout)
