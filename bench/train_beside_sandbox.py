"""Training beside the sandbox: the sandbox's tick rate while one ``hamron train`` run works in the
background, and that run's speed against its speed alone, at a few nice levels of the trainer.

The sandbox is the real app in a child process of its own, ``bench/soak.py``'s server: 10 robots,
30 circle-crossing humans and the paper's 15 obstacles, the shipped HAMRON policy, every overlay
for every robot drawn into the viser scene, torch on one thread as in ``hamron-viz serve``; no
client is connected. The trainer is ``hamron train`` started as the sandbox's run manager starts
it: its own process group, output to ``runs/NAME/train.log`` in a temporary workspace,
``--threads 1``, the default TrainConfig (paper_default, 3 robots x 64 environments) but for a
budget that outlasts the phase, under ``nice -n N``. Its speed is the ``sps`` of each update in
``runs/NAME/progress.json`` (simulate + infer + learn; the checkpoint writes and evaluation
drawings between updates fall outside it, and show in the "wall" figure), counted from the end of
the first ``--warmup-updates`` updates (compilation, warm-up).

Phases, ``--seconds`` of measurement each; the sandbox plays at three speeds: 100x (400 ticks/s
asked, more than it can give: the figure is the achievable rate), 5x (20 ticks/s: the target
rate exactly) and 1x (1/dt = 4 ticks/s, real time):

1. the trainer alone (nice 0, the sandbox paused);
2. the sandbox alone, at each speed;
3. for each ``--nice`` level, one trainer at that level while the sandbox plays at each speed;
4. the trainer alone again: the host's speed drifts (``bench/train_bench.py``), so each ratio is
   taken against the mean of the two solo readings, and their difference is printed.

Targets (issue 12): the sandbox keeps >= 20 ticks/s and training keeps >= 70% of its solo SPS,
judged together with the sandbox asked for 20 ticks/s (5x): it must give them in its slowest 5-s
window (95% of them), and hold 1x. At 100x the sandbox takes a whole core for ticks nobody needs,
so the trainer's SPS beside it is printed but not judged. The nice level chosen is the lowest
that meets both targets (a niced trainer yields to all other work on the machine too).

The machine's load is printed with every phase: the load average before and after it, and the CPU
(in cores) that the sandbox, the trainer and everything else ("others") used meanwhile. Before
each phase everything of ours is idle for 2 s, and the script warns when others' work then
exceeds 0.5 cores, or before the first phase when the load average does (later its 1-min mean
still holds our own previous phase).

Every child stops when the script ends, Ctrl-C and SIGTERM included; the trainers' budgets are
bounded and the server has a deadline, so that even a killed script leaves nothing running long.

Run: ``python bench/train_beside_sandbox.py [--seconds 20] [--nice 0 5 10 19] [--quick] [--json OUT]``
(the full run takes about 9 minutes; ``--quick``, a smoke run, about 3-4).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import shutil
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")  # as hamron-viz serve; the trainers inherit it from the server too

import soak  # noqa: E402  (bench/soak.py, beside this script: the sandbox server process and its tick counter)

MIN_TICK_RATE = 20.0  # ticks/s: the sandbox's slowest window with a run in the background (issue 12)
MIN_SPS_RATIO = 0.70  # training's SPS beside the sandbox / alone (issue 12)
HOLD_FRACTION = 0.95  # the sandbox "holds" an asked rate when it gives at least this share of it
MAX_DRIFT = 0.10  # the two solo readings of the trainer further apart than this: a warning
MAX_SPEED = 100.0  # x real time: the most the sandbox accepts, far more ticks than it can give
TICK_WINDOW_S = 5.0  # the window of the sandbox's slowest-window rate
SETTLE_S = 3.0  # after the sandbox starts playing or changes speed, before a window opens
QUIET_S = 2.0  # everything of ours idle before a phase, to measure others' work
QUIET_CORES = 0.5  # others' load above this before a phase: the figures are not the quiet machine's
POLL_S = 0.2  # how often the trainer's progress file is read (an update takes about 1 s)
BUDGET_SPS = 20_000  # robot-steps/s the trainer's budget is sized for: ~3x its solo speed here (~6,000)
BUDGET_MARGIN_S = 120.0  # seconds of budget beyond the phase's, for a slow start
START_TIMEOUT_S = 240.0  # for the trainer's warm-up updates, and for the server to come up


@dataclass
class Update:
    """One training update as ``progress.json`` reported it."""

    update: int
    step: int
    sps: float  # robot-steps per second of this update
    updated_at: float  # s since the epoch, when it was written (after the update's checkpoint, if any)

    @property
    def started_at(self) -> float:
        return self.updated_at - (self.step / self.update) / self.sps


@dataclass
class Phase:
    """One measured window and what the machine did meanwhile."""

    label: str
    nice: int | None  # the trainer's nice level; None: no trainer
    speed: float | None  # the sandbox's playback speed (x real time); None: paused
    asked: float | None  # ticks/s that speed asks of the sandbox
    seconds: float  # wall time of the window
    tick_rate: float | None  # the sandbox's ticks/s over the window
    worst_tick_rate: float | None  # its slowest TICK_WINDOW_S window
    sps: list[float]  # the trainer's sps of each update inside the window
    wall_sps: float | None  # robot-steps per second of wall time, checkpoint writes and evaluations included
    cores: dict[str, float]  # CPU used during the window, in cores: sandbox, trainer, others, steal
    load_before: tuple[float, float]  # load average (1 min, 5 min)
    load_after: tuple[float, float]
    warnings: list[str] = field(default_factory=list)

    @property
    def sps_mean(self) -> float | None:
        return statistics.fmean(self.sps) if self.sps else None

    @property
    def sps_sd(self) -> float | None:
        return statistics.stdev(self.sps) if len(self.sps) > 1 else None


def load_average() -> tuple[float, float]:
    one, five, _ = os.getloadavg()
    return one, five


# ------------------------------------------------------------------------------ CPU accounting
def _busy(t) -> float:
    return t.user + t.nice + t.system + t.irq + t.softirq


def _process_cpu(pid: int) -> float:
    import psutil

    try:
        t = psutil.Process(pid).cpu_times()
    except psutil.Error:  # exited meanwhile: the interval counts it as 0
        return math.nan
    return t.user + t.system


class CpuMeter:
    """CPU used over an interval, in cores (CPU seconds per wall second): each of our processes
    named in ``ours`` (role -> pid), the rest of the machine ("others"), and time the hypervisor
    gave to other guests ("steal": the host itself is busy)."""

    def __init__(self, ours: dict[str, int]):
        import psutil

        self.ours = {**ours, "bench": os.getpid()}
        self.t0, self.sys0 = time.monotonic(), psutil.cpu_times()
        self.p0 = {role: _process_cpu(pid) for role, pid in self.ours.items()}

    def read(self) -> dict[str, float]:
        import psutil

        sys1, dt = psutil.cpu_times(), time.monotonic() - self.t0
        used = {role: (_process_cpu(pid) - self.p0[role]) / dt for role, pid in self.ours.items()}
        used = {role: 0.0 if math.isnan(v) else v for role, v in used.items()}
        busy = (_busy(sys1) - _busy(self.sys0)) / dt
        out = {role: used[role] for role in ("sandbox", "trainer") if role in used}
        out["others"] = max(0.0, busy - sum(used.values()))
        out["steal"] = getattr(sys1, "steal", 0.0) - getattr(self.sys0, "steal", 0.0)
        out["steal"] /= dt
        return out


# ------------------------------------------------------------------------------ the processes
def hamron_command() -> str:
    """The ``hamron`` console script of this interpreter's environment."""
    beside = Path(sys.executable).with_name("hamron")
    found = str(beside) if beside.is_file() else shutil.which("hamron")
    if found is None:
        raise SystemExit("train_beside_sandbox: no 'hamron' command beside this Python or on PATH (pip install -e .)")
    return found


