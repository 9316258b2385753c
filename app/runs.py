"""Training runs started from the sandbox: each one a ``hamron train`` child process.

A run is the folder ``WORKSPACE/runs/NAME`` (the trainer's run folder). The sandbox starts
``python -m hamron.cli train --run runs/NAME ...`` with the workspace as its working folder, in a
session (and process group) of its own, with stdout and stderr appended to ``train.log`` and
the CPU priority lowered (``--nice``): never a thread of the server, so the scene keeps its frame
rate, and a run goes on when the sandbox stops or restarts. Beside it the sandbox writes
``run.json`` (the pid file: pid, the process's start time, the command), atomically.

A run's status is read, never remembered: the trainer's ``progress.json``
(:mod:`hamron.train.progress`, written after every update whoever started the run) says what the
run last did, and the pid file plus a liveness check say whether its process still lives. A
process that is gone while its progress still says ``running`` (killed, out of memory) is
``failed``, with the last lines of its log, and resumable when it left a checkpoint. Runs that
``hamron train`` started from a shell are listed too (their pid comes from ``progress.json``).

At most ``max_runs`` runs train at once (:class:`RunBusy` names the busy ones); a run name that
exists is refused (:class:`RunExists`) unless the run is resumed.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from pydantic import ValidationError

from hamron.files import atomic_write_text
from hamron.sim.scenario import NAME_PATTERN, Scenario, ScenarioError, check_name
from hamron.train.cli import option_text
from hamron.train.config import CHANGEABLE_ON_RESUME, TrainConfig, resume_config
from hamron.train.progress import PROGRESS_FILE, Progress, read_progress
from hamron.workspace import POLICY_FILE, TRAINING_FILE

RUN_FILE = "run.json"  # the pid file the sandbox writes beside the run
LOG_FILE = "train.log"
LIVE_SCENARIO = "scenario.json"  # runs/NAME/scenario.json: the scene being edited when the run started
LOG_TAIL_LINES = 20
DEFAULT_NICE = 10  # docs/performance.md, "Training beside the sandbox": the scene keeps 20 ticks/s, training 95% of its SPS


class RunError(Exception):
    """A run request that cannot be done; the message says why (one line)."""


class UnknownRun(RunError, KeyError):
    def __str__(self) -> str:  # KeyError would quote the message
        return str(self.args[0])


class RunExists(RunError):
    """The name is taken (the request may resume it instead)."""


class RunBusy(RunError):
    """As many runs as allowed are training."""


class RunConflict(RunError):
    """The run is not in a state that allows the request (stopping a finished run, resuming a running one)."""


@dataclass(frozen=True)
class RunStatus:
    """What the sandbox knows of one run (the ``/api/runs`` entry)."""

    name: str
    status: str  # running, stopped, finished, failed
    progress: Progress | None
    pid: int | None
    alive: bool
    launched_by_sandbox: bool
    resumable: bool  # a training checkpoint is on disk and the run is not running
    has_policy: bool  # runs/NAME/policy.pt exists: a robot can run "run:NAME"
    log_tail: list[str] | None  # the log's last lines, for a failed run
    exit_code: int | None
    config: dict | None  # train_config.json
    started_at: float | None
    stop_requested: bool


# ----------------------------------------------------------------------------- processes
def process_start_ticks(pid: int) -> int | None:
    """When process ``pid`` started (clock ticks since boot, /proc/PID/stat field 22), None when
    there is no such process or no /proc. With the pid it names one process: a pid reused later by
    another process has another start time."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    fields = stat[stat.rindex(")") + 2 :].split()  # after "pid (command) "
    if fields[0] in ("Z", "X"):  # a zombie has exited: it is only waiting for its parent
        return None
    return int(fields[19])


