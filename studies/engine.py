"""The studies' engine: each run of a plan is one Dask task, on an embedded or a running cluster.

A study turns its plan into `Task`s (one run, one fleet, each) and calls `run_plan`. Without a
scheduler address the engine starts a `LocalCluster` on loopback (`jobs` worker processes, one
thread each: one fleet per worker, since a fleet already uses the cores); with
`tcp://HOST:PORT` it submits to a running cluster (`dask scheduler` + `dask worker`s,
docs/ccl.md "Run it on a cluster").

No filesystem is shared: a task runs in a scratch directory of its own on the worker, returns
the files the reports read through the engine, and removes the scratch directory; the client
writes what comes back into the task's folder under `--out` (a finished folder is skipped when
the plan runs again). Worker-side, a run's processes die with their worker (PR_SET_PDEATHSIG),
and a cancelled plan stops them (SIGTERM, then SIGKILL); a worker lost mid-run gets its run
rescheduled by the scheduler (at most `distributed.scheduler.allowed-failures` times), and a run
that fails by itself comes back as a failure with its log tail, never retried.
"""

from __future__ import annotations

import asyncio
import hashlib
import os
import platform
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
import traceback
import uuid
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from importlib import metadata
from importlib.util import find_spec
from pathlib import Path
from typing import Any

import dask
from distributed import Client, Future, LocalCluster
from distributed.client import FutureCancelledError
from distributed.diagnostics.plugin import WorkerPlugin
from distributed.scheduler import KilledWorker
from rich.console import Console
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

from recordings.fingerprint import differences, fingerprint_id, numeric_fingerprint
from studies import REPO

DIST = "ccl-fleet"
PACKAGES = ("protocol", "recordings", "bus_sim", "agents", "fleet", "studies")
PLUGIN_GROUP_PREFIX = "ccl_fleet"  # entry-point groups of installed plugins (docs/extending.md)
RECORD = "engine.json"  # written last into a run's folder: the run is complete
STOP_GRACE_S = 30.0  # a fleet's own shutdown (robots, logs, MCAP merge) before SIGKILL
LOG_TAIL = 3000  # characters of a failed run's log in the summary
NO_WORKER_WARN_S = 60.0  # say so when the scheduler has had no worker this long
PR_SET_PDEATHSIG = 1


class EngineError(RuntimeError):
    """The plan cannot run: no scheduler, no workers, or a worker with other software."""


class RunFailed(Exception):
    """A run failed by itself (a crash, a bad scenario): reported with its log tail."""

    def __init__(self, message: str, log_tail: str = "") -> None:
        super().__init__(message)
        self.log_tail = log_tail


class Cancelled(RunFailed):
    """The plan was cancelled while this run was on a worker."""


@dataclass(frozen=True)
class Task:
    """One run: `fn(ctx, *args)` runs on a worker and returns {relative path: bytes} of the
    files the reports read (and may add {"record": {...}} through `ctx.record`); the client
    writes them into `dest`. `done(dest)` says a previous plan finished it (default: the
    engine's record is there)."""

    name: str
    fn: Callable[..., dict[str, bytes]]
    args: tuple[Any, ...]
    dest: Path
    done: Callable[[Path], bool] | None = None

    def is_done(self) -> bool:
        if self.done is not None:
            return self.done(self.dest)
        return (self.dest / RECORD).is_file()


@dataclass
class Outcome:
    """What became of one task, client-side."""

    name: str
    status: str  # ok | skipped | failed | cancelled
    record: dict[str, Any] = field(default_factory=dict)
    error: str = ""
    log_tail: str = ""
    files: dict[str, bytes] = field(default_factory=dict, repr=False)  # until written


# ---------------------------------------------------------------------------------- worker
_LIVE: dict[str, set[subprocess.Popen[bytes]]] = {}  # plan id -> its processes on this worker
_CANCELLED: set[str] = set()
_LOCK = threading.Lock()

# Set PR_SET_PDEATHSIG in the child, then exec the command: the run dies with the thread that
# started it (the worker's task thread, alive until the run ends), so a worker killed even by
# SIGKILL leaves no fleet (its robots die with their supervisor: agents/run.py). Done in the
# child before exec, not with preexec_fn, which is unsafe in a threaded process.
_EXEC_WITH_PDEATHSIG = (
    "import ctypes, os, signal, sys\n"
    f"ctypes.CDLL('libc.so.6', use_errno=True).prctl({PR_SET_PDEATHSIG}, signal.SIGTERM)\n"
    "if os.getppid() != int(sys.argv[1]):\n"
    "    sys.exit(3)\n"
    "os.execvp(sys.argv[2], sys.argv[2:])\n")