class TrainerProcess:
    """``hamron train`` in its own process group, niced, its progress file read as it goes."""

    def __init__(self, workspace: Path, name: str, nice: int, steps: int):
        nice_cmd = shutil.which("nice")
        if nice_cmd is None:
            raise SystemExit("train_beside_sandbox: no 'nice' command on PATH")
        self.run_dir = workspace / "runs" / name
        self.run_dir.mkdir(parents=True)
        self.log_path = self.run_dir / "train.log"
        train = [
            hamron_command(),
            "train",
            "--run",
            str(self.run_dir),
            "--steps",
            str(steps),
            "--threads",
            "1",
            "--no-progress",
        ]
        cmd = [nice_cmd, "-n", str(nice), *train]
        # Should this script be killed outright, the trainer gets SIGTERM too (util-linux's setpriv;
        # without it the bounded budget ends it). Not preexec_fn: unsafe once this process has threads.
        if (setpriv := shutil.which("setpriv")) is not None:
            cmd = [setpriv, "--pdeathsig", "TERM", *cmd]
        with self.log_path.open("w") as log:
            # Its own session, stdin closed: a Ctrl-C at the terminal does not reach it, as for a run the sandbox starts.
            self.proc = subprocess.Popen(cmd, cwd=workspace, stdin=subprocess.DEVNULL, stdout=log, stderr=subprocess.STDOUT, start_new_session=True)  # fmt: skip
        self.nice = nice
        self.updates: dict[int, Update] = {}

    @property
    def pid(self) -> int:
        return self.proc.pid

    def poll(self) -> None:
        """Read the progress file; raise if the trainer exited (it must outlast every phase)."""
        from hamron.train.progress import read_progress

        p = read_progress(self.run_dir)  # written atomically: never half a file
        if p is not None and p.update > 0 and p.sps and p.update not in self.updates:
            self.updates[p.update] = Update(p.update, p.step, p.sps, p.updated_at)
        if self.proc.poll() is not None:
            raise RuntimeError(
                f"the trainer (nice {self.nice}) exited with status {self.proc.returncode}:\n{self.log_tail()}"
            )

    def wait_for_updates(self, n: int, timeout: float) -> None:
        deadline = time.monotonic() + timeout
        while max(self.updates, default=0) < n:
            if time.monotonic() > deadline:
                raise RuntimeError(
                    f"the trainer (nice {self.nice}) did not finish {n} updates in {timeout:.0f} s:\n{self.log_tail()}"
                )
            self.poll()
            time.sleep(POLL_S)

    def updates_between(self, t0: float, t1: float) -> list[Update]:
        """The updates that ran wholly inside [t0, t1] (s since the epoch)."""
        return [u for _, u in sorted(self.updates.items()) if u.started_at >= t0 and u.updated_at <= t1]

    def log_tail(self, lines: int = 15) -> str:
        with contextlib.suppress(OSError):
            return "\n".join(self.log_path.read_text(errors="replace").splitlines()[-lines:])
        return "(no log)"

    def stop(self) -> None:
        """SIGTERM (the trainer finishes its update, saves and exits), then SIGKILL if it lingers."""
        if self.proc.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(self.proc.pid, signal.SIGTERM)
            try:
                self.proc.wait(timeout=60)
            except subprocess.TimeoutExpired:
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(self.proc.pid, signal.SIGKILL)
                self.proc.wait(timeout=10)


