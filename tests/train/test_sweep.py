"""`hamron sweep`: the spec and its errors, the run folders' states (new, resume, finished, busy,
conflicting), and tiny sweeps on one local Ray instance shared by the module: four runs trained,
submitted again and all skipped; a run killed with kill -9 resumed by the next submission, whose
Ray worker is then killed too and whose task Ray retries, resuming it again."""

import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from hamron.cli import build_parser, main
from hamron.policy.checkpoint import TRAINING_FILE, read_checkpoint
from hamron.train.progress import PROGRESS_FILE, read_progress
from hamron.train.sweep import LOG_FILE, SweepConflict, inspect_run, plan_sweep, ray_session, run_sweep, summary_lines
from hamron.train.sweep_spec import SweepSpec, SweepSpecError, load_sweep_spec

REPO = Path(__file__).resolve().parents[2]
UPDATE = 4 * 8  # robot-steps per update of TINY: 4 environments x 8 steps x 1 robot
TINY = {
    "scenario": "open_crossing", "robots": 1, "num_envs": 4, "rollout_steps": 8, "chunk_len": 8,
    "num_minibatches": 1, "threads": 1, "eval_every": 1000, "checkpoint_every": 4,
}  # fmt: skip
SPEC = {
    "name": "tiny",
    "base": TINY | {"total_steps": 8 * UPDATE},
    "configs": {"a": {"learning_rate": 5e-4}, "b": {"num_envs": 2}},
    "seeds": [0, 1],
}
NAMES = ["tiny_a_s0", "tiny_b_s0", "tiny_a_s1", "tiny_b_s1"]  # seed by seed


def write_spec(path: Path, spec: dict) -> Path:
    path.write_text(json.dumps(spec))
    return path


# ------------------------------------------------------------------------------ the spec
def test_spec_expands_configurations_and_seeds_into_run_folders():
    runs = SweepSpec.model_validate(
        SPEC | {"configs": SPEC["configs"] | {"c": {"num_envs": 8, "workers": 2, "threads": 2}}}
    ).runs("out")
    assert [r.name for r in runs] == ["tiny_a_s0", "tiny_b_s0", "tiny_c_s0", "tiny_a_s1", "tiny_b_s1", "tiny_c_s1"]
    assert [str(r.run_dir) for r in runs[:2]] == ["out/tiny_a_s0", "out/tiny_b_s0"]
    a0, b1, c0 = runs[0], runs[4], runs[2]
    assert (a0.config.learning_rate, a0.config.num_envs, a0.config.seed) == (5e-4, 4, 0)
    assert (b1.config.num_envs, b1.config.seed, b1.config.learning_rate) == (2, 1, 8e-4)  # the default
    assert (a0.cpus, c0.cpus) == (1, 4)  # workers x threads
    args = a0.train_args(resume=False)
    assert args[:2] == ["--run", "out/tiny_a_s0"] and "--resume" not in args and args[-1] == "--no-progress"
    assert args[args.index("--learning-rate") + 1] == "0.0005" and args[args.index("--steps") + 1] == str(8 * UPDATE)
    assert "--no-clip-vloss" in args and "--stagger-episodes" in args  # booleans spelled out either way
    assert "--target-kl" not in args  # None, its default: left out
    assert "--resume" in a0.train_args(resume=True)
    # The parsed options are the run's config again.
    parsed = build_parser().parse_args(["train", *args])
    assert all(
        getattr(parsed, k) == v for k, v in a0.config.model_dump().items() if k != "total_steps" and v is not None
    )


def test_a_mixture_configuration_becomes_the_scenario_mix_option():
    mix = {"paper_default": 0.5, "corridor": 0.25, "procedural": 0.25}
    (run,) = SweepSpec.model_validate(SPEC | {"configs": {"g": {"scenario_mix": mix, "waypoints": True}}, "seeds": [3]}).runs("out")
    args = run.train_args(resume=False)
    assert "--scenario" not in args  # the mixture replaces it
    assert args[args.index("--scenario-mix") + 1] == "paper_default=0.5,corridor=0.25,procedural=0.25"
    parsed = build_parser().parse_args(["train", *args])
    assert parsed.scenario_mix == mix and parsed.waypoints is True and parsed.scenario is None


