"""`fleet up --connect`: the same run lifecycle (fleet.run.lifecycle.RunContext) on an external hub.

`Attach` replaces two steps of a one-box run: instead of hosting the hub, the supervisor joins
the hub at `--connect` as a client; instead of spawning every robot, it adopts each robot of
the plan whose liveliness token is already up in the run (after checking, by its status
reply, that it runs this very plan) and spawns only the missing ones. An adopted robot is no
child of ours: it is driven and shut down over the bus like any other, never signalled, and
once it has left, its logs are copied into the run folder when they are reachable here (same
host, or a shared file system); otherwise the run says where they are (docs/deploy.md).
"""

from __future__ import annotations

import shutil
import socket
import subprocess
import time
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from agents.config import RobotConfig
from bus_sim.identity import SECRET_ENV, FleetSecret
from bus_sim.zenoh_bus import ZenohBus
from bus_sim.zenoh_mesh import EndpointError, Tls, check_connect, client_config, open_session
from fleet.deploy.hub import SUPERVISOR_CHUNK_BYTES, Hub
from fleet.deploy.launcher import RobotProcess
from fleet.run.context import SUPERVISOR, RunFailed
from fleet.scenario.conditions import needed_strategies
from protocol import keys
from protocol.envelope import decode, encode
from protocol.status import StatusQuery, StatusReply
from recordings.ledger import Ledger

if TYPE_CHECKING:
    from fleet.run.context import RunContext

LOG_SUFFIXES = (".mcap", ".ledger.json", ".config.json", ".log")
ALIVE_ASKS, ALIVE_RETRY_S = 3, 0.5  # liveliness asks before a plan robot counts as missing


@dataclass
class AttachedHub(Hub):
    """A hub run by someone else (`fleet hub`), joined as a client."""

    tls_ca: str = ""

    def alive(self) -> bool:
        return bool(list(self.bus.session.info.routers_zid()))  # no router: the hub is gone

    def client(self, run: str, robot: str, ledger_dir: Path) -> ZenohBus:
        ledger = Ledger(robot, run, ledger_dir, chunk_size=SUPERVISOR_CHUNK_BYTES)
        creds = self.secret.credentials(robot)
        return ZenohBus(run, robot, ledger, config=client_config(self.endpoint, creds,
                                                                 tls_ca=self.tls_ca))


def connect_problems(endpoint: str, tls_ca: str) -> list[str]:
    """What makes `fleet up --connect` unrunnable, found before anything starts."""
    problems = []
    try:
        check_connect(endpoint)
        if tls_ca or endpoint.startswith("tls/"):
            Tls(tls_ca).check(listening=False)
    except EndpointError as e:
        problems.append(f"--connect {endpoint}: {e}")
    try:
        if FleetSecret.from_env() is None:
            problems.append(f"--connect: set {SECRET_ENV} to the fleet secret (the supervisor "
                            "derives its own and its robots' credentials from it)")
    except ValueError as e:
        problems.append(f"${SECRET_ENV}: {e}")
    return problems


class RemoteHandle:
    """Stands in for the Popen of an adopted robot: it has exited once its liveliness token
    is gone — until `wait` collects its logs, a token that comes back (its host was cut off
    and the link healed) says it had not. It can never be signalled (it may be elsewhere)."""

    def __init__(self, run: RunContext, robot: str, status: StatusReply) -> None:
        self.run, self.robot, self.status = run, robot, status
        self.pid = status.pid  # on its own host
        self.returncode: int | None = None
        self._seen = False
        self.hub_lost = False
        self.logs = "not collected (the robot did not leave during the run)"

    def poll(self) -> int | None:
        if self.logs.startswith("not collected"):  # not waited for yet
            alive = self.robot in self.run.ready.snapshot()
            self._seen = self._seen or alive
            if alive:
                self.returncode = None  # (back, if it had gone: it was out of reach)
            elif self._seen and self.returncode is None:
                self.returncode = 0  # it left (its token is gone) ...
                hub = self.run.hub
                # ... unless its token went with the hub: how it ended is then not known.
                self.hub_lost = hub is not None and not hub.alive()
        return self.returncode

    def wait(self, timeout: float | None = None) -> int:
        deadline = time.monotonic() + (timeout if timeout is not None else 1e9)
        while self.poll() is None:
            if time.monotonic() > deadline:
                raise subprocess.TimeoutExpired(f"adopted robot {self.robot}", timeout or 0)
            time.sleep(0.05)
        if self.logs.startswith("not collected"):
            self.logs = collect_logs(self.robot, self.status, self.run.robots_dir,
                                     max(5.0, deadline - time.monotonic()))
        return self.returncode


