"""``hamron train``: headless IPPO training into a run folder, resumable, recorded with Rerun."""

from __future__ import annotations

import argparse
import contextlib
import os
import re
import sys
import uuid
from pathlib import Path
from typing import get_args, get_origin

from hamron.sim.scenario import NAME_PATTERN
from hamron.train.config import CHANGEABLE_ON_RESUME, ResumeConflict, TrainConfig, resume_config
from hamron.workspace import TRAINING_FILE

_SUFFIX = {"": 1, "k": 10**3, "K": 10**3, "m": 10**6, "M": 10**6, "g": 10**9, "G": 10**9}


def parse_steps(text: str) -> int:
    """'10M' -> 10_000_000, '250k' -> 250_000, '5000' -> 5000."""
    m = re.fullmatch(r"\s*([0-9]*\.?[0-9]+)\s*([kKmMgG]?)\s*", text)
    if not m:
        raise argparse.ArgumentTypeError(f"steps {text!r}: use a number with an optional k/M/G suffix")
    return int(float(m.group(1)) * _SUFFIX[m.group(2)])


def parse_weights(text: str) -> dict[str, float]:
    """'paper_default=0.4,corridor=0.2' -> {'paper_default': 0.4, 'corridor': 0.2} (a mapping
    field's option, e.g. --scenario-mix; the values are checked by TrainConfig)."""
    out: dict[str, float] = {}
    for item in text.split(","):
        name, eq, value = item.strip().partition("=")
        name = name.strip()
        if not eq or not name:
            raise argparse.ArgumentTypeError(f"{text!r}: write NAME=WEIGHT pairs separated by commas, e.g. paper_default=0.4,corridor=0.6")
        if name in out:
            raise argparse.ArgumentTypeError(f"{text!r}: {name!r} is given twice")
        try:
            out[name] = float(value)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r}: the weight of {name!r} must be a number, not {value.strip()!r}") from None
    return out


def is_mapping(annotation) -> bool:
    """A ``dict[...]`` field (``X | None`` included)."""
    return any(get_origin(a) is dict for a in (annotation, *get_args(annotation)))


def check_run_dir(path: str) -> Path:
    """A run folder path whose parts are plain names (no '..'), so it stays where the user points."""
    p = Path(path)
    if any(part == ".." for part in p.parts) or not NAME_PATTERN.match(p.name):
        raise argparse.ArgumentTypeError(f"run {path!r}: the run name must be 1-64 letters, digits, '_' or '-', with no '..'")
    return p


def niceness(text: str) -> int:
    n = int(text)
    if not 0 <= n <= 19:
        raise argparse.ArgumentTypeError(f"nice {text!r}: use 0 (normal priority) to 19 (lowest)")
    return n


def lower_priority(n: int) -> None:
    """Nice this process by ``n``: on Linux a thread's own, so every thread running now (numpy's
    BLAS workers start at import) gets it, and the threads started later inherit it."""
    os.nice(n)
    target = os.getpriority(os.PRIO_PROCESS, 0)
    tasks = Path("/proc/self/task")
    for tid in os.listdir(tasks) if tasks.is_dir() else []:
        with contextlib.suppress(OSError):  # a thread that just ended
            os.setpriority(os.PRIO_PROCESS, int(tid), target)


def add_train_parser(sub) -> None:
    p = sub.add_parser("train", help="train HAMRON with IPPO (headless, resumable, Rerun recording)")
    p.add_argument("--run", type=check_run_dir, required=True, help="run folder, e.g. runs/NAME")
    p.add_argument(
        "--resume", action="store_true",
        help="continue the run in --run from its last checkpoint; of the training settings only"
        f" {', '.join(sorted(flag_of(f) for f in CHANGEABLE_ON_RESUME))} may change (others must repeat the saved value)",
    )  # fmt: skip
    p.add_argument("--steps", type=parse_steps, default=None, help="training budget in robot-steps (e.g. 10M)")
    p.add_argument("--rerun-connect", default=None, help="also stream to a running Rerun viewer at this gRPC URL")
    p.add_argument("--rerun-serve", action="store_true", help="serve a Rerun web viewer on 127.0.0.1 and stream to it")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument(
        "--nice", type=niceness, default=0,
        help="lower the run's CPU priority by N (0-19), so that it takes only the CPU time that other programs (the sandbox) leave",
    )  # fmt: skip
    for name, field in TrainConfig.model_fields.items():
        if name == "total_steps":
            continue
        flag = "--" + name.replace("_", "-")
        default = field.default
        help_text = f"{field.description} (default: {default})"
        if field.annotation is bool:
            p.add_argument(flag, action=argparse.BooleanOptionalAction, default=None, help=help_text)
        elif is_mapping(field.annotation):
            p.add_argument(flag, type=parse_weights, default=None, metavar="NAME=W,...", help=help_text)
        else:
            typ = next((t for t in (int, float, str) if t in (field.annotation, *get_args(field.annotation))), str)
            p.add_argument(flag, type=typ, default=None, help=help_text)
    p.set_defaults(func=cmd_train)