def _child_env() -> dict[str, str]:
    """The worker's environment without what a Dask nanny adds to it (one-thread BLAS and
    OpenMP pools, malloc trimming): a run on a worker sees what a run started directly sees."""
    added = dask.config.get("distributed.nanny.pre-spawn-environ", {}) or {}
    env = {k: v for k, v in os.environ.items() if k not in added}
    # The studies are not installed: a run's own processes (python -m studies...) find them
    # where this worker imported them from.
    env["PYTHONPATH"] = os.pathsep.join([str(REPO)] + [p for p in env.get("PYTHONPATH", "")
                                                       .split(os.pathsep) if p])
    return env


@dataclass
class RunContext:
    """What a task gets on its worker: its scratch directory and a way to start processes."""

    scratch: Path
    plan: str
    record: dict[str, Any] = field(default_factory=dict)

    def fleet_up(self, name: str, text: str) -> Path:
        """`fleet up` of scenario `text` (written to scratch/`name`.toml) into scratch/`name`,
        its log in scratch/fleet.log, its wall time in the record; the run folder (RunFailed
        with the log's tail if it exits non-zero)."""
        toml, out = self.scratch / f"{name}.toml", self.scratch / name
        toml.write_text(text)
        t0 = time.monotonic()
        self.run([sys.executable, "-m", "fleet.cli.main", "up", str(toml), "--out", str(out),
                  "--quiet"], "fleet.log")
        self.record["wall_seconds"] = round(time.monotonic() - t0, 1)
        return out

    def run(self, cmd: Sequence[str], log: str, *, check: bool = True) -> int:
        """Run `cmd` in the scratch directory (stdout and stderr to scratch/`log`) until it
        exits; its exit code. See `run_all`."""
        return self.run_all([(cmd, log)], check=check)[0]

    def run_all(self, cmds: Sequence[tuple[Sequence[str], str]], *,
                check: bool = True) -> list[int]:
        """Run these (command, log) pairs at the same time in the scratch directory until
        all exit; their exit codes. A cancelled plan stops them (Cancelled); with `check`, a
        non-zero exit raises RunFailed with the tail of that command's log."""
        procs = []
        with _LOCK:
            if self.plan in _CANCELLED:
                raise Cancelled("the plan was cancelled")
            for cmd, log in cmds:
                log_path = self.scratch / log
                log_path.parent.mkdir(parents=True, exist_ok=True)
                with open(log_path, "ab") as fh:
                    procs.append(subprocess.Popen(
                        [sys.executable, "-c", _EXEC_WITH_PDEATHSIG, str(os.getpid()), *cmd],
                        cwd=self.scratch, stdin=subprocess.DEVNULL, stdout=fh,
                        stderr=subprocess.STDOUT, env=_child_env()))
            _LIVE.setdefault(self.plan, set()).update(procs)
        try:
            codes = [p.wait() for p in procs]
        finally:
            with _LOCK:
                _LIVE.get(self.plan, set()).difference_update(procs)
        if self.plan in _CANCELLED:
            raise Cancelled("the plan was cancelled", tail(self.scratch / cmds[0][1]))
        for (cmd, log), code in zip(cmds, codes, strict=True):
            if code != 0 and check:
                raise RunFailed(f"`{' '.join(cmd[1:4])} ...` exited {code}",
                                tail(self.scratch / log))
        return codes


def tail(path: Path, chars: int = LOG_TAIL) -> str:
    """The last `chars` characters of a log ("" if there is none)."""
    try:
        data = path.read_bytes()
    except OSError:
        return ""
    return data[-chars:].decode(errors="replace")


