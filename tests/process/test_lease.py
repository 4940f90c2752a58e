"""A supervisor paused by Ctrl-Z must not lose its robots (issue 12, finding 8).

The hub lives in the supervisor. Here a hub process asks a robot session (the fleet's own
Zenoh configs, bus_sim/zenoh_config.py) a question, is SIGSTOPped for 12 s while the robot
sends an 8 MB answer, and is continued: the answer must arrive. With Zenoh's defaults (10 s
lease, 5 s wait_before_close) it was lost after 8 s of pause already.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import threading
import time

import pytest
import zenoh

from bus_sim.zenoh_config import endpoint, free_port, robot_config

pytestmark = [pytest.mark.process, pytest.mark.timeout(120)]  # two processes, a 12 s pause

HUB = textwrap.dedent("""
    import sys
    import zenoh
    from bus_sim.zenoh_config import hub_config
    s = zenoh.open(hub_config(int(sys.argv[1])))
    print("up", flush=True)
    sys.stdin.readline()
    sizes = [len(r.ok.payload.to_bytes()) if r.ok is not None else -1
             for r in s.get("lease/probe", timeout=90)]
    print(sizes, flush=True)
    s.close()
""")

PAUSE_S, ANSWER_BYTES = 12.0, 8_000_000


def test_a_query_survives_a_paused_hub():
    port = free_port()
    hub = subprocess.Popen([sys.executable, "-c", HUB, str(port)], stdin=subprocess.PIPE,
                           stdout=subprocess.PIPE, text=True)
    session = None
    try:
        assert hub.stdout.readline().strip() == "up"
        session = zenoh.open(robot_config(endpoint(port)))
        asked = threading.Event()

        def on_query(query: zenoh.Query) -> None:
            asked.set()

            def answer() -> None:  # sent while the hub is stopped
                time.sleep(3.0)
                query.reply("lease/probe", b"x" * ANSWER_BYTES)
                query.drop()

            threading.Thread(target=answer, daemon=True).start()

        queryable = session.declare_queryable("lease/probe", on_query)
        time.sleep(1.0)
        hub.stdin.write("go\n")
        hub.stdin.flush()
        assert asked.wait(10)
        os.kill(hub.pid, signal.SIGSTOP)
        time.sleep(PAUSE_S)
        os.kill(hub.pid, signal.SIGCONT)
        assert hub.stdout.readline().strip() == f"[{ANSWER_BYTES}]"
        queryable.undeclare()
    finally:
        if hub.poll() is None:
            os.kill(hub.pid, signal.SIGCONT)
            hub.kill()
        hub.wait()
        if session is not None:
            session.close()