def flag_of(field: str) -> str:
    """The ``hamron train`` option of a TrainConfig field."""
    return "--steps" if field == "total_steps" else "--" + field.replace("_", "-")


def option_text(field: str, value: object) -> str:
    """How the option setting ``field`` to ``value`` is written: '--seed 1', '--no-anneal-lr'."""
    flag = flag_of(field)
    if isinstance(value, bool):
        return flag if value else "--no-" + flag[2:]
    if isinstance(value, dict):
        return f"{flag} " + ",".join(f"{k}={v}" for k, v in value.items())
    return f"{flag} {value}"


def cmd_train(args) -> int:
    from hamron.recording.writer import TrainRecorder
    from hamron.train.ppo import Trainer, read_training_state
    from hamron.train.workers import WorkerFailed

    run: Path = args.run
    ckpt = run / TRAINING_FILE
    if args.nice:
        lower_priority(args.nice)
    # The options the user gave (every TrainConfig option defaults to None).
    given = {k: getattr(args, k) for k in TrainConfig.model_fields if getattr(args, k, None) is not None}
    if args.steps is not None:
        given["total_steps"] = args.steps
    rec_kwargs = dict(connect=args.rerun_connect, serve_web=args.rerun_serve)
    if args.resume:
        if not ckpt.is_file():
            print(f"hamron train: error: {run} has no {TRAINING_FILE} to resume from", file=sys.stderr)
            return 2
        # Refuse a changed training setting before anything is opened or started.
        try:
            resume_config(TrainConfig.model_validate(read_training_state(run)["train_config"]), given)
        except ResumeConflict as err:
            allowed = ", ".join(sorted(flag_of(f) for f in CHANGEABLE_ON_RESUME))
            print(
                f"hamron train: error: {option_text(err.field, err.given)} differs from the run's saved value"
                f" ({option_text(err.field, err.saved)});"
                f" a resumed run keeps its training settings (it may change {allowed}, --rerun-serve,"
                f" --rerun-connect and --no-progress)",
                file=sys.stderr,
            )
            return 2
        rec_id = (run / "recording_id").read_text().strip()
        recorder = TrainRecorder(run / "train.rrd", rec_id, resume=True, **rec_kwargs)
        trainer = Trainer.from_checkpoint(run, changes=given, recorder=recorder)
        print(f"resuming {run} at step {trainer.global_step:,} (update {trainer.update}), updated in {trainer.precision}")
    else:
        if ckpt.exists():
            print(f"hamron train: error: {run} already holds a run; pass --resume or choose another --run", file=sys.stderr)
            return 2
        if "scenario" in given and "scenario_mix" in given:
            print("hamron train: error: give --scenario or --scenario-mix, not both (a mixture replaces the scenario)", file=sys.stderr)
            return 2
        cfg = TrainConfig.model_validate(given)
        run.mkdir(parents=True, exist_ok=True)
        rec_id = f"hamron-train-{uuid.uuid4().hex[:12]}"
        (run / "recording_id").write_text(rec_id + "\n")
        (run / "train_config.json").write_text(cfg.model_dump_json(indent=2) + "\n")
        recorder = TrainRecorder(run / "train.rrd", rec_id, resume=False, **rec_kwargs)
        trainer = Trainer(cfg, run, recorder=recorder)
        what = trainer.scenario.name if trainer.mix_scenarios is None else mixture_text(trainer)
        print(
            f"training {what} with {trainer.R} robots x {cfg.num_envs} envs"
            f"{f' in {cfg.workers} processes' if cfg.workers > 1 else ''}{', rollouts in a second process' if cfg.overlap else ''}"
            f" for {cfg.total_steps:,} robot-steps;"
            f" network {trainer.net.num_parameters():,} parameters, updated in {trainer.precision}; run folder {run}"
        )
    failure: Exception | None = None
    try:
        last = trainer.train(progress=not args.no_progress)
    except (OSError, WorkerFailed) as e:  # a checkpoint (or the recording) could not be written; a worker died
        failure = e
    finally:
        trainer.close()
        with contextlib.suppress(Exception) if failure else contextlib.nullcontext():  # the first error is the one to report
            recorder.close()
    if failure is not None:
        print(f"hamron train: error: {failure}; stopped at step {trainer.global_step:,}", file=sys.stderr)
        print(f"hamron train: {saved_text(trainer.saved_step, ckpt, disk_error=isinstance(failure, OSError))}", file=sys.stderr)
        return 1
    state = "stopped" if trainer.stop_requested else "finished"
    print(
        f"{state} at step {trainer.global_step:,}: success {last.get('charts/success_rate', float('nan')):.3f},"
        f" SPS {last.get('charts/SPS', float('nan')):.0f}; checkpoint {ckpt}"
    )
    return 0