class Sandbox:
    """Playback control of the sandbox server over its REST API."""

    def __init__(self, server: soak.ServerProcess, dt: float):
        import httpx

        self.server, self.dt = server, dt
        self.api = httpx.Client(base_url=f"http://127.0.0.1:{server.port}", timeout=10.0, trust_env=False)

    def play(self, speed: float) -> None:
        """Play at ``speed`` x real time, episodes looping."""
        state = self.api.post("/api/sim/settings", json={"speed": speed, "loop": True}).raise_for_status().json()
        if state["speed"] != speed:
            raise RuntimeError(f"the sandbox plays at {state['speed']:g}x, not the {speed:g}x asked")
        self.api.post("/api/sim/play").raise_for_status()

    def pause(self) -> None:
        self.api.post("/api/sim/pause").raise_for_status()

    def mark(self) -> int:
        """The index of the server's newest tick sample."""
        return len(self.server.ticks) - 1

    def rates(self, a: int, b: int) -> tuple[float | None, float | None]:
        """Ticks/s between samples ``a`` and ``b``, and the slowest TICK_WINDOW_S window in between."""
        samples = self.server.ticks
        if b <= a:
            return None, None
        # Consecutive windows of at least TICK_WINDOW_S that cover [a, b] (a shorter tail joins the last
        # one), so that the slowest is never above the whole.
        bounds = [a]
        for j in range(a + 1, b + 1):
            if samples[j][0] - samples[bounds[-1]][0] >= TICK_WINDOW_S:
                bounds.append(j)
        if bounds[-1] != b:
            if len(bounds) > 1:
                bounds.pop()  # the tail joins the last window
            bounds.append(b)
        windows = [soak.tick_rate_between(samples, i, j) for i, j in zip(bounds, bounds[1:], strict=False)]
        return soak.tick_rate_between(samples, a, b), min(windows)

    def close(self) -> None:
        self.api.close()


