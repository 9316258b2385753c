"""A sandbox reachable from the network: a loud warning, and writes need the printed token."""

from __future__ import annotations

import pytest
from hamron_app import cli
from hamron_app.auth import is_loopback

from .conftest import small_scenario


@pytest.mark.parametrize(
    ("host", "loopback"),
    [("127.0.0.1", True), ("127.3.2.1", True), ("::1", True), ("[::1]", True), ("localhost", True),
     ("0.0.0.0", False), ("::", False), ("192.168.1.20", False), ("example.org", False)],
)  # fmt: skip
def test_loopback_addresses(host, loopback):
    assert is_loopback(host) is loopback


def test_with_a_token_writes_need_it_and_reads_stay_open(make_client, scenario_dir):
    c = make_client(token="s3cret")
    assert c.get("/api/state").status_code == 200 and c.get("/api/scenarios").status_code == 200
    body = small_scenario("mine").model_dump(mode="json")
    for headers in ({}, {"Authorization": "Bearer wrong"}, {"Authorization": "s3cret"}):
        assert c.post("/api/sim/step", json={"steps": 1}, headers=headers).status_code == 401
        r = c.put("/api/scenarios/mine", json=body, headers=headers)
        assert r.status_code == 401 and "token" in r.json()["detail"]
    assert c.get("/api/state").json()["metrics"]["t"] == 0 and not (scenario_dir / "mine.json").exists()
    ok = {"Authorization": "Bearer s3cret"}
    assert c.post("/api/sim/step", json={"steps": 1}, headers=ok).status_code == 200
    assert c.put("/api/scenarios/mine", json=body, headers=ok).status_code == 201
    assert (scenario_dir / "mine.json").is_file()


def test_without_a_token_a_loopback_sandbox_takes_writes(make_client):
    assert make_client().post("/api/sim/step", json={"steps": 1}).status_code == 200


def test_serve_on_a_network_address_warns_and_makes_a_token(monkeypatch, capsys, tmp_path):
    made = {}

    class NoServer:  # never bind a network address in a test: capture what would be served
        def __init__(self, config):
            made["app"] = config.app

        async def startup(self, *a, **kw):
            pass

        def run(self):
            pass

    import uvicorn

    monkeypatch.setattr(uvicorn, "Server", NoServer)
    monkeypatch.chdir(tmp_path)
    assert cli.main(["serve", "--host", "0.0.0.0", "--port", "8123", "--policy", "orca"]) == 0
    out = capsys.readouterr()
    assert "WARNING: bound to 0.0.0.0" in out.err and "reachable" in out.err and "8123" in out.err
    (line,) = [x for x in out.out.splitlines() if "Authorization: Bearer" in x]
    token = line.rsplit(" ", 1)[-1]
    assert len(token) >= 24 and made["app"].state.token == token
    # On loopback: no warning and no token, unless one is asked for.
    assert cli.main(["serve", "--port", "8123", "--policy", "orca"]) == 0
    out = capsys.readouterr()
    assert "WARNING" not in out.err and "Bearer" not in out.out and made["app"].state.token is None
    assert cli.main(["serve", "--port", "8123", "--policy", "orca", "--token", "mine"]) == 0
    assert "Bearer mine" in capsys.readouterr().out and made["app"].state.token == "mine"


def test_a_token_server_documents_its_401(make_client):
    doc = make_client(token="t").get("/openapi.json").json()
    put = doc["paths"]["/api/scenarios/{name}"]["put"]
    assert "401" in put["responses"] and "bearer" in str(doc["components"]["securitySchemes"]).lower()
    assert "401" not in make_client().get("/openapi.json").json()["paths"]["/api/scenarios/{name}"]["put"]["responses"]
