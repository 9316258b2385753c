"""hamron as a user gets it: the wheel, installed without the source tree, run from elsewhere.

The wheel is built from a copy of the source (no network, no build isolation), installed with
``--no-deps`` into a temporary target folder, and used from another working directory with only
that folder on ``PYTHONPATH``: the shipped scenarios, checkpoints and landing page must come
from the installed package data.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from hamron import shipped

REPO = Path(__file__).resolve().parents[1]
IGNORE = shutil.ignore_patterns(".git", "runs", "build", "dist", "recordings", "test-artifacts", "__pycache__", "*.egg-info", ".*cache")


@pytest.fixture(scope="module")
def installed(tmp_path_factory) -> Path:
    """The target folder the wheel was installed into."""
    tmp = tmp_path_factory.mktemp("wheel")
    src, dist, target = tmp / "src", tmp / "dist", tmp / "target"
    shutil.copytree(REPO, src, ignore=IGNORE)
    pip = [sys.executable, "-m", "pip", "--disable-pip-version-check", "--no-input"]
    build = subprocess.run([*pip, "wheel", "--no-deps", "--no-build-isolation", "--no-index", "-w", str(dist), str(src)], capture_output=True, text=True)
    assert build.returncode == 0, build.stdout[-3000:] + build.stderr[-3000:]
    (wheel,) = dist.glob("hamron-*.whl")
    inst = subprocess.run([*pip, "install", "--no-deps", "--no-index", "--no-compile", "--target", str(target), str(wheel)], capture_output=True, text=True)
    assert inst.returncode == 0, inst.stdout[-3000:] + inst.stderr[-3000:]
    return target


SIMULATE = (
    "-m", "hamron.cli", "simulate", "--scenario", "paper_default",
    "--policy", "hamron_paper_default_3r", "--robots", "3", "--episodes", "2", "--seed", "0", "--json",
)  # fmt: skip


def run_installed(target: Path, cwd: Path, *args: str, timeout: float = 600) -> subprocess.CompletedProcess:
    env = os.environ | {"PYTHONPATH": str(target), "OMP_WAIT_POLICY": "PASSIVE"}
    return subprocess.run([sys.executable, *args], cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout)


def test_wheel_holds_every_module_and_the_shipped_data(installed):
    def modules(root: Path, pkg: Path) -> set[str]:
        return {str(p.relative_to(root)) for p in pkg.rglob("*.py") if "__pycache__" not in p.parts}

    assert modules(installed / "hamron", installed / "hamron") >= modules(REPO / "hamron", REPO / "hamron")
    assert modules(installed / "hamron_app", installed / "hamron_app") >= modules(REPO / "app", REPO / "app")
    from hamron import shipped

    for name in shipped.scenario_names():
        assert (installed / "hamron/shipped/scenarios" / f"{name}.json").is_file(), name
    for name in shipped.checkpoint_names():
        for f in ("policy.pt", "config.json", "eval.json"):
            assert (installed / "hamron/shipped/checkpoints" / name / f).is_file(), (name, f)
    assert (installed / "hamron_app/static/index.html").is_file()


def test_installed_cli_finds_shipped_scenario_and_checkpoint_by_name(installed, tmp_path):
    where = run_installed(installed, tmp_path, "-c", "import hamron, hamron.shipped as s; print(hamron.__file__); print(s.scenario_dir())")
    assert where.returncode == 0, where.stderr
    assert all(line.startswith(str(installed)) for line in where.stdout.split()), where.stdout  # not the source tree
    r = run_installed(installed, tmp_path, *SIMULATE)
    assert r.returncode == 0, r.stderr[-3000:]
    out = json.loads(r.stdout)
    assert out["scenario"] == "paper_default" and out["robots"] == 3 and out["robot_episodes"] == 6
    # The installed package computes what the source tree computes, to the last digit: the same
    # command in a fresh process of the source tree (same thread defaults; a test process may
    # have changed torch's thread count, which changes the rounding).
    src = subprocess.run([sys.executable, *SIMULATE], cwd=tmp_path, capture_output=True, text=True, timeout=600,
                         env={k: v for k, v in os.environ.items() if k != "PYTHONPATH"} | {"OMP_WAIT_POLICY": "PASSIVE"})
    assert src.returncode == 0, src.stderr[-3000:]
    assert out["metrics"] == json.loads(src.stdout)["metrics"]
    # The user's own scenario in the workspace (here the working directory) is found by name too,
    # and an unknown name lists what is known.
    (tmp_path / "scenarios").mkdir()
    shutil.copy(REPO / "scenarios/open_crossing.json", tmp_path / "scenarios/mine.json")
    ok = run_installed(installed, tmp_path, "-m", "hamron.cli", "scenario", "validate", "mine")
    assert ok.returncode == 0 and "valid" in ok.stdout, ok.stderr
    bad = run_installed(installed, tmp_path, "-m", "hamron.cli", "simulate", "--scenario", "nope", "--episodes", "1")
    assert bad.returncode == 2 and "paper_default" in bad.stderr and "mine" in bad.stderr
    assert not any(p.suffix == ".json" and p.stem == "mine" for p in (installed / "hamron/shipped/scenarios").iterdir())


SANDBOX = """
import json
from fastapi.testclient import TestClient
import hamron_app
from hamron.ports import free_port
from hamron_app.server import create_app

app = create_app(viser_port=free_port(), tick=False)  # defaults: paper_default, the best checkpoint
with TestClient(app) as c:
    page = c.get("/")
    cks = c.get("/api/checkpoints").json()
    stepped = c.post("/api/sim/step", json={"steps": 3}).json()
    body = c.get("/api/scenarios/doorway").json()
    body["name"] = "my_door"
    saved = c.put("/api/scenarios/my_door", json=body)
    refused = c.delete("/api/scenarios/doorway")
    print(json.dumps({
        "module": hamron_app.__file__, "page": page.status_code, "html": "hamron sandbox" in page.text,
        "checkpoints": {k["name"]: k["shipped"] for k in cks},
        "policies": sorted({r["policy"] for r in stepped["robots"]}), "t": stepped["metrics"]["t"],
        "saved": saved.status_code, "saved_path": saved.json().get("path"), "refused": refused.status_code,
    }))
"""


def test_installed_sandbox_serves_its_landing_page_and_shipped_checkpoint(installed, tmp_path):
    r = run_installed(installed, tmp_path, "-c", SANDBOX)
    assert r.returncode == 0, r.stderr[-3000:]
    (line,) = [x for x in r.stdout.splitlines() if x.startswith("{")]  # viser prints its own lines too
    out = json.loads(line)
    assert out["module"].startswith(str(installed))
    assert out["page"] == 200 and out["html"]  # static/index.html, from the package data
    assert out["checkpoints"] == dict.fromkeys(shipped.checkpoint_names(), True)  # every shipped one, from the package data
    assert out["policies"] == ["hamron_paper_default_3r"] and out["t"] == 3
    # What the user saves goes to the workspace (the working directory), never into the package.
    assert out["saved"] == 201 and out["saved_path"] == str(tmp_path / "scenarios/my_door.json")
    assert (tmp_path / "scenarios/my_door.json").is_file()
    assert out["refused"] == 409 and (installed / "hamron/shipped/scenarios/doorway.json").is_file()
