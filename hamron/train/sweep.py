"""``hamron sweep SPEC``: every (configuration, seed) of a spec (:mod:`hamron.train.sweep_spec`)
trained as an ordinary run folder, ``RUNS/{name}_{config}_s{seed}``, one Ray task per run.

The run folder is the only state. Before anything starts, each folder is read: no checkpoint
means a new run; a checkpoint whose step has reached the spec's budget, a finished run (skipped);
one short of it, an interrupted run (resumed with ``hamron train --resume``). A checkpoint whose
saved settings differ from the spec in a setting that a resume may not change
(:data:`~hamron.train.config.CHANGEABLE_ON_RESUME`) stops the sweep before it starts, naming
the run and the field; so does a folder whose checkpoint cannot be read. A run that a live
process is training now (its ``progress.json``) is left alone and reported busy.

Each task asks Ray for ``workers x threads`` CPUs (and a GPU for ``device = 'cuda'``), reads its
folder again (a retried task resumes what the dead one left) and runs ``hamron train`` as a child
process (:mod:`hamron.train.sweep_child`), its output appended to ``RUN/train.log``. A child
killed by a signal it did not ask for (the OOM killer, a kill -9) raises :class:`RunKilled`, and
Ray retries the task, as it does when the worker itself dies; the child of a dead worker is killed
by the kernel. The driver prints a line per running run every ``--poll`` seconds from its
``progress.json``, a line as each ends, and a summary; Ctrl-C (or SIGTERM) stops every run with a
checkpoint, as it stops ``hamron train``.

Ray is imported here only, inside functions: ``hamron --help`` and ``hamron train`` never load it.
Why tasks and not Ray Tune: docs/training.md, "Seed sweeps on Ray".
"""

from __future__ import annotations

import contextlib
import logging
import os
import shlex
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from datetime import datetime
from pathlib import Path
from typing import Literal

from pydantic import ValidationError

from hamron.train.config import CHANGEABLE_ON_RESUME, ResumeConflict, TrainConfig, resume_config
from hamron.train.progress import Progress, read_progress
from hamron.train.sweep_spec import SweepRun, describe, load_sweep_spec
from hamron.workspace import TRAINING_FILE

LOG_FILE = "train.log"  # the run's output, appended session by session (the sandbox's runs use the same)
EXTRA_HINT = "pip install 'hamron[sweep]'"
OBJECT_STORE_BYTES = 128 * 2**20  # a local instance's object store: tasks pass only small records
STOP_TIMEOUT_S = 600.0  # for a stopped run to finish its update and write its checkpoint
LOCAL_ONLY_ENV = "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"  # "0": Ray's own single-machine mode, every port on 127.0.0.1

Action = Literal["new", "resume", "finished", "busy"]
Outcome = Literal["finished", "skipped", "busy", "stopped", "not started", "failed"]


class SweepConflict(ValueError):
    """A run folder that the spec cannot resume: its settings differ, or it cannot be read."""


class RunKilled(RuntimeError):
    """The run's process was killed by a signal it did not ask for; Ray retries the task."""


@dataclass(frozen=True)
class RunPlan:
    """What a run folder holds and so what to do with it."""

    run: SweepRun
    action: Action
    step: int | None = None  # the checkpoint's step
    pid: int | None = None  # the live process training it (busy)

    def describe(self) -> str:
        res = f"{self.run.cpus} CPU{'s' if self.run.cpus > 1 else ''}" + (
            f", {self.run.gpus} GPU" if self.run.gpus else ""
        )
        if self.action == "new":
            return f"new ({res})"
        if self.action == "resume":
            return f"resume from step {self.step:,} ({res})"
        if self.action == "finished":
            return f"finished at step {self.step:,}: skipped"
        return f"busy: process {self.pid} is training it now; left alone"


@dataclass(frozen=True)
class RunResult:
    name: str
    outcome: Outcome
    detail: str = ""
    step: int | None = None
    seconds: float | None = None