# ------------------------------------------------------------------------------ the phases
class Bench:
    """Runs the phases in order and keeps their figures."""

    def __init__(self, args, workspace: Path, sandbox: Sandbox, initial_load: tuple[float, float]):
        self.args, self.workspace, self.sb, self.initial_load = args, workspace, sandbox, initial_load
        # More ticks than the sandbox can give, the target rate exactly, real time.
        self.speeds = (MAX_SPEED, target_speed(sandbox.dt), 1.0)
        self.phases: list[Phase] = []
        self.trainer: TrainerProcess | None = None
        self.runs = 0

    def ours(self) -> dict[str, int]:
        roles = {"sandbox": self.sb.server.proc.pid}
        if self.trainer is not None:
            roles["trainer"] = self.trainer.pid
        return roles

    def quiet_check(self) -> list[str]:
        """Everything of ours idle for QUIET_S: is the rest of the machine quiet? (After the first
        phase the load average is no guide: its 1-min mean still holds our own work.)"""
        load = load_average()
        meter = CpuMeter(self.ours())
        time.sleep(QUIET_S)
        others = meter.read()["others"]
        print(f"  before: load average {load[0]:.2f} / {load[1]:.2f} (1 / 5 min); others used {others:.2f} cores while ours were idle", flush=True)  # fmt: skip
        warnings = []
        if not self.phases and self.initial_load[0] > QUIET_CORES:
            warnings.append(f"load average {self.initial_load[0]:.2f} before the script started anything")
        if others > QUIET_CORES:
            warnings.append(f"others used {others:.2f} cores before the phase, with ours idle")
        for w in warnings:
            print(f"  WARNING: {w}: other work shares the cores, these are not the quiet machine's figures", flush=True)
        return warnings

    def start_trainer(self, nice: int, windows: int) -> None:
        self.runs += 1
        steps = int(BUDGET_SPS * (windows * (self.args.seconds + SETTLE_S) + BUDGET_MARGIN_S))
        self.trainer = TrainerProcess(self.workspace, f"bench{self.runs}_nice{nice}", nice, steps)
        t0 = time.monotonic()
        self.trainer.wait_for_updates(self.args.warmup_updates, START_TIMEOUT_S)
        print(f"  trainer pid {self.trainer.pid} at nice {nice}: {self.args.warmup_updates} warm-up updates took {time.monotonic() - t0:.1f} s", flush=True)  # fmt: skip

    def stop_trainer(self) -> None:
        if self.trainer is not None:
            self.trainer.stop()
            self.trainer = None

    def window(self, label: str, nice: int | None, speed: float | None, warnings: list[str]) -> Phase:
        """Measure for ``--seconds`` what runs now: the trainer (if any), the sandbox at ``speed``
        (None: paused)."""
        load_before = load_average()
        meter, a, t0 = CpuMeter(self.ours()), self.sb.mark(), time.time()
        end = time.monotonic() + self.args.seconds
        while time.monotonic() < end:
            if self.trainer is not None:
                self.trainer.poll()
            if not self.sb.server.alive():
                raise RuntimeError(f"the sandbox server exited ({self.sb.server.proc.returncode})")
            time.sleep(POLL_S)
        cores, b, t1 = meter.read(), self.sb.mark(), time.time()
        updates: list[Update] = []
        if self.trainer is not None:
            self.trainer.poll()  # an update written just before t1
            updates = self.trainer.updates_between(t0, t1)
        rate, worst = self.sb.rates(a, b) if speed is not None else (None, None)
        wall = None
        if len(updates) > 1:
            wall = (updates[-1].step - updates[0].step) / (updates[-1].updated_at - updates[0].updated_at)
        phase = Phase(
            label=label, nice=nice, speed=speed, asked=None if speed is None else speed / self.sb.dt, seconds=t1 - t0,
            tick_rate=rate, worst_tick_rate=worst, sps=[u.sps for u in updates], wall_sps=wall, cores=cores,
            load_before=load_before, load_after=load_average(), warnings=list(warnings),
        )  # fmt: skip
        if cores["others"] > QUIET_CORES:
            phase.warnings.append(f"others used {cores['others']:.2f} cores during the phase")
        self.phases.append(phase)
        print(f"  {describe(phase)}", flush=True)
        return phase

    def trainer_alone(self, label: str) -> None:
        print(f"{label}: the trainer at nice 0, the sandbox paused", flush=True)
        warnings = self.quiet_check()
        self.start_trainer(0, windows=1)
        try:
            self.window(label, 0, None, warnings)
        finally:
            self.stop_trainer()

    def sandbox_alone(self) -> None:
        print(f"sandbox alone: at {', '.join(f'{s:g}x' for s in self.speeds)}", flush=True)
        warnings = self.quiet_check()
        try:
            for speed in self.speeds:
                self.sb.play(speed)
                time.sleep(SETTLE_S)
                self.window("sandbox alone", None, speed, warnings)
        finally:
            self.sb.pause()

    def together(self, nice: int) -> None:
        print(
            f"together: the trainer at nice {nice}, the sandbox at {', '.join(f'{s:g}x' for s in self.speeds)}",
            flush=True,
        )
        warnings = self.quiet_check()
        self.sb.play(self.speeds[0])  # playing while the trainer starts, as when a user presses Train
        try:
            self.start_trainer(nice, windows=len(self.speeds))
            for speed in self.speeds:
                self.sb.play(speed)
                time.sleep(SETTLE_S)
                self.window("together", nice, speed, warnings)
        finally:
            self.stop_trainer()
            self.sb.pause()


