"""Schema fuzzing of the REST API with schemathesis, in-process: every operation of the app's own
OpenAPI document, the ones that write included, over a temporary workspace.

Each operation gets a bounded number of generated requests, valid ones and invalid ones
(wrong types, values out of range, missing fields, bodies that are not JSON). Every response must
be no server error, carry a documented status code and match its documented schema (the errors
too: ``Problem`` for 404/409, ``ValidationProblem`` for 422). After the run, the live world must
still be finite. ``bench/fuzz_api.py`` runs the same checks, longer, against a real server.
"""

from __future__ import annotations

import json
import math
import subprocess
from dataclasses import dataclass, field

import httpx
import numpy as np
import pytest
import schemathesis
from hamron_app.runs import RUN_FILE, process_start_ticks
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as hst
from schemathesis import GenerationMode
from schemathesis.checks import (
    FailureGroup,
    content_type_conformance,
    not_a_server_error,
    response_schema_conformance,
    status_code_conformance,
)
from schemathesis.openapi.checks import JsonSchemaError

from hamron.ports import free_port
from hamron.sim.config import SEED_MAX

from .conftest import free_spot, small_scenario

CHECKS = [not_a_server_error, status_code_conformance, content_type_conformance, response_schema_conformance]
EXAMPLES_PER_OPERATION = 50
REQUEST_KEYS = ("method", "url", "headers", "params", "json", "content")


@dataclass
class FuzzFigures:
    operations: list[str] = field(default_factory=list)
    examples: int = 0
    statuses: dict[int, int] = field(default_factory=dict)


def fuzz_operation(client, operation, examples: int, figures: FuzzFigures) -> None:
    """Send ``examples`` generated requests (valid and invalid, deterministic) for one operation
    through ``client`` and check each response; the first failing check raises."""
    cases = hst.one_of(operation.as_strategy(GenerationMode.POSITIVE), operation.as_strategy(GenerationMode.NEGATIVE))

    @settings(max_examples=examples, derandomize=True, deadline=None, database=None, suppress_health_check=list(HealthCheck))
    @given(case=cases)
    def run(case) -> None:
        response = send_and_check(client, case)
        figures.examples += 1
        figures.statuses[response.status_code] = figures.statuses.get(response.status_code, 0) + 1

    figures.operations.append(operation.label)
    run()


def send_and_check(client, case):
    """Send one schemathesis case through ``client``; every check must pass."""
    kwargs = case.as_transport_kwargs(base_url=str(client.base_url))
    if "data" in kwargs:  # raw bytes: httpx names them content
        kwargs["content"] = kwargs.pop("data")
    response = client.request(**{k: v for k, v in kwargs.items() if k in REQUEST_KEYS and v != {}})
    case.validate_response(response, checks=CHECKS)
    return response


def fuzz_app(client, examples: int) -> FuzzFigures:
    """Every operation of the app's OpenAPI document, in its order (reads, then writes per route)."""
    schema = schemathesis.openapi.from_dict(client.get("/openapi.json").json())
    figures = FuzzFigures()
    for result in schema.get_all_operations():
        fuzz_operation(client, result.ok(), examples, figures)
    return figures


def non_finite_numbers(value, path: str = "") -> list[str]:
    """Paths of the numbers in a JSON value that are not finite (or a null where a point was)."""
    if isinstance(value, dict):
        return [p for k, v in value.items() for p in non_finite_numbers(v, f"{path}.{k}")]
    if isinstance(value, list):
        if any(v is None for v in value):  # a NaN coordinate serialised as null
            return [path]
        return [p for i, v in enumerate(value) for p in non_finite_numbers(v, f"{path}[{i}]")]
    if isinstance(value, float) and not math.isfinite(value):
        return [path]
    return []


def assert_world_finite(client) -> None:
    state = client.get("/api/state")
    assert state.status_code == 200
    assert non_finite_numbers(state.json()) == []
    sb = client.app.state.sandbox
    for name in ("robot_pos", "robot_vel", "robot_goal", "human_pos", "human_vel", "obstacles"):
        assert np.isfinite(getattr(sb.state, name)).all(), name


@pytest.fixture
def fuzz_client(workspace, scenario_dir, monkeypatch):
    """The app over a temporary workspace under TestClient (lifespan on), server errors answered
    as 500s rather than raised, so that the checks see them."""
    from fastapi.testclient import TestClient
    from hamron_app.server import create_app

    from hamron import shipped

    monkeypatch.setattr(shipped, "checkpoint_names", lambda: ())  # ORCA drives: fast steps
    holder = hold_the_run_slot(workspace)
    try:
        app = create_app("paper_default", viser_port=free_port(), workspace=workspace, tick=False)
        with TestClient(app, raise_server_exceptions=False) as client:
            yield client
    finally:
        holder.kill()
        holder.wait()


SLOT_HOLDER = "slot_holder"


def hold_the_run_slot(workspace) -> subprocess.Popen:
    """A run that is always training: a process of its own (``sleep``), recorded in a pid file as
    the sandbox records the runs it starts. With the app's one run slot taken, a valid request
    to start or resume a run is refused (409) before anything starts, so that fuzzing never
    launches a trainer with generated settings (tests/app/test_runs.py starts real ones)."""
    proc = subprocess.Popen(["sleep", "600"], start_new_session=True, stdin=subprocess.DEVNULL)
    run = workspace / "runs" / SLOT_HOLDER
    run.mkdir(parents=True)
    record = {"pid": proc.pid, "pgid": proc.pid, "start_ticks": process_start_ticks(proc.pid), "command": ["sleep", "600"]}
    (run / RUN_FILE).write_text(json.dumps(record))
    return proc


