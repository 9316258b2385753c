"""Live checkpoint reload: a robot's policy ``run:NAME`` is the latest ``runs/NAME/policy.pt``.

In-process and fast: the run folders are written here with tiny HAMRON networks exported the way
the trainer exports them (a policy export with ``progress.global_step``); the lead's test drives a
real trainer in a child process."""

from __future__ import annotations

import os
import time
from pathlib import Path

import numpy as np
import pytest
import torch
from hamron_app.catalog import Catalog
from hamron_app.sandbox import Sandbox
from hamron_app.server import TickThread

from hamron.policy.checkpoint import load_checkpoint_policy, save_checkpoint
from hamron.policy.hamron_net import HamronNet, HamronNetConfig
from hamron.sim.scenario import Scenario

from .conftest import make_checkpoint, small_scenario


def export(run: Path, scenario: Scenario, seed: int, step: int) -> Path:
    """Write ``run/policy.pt``: a tiny network drawn with ``seed``, as a policy export of training
    step ``step`` (the keys of ``Trainer.payload(full=False)``), atomically."""
    torch.manual_seed(seed)
    cfg = HamronNetConfig.from_sim(
        scenario.sim, lidar_features=16, state_hidden=16, state_features=16, node_embed=8,
        keep_hidden=8, gru_hidden=16, head_hidden=16,
    )  # fmt: skip
    net = HamronNet(cfg)
    with torch.no_grad():  # an untrained actor head is near zero: make the two networks' actions clearly apart
        for p in net.parameters():
            p.normal_(0.0, 0.5)
    path = run / "policy.pt"
    payload = {
        "net_config": cfg.model_dump(mode="json"), "scenario": scenario.model_dump(mode="json"), "train_config": {},
        "model": net.state_dict(), "progress": {"global_step": step, "update": step // 10, "wall_time": 1.0},
    }  # fmt: skip
    save_checkpoint(path, payload)
    return path


def replace_bytes(path: Path, data: bytes) -> None:
    """Put ``data`` at ``path`` by write-then-rename, as every hamron writer does."""
    tmp = path.with_name(f".{path.name}.test.tmp")
    tmp.write_bytes(data)
    os.replace(tmp, path)


def expected_actions(path: Path, sb: Sandbox) -> np.ndarray:
    """What a fresh policy from ``path`` does on the observation the sandbox shows."""
    return load_checkpoint_policy(path, sb.sim.cfg).act(sb.obs.flat())


@pytest.fixture
def scenario() -> Scenario:
    return small_scenario(robots=2, humans=2)


@pytest.fixture
def run_dir(workspace: Path, scenario: Scenario) -> Path:
    """``runs/alpha`` holding the export of step 100 (network seed 1)."""
    d = workspace / "runs" / "alpha"
    export(d, scenario, seed=1, step=100)
    return d


@pytest.fixture
def sandbox(workspace: Path, run_dir: Path, scenario: Scenario) -> Sandbox:
    return Sandbox(scenario, catalog=Catalog(workspace), policy="run:alpha")


def collect_messages(sb: Sandbox) -> list[tuple[str, str]]:
    seen: list[tuple[str, str]] = []
    sb.on_message(lambda level, text: seen.append((level, text)))
    return seen


# ------------------------------------------------------------------------------ catalog
def test_policy_names_list_runs_with_a_readable_policy(workspace, scenario, run_dir):
    make_checkpoint(workspace / "checkpoints" / "hamron_tiny", scenario)
    (workspace / "runs" / "empty").mkdir()  # started, no checkpoint yet
    bad = workspace / "runs" / "broken"
    bad.mkdir()
    (bad / "policy.pt").write_bytes(b"not a checkpoint")
    odd = workspace / "runs" / "has space"  # not a run name: never offered
    export(odd, scenario, seed=3, step=1)
    names = Catalog(workspace).policy_names()
    assert names[:3] == ["straight", "social_force", "orca"]
    assert names.index("hamron_tiny") < names.index("run:alpha")
    assert [n for n in names if n.startswith("run:")] == ["run:alpha"]


def test_resolve_run_policies_and_refusals(workspace, run_dir):
    cat = Catalog(workspace)
    assert cat.resolve_policy("run:alpha") == ("run:alpha", str(run_dir / "policy.pt"))
    (workspace / "runs" / "empty").mkdir()
    with pytest.raises(KeyError, match="has no policy.pt yet"):
        cat.resolve_policy("run:empty")
    with pytest.raises(KeyError, match="unknown run 'nope'"):
        cat.resolve_policy("run:nope")
    for bad in ("run:../alpha", "run:", "run:a/b", "run:.."):
        with pytest.raises(KeyError, match="not a run name"):
            cat.resolve_policy(bad)


# ------------------------------------------------------------------------------ reloading
def test_episode_mode_reloads_at_the_next_episode_only(sandbox, run_dir, scenario):
    sb = sandbox
    assert sb.reload_mode == "episode"
    before = sb.actions.copy()
    np.testing.assert_allclose(before, expected_actions(run_dir / "policy.pt", sb), atol=1e-6)
    assert sb.world_state().robots[0].policy_step == 100

    export(run_dir, scenario, seed=2, step=200)
    new_actions = expected_actions(run_dir / "policy.pt", sb)
    assert not np.allclose(new_actions, before, atol=1e-3)  # the two networks act differently here
    assert sb.check_runs() is False  # loaded, waiting: the weights in use did not change
    np.testing.assert_array_equal(sb.actions, before)
    ws = sb.world_state()
    assert [r.policy_step for r in ws.robots] == [100, 100]
    (rp,) = ws.run_policies
    assert (rp.name, rp.step, rp.pending, rp.pending_step, rp.error, rp.robots) == ("run:alpha", 100, True, 200, None, [0, 1])

    # The rest of this episode runs on the old weights.
    in_use = sb.policies["run:alpha"]
    while not sb.episode_over:
        sb.step(10)
        assert sb.world_state().robots[0].policy_step == 100 and sb.policies["run:alpha"] is in_use
    sb.play()  # the next episode begins: the new weights come in
    sb.pause()
    assert sb.world_state().robots[0].policy_step == 200
    assert not sb.world_state().run_policies[0].pending
    np.testing.assert_allclose(sb.actions, expected_actions(run_dir / "policy.pt", sb), atol=1e-6)


def test_now_mode_reloads_at_once_while_paused(sandbox, run_dir, scenario):
    sb = sandbox
    frames = []
    sb.add_listener(lambda snap: frames.append(snap))
    sb.set_reload_mode("now")
    sb.step(3)  # mid-episode
    before, t = sb.actions.copy(), int(sb.state.t[0])
    assert not sb.playing
    assert sb.check_runs() is False  # nothing new
    export(run_dir, scenario, seed=2, step=200)
    n = len(frames)
    assert sb.check_runs() is True
    assert len(frames) == n + 1  # republished
    assert int(sb.state.t[0]) == t  # same state, new actions for it
    np.testing.assert_allclose(sb.actions, expected_actions(run_dir / "policy.pt", sb), atol=1e-6)
    assert not np.allclose(sb.actions, before, atol=1e-3)
    assert [r.policy_step for r in sb.world_state().robots] == [200, 200]
    assert sb.check_runs() is False  # the same version is not loaded twice


def test_switching_to_now_swaps_in_a_waiting_version(sandbox, run_dir, scenario):
    sb = sandbox
    export(run_dir, scenario, seed=2, step=200)
    sb.check_runs()
    assert sb.world_state().robots[0].policy_step == 100
    sb.set_reload_mode("now")
    assert sb.world_state().robots[0].policy_step == 200
    np.testing.assert_allclose(sb.actions, expected_actions(run_dir / "policy.pt", sb), atol=1e-6)
    with pytest.raises(ValueError, match="reload mode 'soon'"):
        sb.set_reload_mode("soon")


def test_a_corrupt_file_keeps_the_weights_and_is_reported_once_per_version(sandbox, run_dir, scenario):
    sb = sandbox
    messages = collect_messages(sb)
    sb.set_reload_mode("now")
    before = sb.actions.copy()
    good = (run_dir / "policy.pt").read_bytes()
    replace_bytes(run_dir / "policy.pt", good[: len(good) // 2])  # truncated
    for _ in range(3):
        assert sb.check_runs() is False
    assert len(messages) == 1 and messages[0][0] == "warning"
    assert "run:alpha" in messages[0][1] and "keep the weights of step 100" in messages[0][1]
    np.testing.assert_array_equal(sb.actions, before)
    (rp,) = sb.world_state().run_policies
    assert rp.step == 100 and rp.error is not None and "not a readable checkpoint" in rp.error

    replace_bytes(run_dir / "policy.pt", b"garbage")  # another bad version: said once more
    sb.check_runs()
    sb.check_runs()
    assert len(messages) == 2
    export(run_dir, scenario, seed=2, step=300)  # a good one again
    assert sb.check_runs() is True
    (rp,) = sb.world_state().run_policies
    assert (rp.step, rp.error) == (300, None)
    assert len(messages) == 2


def test_a_vanished_file_keeps_the_weights(sandbox, run_dir):
    sb = sandbox
    messages = collect_messages(sb)
    (run_dir / "policy.pt").unlink()
    sb.check_runs()
    sb.check_runs()
    assert len(messages) == 1 and "could not be loaded" in messages[0][1]
    assert sb.world_state().robots[0].policy_step == 100
    sb.step()  # still runs on the loaded weights


def test_a_temporary_file_beside_is_never_read(sandbox, run_dir):
    """The trainer writes ``.policy.pt.XXXX.tmp`` and renames it: until the rename nothing changes."""
    sb = sandbox
    messages = collect_messages(sb)
    good = (run_dir / "policy.pt").read_bytes()
    (run_dir / ".policy.pt.abcd.tmp").write_bytes(good[:100])
    assert sb.check_runs() is False
    assert messages == [] and sb.world_state().run_policies[0].pending is False
    assert Catalog(run_dir.parent.parent).policy_names().count("run:alpha") == 1


def test_only_run_policies_in_use_are_watched(sandbox, run_dir, scenario):
    sb = sandbox
    sb.set_policy(None, "orca")
    export(run_dir, scenario, seed=2, step=200)
    assert sb.check_runs() is False and sb.world_state().run_policies == []
    sb.set_policy(1, "run:alpha")  # chosen again: the newest weights at once, in any mode
    ws = sb.world_state()
    assert [r.policy_step for r in ws.robots] == [None, 200]
    assert ws.run_policies[0].robots == [1]


def test_the_tick_thread_checks_while_paused(sandbox, run_dir, scenario, monkeypatch):
    sb = sandbox
    sb.set_reload_mode("now")
    monkeypatch.setattr(TickThread, "run_check_s", 0.05)
    thread = TickThread(sb)
    thread.start()
    try:
        export(run_dir, scenario, seed=2, step=200)
        deadline = time.monotonic() + 10.0
        while sb.world_state().robots[0].policy_step != 200 and time.monotonic() < deadline:
            time.sleep(0.02)
    finally:
        thread.stop()
    assert not sb.playing
    assert sb.world_state().robots[0].policy_step == 200


# ----------------------------------------------------------------------------------- API
def test_api_sets_run_policies_refuses_bad_names_and_shows_the_step(make_client, workspace, scenario, scenario_dir):
    from hamron.sim.scenario import save_scenario

    save_scenario(scenario.model_copy(update={"name": "small"}), scenario_dir, "small")
    run = workspace / "runs" / "alpha"
    export(run, scenario, seed=1, step=100)
    (workspace / "runs" / "empty").mkdir()
    c = make_client("small")
    assert "run:alpha" in c.get("/api/policies").json()["policies"]
    for bad in ("run:../x", "run:nope", "run:empty", "run:"):
        r = c.post("/api/policy", json={"robot": "all", "policy": bad})
        assert r.status_code == 422, bad
        assert r.json()["detail"][0]["loc"] == ["body", "policy"]
    assert "has no policy.pt yet" in c.post("/api/policy", json={"robot": 0, "policy": "run:empty"}).json()["detail"][0]["msg"]

    r = c.post("/api/policy", json={"robot": 0, "policy": "run:alpha"})
    assert r.status_code == 200 and r.json()["policies"][0] == "run:alpha"
    state = c.get("/api/state").json()
    assert state["reload"] == "episode"
    assert [x["policy_step"] for x in state["robots"]] == [100, None]
    assert state["run_policies"][0] | {"modified": None} == {
        "name": "run:alpha", "path": str(run / "policy.pt"), "step": 100, "modified": None, "pending": False,
        "pending_step": None, "error": None, "robots": [0],
    }  # fmt: skip
    gui = c.app.state.gui
    assert "run:alpha" in gui.runs_md.content and "step 100" in gui.runs_md.content

    r = c.post("/api/sim/settings", json={"reload": "sometimes"})
    assert r.status_code == 422 and r.json()["detail"][0]["loc"] == ["body", "reload"]
    r = c.post("/api/sim/settings", json={"reload": "now"})
    assert r.status_code == 200 and r.json()["reload"] == "now"
    assert gui.reload.value == "at once"
    export(run, scenario, seed=2, step=200)
    c.app.state.sandbox.check_runs()  # what the tick thread does each second
    assert c.get("/api/state").json()["robots"][0]["policy_step"] == 200
    assert "step 200" in gui.runs_md.content


def test_versions_with_the_same_mtime_and_size_are_told_apart(sandbox, run_dir, scenario):
    """A coarse file-system clock can give two writes the same mtime; the rename brings a new file."""
    sb = sandbox
    sb.set_reload_mode("now")
    st = (run_dir / "policy.pt").stat()
    export(run_dir, scenario, seed=2, step=200)
    os.utime(run_dir / "policy.pt", ns=(st.st_atime_ns, st.st_mtime_ns))
    assert (run_dir / "policy.pt").stat().st_size == st.st_size  # the premise: only the file differs
    assert sb.check_runs() is True
    assert sb.world_state().robots[0].policy_step == 200