def test_a_grid_is_crossed_with_the_configurations_and_named_from_its_values():
    spec = SweepSpec.model_validate(
        {
            "name": "g",
            "base": TINY,
            "configs": {"x": {}},
            "grid": {"learning_rate": [3e-4, 1e-3], "norm_adv": [True, False]},
            "seeds": [5],
        }
    )
    runs = spec.runs("runs")
    assert [r.name for r in runs] == [
        "g_x_learning_rate-0p0003_norm_adv-true_s5", "g_x_learning_rate-0p0003_norm_adv-false_s5",
        "g_x_learning_rate-0p001_norm_adv-true_s5", "g_x_learning_rate-0p001_norm_adv-false_s5",
    ]  # fmt: skip
    assert [(r.config.learning_rate, r.config.norm_adv) for r in runs] == [
        (3e-4, True),
        (3e-4, False),
        (1e-3, True),
        (1e-3, False),
    ]
    only_grid = SweepSpec.model_validate({"name": "g", "base": TINY, "grid": {"num_envs": [2, 4]}, "seeds": [0]})
    assert [r.name for r in only_grid.runs("runs")] == ["g_num_envs-2_s0", "g_num_envs-4_s0"]


@pytest.mark.parametrize(
    "change, message",
    [
        ({"configs": {"a": {"robotz": 1}}}, "configs.a.robotz: Extra inputs are not permitted"),
        ({"base": TINY | {"num_envs": "many"}}, "base.num_envs: Input should be a valid integer"),
        (
            {"configs": {"b": {"num_envs": 3, "workers": 2}}},
            "configs.b: workers: 2 processes cannot share num_envs = 3",
        ),
        ({"base": TINY | {"seed": 3}}, "base.seed: the seeds come from `seeds`"),
        ({"seeds": [0, 0]}, "seeds: [0, 0]: a seed is listed twice"),
        ({"seeds": []}, "seeds: List should have at least 1 item"),
        ({"name": "no spaces"}, "name: 'no spaces': use 1-64 letters"),
        ({"name": "n" * 60}, "configs.a: run '" + "n" * 60 + "_a_s0': the run name must be 1-64 letters"),
        ({"configs": {"a b": {}}}, "configs.a b: a configuration name is 1-64 letters"),
        ({"configs": {}}, "configs: give named configurations, a grid, or both"),
        (
            {"configs": {"a": {"robots": None}}},
            "configs.a.robots: null cannot be given to hamron train (its default is 3)",
        ),
        ({"grid": {"num_envs": [2]}}, "grid.num_envs: configs.b sets it too"),
        ({"grid": {"learning_rate": []}}, "grid.learning_rate: give at least one value"),
        (
            {"grid": {"workers": [3]}},
            "configs.a: workers: 3 processes cannot share num_envs = 4 environments evenly (grid point workers = 3)",
        ),
        ({"tags": ["x"]}, "tags: Extra inputs are not permitted"),
    ],
)
def test_spec_errors_name_the_file_and_the_field(tmp_path, change, message):
    path = write_spec(tmp_path / "s.json", SPEC | change)
    with pytest.raises(SweepSpecError) as err:
        load_sweep_spec(path)
    assert str(err.value).startswith(f"{path}: ") and message in str(err.value), str(err.value)


def test_spec_files_toml_and_bad_ones(tmp_path):
    toml = tmp_path / "s.toml"
    toml.write_text(
        'name = "t"\nseeds = [1]\n[base]\nscenario = "open_crossing"\ntotal_steps = 1_000\n[configs.one]\nrobots = 1\n'
    )
    (run,) = load_sweep_spec(toml).runs("runs")
    assert (run.name, run.config.total_steps, run.config.robots, run.config.scenario) == (
        "t_one_s1",
        1000,
        1,
        "open_crossing",
    )
    toml.write_text('name = "t"\nseeds = [1\n')
    with pytest.raises(SweepSpecError, match="not valid TOML"):
        load_sweep_spec(toml)
    with pytest.raises(SweepSpecError, match="a sweep spec is a .toml or .json file"):
        load_sweep_spec(write_spec(tmp_path / "s.yaml", SPEC))
    with pytest.raises(SweepSpecError, match="cannot read the sweep spec"):
        load_sweep_spec(tmp_path / "missing.toml")