# ---------------------------------------------------------------------------- run folders
def trained_now_by(run_dir: Path) -> int | None:
    """The pid of a live process training ``run_dir`` now, or None: its ``progress.json`` says
    running and names a process that lives (not a zombie) and whose command line names the run (a
    pid reused by another program is not the run). Without /proc, a live pid is taken at its word."""
    try:
        progress = read_progress(run_dir)
    except (OSError, ValueError):
        return None
    if progress is None or progress.status != "running":
        return None
    pid = progress.pid
    if not Path("/proc").is_dir():
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            return None
        except PermissionError:
            pass
        return pid
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
        command = Path(f"/proc/{pid}/cmdline").read_bytes()
    except (OSError, IndexError):
        return None
    return pid if state not in ("Z", "X") and Path(run_dir).name.encode() in command else None


def inspect_run(run: SweepRun, root: Path) -> RunPlan:
    """Read ``run``'s folder (relative paths from ``root``): new, resume, finished or busy;
    SweepConflict when its checkpoint cannot be read or was trained with other settings."""
    folder = root / run.run_dir
    busy = trained_now_by(folder)
    ckpt = folder / TRAINING_FILE
    if not ckpt.is_file():
        return RunPlan(run, "busy", pid=busy) if busy else RunPlan(run, "new")
    from hamron.policy.checkpoint import CheckpointError, read_checkpoint

    try:
        data = read_checkpoint(ckpt)
    except CheckpointError as e:
        raise SweepConflict(f"run {run.run_dir}: {e}") from None
    if "optimizer" not in data:
        raise SweepConflict(
            f"run {run.run_dir}: {TRAINING_FILE} is a policy export, not a training state; cannot resume it"
        )
    try:
        saved = TrainConfig.model_validate(data["train_config"])
    except ValidationError as e:
        raise SweepConflict(
            f"run {run.run_dir}: its saved training settings are not valid for this hamron ({describe(e)})"
        ) from None
    try:
        resume_config(saved, run.config.model_dump())
    except ResumeConflict as e:
        allowed = ", ".join(sorted(CHANGEABLE_ON_RESUME))
        raise SweepConflict(
            f"run {run.run_dir}: {e.field} is {e.given!r} in the spec, but the run was trained with {e.field} = {e.saved!r};"
            f" a resumed run keeps its training settings (only {allowed} may change): set it back in the spec,"
            f" or move the run folder away to train it anew"
        ) from None
    step = int(data["progress"]["global_step"])
    if step >= run.config.total_steps:  # every update trains the same number of steps, so the budget is spent
        return RunPlan(run, "finished", step=step)
    return RunPlan(run, "busy", step=step, pid=busy) if busy else RunPlan(run, "resume", step=step)


def plan_sweep(runs: list[SweepRun], root: Path) -> list[RunPlan]:
    """Every run's plan; SweepConflict naming every run that conflicts, before anything starts."""
    plans, conflicts = [], []
    for run in runs:
        try:
            plans.append(inspect_run(run, root))
        except SweepConflict as e:
            conflicts.append(str(e))
    if conflicts:
        head = (
            "a run folder conflicts with the spec"
            if len(conflicts) == 1
            else f"{len(conflicts)} run folders conflict with the spec"
        )
        raise SweepConflict(f"{head}; nothing was started:\n  " + "\n  ".join(conflicts))
    return plans


def _error_line(log: Path, offset: int) -> str:
    """The line that says why the run stopped: the last error line of this session's output in
    the log (from ``offset``), else its last line."""
    try:
        with open(log, "rb") as f:
            f.seek(offset)
            lines = [x.strip() for x in f.read().decode("utf-8", "replace").splitlines() if x.strip()]
    except OSError:
        return ""
    errors = [x for x in lines if "error" in x.lower()]
    return ((errors or lines or [""])[-1])[:400]


