"""The REST API in-process (TestClient, lifespan on, viser on a free port)."""

from __future__ import annotations

import json

import pytest

from hamron import shipped
from hamron.sim.metrics import MEANS
from hamron.sim.scenario import Scenario, load_scenario, save_scenario

from .conftest import SHIPPED, free_spot, small_scenario


def loc_of(resp) -> list[list]:
    return [d["loc"] for d in resp.json()["detail"]]


def test_pages_and_openapi(make_client):
    c = make_client()
    r = c.get("/")
    assert r.status_code == 200 and "hamron sandbox" in r.text and "/api/scenarios" in r.text
    assert c.get("/docs").status_code == 200
    paths = c.get("/openapi.json").json()["paths"]
    for p in ("/api/scenarios", "/api/scenarios/{name}", "/api/checkpoints", "/api/state", "/api/sim/play",
              "/api/sim/pause", "/api/sim/step", "/api/sim/reset", "/api/policy", "/api/entities"):  # fmt: skip
        assert p in paths
    info = c.get("/api/info").json()
    assert info["viser_url"].startswith("http://127.0.0.1:") and info["scenario"] == "paper_default"


def test_openapi_documents_the_response_shapes(make_client):
    c = make_client()
    api = c.get("/openapi.json").json()
    schemas = api["components"]["schemas"]

    def response_ref(path: str, method: str = "get") -> str:
        content = api["paths"][path][method]["responses"]["200"]["content"]["application/json"]["schema"]
        return content.get("$ref", content.get("items", {}).get("$ref", "")).rsplit("/", 1)[-1]

    assert response_ref("/api/state") == "WorldState"
    assert set(schemas["WorldState"]["properties"]) == set(c.get("/api/state").json())
    assert {"robots", "humans", "obstacles", "walls", "metrics", "playing", "seed"} <= set(schemas["WorldState"]["properties"])
    assert {"position", "velocity", "goal", "status", "policy", "learned"} <= set(schemas["RobotState"]["properties"])
    assert {"t", "episode_over", "tick_rate", "total", "episode_intrusion_ratio", "episode_intrusion_ratio_pred"} <= set(schemas["LiveMetrics"]["properties"])
    assert "percent" in schemas["Totals"]["properties"]["intrusion_ratio"]["description"].lower()
    assert set(MEANS) <= set(schemas["Totals"]["properties"])  # every mean hamron simulate reports
    for path, model in [("/api/info", "Info"), ("/api/scenarios", "ScenarioEntry"), ("/api/checkpoints", "CheckpointEntry"),
                        ("/api/recordings", "RecordingEntry"), ("/api/policies", "Policies")]:  # fmt: skip
        assert response_ref(path) == model, path
    for path, model in [("/api/sim/play", "WorldState"), ("/api/sim/step", "Stepped"), ("/api/policy", "PolicySet")]:
        assert response_ref(path, "post") == model, path


def test_list_and_get_scenarios(make_client, scenario_dir):
    save_scenario(small_scenario("mine"), scenario_dir)
    c = make_client()
    listed = {s["name"]: s for s in c.get("/api/scenarios").json()}
    assert set(listed) == SHIPPED | {"mine"}
    assert all(s["shipped"] == (n != "mine") and s["valid"] for n, s in listed.items())
    assert listed["paper_default"]["robots"] == 3 and listed["paper_default"]["obstacles"] == 15
    r = c.get("/api/scenarios/doorway")
    assert r.status_code == 200
    assert Scenario.model_validate(r.json()) == load_scenario("doorway")
    assert Scenario.model_validate(c.get("/api/scenarios/mine").json()) == small_scenario("mine")
    assert c.get("/api/scenarios/nope").status_code == 404