def target_speed(dt: float) -> float:
    """The playback speed that asks exactly MIN_TICK_RATE ticks/s (5x for dt = 0.25 s)."""
    return MIN_TICK_RATE * dt


# ------------------------------------------------------------------------------ the report
def _f(x: float | None, fmt: str = ".1f") -> str:
    return "-" if x is None or not math.isfinite(x) else format(x, fmt)


def name(p: Phase) -> str:
    """'trainer alone', 'sandbox alone, 100x', 'together, nice 5, 1x'."""
    parts = [p.label] + ([f"nice {p.nice}"] if p.label == "together" else []) + ([f"{p.speed:g}x"] if p.speed else [])
    return ", ".join(parts)


def describe(p: Phase) -> str:
    ticks = "" if p.asked is None else f"; sandbox {_f(p.tick_rate)} ticks/s (slowest {TICK_WINDOW_S:g} s: {_f(p.worst_tick_rate)}) of {p.asked:g} asked"  # fmt: skip
    sps = (
        "" if not p.sps else f"; trainer {_f(p.sps_mean, ',.0f')} SPS (sd {_f(p.sps_sd, ',.0f')}, {len(p.sps)} updates)"
    )
    cores = ", ".join(f"{k} {v:.2f}" for k, v in p.cores.items())
    return f"{name(p)}, {p.seconds:.1f} s{ticks}{sps}; cores: {cores}; load {p.load_before[0]:.2f} -> {p.load_after[0]:.2f}"


def solo_sps(phases: list[Phase]) -> tuple[float | None, list[float]]:
    """The trainer's solo SPS: the mean of the solo phases' means, and those means."""
    means = [p.sps_mean for p in phases if p.label.startswith("trainer alone") and p.sps_mean is not None]
    return (statistics.fmean(means) if means else None), means


def held(p: Phase | None) -> bool:
    """The sandbox gave what it was asked, in its slowest window too."""
    return p is not None and p.worst_tick_rate is not None and p.worst_tick_rate >= HOLD_FRACTION * p.asked