# ---------------------------------------------------------------------------- the Ray task
def train_task(run: SweepRun, root: str, omp_num_threads: str | None) -> RunResult:
    """One run, in a Ray worker: read its folder again, then ``hamron train`` it in a child
    process until it ends. ``root``: the folder the run paths are relative to (the driver's);
    ``omp_num_threads``: the driver's OMP_NUM_THREADS (Ray sets its own for a task), so the child
    sees what ``hamron train`` from the driver's shell would."""
    folder = Path(root) / run.run_dir
    try:
        plan = inspect_run(run, Path(root))
    except SweepConflict as e:
        return RunResult(run.name, "failed", str(e))
    if plan.action in ("finished", "busy"):
        return _left(plan)
    args = ["train", *run.train_args(resume=plan.action == "resume")]
    env = dict(os.environ)
    env.pop("OMP_NUM_THREADS", None)
    if omp_num_threads is not None:
        env["OMP_NUM_THREADS"] = omp_num_threads
    folder.mkdir(parents=True, exist_ok=True)
    log = folder / LOG_FILE
    t0 = time.monotonic()
    with open(log, "ab") as out:
        out.write(
            f"\n=== hamron sweep, {datetime.now():%Y-%m-%d %H:%M:%S} on {os.uname().nodename}: hamron {shlex.join(args)}\n".encode()
        )
        out.flush()
        offset = out.tell()
        cmd = [sys.executable, "-m", "hamron.train.sweep_child", str(os.getpid()), *args]
        rc, stopping = _run_child(cmd, root, env, out)
    seconds = time.monotonic() - t0
    progress = _read_or_none(folder)
    step = progress.step if progress else plan.step
    if rc < 0 and not stopping:
        raise RunKilled(f"run {run.name}: hamron train was killed by {signal.Signals(-rc).name} at step {step or 0:,}")
    if rc != 0:
        return RunResult(
            run.name, "failed", f"hamron train exited with code {rc}: {_error_line(log, offset)}", step, seconds
        )
    if progress is not None and progress.status == "finished":
        return RunResult(run.name, "finished", _result_text(progress), step, seconds)
    return RunResult(run.name, "stopped", f"at step {step or 0:,}; resumable: submit the sweep again", step, seconds)


def _run_child(cmd: list[str], cwd: str, env: dict[str, str], out) -> tuple[int, bool]:
    """Run the training child until it exits: its exit code, and whether it was stopped because
    the task was cancelled. ray.cancel raises KeyboardInterrupt in the task through Python's
    SIGINT handler, which a worker started by a driver that ignores SIGINT (a background job)
    would not have: it is set for the task's time (tasks run on the worker's main thread)."""
    main_thread = threading.current_thread() is threading.main_thread()
    previous = signal.signal(signal.SIGINT, signal.default_int_handler) if main_thread else None
    try:
        proc = subprocess.Popen(cmd, cwd=cwd, env=env, stdin=subprocess.DEVNULL, stdout=out, stderr=subprocess.STDOUT)
        try:
            while True:  # not one blocking wait: the KeyboardInterrupt arrives between bytecodes
                try:
                    return proc.wait(timeout=1.0), False
                except subprocess.TimeoutExpired:
                    pass
        except KeyboardInterrupt:  # stop it as Ctrl-C stops hamron train: a checkpoint, then exit
            proc.send_signal(signal.SIGINT)
            try:
                return proc.wait(timeout=STOP_TIMEOUT_S), True
            except subprocess.TimeoutExpired:
                proc.kill()
                return proc.wait(), True
    finally:
        if main_thread:
            signal.signal(signal.SIGINT, previous)


def _left(plan: RunPlan) -> RunResult:
    """The result of a run that the sweep leaves as it is: finished before, or busy."""
    if plan.action == "finished":
        return RunResult(plan.run.name, "skipped", f"finished before, at step {plan.step:,}", plan.step)
    return RunResult(plan.run.name, "busy", f"process {plan.pid} is training it; not started", plan.step)


def _read_or_none(folder: Path) -> Progress | None:
    try:
        return read_progress(folder)
    except (OSError, ValueError):
        return None


def _rate(x: float | None) -> str:
    return "-" if x is None else f"{x:.2f}"