def test_scenario_round_trip_is_identical_and_atomic(make_client, scenario_dir):
    c = make_client()
    sc = small_scenario("my_room")
    body = sc.model_dump(mode="json")
    r = c.put("/api/scenarios/my_room", json=body)
    assert r.status_code == 201, r.text
    assert r.json()["created"] is True
    got = c.get("/api/scenarios/my_room")
    assert got.status_code == 200
    assert Scenario.model_validate(got.json()) == sc
    assert load_scenario(scenario_dir / "my_room.json") == sc
    # Written through a temporary file renamed into place: nothing else is left behind.
    assert sorted(p.name for p in scenario_dir.iterdir() if p.name.startswith(".")) == []
    # Replacing a user's scenario needs no confirmation.
    body["description"] = "second version"
    r = c.put("/api/scenarios/my_room", json=body)
    assert r.status_code == 200 and r.json()["created"] is False
    assert c.get("/api/scenarios/my_room").json()["description"] == "second version"
    assert "my_room" in {s["name"] for s in c.get("/api/scenarios").json()}


@pytest.mark.parametrize(
    "patch, field",
    [
        ({"arena_size": "big"}, "arena_size"),
        ({"arena_size": -3}, "arena_size"),
        ({"obstacles": {"fixed": [{"x": 0, "y": 0, "radius": -1}]}}, "radius"),
        ({"robots": {"fixed": [{"start": [0, 0]}]}}, "goal"),
        ({"colour": "red"}, "colour"),
        ({"sim": {"dt": 0}}, "dt"),
    ],
)
def test_bad_bodies_are_422_naming_the_field_and_leave_the_file(make_client, scenario_dir, patch, field):
    c = make_client()
    good = small_scenario("keep_me").model_dump(mode="json")
    assert c.put("/api/scenarios/keep_me", json=good).status_code == 201
    before = (scenario_dir / "keep_me.json").read_bytes()
    r = c.put("/api/scenarios/keep_me", json=good | patch)
    assert r.status_code == 422, r.text
    assert any(field in [str(x) for x in loc] for loc in loc_of(r)), r.json()
    assert (scenario_dir / "keep_me.json").read_bytes() == before


def test_world_errors_are_422_with_the_field_in_the_message(make_client, scenario_dir):
    c = make_client()
    bad = small_scenario("inside").model_dump(mode="json")
    bad["robots"]["fixed"][0]["start"] = [0.0, 3.0]  # inside obstacle 0
    r = c.put("/api/scenarios/inside", json=bad)
    assert r.status_code == 422
    assert "robots.fixed[0].start" in r.json()["detail"][0]["msg"]
    assert not (scenario_dir / "inside.json").exists()
    # The name in the body must be the name in the path.
    r = c.put("/api/scenarios/other", json=small_scenario("inside").model_dump(mode="json"))
    assert r.status_code == 422 and loc_of(r) == [["body", "name"]]


@pytest.mark.parametrize("name", ["a.b", "a b", "-abc", "x" * 65, "%2e%2e", "..json", "a%2Fb", "..%2Fx"])
def test_bad_names_are_refused(make_client, scenario_dir, name):
    c = make_client()
    before = sorted(p.name for p in scenario_dir.parent.rglob("*"))
    body = small_scenario("ok").model_dump(mode="json")
    for method in ("get", "delete"):
        r = getattr(c, method)(f"/api/scenarios/{name}")
        assert r.status_code in (404, 422), (method, r.status_code)
    r = c.put(f"/api/scenarios/{name}", json=body)
    assert r.status_code in (404, 422)
    if r.status_code == 422:
        assert any("name" in [str(x) for x in loc] for loc in loc_of(r))
    assert sorted(p.name for p in scenario_dir.parent.rglob("*")) == before


@pytest.mark.parametrize("path", ["/api/scenarios/..", "/api/scenarios/../etc", "/api/scenarios/a/b"])
def test_paths_that_leave_the_folder_never_reach_a_file(make_client, scenario_dir, path):
    c = make_client()
    before = sorted(p.name for p in scenario_dir.parent.parent.rglob("*"))
    r = c.put(path, json=small_scenario("ok").model_dump(mode="json"))
    assert r.status_code in (404, 405, 422)
    assert sorted(p.name for p in scenario_dir.parent.parent.rglob("*")) == before