def test_the_table1_spec():
    runs = load_sweep_spec(REPO / "sweeps" / "table1.toml").runs("runs")
    assert (
        len(runs) == 12 and runs[0].name == "table1_hamron_1r_s0" and str(runs[0].run_dir) == "runs/table1_hamron_1r_s0"
    )
    by_config = {r.config_name: r for r in runs}
    assert list(by_config) == ["hamron_1r", "lidar_nav_1r", "height_1r", "hamron_3r"]
    assert [by_config[n].config.arch for n in by_config] == ["hamron", "lidar_nav", "height", "hamron"]
    assert all(
        r.config.total_steps == 10_000_000 and r.config.compile == "inference" and r.config.scenario == "paper_default"
        for r in runs
    )
    h3 = by_config["hamron_3r"]
    assert (h3.config.robots, h3.config.num_envs, h3.config.workers, h3.config.snapshot_every, h3.cpus) == (
        3,
        64,
        2,
        25,
        2,
    )


# ------------------------------------------------------------------------------ the command line
def test_help_lists_the_sweep_command(capsys):
    assert "sweep" in build_parser().format_help()
    with pytest.raises(SystemExit) as done:
        main(["sweep", "--help"])
    assert done.value.code == 0
    out = capsys.readouterr().out
    assert "SPEC" in out and "--runs DIR" in out and "--address" in out and "hamron[sweep]" in out


def test_the_command_line_does_not_import_ray():
    code = (
        "import sys, hamron.cli, hamron.train.ppo, hamron.train.sweep, hamron.train.sweep_spec; hamron.cli.build_parser();"
        " print('ray' in sys.modules)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "False"


def test_without_ray_the_command_names_the_extra(tmp_path, monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "ray", None)  # import ray now fails as if it were not installed
    assert main(["sweep", str(write_spec(tmp_path / "s.json", SPEC))]) == 2
    assert "hamron sweep needs Ray, which is not installed: pip install 'hamron[sweep]'" in capsys.readouterr().err


def test_dry_run_prints_each_plan_and_command(tmp_path, monkeypatch, capsys):
    pytest.importorskip("ray")
    monkeypatch.chdir(tmp_path)
    assert main(["sweep", str(write_spec(tmp_path / "s.json", SPEC)), "--runs", "out", "--dry-run"]) == 0
    out = capsys.readouterr().out
    assert "sweep tiny: 4 runs in out/ (2 configurations x 2 seeds)" in out
    assert "tiny_b_s1  new (1 CPU)" in out and "hamron train --run out/tiny_b_s1 " in out
    assert not (tmp_path / "out").exists()


def test_a_run_being_trained_is_busy(tmp_path):
    (run,) = SweepSpec.model_validate(SPEC | {"configs": {"a": {}}, "seeds": [0]}).runs("runs")
    folder = tmp_path / run.run_dir
    folder.mkdir(parents=True)
    stand_in = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)", "--run", str(run.run_dir)])
    try:
        progress = {
            "status": "running",
            "step": 0,
            "total_steps": 1,
            "update": 0,
            "num_updates": 1,
            "sps": None,
            "sps_mean": None,
        }
        progress |= {
            "success_rate": None,
            "collision_rate": None,
            "losses": {},
            "eta_s": None,
            "last_checkpoint_step": None,
        }
        (folder / PROGRESS_FILE).write_text(json.dumps(progress | {"pid": stand_in.pid, "updated_at": time.time()}))
        plan = inspect_run(run, tmp_path)
        assert (plan.action, plan.pid) == ("busy", stand_in.pid)
        (folder / PROGRESS_FILE).write_text(json.dumps(progress | {"pid": os.getpid(), "updated_at": time.time()}))
        assert inspect_run(run, tmp_path).action == "new"  # a live process, but not one training this run
    finally:
        stand_in.kill()
        stand_in.wait()
    assert inspect_run(run, tmp_path).action == "new"  # it died (a kill -9 leaves "running" behind)


