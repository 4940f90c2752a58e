"""`fleet up --connect`, with a link cut and healed between stages
(tests/process/test_multihost.py).

Run inside the supervisor's namespace (root): exactly the run `fleet up SCENARIO --connect HUB
--run-id RUN --out OUT --tls-ca CA --quiet` makes (fleet.cli.up.up, FleetRun, Attach), but just
before stage CUT starts the interface IFACE goes down, and just before stage HEAL it comes
back up and the run waits until robot PROBE answers a status query again: so the cut always
falls on stage CUT's encounter, and stage HEAL always finds the link back.

    python tests/helpers/netns_supervisor.py SCENARIO OUT RUN HUB CA IFACE CUT HEAL PROBE
"""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

from fleet import scenario as scenario_mod
from fleet.modes.select import make_mode
from fleet.run.attach import Attach
from fleet.run.lifecycle import FleetRun
from fleet.view.terminal import Progress
from protocol import keys
from protocol.envelope import decode, encode
from protocol.status import StatusQuery, StatusReply


class CutAndHeal(Progress):
    """The progress display, plus the cut and the heal on cue."""

    def __init__(self, iface: str, cut: int, heal: int, probe: str) -> None:
        super().__init__(quiet=True)
        self.iface, self.cut, self.heal, self.probe = iface, cut, heal, probe
        self.run: FleetRun | None = None

    def stage_started(self, stage: int, teacher: str | None) -> None:
        super().stage_started(stage, teacher)
        if stage == self.cut:
            subprocess.run(["ip", "link", "set", self.iface, "down"], check=True)
            print(f"netns_supervisor: cut {self.iface} before stage {stage}", file=sys.stderr)
        elif stage == self.heal:
            subprocess.run(["ip", "link", "set", self.iface, "up"], check=True)
            t0 = time.monotonic()
            self._wait_reachable()
            print(f"netns_supervisor: healed {self.iface} before stage {stage}; "
                  f"{self.probe} answered after {time.monotonic() - t0:.1f} s", file=sys.stderr)

    def _wait_reachable(self, timeout_s: float = 90.0) -> None:
        assert self.run is not None and self.run.hub is not None
        session, run = self.run.hub.bus.session, self.run.run_id
        payload = encode(StatusQuery(), run=run, src="netns-probe", dst=self.probe, seq=0,
                         stage=0, t=time.time_ns())
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            for reply in session.get(keys.key(run, self.probe, keys.STATUS), payload=payload,
                                     timeout=1.0):
                if reply.ok is not None and isinstance(
                        decode(reply.ok.payload.to_bytes(), dst="netns-probe")[1], StatusReply):
                    return
            time.sleep(0.2)
        raise RuntimeError(f"{self.probe} unreachable {timeout_s:g} s after the heal")


def main(argv: list[str]) -> int:
    scenario, out, run_id, hub, ca, iface, cut, heal, probe = argv
    sc, text = scenario_mod.load(scenario)
    progress = CutAndHeal(iface, int(cut), int(heal), probe)
    run = FleetRun(sc, text, Path(out), make_mode(sc), run_id=run_id, progress=progress,
                   attach=Attach(hub, ca), command="fleet up --connect (cut and heal)")
    progress.run = run
    return run.execute()


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