def execute(fn: Callable[..., dict[str, bytes]], name: str, plan: str,
            args: tuple[Any, ...]) -> dict[str, Any]:
    """The task as a worker runs it: in a scratch directory of its own, removed at the end;
    what comes back is plain data (the files, the record, or the failure and its log tail)."""
    from distributed import get_worker

    try:
        base = get_worker().local_directory
    except ValueError:  # not on a worker (the benchmark's direct runs)
        base = None
    scratch = Path(tempfile.mkdtemp(prefix=f"run-{name[:40]}-", dir=base))
    ctx = RunContext(scratch, plan)
    t0 = time.monotonic()
    try:
        files = fn(ctx, *args)
        status, error, log_tail = "ok", "", ""
    except Cancelled as e:
        files, status, error, log_tail = {}, "cancelled", str(e), e.log_tail
    except RunFailed as e:
        files, status, error, log_tail = {}, "failed", str(e), e.log_tail
    except Exception as e:  # noqa: BLE001 - a run that fails by itself is reported, not retried
        files, status, error = {}, "failed", f"{type(e).__name__}: {e}"
        log_tail = traceback.format_exc()[-LOG_TAIL:]
    finally:
        shutil.rmtree(scratch, ignore_errors=True)
    record = {**ctx.record, "task_seconds": round(time.monotonic() - t0, 2),
              "host": platform.node(), "worker_pid": os.getpid()}
    return {"status": status, "files": files, "record": record, "error": error,
            "log_tail": log_tail}


async def stop_plan(plan: str, grace_s: float = STOP_GRACE_S) -> list[int]:
    """Stop this worker's processes of `plan` (run by the client on every worker through
    `Client.run` when the plan is cancelled): SIGTERM (a fleet stops its robots and finishes
    its logs), SIGKILL after `grace_s`; no later run of the plan starts here. Returns the pids
    it had to stop."""
    with _LOCK:
        _CANCELLED.add(plan)
        procs = list(_LIVE.get(plan, ()))
    for p in procs:
        if p.poll() is None:
            p.send_signal(signal.SIGTERM)
    deadline = time.monotonic() + grace_s
    while any(p.poll() is None for p in procs) and time.monotonic() < deadline:
        await asyncio.sleep(0.1)
    for p in procs:
        if p.poll() is None:
            p.kill()
    return [p.pid for p in procs]


# ------------------------------------------------------------------------------- software
def _package_roots() -> list[str]:
    """Where this process imports the project's packages from."""
    roots = []
    for pkg in PACKAGES:
        spec = find_spec(pkg)
        roots.append(str(Path(next(iter(spec.submodule_search_locations))).resolve())
                     if spec is not None and spec.submodule_search_locations else "missing")
    return roots


def _source_digest() -> str:
    """SHA-256 over the Python sources of the project's packages, as imported here."""
    h = hashlib.sha256()
    for pkg, root in zip(PACKAGES, _package_roots(), strict=True):
        if root == "missing":
            h.update(f"{pkg}: missing\n".encode())
            continue
        for f in sorted(Path(root).rglob("*.py")):
            h.update(f"{pkg}/{f.relative_to(root).as_posix()}\n".encode())
            h.update(f.read_bytes())
    return h.hexdigest()[:16]


def _checkout() -> str:
    """This boot of this machine and the folders the packages come from: a worker with the
    client's checkout reads the very files the client reads."""
    try:
        boot = Path("/proc/sys/kernel/random/boot_id").read_text().strip()
    except OSError:
        boot = platform.node()
    return f"{boot}:" + ",".join(_package_roots())


def installed_plugins() -> list[str]:
    """Every installed plugin: `group:name=package version` of the entry points in the
    ccl_fleet.* groups (agents/plugins.py reads these groups; listed without loading them)."""
    out = []
    eps = metadata.entry_points()
    for group in sorted(g for g in eps.groups if g.startswith(PLUGIN_GROUP_PREFIX)):
        for ep in eps.select(group=group):
            dist = f"{ep.dist.name} {ep.dist.version}" if ep.dist is not None else "?"
            out.append(f"{group}:{ep.name}={dist}")
    return sorted(out)


def software() -> dict[str, Any]:
    """What must be the same on the client and every worker for the same rows."""

    def ver(dist: str) -> str:
        try:
            return metadata.version(dist)
        except metadata.PackageNotFoundError:
            return "not installed"

    return {DIST: ver(DIST), "checkout": _checkout(), "sources": _source_digest(),
            "python": platform.python_version(),
            "torch": ver("torch"), "numpy": ver("numpy"), "eclipse-zenoh": ver("eclipse-zenoh"),
            "distributed": ver("distributed"), "plugins": installed_plugins()}