def test_shipped_scenarios_are_read_only(make_client, scenario_dir):
    c = make_client()
    path = shipped.scenario_dir() / "paper_default.json"
    before = path.read_bytes()
    body = c.get("/api/scenarios/paper_default").json()
    body["description"] = "changed"
    for query in ("", "?overwrite=true", "?force=true"):
        r = c.put(f"/api/scenarios/paper_default{query}", json=body)
        assert r.status_code == 409 and "read-only" in r.json()["detail"], r.text
        assert c.delete(f"/api/scenarios/paper_default{query}").status_code == 409
    assert path.read_bytes() == before
    assert list(scenario_dir.iterdir()) == []  # no copy written to the workspace either
    # A copy under a new name is the user's own.
    body["name"] = "my_paper"
    assert c.put("/api/scenarios/my_paper", json=body).status_code == 201
    assert json.loads((scenario_dir / "my_paper.json").read_text())["description"] == "changed"


def test_delete_user_scenario_and_unknown(make_client, scenario_dir):
    c = make_client()
    c.put("/api/scenarios/tmp1", json=small_scenario("tmp1").model_dump(mode="json"))
    assert c.delete("/api/scenarios/tmp1").json() == {"deleted": "tmp1"}
    assert not (scenario_dir / "tmp1.json").exists()
    assert c.delete("/api/scenarios/tmp1").status_code == 404


def test_checkpoints_recordings_policies(make_client, checkpoint_dir, workspace):
    rec = workspace / "runs" / "r1" / "train.rrd"
    rec.parent.mkdir(parents=True)
    rec.write_bytes(b"x" * 10)
    c = make_client("paper_default", policy="orca")
    cks = c.get("/api/checkpoints").json()
    assert [k["name"] for k in cks] == ["hamron_tiny"] and cks[0]["path"].endswith("hamron_tiny/policy.pt")
    assert not cks[0]["shipped"]
    assert [r["name"] for r in c.get("/api/recordings").json()] == ["runs/r1/train.rrd"]
    pol = c.get("/api/policies").json()
    assert pol["policies"] == ["straight", "social_force", "orca", "hamron_tiny"] and pol["best"] == "hamron_tiny"


def test_shipped_checkpoints_are_listed_beside_the_workspaces(make_client, checkpoint_dir):
    c = make_client("paper_default", policy="orca", shipped_checkpoints=True)
    cks = {k["name"]: k["shipped"] for k in c.get("/api/checkpoints").json()}
    assert cks == {**dict.fromkeys(shipped.checkpoint_names(), True), "hamron_tiny": False}
    assert c.get("/api/policies").json()["best"] == "hamron_tiny"  # the newest hamron* checkpoint


def test_default_policy_without_checkpoints_is_orca(make_client):
    c = make_client("paper_default")
    assert {r["policy"] for r in c.get("/api/state").json()["robots"]} == {"orca"}


def test_default_policy_is_the_hamron_checkpoint(make_client, checkpoint_dir):
    robots = make_client("paper_default").get("/api/state").json()["robots"]
    assert {r["policy"] for r in robots} == {"hamron_tiny"} and all(r["learned"] for r in robots)


def test_state_and_sim_controls(make_client):
    c = make_client()
    s = c.get("/api/state").json()
    assert s["scenario"] == "paper_default" and len(s["robots"]) == 3 and len(s["humans"]) == 15
    assert len(s["obstacles"]) == 15 and len(s["walls"]) == 4
    assert {r["status"] for r in s["robots"]} == {"running"}
    assert s["metrics"]["t"] == 0 and not s["playing"]
    r = c.post("/api/sim/step", json={"steps": 4}).json()
    assert r["stepped"] == 4 and r["metrics"]["t"] == 4
    assert r["robots"][0]["position"] != s["robots"][0]["position"]
    assert c.post("/api/sim/step").json()["metrics"]["t"] == 5
    assert c.post("/api/sim/step", json={"steps": 0}).status_code == 422
    assert c.post("/api/sim/reset").json()["metrics"]["t"] == 0
    assert c.post("/api/sim/reset", json={"seed": 7}).json()["seed"] == 7
    assert c.post("/api/sim/play").json()["playing"] is True
    assert c.post("/api/sim/pause").json()["playing"] is False
    r = c.post("/api/sim/settings", json={"speed": 4, "loop": True, "selected": 2}).json()
    assert (r["speed"], r["loop"], r["selected"]) == (4.0, True, 2)
    r = c.post("/api/sim/settings", json={"selected": 9})
    assert r.status_code == 422 and loc_of(r) == [["body", "selected"]]
    assert c.post("/api/sim/settings", json={"speed": "fast"}).status_code == 422