def _result_text(p: Progress) -> str:
    return f"step {p.step:,}: success {_rate(p.success_rate)}, collision {_rate(p.collision_rate)}"


def progress_line(name: str, p: Progress) -> str:
    """One line of a running run's progress: step, robot-steps/s, success and collision, ETA."""
    sps = p.sps_mean if p.sps_mean is not None else p.sps
    eta = "" if p.eta_s is None else f", ETA {p.eta_s / 60:.0f} min" if p.eta_s >= 60 else f", ETA {p.eta_s:.0f} s"
    return (
        f"{name}: step {p.step:,}/{p.total_steps:,} ({100 * p.step / max(p.total_steps, 1):.0f}%),"
        f" {'-' if sps is None else f'{sps:,.0f}'} SPS, success {_rate(p.success_rate)}, collision {_rate(p.collision_rate)}{eta}"
    )


# ---------------------------------------------------------------------------- Ray
def import_ray(local: bool):
    """``ray``, or ValueError naming the extra. ``local``: a local instance will be started, so
    Ray is first told to keep to this machine (its single-machine mode binds every port to
    127.0.0.1; read when ray is first imported)."""
    if local:
        os.environ.setdefault(LOCAL_ONLY_ENV, "0")
        os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
    try:
        import ray
    except ImportError:
        raise ValueError(f"hamron sweep needs Ray, which is not installed: {EXTRA_HINT}") from None
    return ray


def available_cpus() -> int:
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1


@contextlib.contextmanager
def ray_session(address: str | None, num_cpus: int | None) -> Iterator[str]:
    """Ray for the sweep: the caller's instance if one is up already, else a local one started
    here (no dashboard, on 127.0.0.1, ``num_cpus`` or every CPU this process may use) or the
    cluster at ``address``; the one started here is shut down on leaving. Yields a description."""
    ray = import_ray(local=address is None)
    if ray.is_initialized():
        yield "the Ray instance already started in this process"
        return
    quiet = dict(log_to_driver=False, logging_level=logging.WARNING)
    if address is None:
        ray.init(
            address="local",
            num_cpus=num_cpus or available_cpus(),
            include_dashboard=False,
            object_store_memory=OBJECT_STORE_BYTES,
            **quiet,
        )
        where = f"a local Ray instance on {ray.util.get_node_ip_address()} with {int(ray.cluster_resources().get('CPU', 0))} CPUs, no dashboard"
    else:
        ray.init(address=address, **quiet)
        where = f"the Ray cluster at {address} ({int(ray.cluster_resources().get('CPU', 0))} CPUs)"
    try:
        yield where
    finally:
        ray.shutdown()


def check_resources(plans: list[RunPlan]) -> None:
    """ValueError for a run that no node of the Ray instance can ever hold (its task
    would wait for ever)."""
    import ray

    nodes = [n["Resources"] for n in ray.nodes() if n.get("Alive")]
    best_cpu = max((r.get("CPU", 0) for r in nodes), default=0)
    best_gpu = max((r.get("GPU", 0) for r in nodes), default=0)
    for p in plans:
        if p.run.cpus > best_cpu or p.run.gpus > best_gpu:
            raise ValueError(
                f"run {p.run.name} needs {p.run.cpus} CPUs (workers x threads) and {p.run.gpus} GPUs, but no Ray node has"
                f" more than {best_cpu:g} CPUs and {best_gpu:g} GPUs"
                + (" (--num-cpus sets a local instance's)" if best_gpu >= p.run.gpus else "")
            )


def run_sweep(
    plans: list[RunPlan], root: Path, *, retries: int = 2, poll_s: float = 10.0, out: Callable[[str], None] = print
) -> list[RunResult]:
    """Every run's result, in the plans' order: finished runs skipped, busy ones left alone, and
    the new and interrupted ones trained on the Ray instance this process is connected to (only
    those need Ray), with progress printed through ``out``. A KeyboardInterrupt stops the runs
    with a checkpoint and returns what each reached."""
    results: dict[str, RunResult] = {}
    for p in plans:
        if p.action in ("finished", "busy"):
            results[p.run.name] = _left(p)
    todo = [p for p in plans if p.action in ("new", "resume")]
    if todo:
        results |= _train_on_ray(todo, root, retries, poll_s, out)
    return [results[p.run.name] for p in plans]