def collect_logs(robot: str, status: StatusReply, robots_dir: Path, timeout_s: float) -> str:
    """Copy robots/<id>.* of a robot that has left into the run folder, if reachable here."""
    src = Path(status.log_dir)
    if status.host != socket.gethostname() or not src.is_dir():
        return f"on host {status.host} in {src}: copy robots/{robot}.* into this run's robots/"
    if src.resolve() == robots_dir.resolve():
        return "in the run folder"
    ledger = src / f"{robot}.ledger.json"
    deadline = time.monotonic() + timeout_s
    while not ledger.exists() and time.monotonic() < deadline:  # written as it closes
        time.sleep(0.05)
    robots_dir.mkdir(parents=True, exist_ok=True)
    copied = []
    for suffix in LOG_SUFFIXES:
        f = src / f"{robot}{suffix}"
        if f.is_file():
            shutil.copy2(f, robots_dir / f.name)
            copied.append(f.name)
    return f"copied from {src}: {', '.join(copied)}"


class AdoptedRobot(RobotProcess):
    """A robot of the plan that was already serving on the hub."""

    @property
    def handle(self) -> RemoteHandle:
        assert isinstance(self.popen, RemoteHandle)
        return self.popen

    def entry(self, out_dir: Path) -> dict[str, object]:
        """Its line in results.json's `robots`."""
        s = self.handle.status
        lost = self.handle.hub_lost
        return {"id": self.id, "role": self.cfg.role, "pid": s.pid, "session": self.cfg.session,
                "exit_code": None if lost else self.exit_code(), "log": None, "adopted": True,
                "host": s.host, "logs": self.handle.logs,
                **({"note": "its token went with the hub: how it ended is not known"}
                   if lost else {})}


class Attach:
    """Join the hub at `endpoint`; adopt the robots of the plan already alive there."""

    def __init__(self, endpoint: str, tls_ca: str = "") -> None:
        self.endpoint = endpoint
        self.tls_ca = str(Path(tls_ca).resolve()) if tls_ca else ""
        self._checked: dict[str, StatusReply] = {}  # by check_all, before anything started

    def hub(self, run: RunContext) -> Hub:
        secret = FleetSecret.from_env()
        if secret is None:
            raise RunFailed(f"--connect: set {SECRET_ENV} to the fleet secret")
        cfg = client_config(self.endpoint, secret.credentials(SUPERVISOR), tls_ca=self.tls_ca)
        try:
            session = open_session(cfg, f"cannot join the hub at {self.endpoint}")
        except ConnectionError as e:
            raise RunFailed(str(e)) from None
        session.close()  # reachable and the credential accepted: now the supervisor's bus
        ledger = Ledger(SUPERVISOR, run.run_id, run.robots_dir,
                        chunk_size=SUPERVISOR_CHUNK_BYTES)
        bus = ZenohBus(run.run_id, SUPERVISOR, ledger, config=cfg)
        return AttachedHub(bus, self.endpoint, secret, tls_ca=self.tls_ca)

    def check_all(self, run: RunContext, cfgs: list[RobotConfig]) -> None:
        """Before any robot starts: each robot of the plan that is already on the hub (serving,
        or preparing: waited for) must run this plan and answer every strategy it needs;
        RunFailed naming every robot that does not, and why. The robots not on the hub are
        spawned here later, in this environment, which `fleet up` checked already."""
        assert run.hub is not None
        planned = {c.robot: c for c in cfgs}
        on_hub = tokens(run, keys.STARTING) | tokens(run, keys.ALIVE)
        problems = []
        for robot in sorted(on_hub & set(planned)):
            try:
                self._wait_serving(run, robot)
                status = self._status(run, robot)
                check_plan(run, planned[robot], status)
            except RunFailed as e:
                problems.append(str(e))
                continue
            self._checked[robot] = status
        if problems:
            raise RunFailed(f"--connect: {len(problems)} robot(s) on the hub cannot take part "
                            f"(nothing was started): {'; '.join(problems)}")

    def _wait_serving(self, run: RunContext, robot: str) -> None:
        """A robot started elsewhere that is still preparing (training): wait until it serves."""
        assert run.hub is not None
        if not self._preparing(run, robot):
            return
        run.progress.console.log(f"{robot} is preparing on the hub: waiting for it")
        deadline = time.monotonic() + run.sc.timeouts.ready_s
        while not run.hub.bus.peer_alive(robot):
            if time.monotonic() > deadline:
                raise RunFailed(f"{robot} was preparing on the hub but did not serve "
                                f"within {run.sc.timeouts.ready_s:g} s")
            time.sleep(0.2)

    def start(self, run: RunContext, cfg: RobotConfig) -> RobotProcess:
        """Adopt the robot if it is alive on the hub, else spawn it (joining that hub)."""
        assert run.hub is not None
        cfg.tls_ca = self.tls_ca
        status = self._checked.pop(cfg.robot, None)
        if status is None:  # not on the hub when check_all looked: it may be by now
            if self._preparing(run, cfg.robot):
                self._wait_serving(run, cfg.robot)
            elif not self._alive(run, cfg.robot):
                run.progress.console.log(f"{cfg.robot} is not serving on the hub: spawned here")
                return run.spawn(cfg)
            status = self._status(run, cfg.robot)
            check_plan(run, cfg, status)
        for f in run.sc.faults:
            default = "aggregator" if f.kind == "restart" else f"teacher{f.stage}"
            target = f.robot == cfg.robot or (f.robot is None and cfg.robot.endswith(default))
            if f.kind in ("kill", "stop", "restart") and not f.mid_transfer and target:
                raise RunFailed(f"fault {f.kind} at stage {f.stage} needs its target as a "
                                f"process of this supervisor; {cfg.robot} is adopted")
        return adopt(run, cfg, status)

    def _alive(self, run: RunContext, robot: str) -> bool:
        """Whether `robot` serves on the hub, asked three ways before it counts as missing.

        A wrong "no" spawns a second robot under the same id, which then refuses to start
        (IdInUse) and fails the run: on a loaded machine a single liveliness query across a
        router mesh once came back without a token that was up (CI, three hosts). A wrong
        "yes" cannot happen (a token or a status reply is the robot itself), so every doubt
        is resolved towards "alive"; asking costs milliseconds when the answer is a clean no.
        """
        assert run.hub is not None
        for attempt in range(ALIVE_ASKS):
            if run.hub.bus.peer_alive(robot) or robot in run.ready.snapshot():
                return True
            if attempt + 1 < ALIVE_ASKS:
                time.sleep(ALIVE_RETRY_S)
        return status_reply(run, robot, tries=1) is not None

    def _preparing(self, run: RunContext, robot: str) -> bool:
        """Whether `robot` is up on the hub but still preparing (its `starting` token, which
        it withdraws once it serves)."""
        assert run.hub is not None
        return run.hub.bus.peer_alive(robot, keys.STARTING)

    def _status(self, run: RunContext, robot: str) -> StatusReply:
        return status_of(run, robot)


