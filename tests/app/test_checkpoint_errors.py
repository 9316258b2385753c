"""Checkpoints the sandbox cannot load (truncated, foreign, old format, code inside): listed as
unreadable with the reason in ``/api/checkpoints`` and in the GUI, left out of the policy choice,
refused with a 4xx when asked for, and the sandbox keeps running what it ran."""

from __future__ import annotations

import os
from pathlib import Path

import torch

from hamron.policy.checkpoint import UNSAFE_FORMAT_VERSION, read_checkpoint
from tests.app.conftest import make_checkpoint, small_scenario


def break_checkpoints(checkpoint_dir: Path) -> dict[str, str]:
    """Beside hamron_tiny: a truncated copy, a foreign torch file, a format-1 export and a text
    file, each as NAME/policy.pt; returns name -> a phrase its error must hold."""
    good = (checkpoint_dir / "hamron_tiny" / "policy.pt").read_bytes()
    files = {
        "hamron_truncated": (good[: len(good) // 3], "not a readable checkpoint"),
        "hamron_text": (b"{'weights': 'somewhere else'}\n", "not a readable checkpoint"),
    }
    for name, (content, _) in files.items():
        (checkpoint_dir / name).mkdir()
        (checkpoint_dir / name / "policy.pt").write_bytes(content)
    (checkpoint_dir / "foreign").mkdir()
    torch.save({"state_dict": {"w": torch.zeros(2)}}, checkpoint_dir / "foreign" / "policy.pt")
    old = read_checkpoint(checkpoint_dir / "hamron_tiny")
    (checkpoint_dir / "hamron_old").mkdir()
    torch.save({**old, "format_version": UNSAFE_FORMAT_VERSION}, checkpoint_dir / "hamron_old" / "policy.pt")
    # The broken hamron* ones are the newest: the default choice would pick them if it did not skip them.
    for name in ("hamron_truncated", "hamron_text", "hamron_old"):
        os.utime(checkpoint_dir / name / "policy.pt", (2e9, 2e9))
    return {
        **{n: why for n, (_, why) in files.items()},
        "foreign": "not a hamron checkpoint",
        "hamron_old": "hamron checkpoint convert",
    }


def test_unreadable_checkpoints_are_listed_with_why(make_client, checkpoint_dir):
    broken = break_checkpoints(checkpoint_dir)
    c = make_client("paper_default")
    r = c.get("/api/checkpoints")
    assert r.status_code == 200
    entries = {e["name"]: e for e in r.json()}
    assert set(entries) == {"hamron_tiny", *broken}
    assert entries["hamron_tiny"]["readable"] and entries["hamron_tiny"]["error"] is None
    for name, why in broken.items():
        e = entries[name]
        assert e["readable"] is False and why in e["error"] and "\n" not in e["error"], e
    # Left out of the choice; the default policy skips them for the readable hamron_tiny.
    pol = c.get("/api/policies").json()
    assert pol["policies"] == ["straight", "social_force", "orca", "hamron_tiny"] and pol["best"] == "hamron_tiny"
    assert {rb["policy"] for rb in c.get("/api/state").json()["robots"]} == {"hamron_tiny"}
    # The GUI: not in the dropdown, and a note says which and why.
    gui = c.app.state.gui
    assert list(gui.policy.options) == ["auto", *pol["policies"]]  # auto: the automatic default
    for name, why in broken.items():
        assert f"**{name}**" in gui.checkpoint_md.content and why in gui.checkpoint_md.content


def test_asking_for_an_unreadable_checkpoint_is_a_4xx_and_the_sandbox_runs_on(make_client, checkpoint_dir):
    broken = break_checkpoints(checkpoint_dir)
    c = make_client("paper_default", policy="orca")
    c.post("/api/policy", json={"robot": 1, "policy": "hamron_tiny"})
    before = [rb["policy"] for rb in c.get("/api/state").json()["robots"]]
    assert before == ["orca", "hamron_tiny", "orca"]
    for name, why in broken.items():
        for robot in ("all", 0):
            r = c.post("/api/policy", json={"robot": robot, "policy": name})
            assert r.status_code == 422, r.text
            assert why in r.json()["detail"][0]["msg"]
    assert [rb["policy"] for rb in c.get("/api/state").json()["robots"]] == before
    r = c.post("/api/sim/step", json={"steps": 3})
    assert r.status_code == 200 and r.json()["metrics"]["t"] == 3


def test_a_checkpoint_that_breaks_while_listed_is_reported_and_recovers(make_client, checkpoint_dir):
    c = make_client("paper_default", policy="orca")
    path = checkpoint_dir / "hamron_tiny" / "policy.pt"
    good = path.read_bytes()
    path.write_bytes(good[:100])
    (entry,) = c.get("/api/checkpoints").json()
    assert not entry["readable"] and "not a readable checkpoint" in entry["error"]
    c.app.state.gui.refresh_lists()
    assert "hamron_tiny" not in c.app.state.gui.policy.options
    path.write_bytes(good)  # fixed: a new size, so it is read again
    (entry,) = c.get("/api/checkpoints").json()
    assert entry["readable"] and entry["error"] is None
    c.app.state.gui.refresh_lists()
    assert "hamron_tiny" in c.app.state.gui.policy.options and c.app.state.gui.checkpoint_md.content == ""


def test_each_file_is_read_once_per_version(make_client, checkpoint_dir, monkeypatch):
    import hamron_app.catalog as catalog

    reads = []
    real = catalog.checkpoint_problem
    monkeypatch.setattr(catalog, "checkpoint_problem", lambda p: reads.append(p) or real(p))
    c = make_client("paper_default", policy="orca")
    for _ in range(5):
        c.get("/api/checkpoints")
        c.get("/api/policies")
    assert reads.count(checkpoint_dir / "hamron_tiny" / "policy.pt") == 1
    make_checkpoint(checkpoint_dir / "hamron_tiny", small_scenario(robots=2))  # rewritten: read again
    c.get("/api/checkpoints")
    assert reads.count(checkpoint_dir / "hamron_tiny" / "policy.pt") == 2