def test_episode_runs_to_its_end_and_stops_on_the_final_frame(make_client):
    c = make_client()
    c.post("/api/policy", json={"robot": "all", "policy": "straight"})
    r = c.post("/api/sim/step", json={"steps": 500}).json()
    m = r["metrics"]
    assert m["episode_over"] and r["stepped"] <= 100
    # Finished robots are frozen where they finished, with a status; the state is not reset.
    assert m["t"] == r["stepped"] and m["running"] == 0
    assert all(rb["status"] != "running" and not rb["active"] for rb in r["robots"]) or m["t"] == 100
    total = m["total"]
    assert total["robot_episodes"] == 3 and total["episodes"] == 1
    statuses = [rb["status"] for rb in r["robots"]]
    assert total["successes"] == statuses.count("arrived") == m["arrived"]
    assert total["timeouts"] == statuses.count("timeout") == m["timed_out"]
    assert total["collisions"] == sum(st.startswith("collided") for st in statuses) == m["collided"]
    assert c.post("/api/sim/step").json()["stepped"] == 0
    # Play starts the next episode.
    c.post("/api/sim/play")
    s = c.get("/api/state").json()
    assert s["metrics"]["t"] == 0 and s["metrics"]["episode"] == 2 and s["seed"] == 1


def test_policy_route(make_client, checkpoint_dir):
    c = make_client(policy="orca")
    r = c.post("/api/policy", json={"robot": "all", "policy": "social_force"})
    assert r.status_code == 200 and r.json()["policies"] == ["social_force"] * 3
    r = c.post("/api/policy", json={"robot": 1, "policy": "hamron_tiny"})
    assert r.status_code == 200 and r.json()["policies"] == ["social_force", "hamron_tiny", "social_force"]
    robots = c.get("/api/state").json()["robots"]
    assert [rb["learned"] for rb in robots] == [False, True, False]
    c.post("/api/sim/step", json={"steps": 2})
    r = c.post("/api/policy", json={"robot": "all", "policy": "nope"})
    assert r.status_code == 422 and loc_of(r) == [["body", "policy"]]
    r = c.post("/api/policy", json={"robot": 3, "policy": "orca"})
    assert r.status_code == 422 and loc_of(r) == [["body", "robot"]]
    r = c.post("/api/policy", json={"robot": "some", "policy": "orca"})
    assert r.status_code == 422 and any("robot" in loc for loc in loc_of(r))
    r = c.post("/api/policy", json={"policy": "/etc/passwd"})
    assert r.status_code == 422  # only checkpoints in the checkpoints folder are ever loaded
    assert c.post("/api/policy", json={"robot": "all"}).status_code == 422