def check_plan(run: RunContext, cfg: RobotConfig, status: StatusReply) -> None:
    """RunFailed unless the live robot runs this very plan (its status reply's digest)."""
    if status.plan != cfg.plan_digest() or status.role != cfg.role:
        raise RunFailed(
            f"{cfg.robot} is alive in run {run.run_id} but serves another plan (role "
            f"{status.role}, session {status.session}, seed {status.seed}; plan digest "
            f"{status.plan}, ours {cfg.plan_digest()}): start it with this scenario, or "
            "stop it first (fleet down)")
    if cfg.role in ("teacher", "peer"):  # it must answer every strategy the plan asks for
        have = {s.name for s in status.strategies}
        lack = [s for s in needed_strategies(run.sc) if s not in have]
        if lack:
            raise RunFailed(
                f"{cfg.robot} (on {status.host}) cannot answer strategy "
                f"{', '.join(map(repr, lack))}: no such plugin is installed where it runs; "
                "install the package that ships it there and restart the robot")


def adopt(run: RunContext, cfg: RobotConfig, status: StatusReply) -> AdoptedRobot:
    """Drive `cfg.robot`, alive on the hub and serving this plan, as a robot of the run."""
    robot = AdoptedRobot(cfg, RemoteHandle(run, cfg.robot, status),  # type: ignore[arg-type]
                         run.robots_dir / f"{cfg.robot}.log")
    run.state.adopted.append(robot)
    run.progress.console.log(f"{cfg.robot} adopted: serving on {status.host} "
                             f"(pid {status.pid})")
    return robot


def tokens(run: RunContext, endpoint: str = keys.ALIVE) -> set[str]:
    """The robots of the run whose liveliness token (ALIVE, or STARTING) the hub knows now."""
    assert run.hub is not None
    out = set()
    for reply in run.hub.bus.session.liveliness().get(keys.alive_pattern(run.run_id, endpoint),
                                                      timeout=5.0):
        if reply.ok is not None:
            try:
                out.add(keys.parse(str(reply.ok.key_expr))[1])
            except ValueError:
                continue  # not a robot's key: nobody of ours
    return out


def status_reply(run: RunContext, robot: str, tries: int = 3,
                 timeout_s: float = 5.0) -> StatusReply | None:
    """The robot's status reply, asked as the supervisor but apart from the books; None if
    none came in `tries` asks of `timeout_s` each."""
    assert run.hub is not None
    session = run.hub.bus.session
    payload = encode(StatusQuery(), run=run.run_id, src="fleet-up", dst=robot, seq=0,
                     stage=0, t=time.time_ns())
    for _ in range(tries):
        for reply in session.get(keys.key(run.run_id, robot, keys.STATUS),
                                 payload=payload, timeout=timeout_s):
            if reply.ok is not None:
                _, body = decode(reply.ok.payload.to_bytes(), run=run.run_id,
                                 dst="fleet-up")
                if isinstance(body, StatusReply):
                    return body
    return None


def status_of(run: RunContext, robot: str) -> StatusReply:
    """The robot's status reply; RunFailed if it does not give one."""
    status = status_reply(run, robot)
    if status is None:
        raise RunFailed(f"{robot} is alive in run {run.run_id} but does not say who it is "
                        "(no status reply)")
    return status
