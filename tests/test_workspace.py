"""The workspace (a user's own folders) beside the shipped, read-only package data."""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

from hamron import shipped
from hamron.sim.scenario import load_scenario
from hamron.workspace import Workspace

REPO = Path(__file__).resolve().parents[1]


def test_shipped_lists_match_the_files_the_repository_tracks():
    def tracked(pattern: str) -> set[str]:
        out = subprocess.run(["git", "ls-files", pattern], cwd=REPO, capture_output=True, text=True, check=True).stdout
        return set(out.split())

    assert {f"scenarios/{n}.json" for n in shipped.scenario_names()} == tracked("scenarios/*.json")
    # One level down only: checkpoints/table1/ (Table I's, read by hamron table1 in a checkout) is not package data.
    top_level = {f for f in tracked("checkpoints/*/policy.pt") if f.count("/") == 2}
    assert {f"checkpoints/{n}/policy.pt" for n in shipped.checkpoint_names()} == top_level


def test_default_workspace_is_the_current_folder(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    ws = Workspace.at()
    assert ws.root == tmp_path and ws.scenarios == tmp_path / "scenarios" and ws.runs == tmp_path / "runs"
    assert Workspace.at(tmp_path / "w").checkpoints == tmp_path / "w" / "checkpoints"


def test_user_items_are_listed_beside_shipped_ones_and_shipped_names_win(tmp_path):
    ws = Workspace.at(tmp_path)
    ws.scenarios.mkdir()
    shutil.copy(REPO / "scenarios/open_crossing.json", ws.scenarios / "mine.json")
    (ws.scenarios / "paper_default.json").write_text('{"name": "paper_default", "robots": {"count": 1}}')
    entries = ws.scenario_entries()
    assert [n for n, e in entries.items() if e.shipped] == sorted(shipped.scenario_names())
    assert not entries["mine"].shipped and entries["mine"].path == ws.scenarios / "mine.json"
    assert entries["paper_default"].shipped and entries["paper_default"].path.parent == shipped.scenario_dir()
    assert load_scenario("paper_default", ws.scenarios).num_robots == 3  # the user's 1-robot copy is shadowed
    assert load_scenario("mine", ws.scenarios).name == "open_crossing"

    shutil.copytree(REPO / "checkpoints/hamron_paper_default_3r", ws.checkpoints / "mine")
    (ws.checkpoints / "empty").mkdir()  # no policy.pt: not a checkpoint
    cps = ws.checkpoint_entries()
    assert {n: e.shipped for n, e in cps.items()} == {**dict.fromkeys(shipped.checkpoint_names(), True), "mine": False}


def test_a_source_checkout_as_workspace_keeps_shipped_and_user_files_apart(tmp_path, monkeypatch):
    # A source checkout: the workspace's scenarios/ is the shipped folder itself.
    folder = tmp_path / "scenarios"
    folder.mkdir()
    for name in shipped.scenario_names():
        shutil.copy(REPO / f"scenarios/{name}.json", folder)
    shutil.copy(REPO / "scenarios/doorway.json", folder / "mine.json")
    monkeypatch.setattr(shipped, "scenario_dir", lambda: folder)
    entries = Workspace.at(tmp_path).scenario_entries()
    assert len(entries) == len(shipped.scenario_names()) + 1  # each file once
    assert {n for n, e in entries.items() if not e.shipped} == {"mine"}