def software_differences(here: dict[str, Any], there: dict[str, Any]) -> list[str]:
    """`key 'theirs' (client: 'ours')` for each entry of `software()` that differs. A worker
    that imports the project from the client's own checkout (the same folders, on the same
    boot of the same machine) reads the same files: its sources are not compared, since a
    file saved between the two digests (a checkout being edited) would tell them apart."""
    same_files = here.get("checkout") == there.get("checkout")
    return [f"{k} {there.get(k)!r} (client: {v!r})" for k, v in here.items()
            if k != "checkout" and not (k == "sources" and same_files) and there.get(k) != v]


class SameSoftware(WorkerPlugin):
    """Registered by the client after it checked the workers present: a worker that joins
    later (a batch job that starts late) with other software closes at once, saying why, and
    never gets a run."""

    name = "ccl-fleet-same-software"

    def __init__(self, expected: dict[str, Any]) -> None:
        self.expected = expected

    def setup(self, worker: Any) -> None:
        diff = software_differences(self.expected, software())
        if diff:
            why = "other software than the client: " + "; ".join(diff)
            print(f"{worker.address}: closing: {why}", file=sys.stderr, flush=True)
            worker.loop.add_callback(worker.close, reason=why[:500], nanny=True)


def _software_and_numerics() -> tuple[dict[str, Any], dict[str, object]]:
    return software(), numeric_fingerprint()


def check_workers(client: Client, console: Console | None = None
                  ) -> dict[str, dict[str, Any]]:
    """Every worker's software against the client's; EngineError naming each worker that
    differs (and how), or that cannot import the studies. A worker whose numeric fingerprint
    (recordings.fingerprint: CPU, BLAS kernels) differs is named in a warning: its rows may
    differ from another machine's in their last digits (results.csv's `fingerprint` column
    says which machine made each row)."""
    here, numerics = _software_and_numerics()
    try:
        theirs = client.run(_software_and_numerics)
    except (ModuleNotFoundError, ImportError) as e:
        raise EngineError(f"a worker cannot import the studies ({e}): start each `dask worker` "
                          "in a checkout of the same commit with PYTHONPATH=<checkout> "
                          "(docs/ccl.md, Run it on a cluster)") from e
    bad, other = [], []
    for addr, (sw, fp) in sorted(theirs.items()):
        diff = software_differences(here, sw)
        if diff:
            bad.append(f"worker {addr}: " + "; ".join(diff))
        if fp != numerics:
            other.append(f"worker {addr} ({fingerprint_id(fp)}): "
                         + "; ".join(differences(numerics, fp)))
    if bad:
        raise EngineError("workers with other software than the client (same rows need the "
                          "same code, libraries and plugins):\n  " + "\n  ".join(bad))
    client.register_plugin(SameSoftware(here))
    if other and console is not None:
        console.print(f"[yellow]workers with another numeric fingerprint than the client's "
                      f"({fingerprint_id(numerics)}): their rows equal this machine's up to "
                      "rounding, not byte for byte:\n  " + "\n  ".join(other) + "[/yellow]")
    return {addr: sw for addr, (sw, _) in theirs.items()}


# --------------------------------------------------------------------------------- client
def write_files(dest: Path, files: dict[str, bytes], record: dict[str, Any]) -> None:
    """Write a run's files into `dest`: into a sibling folder first, renamed into place with
    the record last, so `dest` is either complete or absent. A `dest` left by an unfinished
    run is moved aside (`dest.replaced-<time>`), never deleted."""
    import json

    tmp = dest.parent / f".{dest.name}.incoming-{uuid.uuid4().hex[:8]}"
    tmp.mkdir(parents=True)
    for rel, data in files.items():
        p = (tmp / rel).resolve()
        if tmp.resolve() not in p.parents:
            shutil.rmtree(tmp)
            raise EngineError(f"{dest.name}: a returned file escapes its run folder: {rel!r}")
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_bytes(data)
    (tmp / RECORD).write_text(json.dumps(record, indent=1, sort_keys=True) + "\n")
    if dest.exists():
        dest.rename(dest.with_name(f"{dest.name}.replaced-{time.strftime('%Y%m%dT%H%M%S')}"))
    tmp.rename(dest)