@dataclass
class Verdict:
    """One nice level against the targets. The targets are judged with the sandbox asked for
    MIN_TICK_RATE exactly: at 100x it takes a whole core for ticks nobody needs, and the trainer's
    share of what is left says more about the scheduler than about the sandbox."""

    nice: int
    most_ticks: float | None  # the sandbox at 100x beside the trainer: its slowest window (ticks/s)
    target_ticks: float | None  # asked MIN_TICK_RATE: its slowest window
    held_target: bool
    held_1x: bool
    ratio: dict[str, float | None]  # the trainer's SPS / solo with the sandbox at "most" (100x), "target" (5x), "1x"

    @property
    def sandbox_ok(self) -> bool:
        return self.held_target and self.held_1x

    @property
    def training_ok(self) -> bool:
        r = self.ratio.get("target")
        return r is not None and r >= MIN_SPS_RATIO


def verdicts(phases: list[Phase], solo: float | None, speeds: tuple[float, float, float]) -> list[Verdict]:
    out = []
    for nice in sorted({p.nice for p in phases if p.label == "together"}):
        at = {
            s: next((p for p in phases if p.label == "together" and p.nice == nice and p.speed == s), None)
            for s in speeds
        }
        fast, target, slow = (at[s] for s in speeds)
        ratios = {}
        for key, p in (("most", fast), ("target", target), ("1x", slow)):
            ratios[key] = p.sps_mean / solo if p is not None and p.sps_mean is not None and solo else None
        out.append(
            Verdict(
                nice, fast and fast.worst_tick_rate, target and target.worst_tick_rate, held(target), held(slow), ratios
            )
        )
    return out


def choose(vs: list[Verdict]) -> tuple[int | None, str]:
    """The nice level to use by default, and why."""
    both = [v for v in vs if v.sandbox_ok and v.training_ok]
    if both:
        v = min(both, key=lambda v: v.nice)
        return v.nice, (
            f"nice {v.nice}: the lowest level that meets both targets (the sandbox held {MIN_TICK_RATE:g} ticks/s, slowest window "
            f"{_f(v.target_ticks)}; training at {100 * v.ratio['target']:.0f}% of its solo SPS meanwhile). A niced trainer also "
            "yields to all other work on the machine, so it gets no more niceness than the sandbox needs."
        )
    trained = [v for v in vs if v.training_ok and v.target_ticks is not None]
    if trained:
        v = max(trained, key=lambda v: v.target_ticks)
        return v.nice, (
            f"nice {v.nice}: no level meets both targets; of those that keep training >= {100 * MIN_SPS_RATIO:.0f}% of its solo SPS, "
            f"it gives the sandbox the most ticks ({_f(v.target_ticks)} ticks/s in its slowest window of {MIN_TICK_RATE:g} asked)."
        )
    return (
        None,
        f"no level keeps training >= {100 * MIN_SPS_RATIO:.0f}% of its solo SPS beside the sandbox: niceness does not fix it here",
    )