# ------------------------------------------------------------------------------ on Ray
@pytest.fixture(scope="module")
def local_ray(tmp_path_factory):
    pytest.importorskip("ray")
    home = tmp_path_factory.mktemp("home")
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("HOME", str(home))  # Ray writes its token there; the runs' Rerun settings go there too
        for var in ("XDG_CONFIG_HOME", "XDG_DATA_HOME", "XDG_CACHE_HOME"):
            mp.setenv(var, str(home / var.lower()))
        mp.setenv("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")
        with ray_session(None, num_cpus=2) as where:
            yield where


@pytest.fixture(scope="module")
def swept(local_ray, tmp_path_factory):
    """The tiny sweep, trained once: (its folder, its spec file, the lines it printed, its results)."""
    root = tmp_path_factory.mktemp("sweep")
    spec_file = write_spec(root / "tiny.json", SPEC)
    plans = plan_sweep(load_sweep_spec(spec_file).runs("runs"), root)
    assert [p.action for p in plans] == ["new"] * 4
    lines: list[str] = []
    t0 = time.monotonic()
    results = run_sweep(plans, root, poll_s=1.0, out=lines.append)
    print(f"\ntiny sweep: {time.monotonic() - t0:.1f} s on {local_ray}:", *lines, *summary_lines(results), sep="\n")
    return root, spec_file, lines, results


def test_a_local_instance_keeps_to_loopback(local_ray):
    assert local_ray.startswith("a local Ray instance on 127.0.0.1 with 2 CPUs")


def test_a_tiny_sweep_trains_every_run(swept):
    root, _, lines, results = swept
    assert [(r.name, r.outcome) for r in results] == [(n, "finished") for n in NAMES], results
    for name in NAMES:
        folder = root / "runs" / name
        assert read_checkpoint(folder / TRAINING_FILE)["progress"]["global_step"] == 8 * UPDATE
        assert read_progress(folder).status == "finished"
        log = (folder / LOG_FILE).read_text()
        assert f"hamron train --run runs/{name} " in log and "finished at step 256" in log
    assert read_checkpoint(root / "runs" / "tiny_b_s1" / TRAINING_FILE)["train_config"]["num_envs"] == 2
    assert any(": step " in line and " SPS, success " in line for line in lines)  # progress while they ran
    assert {line.split(":")[0] for line in lines if ": finished: step 256" in line} == set(NAMES)


def test_submitting_again_skips_every_finished_run(swept, monkeypatch, capsys):
    root, spec_file, _, _ = swept
    files = [root / "runs" / n / f for n in NAMES for f in (TRAINING_FILE, LOG_FILE, PROGRESS_FILE)]
    before = [f.stat().st_mtime_ns for f in files]
    monkeypatch.chdir(root)
    assert main(["sweep", str(spec_file)]) == 0
    out = capsys.readouterr().out
    assert [f.stat().st_mtime_ns for f in files] == before  # nothing was trained, logged or rewritten
    for name in NAMES:
        assert f"{name}  finished at step 256: skipped" in out  # the plan
        assert f"{name}  skipped: finished before, at step 256" in out  # the summary
    assert "on a local Ray" not in out  # nothing to train: no Ray started