def process_alive(pid: int | None, start_ticks: int | None = None) -> bool:
    """Whether ``pid`` is a live process (and, given ``start_ticks``, the same one as then)."""
    if not pid or pid <= 0:
        return False
    if Path("/proc").is_dir():
        ticks = process_start_ticks(pid)
        return ticks is not None and (start_ticks is None or ticks == start_ticks)
    try:  # no /proc (macOS): existence only
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def log_tail(path: Path, lines: int = LOG_TAIL_LINES) -> list[str]:
    """The last ``lines`` lines of a log file (read from its end: a log can be large)."""
    try:
        with open(path, "rb") as f:
            f.seek(0, os.SEEK_END)
            size = f.tell()
            f.seek(max(0, size - 64 * 1024))
            text = f.read().decode("utf-8", errors="replace")
    except OSError:
        return []
    return [ln.rstrip("\r") for ln in text.splitlines()[-lines:]]


def is_run_folder(d: Path) -> bool:
    """A folder with a pid file, a progress file, a training config or a training checkpoint."""
    return d.is_dir() and any((d / m).exists() for m in (RUN_FILE, PROGRESS_FILE, TRAINING_FILE, "train_config.json"))


def _read_json(path: Path) -> dict | None:
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    return data if isinstance(data, dict) else None


# ------------------------------------------------------------------------------ requests
LIVE = "live"  # the scenario of a run request that trains the scene being edited


class RunRequestError(RunError, ValueError):
    """A run request with a bad field: ``field`` names it (as in a 422's ``loc``)."""

    def __init__(self, field: list[str | int], message: str):
        super().__init__(message)
        self.field = field


def request_config(
    catalog, scenario: str, robots: int | None, steps: int, given: dict, live_scene: Callable[[], Scenario]
) -> tuple[TrainConfig, Scenario | None]:
    """The TrainConfig of a run request (the API's and the GUI's), and the live scene to save with
    it when ``scenario`` is :data:`LIVE`. ``robots`` None: the scenario's; ``given``: other
    TrainConfig fields. :class:`RunRequestError` names the first bad field."""
    live = None
    if scenario == LIVE:
        live = live_scene()
        name, count = live.name, live.num_robots
    else:
        try:
            entry = catalog.scenario_entry(scenario)
            if entry is None:
                raise RunRequestError(["scenario"], f"unknown scenario {scenario!r}; known: {', '.join(catalog.scenario_names())}")
            count = catalog.load_scenario(entry.path).num_robots
        except ScenarioError as e:
            raise RunRequestError(["scenario"], str(e)) from None
        name = scenario
    try:
        config = TrainConfig.model_validate({"scenario": name, "robots": robots or count, "total_steps": steps} | given)
    except ValidationError as e:
        err = e.errors()[0]
        field = ["steps"] if err["loc"] == ("total_steps",) else list(err["loc"])
        raise RunRequestError(field, f"{'.'.join(map(str, field))}: {err['msg']}") from None
    return config, live