def _train_on_ray(
    todo: list[RunPlan], root: Path, retries: int, poll_s: float, out: Callable[[str], None]
) -> dict[str, RunResult]:
    import ray

    check_resources(todo)
    task = ray.remote(train_task)
    omp = os.environ.get("OMP_NUM_THREADS")
    refs = {
        task.options(
            name=f"hamron-train-{p.run.name}", num_cpus=p.run.cpus, num_gpus=p.run.gpus,
            max_retries=retries, retry_exceptions=[RunKilled],
        ).remote(p.run, str(root), omp): p
        for p in todo
    }  # fmt: skip
    results: dict[str, RunResult] = {}
    started = time.time()
    shown: dict[str, int] = {}  # the step each run's last progress line showed
    pending = list(refs)
    next_poll = time.monotonic() + poll_s
    try:
        while pending:
            ready, pending = ray.wait(pending, num_returns=1, timeout=max(0.0, next_poll - time.monotonic()))
            for ref in ready:
                r = _collect(ray, ref, refs[ref], root, started)
                results[r.name] = r
                out(f"{r.name}: {r.outcome}" + (f": {r.detail}" if r.detail else ""))
            if time.monotonic() >= next_poll:
                next_poll = time.monotonic() + poll_s
                for ref in pending:
                    run = refs[ref].run
                    p = _read_or_none(root / run.run_dir)
                    if (
                        p is not None
                        and p.status == "running"
                        and p.updated_at >= started
                        and shown.get(run.name) != p.step
                    ):
                        shown[run.name] = p.step
                        out(progress_line(run.name, p))
    except KeyboardInterrupt:
        out(f"interrupted: stopping {len(pending)} run(s); each saves a checkpoint (submit the sweep again to resume)")
        for ref in pending:
            ray.cancel(ref)
        done, _ = ray.wait(pending, num_returns=len(pending), timeout=STOP_TIMEOUT_S + 30)
        for ref in pending:
            plan = refs[ref]
            results[plan.run.name] = (
                _collect(ray, ref, plan, root, started, cancelled=True)
                if ref in done
                else _stopped(plan, root, started)
            )
    return results


def _collect(ray, ref, plan: RunPlan, root: Path, started: float, cancelled: bool = False) -> RunResult:
    """The task's result, or what its exception says (a cancelled task: how far the run got)."""
    name = plan.run.name
    try:
        return ray.get(ref)
    except ray.exceptions.TaskCancelledError:
        return _stopped(plan, root, started)
    except ray.exceptions.RayTaskError as e:  # the task raised: a killed child, retries spent, or a bug
        cause = e.cause if getattr(e, "cause", None) is not None else e
        if cancelled:
            return _stopped(plan, root, started)
        return RunResult(name, "failed", f"{cause}; its last checkpoint is intact: submit the sweep again to resume it")
    except ray.exceptions.RayError as e:  # the worker died (more often than the retries allow), or Ray itself failed
        first = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        return RunResult(
            name,
            "failed",
            f"{type(e).__name__}: {first[:300]}; its last checkpoint is intact: submit the sweep again to resume it",
        )


def _stopped(plan: RunPlan, root: Path, started: float) -> RunResult:
    """A run stopped by an interrupt: how far it got, or that it never started."""
    p = _read_or_none(root / plan.run.run_dir)
    if p is None or p.updated_at < started:
        return RunResult(plan.run.name, "not started", "interrupted before it started")
    return RunResult(plan.run.name, "stopped", f"at step {p.step:,}; resumable: submit the sweep again", p.step)


