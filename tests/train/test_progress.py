"""``runs/NAME/progress.json``: written atomically after every update, whatever started the run."""

from __future__ import annotations

import json

from hamron.train import progress as progress_mod
from hamron.train.ppo import Trainer
from hamron.train.progress import PROGRESS_FILE, WINDOW, read_progress

from .test_ppo import tiny_config, tiny_scenario


def test_progress_follows_every_update_and_says_how_the_run_ended(tmp_path, monkeypatch):
    written = []
    write = progress_mod.atomic_write_text
    monkeypatch.setattr(progress_mod, "atomic_write_text", lambda path, text: (written.append(json.loads(text)), write(path, text))[1])
    run = tmp_path / "run"
    t = Trainer(tiny_config(), run, scenario=tiny_scenario())
    t.train(progress=False, stop_after=2)
    assert [p["status"] for p in written] == ["running", "running", "stopped"]
    assert [p["step"] for p in written[:2]] == [t.batch_steps, 2 * t.batch_steps]
    p = read_progress(run)
    assert p.status == "stopped" and p.step == t.global_step and p.last_checkpoint_step == t.global_step
    assert p.total_steps == t.num_updates * t.batch_steps and p.update == 2 and p.num_updates == t.num_updates
    assert p.sps > 0 and p.sps_mean > 0 and p.eta_s > 0 and set(p.losses) >= {"losses/policy_loss", "losses/value_loss"}
    assert sorted(x.name for x in run.iterdir() if x.name.startswith(".")) == []  # no temporary left
    # A resumed session finishes the run and says so; the ETA is then 0.
    written.clear()
    c = Trainer.from_checkpoint(run)
    c.train(progress=False)
    assert [p["status"] for p in written] == ["running"] * (c.num_updates - 2) + ["finished"]
    p = read_progress(run)
    assert p.status == "finished" and p.step == c.global_step == p.total_steps and p.eta_s == 0


def test_rates_are_the_mean_of_the_last_updates(tmp_path):
    writer = progress_mod.ProgressWriter(tmp_path)
    for k in range(WINDOW + 5):
        writer.add_update({"charts/success_rate": float(k), "charts/collision_rate": 1.0, "charts/SPS": 100.0}, steps=10, seconds=0.5)
    p = writer.write("running", step=150, total_steps=300, update=15, num_updates=30, last_checkpoint_step=None)
    assert p.success_rate == sum(range(5, WINDOW + 5)) / WINDOW and p.collision_rate == 1.0
    assert p.sps == 100.0 and p.sps_mean == 20.0 and p.eta_s == 150 / 20.0
    assert json.loads((tmp_path / PROGRESS_FILE).read_text())["success_rate"] == p.success_rate
    empty = progress_mod.ProgressWriter(tmp_path / "none").write("failed", 0, 10, 0, 1, None)
    assert empty.success_rate is None and empty.sps is None and empty.eta_s is None


def test_a_run_that_fails_says_failed(tmp_path, monkeypatch):
    import pytest

    t = Trainer(tiny_config(), tmp_path / "run", scenario=tiny_scenario())

    def broken_save():
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(t, "save", broken_save)
    with pytest.raises(OSError):
        t.train(progress=False)
    p = read_progress(tmp_path / "run")
    assert p.status == "failed" and p.step == t.batch_steps and p.last_checkpoint_step is None


def test_history_keeps_the_whole_run_in_a_bounded_curve(tmp_path):
    writer = progress_mod.ProgressWriter(tmp_path)
    n = 3 * progress_mod.HISTORY_POINTS
    for k in range(1, n + 1):
        writer.add_update({"charts/success_rate": k / n, "charts/collision_rate": 0.5}, steps=10, seconds=0.1)
        p = writer.write("running", step=10 * k, total_steps=10 * n, update=k, num_updates=n, last_checkpoint_step=None)
    steps = [h[0] for h in p.history]
    assert len(steps) <= progress_mod.HISTORY_POINTS and steps == sorted(steps)
    assert steps[0] <= 10 * n // 10 and steps[-1] >= 10 * n - 10 * p.history_stride  # spans the run
    # A session resumed from an older checkpoint keeps the curve up to its own step, then goes on.
    resumed = progress_mod.ProgressWriter(tmp_path)
    resumed.add_update({"charts/success_rate": 0.0, "charts/collision_rate": 0.0}, steps=10, seconds=0.1)
    q = resumed.write("running", step=10 * (n // 2), total_steps=10 * n, update=n // 2, num_updates=n, last_checkpoint_step=None)
    assert max(h[0] for h in q.history) <= 10 * (n // 2) and len(q.history) >= len(p.history) // 3