def mixture_text(trainer) -> str:
    """'a mixture of paper_default (26 envs), corridor (13 envs), ...' (this process's shares)."""
    env = trainer.env
    parts = ", ".join(f"{name} ({sl.stop - sl.start} envs)" for name, sl in zip(env.names, env.slices, strict=True))
    return f"a mixture of {parts}" + (" per process" if trainer.world > 1 else "")


def saved_text(saved_step: int | None, ckpt: Path, disk_error: bool = True) -> str:
    """What a stopped run has on disk to resume from."""
    if saved_step is None:
        return f"no checkpoint was written; {ckpt} does not exist yet"
    when = " once the disk takes writes again" if disk_error else ""
    return f"the last checkpoint, {ckpt} (step {saved_step:,}), is intact: continue with --resume{when}"


def add_export_parser(sub) -> None:
    p = sub.add_parser("export", help="turn a training run into a small checkpoint folder (policy, config, summary, evaluation)")
    p.add_argument("--run", type=check_run_dir, required=True, help="the run folder (runs/NAME)")
    p.add_argument("--out", type=check_run_dir, required=True, help="the checkpoint folder to write (checkpoints/NAME)")
    p.add_argument("--episodes", type=int, default=100, help="evaluation episodes (0: skip the evaluation)")
    p.add_argument("--seed", type=int, default=0, help="evaluation seed")
    p.set_defaults(func=cmd_export)


def cmd_export(args) -> int:
    import json

    from hamron.evaluate import evaluate
    from hamron.files import atomic_write_text
    from hamron.policy.checkpoint import POLICY_FILE, load_checkpoint_policy, read_checkpoint, save_checkpoint
    from hamron.recording.reader import summarize_recording
    from hamron.sim.metrics import metrics_to_json
    from hamron.sim.scenario import Scenario

    data = read_checkpoint(args.run / TRAINING_FILE)
    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    keep = ("arch", "net_config", "scenario", "scenario_mix", "train_config", "model", "progress")  # arch: absent before there was a choice
    save_checkpoint(out / POLICY_FILE, {k: data[k] for k in keep if k in data})
    config = {k: data[k] for k in ("arch", "net_config", "scenario", "scenario_mix", "train_config", "progress") if k in data}
    atomic_write_text(out / "config.json", json.dumps(config, indent=2) + "\n")
    rrd = args.run / "train.rrd"
    if rrd.is_file():
        atomic_write_text(out / "recording_summary.json", json.dumps(summarize_recording(rrd), indent=2) + "\n")
    if args.episodes > 0:
        sc = Scenario.model_validate(data["scenario"])
        policy = load_checkpoint_policy(out, sc.sim)
        log = evaluate(policy, sc, args.episodes, seed=args.seed)
        result = {
            "command": f"hamron simulate --policy {out} --scenario {sc.name} --robots {sc.num_robots} --episodes {args.episodes} --seed {args.seed} --json",
            "scenario": sc.name, "robots": sc.num_robots, "episodes": args.episodes, "seed": args.seed,
            "robot_episodes": len(log), "metrics": metrics_to_json(log.summary()),
        }  # fmt: skip
        atomic_write_text(out / "eval.json", json.dumps(result, indent=2) + "\n")
        print(json.dumps(result["metrics"]["success"]), json.dumps(result["metrics"]["collision"]))
    print(f"wrote {out}")
    return 0