# ------------------------------------------------------------------------------ manager
class RunManager:
    """Starts, stops, resumes and reports the runs of one workspace's ``runs/`` folder.

    Args:
        runs_dir: the workspace's ``runs/``.
        root: the folder runs are started in (the workspace: scenario names resolve there).
        max_runs: how many runs may train at once.
        nice: the CPU priority runs get (``hamron train --nice``).
        viewer_url: called at each start; the gRPC URL of the live Rerun viewer to stream to, or None.
    """

    def __init__(
        self,
        runs_dir: Path,
        root: Path,
        *,
        max_runs: int = 1,
        nice: int = DEFAULT_NICE,
        viewer_url: Callable[[], str | None] | None = None,
    ):
        if max_runs < 1:
            raise ValueError(f"max_runs: at least 1, not {max_runs}")
        self.runs_dir = Path(runs_dir)
        self.root = Path(root)
        self.max_runs = int(max_runs)
        self.nice = int(nice)
        self.viewer_url = viewer_url or (lambda: None)
        self.lock = threading.Lock()  # one start/resume/stop at a time: the run count stays true
        self._children: dict[str, subprocess.Popen] = {}  # this sandbox's own children, reaped by poll()
        self._stop_requested: set[str] = set()

    # ---------------------------------------------------------------- reading
    def run_dir(self, name: str) -> Path:
        return self.runs_dir / check_name(name)

    def names(self) -> list[str]:
        """Every run folder (see :func:`is_run_folder`) with a valid name."""
        if not self.runs_dir.is_dir():
            return []
        return sorted(p.name for p in self.runs_dir.iterdir() if NAME_PATTERN.match(p.name) and is_run_folder(p))

    def exists(self, name: str) -> bool:
        d = self.run_dir(name)
        return d.is_dir() and any(d.iterdir())

    def status(self, name: str) -> RunStatus:
        d = self.run_dir(name)
        if not is_run_folder(d):
            raise UnknownRun(f"unknown run {name!r}")
        record = _read_json(d / RUN_FILE) or {}
        try:
            progress = read_progress(d)
        except (OSError, ValueError):
            progress = None
        child = self._children.get(name)
        exit_code = None
        if child is not None:
            exit_code = child.poll()  # reaps it: no zombie
            alive = exit_code is None
            pid = child.pid
        else:
            pid = record.get("pid") or (progress.pid if progress else None)
            # The pid file names its process by start time too; progress.json's pid alone may be reused.
            alive = process_alive(pid, record.get("start_ticks") if record.get("pid") == pid else None)
            if progress is not None and pid == progress.pid and not record and progress.status != "running":
                alive = False  # a shell run that said how it ended
        if alive:
            status = "running"
        elif progress is not None and progress.status != "running":
            status = progress.status
        elif progress is None and record.get("pid") is None:
            status = "stopped"  # a folder with a checkpoint and nothing else (copied in)
        else:
            status = "failed"  # the process is gone but never said how it ended
        has_ckpt = (d / TRAINING_FILE).is_file()
        return RunStatus(
            name=name, status=status, progress=progress, pid=pid, alive=alive,
            launched_by_sandbox=bool(record), resumable=has_ckpt and not alive and status != "finished",
            has_policy=(d / POLICY_FILE).is_file(), log_tail=log_tail(d / LOG_FILE) if status == "failed" else None,
            exit_code=exit_code, config=_read_json(d / "train_config.json") or record.get("config"), started_at=record.get("started_at"),
            stop_requested=alive and name in self._stop_requested,
        )  # fmt: skip

    def statuses(self) -> list[RunStatus]:
        out = []
        for n in self.names():
            try:
                out.append(self.status(n))
            except UnknownRun:  # removed meanwhile
                continue
        return out

    def running(self) -> list[str]:
        return [s.name for s in self.statuses() if s.status == "running"]

    # ---------------------------------------------------------------- changing
    def start(self, name: str, config: TrainConfig, *, live_scenario: Scenario | None = None) -> RunStatus:
        """Start a new run ``name`` training ``config``; with ``live_scenario`` the run trains that
        scene, saved as ``runs/NAME/scenario.json`` (``config.scenario`` is then replaced by it)."""
        with self.lock:
            d = self.run_dir(name)
            if self.exists(name):
                raise RunExists(f"run {name!r} exists ({d}): resume it, or choose another name")
            self._check_capacity()
            d.mkdir(parents=True, exist_ok=True)
            if live_scenario is not None:
                path = d / LIVE_SCENARIO  # keeps the scene's own name (save_scenario would rename it after the file)
                atomic_write_text(path, live_scenario.model_dump_json(indent=2, exclude_defaults=True) + "\n")
                config = config.model_copy(update={"scenario": str(path.relative_to(self.root) if path.is_relative_to(self.root) else path)})
            given = config.model_dump(exclude_defaults=True)
            args = [option_text(k, v) for k, v in given.items()]
            return self._launch(name, ["--run", str(self._run_arg(d)), *_split(args)], resume=False, config=config.model_dump())

    def resume(self, name: str, changes: dict | None = None) -> RunStatus:
        """Continue the stopped (or failed) run ``name`` from its last checkpoint; ``changes``
        may set the fields of :data:`CHANGEABLE_ON_RESUME` (ValueError for others that differ)."""
        with self.lock:
            st = self.status(name)
            if st.status == "running":
                raise RunConflict(f"run {name!r} is running (pid {st.pid}): stop it before resuming")
            if not (self.run_dir(name) / TRAINING_FILE).is_file():
                raise RunConflict(f"run {name!r} has no checkpoint to resume from ({TRAINING_FILE}): start a new run instead")
            changes = dict(changes or {})
            if changes:
                saved = TrainConfig.model_validate(st.config or {})
                resume_config(saved, changes)  # ResumeConflict (a ValueError) names the field
            self._check_capacity()
            args = [option_text(k, v) for k, v in changes.items() if k in CHANGEABLE_ON_RESUME]
            run = ["--run", str(self._run_arg(self.run_dir(name))), "--resume", *_split(args)]
            return self._launch(name, run, resume=True, config=st.config)

    def stop(self, name: str) -> RunStatus:
        """Ask run ``name`` to stop (SIGTERM to its process group: the trainer saves a checkpoint
        and exits after the update it is in)."""
        with self.lock:
            st = self.status(name)
            if st.status != "running":
                raise RunConflict(f"run {name!r} is not running (it is {st.status})")
            record = _read_json(self.run_dir(name) / RUN_FILE) or {}
            pid = st.pid
            try:
                if record.get("pid") == pid and record.get("pgid") == pid and process_alive(pid, record.get("start_ticks")):
                    os.killpg(pid, signal.SIGTERM)  # the sandbox's child leads its own group
                else:
                    os.kill(pid, signal.SIGTERM)  # a run started from a shell: the trainer only
            except ProcessLookupError:
                pass  # it ended meanwhile
            self._stop_requested.add(name)
            return self.status(name)

    def wait(self, name: str, timeout: float) -> RunStatus:
        """Wait until run ``name`` no longer runs (or ``timeout`` s); its status then."""
        deadline = time.monotonic() + timeout
        while True:
            st = self.status(name)
            if st.status != "running" or time.monotonic() > deadline:
                return st
            time.sleep(0.1)

    # ---------------------------------------------------------------- internals
    def _check_capacity(self) -> None:
        busy = self.running()
        if len(busy) >= self.max_runs:
            runs = ", ".join(busy)
            raise RunBusy(f"at most {self.max_runs} run(s) at once and {runs} {'is' if len(busy) == 1 else 'are'} training: stop it first")

    def _run_arg(self, d: Path) -> Path:
        return d.relative_to(self.root) if d.is_relative_to(self.root) else d.resolve()

    def _launch(self, name: str, args: list[str], *, resume: bool, config: dict | None) -> RunStatus:
        d = self.run_dir(name)
        cmd = [sys.executable, "-m", "hamron.cli", "train", *args, "--no-progress"]
        if self.nice:
            cmd += ["--nice", str(self.nice)]
        viewer = self.viewer_url()
        if viewer:
            cmd += ["--rerun-connect", viewer]
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        with open(d / LOG_FILE, "ab") as log:
            log.write(f"\n=== {'resumed' if resume else 'started'} by the sandbox at {time.strftime('%Y-%m-%d %H:%M:%S')}: {' '.join(cmd)}\n".encode())
            log.flush()
            proc = subprocess.Popen(cmd, cwd=self.root, env=env, stdin=subprocess.DEVNULL, stdout=log, stderr=subprocess.STDOUT, start_new_session=True)
        self._children[name] = proc
        self._stop_requested.discard(name)
        record = {"pid": proc.pid, "pgid": proc.pid, "start_ticks": process_start_ticks(proc.pid), "command": cmd, "started_at": time.time(), "config": config}
        atomic_write_text(d / RUN_FILE, json.dumps(record, indent=2) + "\n")
        return self.status(name)


def _split(options: list[str]) -> list[str]:
    """'--seed 1' -> ['--seed', '1'] (option_text writes a flag and its value as one string)."""
    out: list[str] = []
    for o in options:
        flag, _, value = o.partition(" ")
        out += [flag, value] if value else [flag]
    return out