def test_a_setting_that_may_not_change_on_resume_is_an_error_naming_run_and_field(swept, monkeypatch, capsys):
    root, _, _, _ = swept
    before = (root / "runs" / "tiny_a_s0" / TRAINING_FILE).stat().st_mtime_ns
    changed = SPEC | {
        "configs": {"a": {"learning_rate": 5e-4, "num_envs": 8}, "b": {"num_envs": 2}},
        "base": SPEC["base"] | {"total_steps": 10 * UPDATE},
    }
    monkeypatch.chdir(root)
    assert main(["sweep", str(write_spec(root / "changed.json", changed))]) == 2
    err = capsys.readouterr().err
    assert "2 run folders conflict with the spec; nothing was started" in err
    for name in ("tiny_a_s0", "tiny_a_s1"):
        assert f"run runs/{name}: num_envs is 8 in the spec, but the run was trained with num_envs = 4" in err
    assert "tiny_b_s0" not in err  # a longer budget is a change a resume takes
    assert (root / "runs" / "tiny_a_s0" / TRAINING_FILE).stat().st_mtime_ns == before
    # Only the settings a resume may change differ: the plan is to resume.
    plans = plan_sweep(SweepSpec.model_validate(changed | {"configs": SPEC["configs"]}).runs("runs"), root)
    assert [(p.action, p.step) for p in plans] == [("resume", 8 * UPDATE)] * 4
    (root / "runs" / "x_a_s0").mkdir()
    (root / "runs" / "x_a_s0" / TRAINING_FILE).write_text("not a checkpoint")
    with pytest.raises(SweepConflict, match="run runs/x_a_s0: .*not a readable checkpoint"):
        plan_sweep(
            SweepSpec.model_validate(SPEC | {"name": "x", "configs": {"a": {}}, "seeds": [0]}).runs("runs"), root
        )


def _pid_state(pid: int) -> str | None:
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return None


def test_a_killed_run_is_resumed_and_a_dead_worker_is_retried(local_ray, tmp_path):
    budget = 60 * UPDATE
    spec = SPEC | {
        "name": "k",
        "base": SPEC["base"] | {"total_steps": budget, "checkpoint_every": 5},
        "configs": {"a": {}},
        "seeds": [0],
    }
    (run,) = SweepSpec.model_validate(spec).runs("runs")
    folder = tmp_path / run.run_dir
    # 1. An interrupted run: hamron train with a larger budget, killed with SIGKILL after its first checkpoint.
    args = run.train_args(resume=False)
    args[args.index("--steps") + 1] = "100000"
    args[args.index("--checkpoint-every") + 1] = "1"
    first = subprocess.Popen(
        [sys.executable, "-m", "hamron.cli", "train", *args],
        cwd=tmp_path,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.STDOUT,
    )
    deadline = time.monotonic() + 120
    while not (folder / TRAINING_FILE).exists() and first.poll() is None and time.monotonic() < deadline:
        time.sleep(0.05)
    first.send_signal(signal.SIGKILL)
    first.wait()
    saved = read_checkpoint(folder / TRAINING_FILE)["progress"]["global_step"]
    assert 0 < saved < budget
    (plan,) = plan_sweep([run], tmp_path)
    assert (plan.action, plan.step) == ("resume", saved)

    # 2. The sweep resumes it; its Ray worker is killed mid-run; Ray retries the task, which resumes again.
    lines: list[str] = []
    out: dict = {}
    sweep = threading.Thread(
        target=lambda: out.setdefault("results", run_sweep([plan], tmp_path, retries=2, poll_s=1.0, out=lines.append))
    )
    sweep.start()
    trainer = None
    deadline = time.monotonic() + 120
    while trainer is None and time.monotonic() < deadline and sweep.is_alive():
        p = read_progress(folder)
        if p is not None and p.pid != first.pid and p.status == "running":
            trainer = p.pid
        time.sleep(0.05)
    assert trainer is not None, lines
    stat = Path(f"/proc/{trainer}/stat").read_text()
    worker = int(stat.rsplit(")", 1)[1].split()[1])  # the trainer's parent: the task's Ray worker
    assert "ray::" in Path(f"/proc/{worker}/cmdline").read_bytes().decode(errors="replace")
    os.kill(worker, signal.SIGKILL)
    deadline = time.monotonic() + 10
    while _pid_state(trainer) not in (None, "Z") and time.monotonic() < deadline:
        time.sleep(0.05)
    assert _pid_state(trainer) in (None, "Z")  # the training died with its worker
    sweep.join(timeout=240)
    assert not sweep.is_alive()
    (result,) = out["results"]
    assert result.outcome == "finished", (result, lines)
    assert read_checkpoint(folder / TRAINING_FILE)["progress"]["global_step"] >= budget
    log = (folder / LOG_FILE).read_text()
    assert log.count("=== hamron sweep") == 2 and log.count("resuming runs/k_a_s0 at step") == 2, log
