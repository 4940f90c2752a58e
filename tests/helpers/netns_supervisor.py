"""`fleet up --connect`, with a link cut and healed on cue (tests/process/test_multihost.py,
tests/process/test_multihost_living.py).

Run inside the supervisor's namespace (root): exactly the run `fleet up SCENARIO --connect HUB
--run-id RUN --out OUT --tls-ca CA --quiet` makes (fleet.cli.up.up, FleetRun, Attach), but the
interface IFACE goes down just before CUT starts, and comes back up just before HEAL, and the
run waits there until every robot of PROBE (comma-separated) answers a status query again: so
the cut always falls on CUT, and HEAL always finds the link back. CUT and HEAL are stages of
a CCL run, ticks of a living fleet (the clock publishes tick k once tick k - 1 is done: the
cue comes between the two).

With FAR_NS (the namespace at the link's other end), the cut also aborts the TCP connections
across the link on both sides (`ss -K`), so both hubs learn at once what their lease (600 s)
would tell them only then: the link is dead, the robots beyond it are gone. A living fleet's
clock then drops them from the roster, and on the heal the run waits as well until its clock
sees their tokens again, so they are back in the roster from HEAL on (docs/fleet.md, "Across
hosts"). Without FAR_NS the connections stay and resume on the heal (a pause).

    python tests/helpers/netns_supervisor.py SCENARIO OUT RUN HUB CA IFACE CUT HEAL PROBE \
        [FAR_NS]
"""

from __future__ import annotations

import ipaddress
import subprocess
import sys
import time
from pathlib import Path

from fleet import scenario as scenario_mod
from fleet.modes.living.mode import LivingMode
from fleet.modes.select import make_mode
from fleet.run.attach import Attach
from fleet.run.lifecycle import FleetRun
from fleet.view.terminal import Progress
from protocol import keys
from protocol.envelope import decode, encode
from protocol.status import StatusQuery, StatusReply

SETTLE_S = 2.0  # after the tokens: the hubs' subscriptions, sent with them, to arrive


class CutAndHeal(Progress):
    """The progress display, plus the cut and the heal on cue."""

    def __init__(self, iface: str, cut: int, heal: int, probes: list[str],
                 far_ns: str | None = None) -> None:
        super().__init__(quiet=True)
        self.iface, self.cut, self.heal, self.probes = iface, cut, heal, probes
        self.far_ns = far_ns
        self.run: FleetRun | None = None
        self.ticks_done = 0

    def stage_started(self, stage: int, teacher: str | None) -> None:
        super().stage_started(stage, teacher)
        self._cue(stage, "stage")

    def advance(self, **counts: int) -> None:
        """A living fleet's tick is done: the next one is about to be published."""
        super().advance(**counts)
        if isinstance(self.run.mode if self.run else None, LivingMode):
            self.ticks_done += 1
            self._cue(self.ticks_done, "tick")

    def _cue(self, k: int, what: str) -> None:
        if k == self.cut:
            subprocess.run(["ip", "link", "set", self.iface, "down"], check=True)
            if self.far_ns is not None:
                self._abort_connections()
            print(f"netns_supervisor: cut {self.iface} before {what} {k}", file=sys.stderr)
        elif k == self.heal:
            subprocess.run(["ip", "link", "set", self.iface, "up"], check=True)
            t0 = time.monotonic()
            for probe in self.probes:
                self._wait_reachable(probe)
            self._wait_clock_sees()
            print(f"netns_supervisor: healed {self.iface} before {what} {k}; "
                  f"{', '.join(self.probes)} answered after {time.monotonic() - t0:.1f} s",
                  file=sys.stderr)

    def _abort_connections(self) -> None:
        """`ss -K` of every TCP connection between the two ends of the link, on both sides."""
        here = subprocess.run(["ip", "-o", "-4", "addr", "show", "dev", self.iface],
                              capture_output=True, text=True, check=True).stdout
        ours = ipaddress.ip_interface(here.split()[3])
        theirs = next(str(a) for a in ours.network.hosts() if a != ours.ip)
        subprocess.run(["ss", "-K", "dst", theirs], capture_output=True, check=True)
        subprocess.run(["ip", "netns", "exec", self.far_ns, "ss", "-K", "dst", str(ours.ip)],
                       capture_output=True, check=True)

    def _wait_clock_sees(self, timeout_s: float = 90.0) -> None:
        """A living fleet: until its clock holds every probe's token again, and a moment more
        for the hubs to exchange their subscriptions (the tokens come with them)."""
        assert self.run is not None
        mode = self.run.mode
        if not isinstance(mode, LivingMode) or mode.clock is None:
            return
        deadline = time.monotonic() + timeout_s
        while not set(self.probes) <= mode.clock.alive():
            if time.monotonic() > deadline:
                raise RuntimeError(f"the clock did not see {self.probes} again")
            time.sleep(0.1)
        time.sleep(SETTLE_S)

    def _wait_reachable(self, probe: str, timeout_s: float = 90.0) -> None:
        assert self.run is not None and self.run.hub is not None
        session, run = self.run.hub.bus.session, self.run.run_id
        payload = encode(StatusQuery(), run=run, src="netns-probe", dst=probe, seq=0,
                         stage=0, t=time.time_ns())
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            for reply in session.get(keys.key(run, probe, keys.STATUS), payload=payload,
                                     timeout=1.0):
                if reply.ok is not None and isinstance(
                        decode(reply.ok.payload.to_bytes(), dst="netns-probe")[1], StatusReply):
                    return
            time.sleep(0.2)
        raise RuntimeError(f"{probe} unreachable {timeout_s:g} s after the heal")


def main(argv: list[str]) -> int:
    scenario, out, run_id, hub, ca, iface, cut, heal, probe, *far = argv
    sc, text = scenario_mod.load(scenario)
    progress = CutAndHeal(iface, int(cut), int(heal), probe.split(","),
                          far[0] if far else None)
    run = FleetRun(sc, text, Path(out), make_mode(sc), run_id=run_id, progress=progress,
                   attach=Attach(hub, ca), command="fleet up --connect (cut and heal)")
    progress.run = run
    return run.execute()


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