def test_place_entities_through_the_api(make_client):
    c = make_client()
    x, y = free_spot(c.get("/api/state").json(), 0.3)
    r = c.post("/api/entities", json={"kind": "obstacle", "x": x, "y": y, "radius": 0.3})
    assert r.status_code == 201, r.text
    k = r.json()["index"]
    sb = c.app.state.sandbox
    assert tuple(sb.state.obstacles[0, k]) == pytest.approx((x, y, 0.3))
    s = c.get("/api/state").json()
    assert s["fixed"] and s["obstacles"][k] == {"index": k, "position": [x, y], "radius": 0.3}
    # The random draw became fixed entities: everything else is where it was.
    assert len(s["obstacles"]) == 16 and len(s["robots"]) == 3
    # Refused placements leave the world as it was, and say why.
    for body, word in [
        ({"kind": "obstacle", "x": x + 0.1, "y": y, "radius": 0.3}, "overlaps"),
        ({"kind": "obstacle", "x": 9.0, "y": 0.0, "radius": 0.3}, "outside the arena"),
        ({"kind": "robot", "start": [x, y], "goal": [-x, -y]}, "inside obstacles"),
    ]:
        r = c.post("/api/entities", json=body)
        assert r.status_code == 422 and word in r.json()["detail"][0]["msg"], r.text
    assert c.get("/api/state").json()["obstacles"] == s["obstacles"]
    assert c.post("/api/entities", json={"kind": "tree", "x": 0, "y": 0}).status_code == 422
    assert c.post("/api/entities", json={"kind": "obstacle", "x": 0, "y": 0, "radius": -1}).status_code == 422


@pytest.fixture
def small_in_folder(scenario_dir):
    from hamron.sim.scenario import save_scenario

    save_scenario(small_scenario(), scenario_dir)
    return scenario_dir


def test_entities_on_a_fixed_scenario(make_client, small_in_folder):
    c = make_client("small")
    assert c.post("/api/entities", json={"kind": "human", "start": [2.5, 0.0], "goal": [4.0, -1.0]}).status_code == 201
    assert c.post("/api/entities", json={"kind": "robot", "start": [-4.5, 4.5], "goal": [4.5, -4.5]}).status_code == 201
    assert c.post("/api/entities", json={"kind": "wall", "start": [-2.0, 5.0], "end": [2.0, 5.0]}).status_code == 201
    s = c.get("/api/state").json()
    assert len(s["humans"]) == 5 and len(s["robots"]) == 4 and len(s["walls"]) == 5
    assert s["robots"][3]["position"] == [-4.5, 4.5] and s["robots"][3]["goal"] == [4.5, -4.5]
    assert s["walls"][4]["start"] == [-2.0, 5.0]
    sb = c.app.state.sandbox
    assert sb.sim.R == 4 and sb.sim.H == 5
    assert c.delete("/api/entities/obstacle/0").status_code == 200
    assert len(c.get("/api/state").json()["obstacles"]) == 1
    assert c.delete("/api/entities/obstacle/5").status_code == 404
    live = c.get("/api/scenario").json()
    assert len(live["robots"]["fixed"]) == 4 and len(live["obstacles"]["fixed"]) == 1


def test_load_and_randomise(make_client, small_in_folder):
    c = make_client()
    r = c.post("/api/scenario/load", json={"name": "small"})
    assert r.status_code == 200 and r.json()["scenario"] == "small" and len(r.json()["robots"]) == 3
    assert c.post("/api/scenario/load", json={"name": "nope"}).status_code == 404
    r = c.post("/api/scenario/load", json={"name": "../x"})
    assert r.status_code == 422 and loc_of(r) == [["body", "name"]]
    c.post("/api/scenario/load", json={"name": "doorway"})
    a = c.post("/api/scenario/randomise", json={"seed": 1}).json()
    b = c.post("/api/scenario/randomise", json={"seed": 2}).json()
    assert a["fixed"] and len(a["walls"]) == 6 and len(a["robots"]) == 3
    assert a["robots"][0]["position"] != b["robots"][0]["position"]


def post_text(c, path: str, text: str):
    """A request whose body is sent as written: Python's json and Starlette read NaN/Infinity."""
    return c.post(path, content=text, headers={"content-type": "application/json"})