def test_every_operation_survives_schema_fuzzing(fuzz_client, workspace):
    shipped_before = {e["name"] for e in fuzz_client.get("/api/scenarios").json() if e["shipped"]}
    figures = fuzz_app(fuzz_client, EXAMPLES_PER_OPERATION)
    api = fuzz_client.get("/openapi.json").json()["paths"]
    documented = {f"{method.upper()} {path}" for path, item in api.items() for method in item}
    assert set(figures.operations) == documented and len(documented) >= 20
    writes = [op for op in figures.operations if op.split()[0] in ("PUT", "POST", "DELETE")]
    assert len(writes) >= 12
    assert figures.examples >= len(documented) * 5
    assert 422 in figures.statuses and 200 in figures.statuses  # both refusals and successes were met
    assert_world_finite(fuzz_client)
    # Shipped scenarios are all still listed (none deleted or overwritten by the writes).
    assert shipped_before <= {e["name"] for e in fuzz_client.get("/api/scenarios").json() if e["shipped"]}
    assert all(p.resolve().is_relative_to(workspace.resolve()) for p in workspace.rglob("*"))
    # No run was started, and the slot holder was not stopped (a stop would free the slot).
    assert [(r["name"], r["status"]) for r in fuzz_client.get("/api/runs").json()] == [(SLOT_HOLDER, "running")]
    assert sorted(p.name for p in workspace.glob("runs/*")) == [SLOT_HOLDER]


def test_successful_writes_match_their_documented_schemas(fuzz_client, scenario_dir):
    # Generated data rarely passes the world checks; these writes do, so every 2xx shape is checked.
    schema = schemathesis.openapi.from_dict(fuzz_client.get("/openapi.json").json())
    room = small_scenario("fuzz_room").model_dump(mode="json")
    x, y = free_spot(fuzz_client.get("/api/state").json(), 0.3)
    calls = [
        ("/api/scenarios/{name}", "PUT", {"path_parameters": {"name": "fuzz_room"}, "body": room}, 201),
        ("/api/scenarios/{name}", "PUT", {"path_parameters": {"name": "fuzz_room"}, "body": room}, 200),
        ("/api/scenarios/{name}", "GET", {"path_parameters": {"name": "fuzz_room"}}, 200),
        ("/api/entities", "POST", {"body": {"kind": "obstacle", "x": x, "y": y, "radius": 0.3}}, 201),
        ("/api/entities/{kind}/{index}", "DELETE", {"path_parameters": {"kind": "obstacle", "index": 0}}, 200),
        ("/api/sim/step", "POST", {"body": {"steps": 3}}, 200),
        ("/api/sim/reset", "POST", {"body": {"seed": SEED_MAX}}, 200),
        ("/api/sim/settings", "POST", {"body": {"speed": 2.0, "loop": True, "selected": 1}}, 200),
        ("/api/policy", "POST", {"body": {"robot": 0, "policy": "straight"}}, 200),
        ("/api/scenario/randomise", "POST", {"body": {"seed": 3}}, 200),
        ("/api/scenario/load", "POST", {"body": {"name": "fuzz_room"}}, 200),
        ("/api/sim/play", "POST", {}, 200),
        ("/api/sim/pause", "POST", {}, 200),
        ("/api/scenarios/{name}", "DELETE", {"path_parameters": {"name": "fuzz_room"}}, 200),
        ("/api/scenarios/{name}", "DELETE", {"path_parameters": {"name": "paper_default"}}, 409),
    ]
    for path, method, parts, status in calls:
        response = send_and_check(fuzz_client, schema[path][method].Case(**parts))
        assert response.status_code == status, (method, path, response.text)
    assert_world_finite(fuzz_client)


def test_the_schema_check_catches_a_response_that_breaks_its_schema(fuzz_client):
    # The conformance check is live: a response that lacks WorldState's fields fails it.
    schema = schemathesis.openapi.from_dict(fuzz_client.get("/openapi.json").json())
    op = schema["/api/state"]["GET"]
    case = op.Case()
    good = fuzz_client.get("/api/state")
    case.validate_response(good, checks=CHECKS)
    bad = httpx.Response(200, json={"scenario": "x"}, request=good.request)
    bad.elapsed = good.elapsed  # a finished exchange, as a client's response is
    with pytest.raises(FailureGroup) as failed:
        case.validate_response(bad, checks=[response_schema_conformance])
    assert failed.group_contains(JsonSchemaError, match="required property")


def test_the_error_responses_are_documented(fuzz_client):
    api = fuzz_client.get("/openapi.json").json()
    for path, item in api["paths"].items():
        for method, op in item.items():
            codes = set(op["responses"])
            if op.get("parameters") or "requestBody" in op:  # takes input: may refuse it
                assert "422" in codes, (method, path)
            for code in codes & {"400", "404", "409"}:
                ref = op["responses"][code]["content"]["application/json"]["schema"]["$ref"]
                assert ref.endswith("/Problem"), (method, path, code)
            if "422" in codes:
                ref = op["responses"]["422"]["content"]["application/json"]["schema"]["$ref"]
                assert ref.endswith("/ValidationProblem"), (method, path)