def _cluster(scheduler: str | None, jobs: int) -> tuple[Client, LocalCluster | None]:
    if scheduler:
        try:
            client = Client(scheduler, timeout="20s")
        except OSError as e:
            raise EngineError(f"no Dask scheduler at {scheduler}: {e}") from e
        return client, None
    # Loopback only, an ephemeral port: the HTTP server (health, metrics) is there even
    # without the dashboard, which it serves when bokeh is installed.
    dashboard = "127.0.0.1:0"
    # Saturation 1.0: a worker holds only the run it is running, so a run waits at the
    # scheduler for the first free worker (not behind another run on a busy one) and the
    # progress bar's "running" is what runs. Memory limit 0: the fleet's memory is its
    # processes', not the worker's, and a worker must never be paused or restarted for it.
    with dask.config.set({"distributed.scheduler.worker-saturation": 1.0}):
        cluster = LocalCluster(n_workers=jobs, threads_per_worker=1, processes=True,
                               host="127.0.0.1", dashboard_address=dashboard, memory_limit=0)
    return Client(cluster), cluster


def run_plan(tasks: Iterable[Task], *, scheduler: str | None = None, jobs: int = 1,
             title: str = "plan", console: Console | None = None,
             on_outcome: Callable[[Task, Outcome], None] | None = None,
             wait_workers_s: float = 60.0) -> list[Outcome]:
    """Run every task not yet done, one per worker thread; write what each returns into its
    folder as it arrives. Returns one Outcome per task, in the plan's order (whatever order
    they finished in). Ctrl-C cancels the plan and stops its processes on every worker."""
    tasks = list(tasks)
    names = [t.name for t in tasks]
    if len(set(names)) != len(names):
        raise EngineError(f"{title}: two runs of one plan share a name")
    console = console or Console(stderr=True)
    outcomes: dict[str, Outcome] = {}
    todo = []
    for t in tasks:
        if t.is_done():
            outcomes[t.name] = Outcome(t.name, "skipped")
        else:
            todo.append(t)
    if not todo:
        console.print(f"{title}: every one of {len(tasks)} runs is already done")
        return [outcomes[n] for n in names]
    plan_id = f"{title}-{uuid.uuid4().hex[:12]}"
    client, cluster = _cluster(scheduler, max(1, jobs))
    futures: list[Future] = []
    try:
        try:
            client.wait_for_workers(1, timeout=wait_workers_s)
        except TimeoutError as e:
            raise EngineError(f"no worker joined the scheduler {scheduler} in "
                              f"{wait_workers_s:g} s") from e
        check_workers(client, console)
        workers = len(client.scheduler_info(n_workers=-1)["workers"])
        where = scheduler or (f"a local cluster of {workers} worker process"
                              + ("es" if workers != 1 else ""))
        console.print(f"{title}: {len(todo)} runs to do ({len(tasks) - len(todo)} done "
                      f"before) on {where}" + (f"; dashboard {client.dashboard_link}"
                                               if find_spec("bokeh") is not None else ""))
        by_key: dict[str, Task] = {}
        for t in todo:
            f = client.submit(execute, t.fn, t.name, plan_id, t.args, key=f"{plan_id}/{t.name}",
                              pure=False)
            by_key[f.key] = t
            futures.append(f)
        _collect(client, futures, by_key, outcomes, console, title, on_outcome)
    except KeyboardInterrupt:
        console.print(f"{title}: interrupted; cancelling the plan and stopping its runs")
        _cancel(client, plan_id, futures)
        raise
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
    return [outcomes.get(n, Outcome(n, "cancelled")) for n in names]