@pytest.mark.parametrize(
    "path, text, loc",
    [
        ("/api/entities", '{"kind": "obstacle", "x": NaN, "y": 5, "radius": 0.5}', ["body", "obstacle", "x"]),
        ("/api/entities", '{"kind": "obstacle", "x": 1, "y": 1, "radius": Infinity}', ["body", "obstacle", "radius"]),
        ("/api/entities", '{"kind": "human", "start": [1e308, NaN], "goal": [1, 1]}', ["body", "human", "start", 1]),
        ("/api/entities", '{"kind": "wall", "start": [0, 0], "end": [-Infinity, 1]}', ["body", "wall", "end", 0]),
        ("/api/sim/settings", '{"speed": NaN}', ["body", "speed"]),
    ],
)
def test_non_finite_numbers_are_422_naming_the_field(make_client, path, text, loc):
    c = make_client(policy="orca")
    before = c.get("/api/scenario").json()
    r = post_text(c, path, text)
    assert r.status_code == 422, r.text
    assert loc in loc_of(r) and any(d["type"] == "finite_number" for d in r.json()["detail"])
    assert c.get("/api/scenario").json() == before  # nothing reached the live scenario


def test_a_refusal_that_echoes_non_finite_numbers_is_still_encodable(make_client):
    c = make_client(policy="orca")
    # FastAPI's own handler answered 500 here: its JSON encoder refuses NaN in the echoed input.
    r = post_text(c, "/api/entities", '{"kind": "robot", "position": [1e308, NaN], "extra": -Infinity}')
    assert r.status_code == 422, r.text
    echoed = json.dumps(r.json())
    assert '"NaN"' in echoed and "1e+308" in echoed
    r = post_text(c, "/api/sim/step", '{"steps": NaN}')
    assert r.status_code == 422 and loc_of(r) == [["body", "steps"]]
    # A body that is not UTF-8 is a documented 400, not a crash.
    r = c.post("/api/sim/reset", content=b"\xff\xfe{", headers={"content-type": "application/json"})
    assert r.status_code == 400 and "detail" in r.json()


def test_scenario_files_with_non_finite_numbers_are_refused(make_client, scenario_dir):
    c = make_client(policy="orca")
    body = json.dumps(small_scenario("nan_room").model_dump(mode="json")).replace('"x": 0.0', '"x": NaN', 1)
    r = c.put("/api/scenarios/nan_room", content=body, headers={"content-type": "application/json"})
    assert r.status_code == 422 and ["body", "obstacles", "fixed", 0, "x"] in loc_of(r)
    assert not (scenario_dir / "nan_room.json").exists()
    # A file edited by hand to hold NaN is reported (409, with the field), not a server error.
    (scenario_dir / "by_hand.json").write_text(body.replace("nan_room", "by_hand"))
    r = c.get("/api/scenarios/by_hand")
    assert r.status_code == 409 and "obstacles.fixed.0.x" in r.json()["detail"]
    assert {s["name"]: s["valid"] for s in c.get("/api/scenarios").json()}["by_hand"] is False
    assert c.post("/api/scenario/load", json={"name": "by_hand"}).status_code == 422


@pytest.mark.parametrize("route", ["/api/sim/reset", "/api/scenario/randomise"])
def test_seeds_are_bounded(make_client, route):
    from hamron.sim.config import SEED_MAX

    c = make_client(policy="orca")
    for seed in (-5624, -1, SEED_MAX + 1, 10**30):
        r = c.post(route, json={"seed": seed})
        assert r.status_code == 422 and loc_of(r) == [["body", "seed"]], (seed, r.text)
    r = c.post("/api/sim/reset", json={"seed": SEED_MAX})
    assert r.status_code == 200 and r.json()["seed"] >= SEED_MAX


def test_indices_are_bounded(make_client, small_in_folder):
    c = make_client("small", policy="orca")
    before = c.get("/api/scenario").json()
    r = c.delete("/api/entities/obstacle/-1")  # a Python index would have deleted the last one
    assert r.status_code == 422 and loc_of(r) == [["path", "index"]]
    assert c.delete(f"/api/entities/robot/{10**30}").status_code == 404
    r = c.post("/api/policy", json={"robot": -1, "policy": "orca"})
    assert r.status_code == 422 and any("robot" in loc for loc in loc_of(r))
    assert c.post("/api/sim/settings", json={"selected": -1}).status_code == 422
    assert c.post("/api/sim/step", json={"steps": 10_001}).status_code == 422
    assert c.post("/api/scenario/load", json={"name": "x" * 10_000}).status_code == 422
    assert c.get("/api/scenario").json() == before