def report(phases: list[Phase], speeds: tuple[float, float, float]) -> dict:
    solo, solos = solo_sps(phases)
    print(f"\n{'phase':<26} {'asked':>5} {'ticks/s':>7} {'slowest':>7} {'trainer SPS':>11} {'sd':>5} {'min-max':>13} {'n':>3} {'vs solo':>7}"
          f" {'wall SPS':>8}  {'cores: sandbox':>14} {'trainer':>7} {'others':>6} {'steal':>5}  {'load before -> after':>20}")  # fmt: skip
    for p in phases:
        span = f"{min(p.sps):,.0f}-{max(p.sps):,.0f}" if p.sps else "-"
        ratio = p.sps_mean / solo if p.sps_mean is not None and solo else None
        c = p.cores
        print(f"{name(p):<26} {_f(p.asked, 'g'):>5} {_f(p.tick_rate):>7} {_f(p.worst_tick_rate):>7} {_f(p.sps_mean, ',.0f'):>11}"
              f" {_f(p.sps_sd, ',.0f'):>5} {span:>13} {len(p.sps):>3} {_f(ratio, '.2f'):>7} {_f(p.wall_sps, ',.0f'):>8}"
              f"  {c.get('sandbox', 0.0):>14.2f} {c.get('trainer', 0.0):>7.2f} {c['others']:>6.2f} {c['steal']:>5.2f}"
              f"  {p.load_before[0]:>10.2f} -> {p.load_after[0]:<6.2f}")  # fmt: skip
    print(f"(asked: ticks/s asked of the sandbox; slowest: its slowest {TICK_WINDOW_S:g}-s window; trainer SPS: the mean of the updates' sps after "
          f"the warm-up, sd and range over them, n updates; vs solo: against {_f(solo, ',.0f')}, the mean of the solo readings; wall SPS: "
          "robot-steps per second of wall time, checkpoint writes and evaluation drawings included; cores: CPU seconds per second; "
          "load: the 1-min load average)")  # fmt: skip
    warnings = [f"WARNING ({name(p)}): {'; '.join(p.warnings)}" for p in phases if p.warnings]
    if len(solos) == 2:
        drift = solos[1] / solos[0] - 1
        print(f"the trainer alone, before / after: {solos[0]:,.0f} / {solos[1]:,.0f} SPS ({100 * drift:+.1f}%)")
        if abs(drift) > MAX_DRIFT:
            warnings.append(f"WARNING: the solo readings differ by {100 * abs(drift):.0f}%: the machine's speed changed during the run, "
                            "and the ratios are uncertain by as much")  # fmt: skip
    print("\n".join(warnings))
    if warnings:
        print(
            "WARNING: repeat when the machine is quiet (load average < 0.5, no one else's work) before choosing by these figures"
        )
    alone = {p.speed: p for p in phases if p.label == "sandbox alone"}
    fast, target, slow = (alone.get(s) for s in speeds)
    print(f"\nsandbox alone: at most {_f(fast and fast.tick_rate)} ticks/s (slowest window {_f(fast and fast.worst_tick_rate)}); "
          f"{speeds[1]:g}x ({_f(target and target.asked, 'g')} ticks/s) {'held' if held(target) else 'NOT held'}; "
          f"1x ({_f(slow and slow.asked, 'g')} ticks/s) {'held' if held(slow) else 'NOT held'}")  # fmt: skip
    vs = verdicts(phases, solo, speeds)
    print(f"targets: the sandbox holds {MIN_TICK_RATE:g} ticks/s ({speeds[1]:g}x) and 1x, in its slowest window, while training keeps "
          f">= {100 * MIN_SPS_RATIO:.0f}% of its solo SPS")  # fmt: skip
    pct = lambda r: _f(r and 100 * r, ".0f") + "%"  # noqa: E731
    for v in vs:
        print(f"nice {v.nice:>2}: sandbox at {speeds[1]:g}x {'held' if v.held_target else 'did NOT hold'} {MIN_TICK_RATE:g} "
              f"(slowest {_f(v.target_ticks)}), 1x {'held' if v.held_1x else 'NOT held'}: {'PASS' if v.sandbox_ok else 'FAIL'}; "
              f"training at {pct(v.ratio['target'])} of solo: {'PASS' if v.training_ok else 'FAIL'}   "
              f"(sandbox at {speeds[0]:g}x: {_f(v.most_ticks)} ticks/s, training {pct(v.ratio['most'])}; at 1x training {pct(v.ratio['1x'])})")  # fmt: skip
    chosen, why = choose(vs)
    print(f"choice: {why}")
    return {
        "solo_sps": solo, "solo_readings": solos, "choice": chosen, "why": why,
        "phases": [{"name": name(p), **asdict(p), "sps_mean": p.sps_mean, "sps_sd": p.sps_sd} for p in phases],
        "verdicts": [{**asdict(v), "sandbox_ok": v.sandbox_ok, "training_ok": v.training_ok} for v in vs],
    }  # fmt: skip