def run_plan_cli(tasks: Iterable[Task], *, prog: str, scheduler: str | None, jobs: int,
                 title: str, on_outcome: Callable[[Task, Outcome], None] | None = None
                 ) -> list[Outcome] | int:
    """`run_plan` for a study's command line: the outcomes, or the exit status when the plan
    did not run to its end, said on stderr under the command's name `prog`: 2 when it could
    not run (EngineError: no scheduler, no worker, a worker with other software), 130 on
    Ctrl-C (its runs stopped on every worker; the finished ones are kept)."""
    try:
        return run_plan(tasks, scheduler=scheduler, jobs=jobs, title=title,
                        on_outcome=on_outcome)
    except EngineError as e:
        print(f"{prog}: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"{prog}: interrupted; the finished runs are kept (run the same command again "
              "to go on)", file=sys.stderr)
        return 130


def _cancel(client: Client, plan_id: str, futures: list[Future]) -> None:
    try:
        client.cancel(futures, force=True)
        client.run(stop_plan, plan_id)
    except Exception as e:  # noqa: BLE001 - best effort on the way out; say what failed
        print(f"engine: could not stop every run of {plan_id}: {type(e).__name__}: {e}",
              file=sys.stderr)


def _collect(client: Client, futures: list[Future], by_key: dict[str, Task],
             outcomes: dict[str, Outcome], console: Console, title: str,
             on_outcome: Callable[[Task, Outcome], None] | None) -> None:
    counts = {"ok": 0, "failed": 0, "cancelled": 0}
    columns = (TextColumn(f"{title}"), BarColumn(), TextColumn(
        "{task.completed}/{task.total} done · {task.fields[running]} running · "
        "{task.fields[failed]} failed"), TimeElapsedColumn())
    pending = set(futures)
    alone_since: float | None = None  # since when the scheduler has had no worker
    last_look, running = 0.0, 0
    with Progress(*columns, console=console, transient=False) as bar:
        pid = bar.add_task(title, total=len(futures), running=0, failed=0)
        while pending:
            done = {f for f in pending if f.done()}
            pending -= done
            for f in done:
                t = by_key[f.key]
                o = _outcome(f, t)
                if o.status == "ok":
                    write_files(t.dest, o.files, o.record)
                    o.files = {}
                outcomes[t.name] = o
                counts[o.status] = counts.get(o.status, 0) + 1
                if o.status != "ok":
                    console.print(f"[red]{t.name}: {o.status}: {o.error}[/red]")
                if on_outcome is not None:
                    on_outcome(t, o)
            now = time.monotonic()
            if now - last_look >= 1.0:  # the scheduler, once a second
                last_look = now
                processing = client.processing()
                running = sum(len(ks) for ks in processing.values())
                if processing:
                    alone_since = None
                elif alone_since is None:
                    alone_since = now
                elif now - alone_since > NO_WORKER_WARN_S:
                    console.print(f"[yellow]{title}: no worker for {now - alone_since:.0f} s; "
                                  "the runs wait for one (Ctrl-C stops the plan)[/yellow]")
                    alone_since = now
            bar.update(pid, completed=counts["ok"] + counts["failed"] + counts["cancelled"],
                       running=min(running, len(pending)), failed=counts["failed"])
            if pending and not done:
                time.sleep(0.1)


def _outcome(f: Future, t: Task) -> Outcome:
    try:
        res = f.result()
    except KilledWorker as e:
        return Outcome(t.name, "failed", error=f"its workers died too often ({e}); not retried")
    except FutureCancelledError:
        return Outcome(t.name, "cancelled", error="cancelled")
    except Exception as e:  # noqa: BLE001 - the engine itself failed this task: report it
        return Outcome(t.name, "failed", error=f"{type(e).__name__}: {e}")
    return Outcome(t.name, res["status"], res["record"], res["error"], res["log_tail"],
                   res["files"])


def summary_lines(outcomes: list[Outcome]) -> list[str]:
    """One line per run that did not finish, with its log tail; then the counts."""
    lines = []
    for o in outcomes:
        if o.status in ("failed", "cancelled"):
            lines.append(f"{o.name}: {o.status}: {o.error}")
            lines += ["    " + x for x in o.log_tail.strip().splitlines()[-20:]]
    n = {s: sum(o.status == s for o in outcomes) for s in ("ok", "skipped", "failed",
                                                          "cancelled")}
    lines.append(", ".join(f"{v} {k}" for k, v in n.items()))
    return lines


def add_arguments(ap: Any, *, jobs_help: str = "worker processes of the embedded local "
                  "cluster (one run each at a time)") -> None:
    """The engine's options, the same in every study: --scheduler and --jobs."""
    ap.add_argument("--scheduler", metavar="tcp://HOST:PORT",
                    help="submit the runs to this running Dask scheduler (`dask scheduler` + "
                    "`dask worker`s); default: an embedded local cluster")
    ap.add_argument("--jobs", type=int, default=None, help=jobs_help)