def summary_lines(results: list[RunResult]) -> list[str]:
    width = max((len(r.name) for r in results), default=0)
    lines = []
    for r in results:
        took = "" if r.seconds is None else f" ({r.seconds / 60:.1f} min)"
        lines.append(f"  {r.name:<{width}}  {r.outcome}{': ' + r.detail if r.detail else ''}{took}")
    return lines


def exit_code(results: list[RunResult]) -> int:
    """0 when every run has finished (now or before), 1 otherwise."""
    return 0 if all(r.outcome in ("finished", "skipped") for r in results) else 1


# ---------------------------------------------------------------------------- the command
def add_sweep_parser(sub) -> None:
    p = sub.add_parser(
        "sweep",
        help="train every (configuration, seed) of a sweep spec on Ray, resumably (needs hamron[sweep])",
        description="Train every (configuration, seed) of a sweep spec (TOML or JSON: name, base, configs, grid, seeds;"
        " docs/training.md, 'Seed sweeps on Ray') as a run folder RUNS/{name}_{config}_s{seed}, one Ray task each."
        " Submitting it again skips finished runs and resumes interrupted ones. Needs Ray: " + EXTRA_HINT + ".",
    )  # fmt: skip
    p.add_argument("spec", metavar="SPEC", help="the sweep spec file (.toml or .json), e.g. sweeps/table1.toml")
    p.add_argument("--runs", default="runs", metavar="DIR", help="folder of the run folders (default: runs)")
    p.add_argument(
        "--address",
        default=None,
        help="an existing Ray cluster (e.g. auto, or HOST:PORT); default: a local instance on 127.0.0.1",
    )
    p.add_argument(
        "--num-cpus",
        type=int,
        default=None,
        help="CPUs of the local Ray instance (default: every CPU this process may use)",
    )
    p.add_argument(
        "--retries", type=int, default=2,
        help="times a run is retried (resumed from its checkpoint) after its Ray worker or its process was killed (default: 2)",
    )  # fmt: skip
    p.add_argument(
        "--poll", type=float, default=10.0, metavar="SECONDS", help="seconds between progress lines (default: 10)"
    )
    p.add_argument(
        "--dry-run",
        action="store_true",
        help="print what each run would do, and its hamron train command; start nothing",
    )
    p.set_defaults(func=cmd_sweep)


def cmd_sweep(args) -> int:
    if args.address is None and args.num_cpus is not None and args.num_cpus < 1:
        raise ValueError("--num-cpus: give at least 1")
    if args.retries < 0 or args.poll <= 0:
        raise ValueError("--retries must be 0 or more and --poll more than 0")
    import_ray(local=args.address is None)  # a missing extra is said first
    spec = load_sweep_spec(args.spec)
    root = Path.cwd()
    plans = plan_sweep(spec.runs(args.runs), root)
    print(
        f"sweep {spec.name}: {len(plans)} runs in {args.runs}/ ({len(spec.configurations())} configurations x {len(spec.seeds)} seeds)"
    )
    width = max(len(p.run.name) for p in plans)
    for p in plans:
        print(f"  {p.run.name:<{width}}  {p.describe()}")
        if args.dry_run and p.action in ("new", "resume"):
            print(f"  {'':<{width}}  hamron {shlex.join(['train', *p.run.train_args(resume=p.action == 'resume')])}")
    if args.dry_run:
        return 0
    if any(p.action in ("new", "resume") for p in plans):
        with ray_session(args.address, args.num_cpus) as where:
            print(f"on {where}", flush=True)
            previous = signal.signal(signal.SIGTERM, _interrupt)  # after ray.init, which sets its own
            try:
                results = run_sweep(
                    plans, root, retries=args.retries, poll_s=args.poll, out=lambda s: print(s, flush=True)
                )
            finally:
                signal.signal(signal.SIGTERM, previous)
    else:  # nothing to train: no Ray to start
        results = run_sweep(plans, root)
    print(f"sweep {spec.name}: summary")
    for line in summary_lines(results):
        print(line)
    return exit_code(results)


def _interrupt(signum, frame):
    raise KeyboardInterrupt