# ------------------------------------------------------------------------------ main
def estimate_s(args) -> float:
    """About how long the whole run takes: the server's start (~20 s), a trainer's start and
    warm-up (~15 s) and stop (~3 s), the quiet checks, the windows."""
    windows = 3 * (args.seconds + SETTLE_S)
    return 20 + 2 * (QUIET_S + 18 + args.seconds) + QUIET_S + windows + len(args.nice) * (QUIET_S + 18 + windows)


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument(
        "--seconds", type=float, default=None, help="measured seconds per phase (default 20; 8 with --quick)"
    )
    ap.add_argument(
        "--nice",
        type=int,
        nargs="+",
        default=None,
        help="the trainer's nice levels, 0-19 (default 0 5 10 19; 0 19 with --quick)",
    )
    ap.add_argument(
        "--warmup-updates", type=int, default=2, help="training updates left out of each reading (compilation, warm-up)"
    )
    ap.add_argument("--quick", action="store_true", help="a short smoke run: --seconds 8 --nice 0 19")
    ap.add_argument("--json", type=Path, default=None, help="also write the figures to this file")
    args = ap.parse_args(argv)
    if args.seconds is None:
        args.seconds = 8.0 if args.quick else 20.0
    if args.nice is None:
        args.nice = [0, 19] if args.quick else [0, 5, 10, 19]
    if not 5.0 <= args.seconds <= 600.0:
        ap.error(
            f"--seconds {args.seconds:g}: must be between 5 and 600 (a phase needs a few training updates of about 1 s)"
        )
    if bad := [n for n in args.nice if not 0 <= n <= 19]:
        ap.error(f"--nice {bad[0]}: levels must be 0-19 (a negative level needs root)")
    if args.warmup_updates < 1:
        ap.error(f"--warmup-updates {args.warmup_updates}: at least 1 (the first update compiles)")
    args.nice = sorted(set(args.nice))
    return args


def _interrupt(signum, frame):
    raise KeyboardInterrupt  # SIGTERM and SIGHUP end the script as Ctrl-C does: through the clean-up below


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    initial_load = load_average()  # before anything of ours runs
    for s in (signal.SIGTERM, signal.SIGHUP):
        signal.signal(s, _interrupt)
    started = time.monotonic()
    workspace = Path(tempfile.mkdtemp(prefix="hamron-train-beside-"))
    print(f"training beside the sandbox: {soak.SCENARIO_NAME} (10 robots, 30 humans, every overlay for every robot) beside `hamron train` "
          f"(paper_default, default TrainConfig, --threads 1) at nice {', '.join(map(str, args.nice))}; {args.seconds:g} s per phase, "
          f"about {estimate_s(args) / 60:.0f} min in all; {os.cpu_count()} CPUs; workspace {workspace}", flush=True)  # fmt: skip
    print(
        f"load average {initial_load[0]:.2f} / {initial_load[1]:.2f} (1 / 5 min) before anything of ours runs",
        flush=True,
    )
    # The server stops by itself after this long, should this script die without telling it.
    server = soak.ServerProcess(2 * estimate_s(args) + 300.0, workspace / "server.log")
    sandbox: Sandbox | None = None
    bench: Bench | None = None
    status = 1
    try:
        soak.wait_until_up(server, timeout=START_TIMEOUT_S)
        sandbox = Sandbox(server, soak.soak_scenario().sim.dt)
        sandbox.pause()
        print(f"sandbox server pid {server.proc.pid} on 127.0.0.1:{server.port}", flush=True)
        bench = Bench(args, workspace, sandbox, initial_load)
        bench.trainer_alone("trainer alone")
        bench.sandbox_alone()
        for nice in args.nice:
            bench.together(nice)
        bench.trainer_alone("trainer alone, again")
        result = report(bench.phases, bench.speeds)
        if args.json is not None:
            from hamron.files import atomic_write_text

            atomic_write_text(
                args.json, json.dumps({"seconds": args.seconds, "nice": args.nice, **result}, indent=2) + "\n"
            )
        status = 0
    except KeyboardInterrupt:
        print("\ninterrupted: stopping the trainer and the sandbox", flush=True)
        status = 130
    except RuntimeError as e:
        print(f"train_beside_sandbox: error: {e}", file=sys.stderr)
        with contextlib.suppress(OSError):
            print(
                f"server log (last lines):\n{(workspace / 'server.log').read_text(errors='replace')[-2000:]}",
                file=sys.stderr,
            )
    finally:
        previous = signal.signal(signal.SIGINT, signal.SIG_IGN)  # a second Ctrl-C must not cut the clean-up short
        try:
            if bench is not None:
                bench.stop_trainer()
            if sandbox is not None:
                sandbox.close()
            server.stop()
            shutil.rmtree(workspace, ignore_errors=True)
        finally:
            signal.signal(signal.SIGINT, previous)
    print(f"took {(time.monotonic() - started) / 60:.1f} min")
    return status


if __name__ == "__main__":
    raise SystemExit(main())
