"""The FastAPI app: the REST API, the landing page, and (in its lifespan) the viser server and the
tick thread. ``create_app(...)`` builds it; ``hamron-viz serve`` runs it under uvicorn."""

from __future__ import annotations

import contextlib
import threading
import time
from pathlib import Path
from typing import Annotated, Any, Literal

from fastapi import Body, FastAPI, HTTPException, Query
from fastapi.responses import FileResponse, JSONResponse
from fastapi.staticfiles import StaticFiles
from pydantic import BaseModel, ConfigDict, Field

from hamron.policy.checkpoint import CheckpointError
from hamron.sim.scenario import SCENARIO_DIR, Scenario, ScenarioError, check_name, load_scenario, save_scenario

from . import editor
from .catalog import DEFAULT_SCENARIO, REPO, Catalog, shipped_scenarios
from .editor import EditError
from .sandbox import Sandbox
from .scene import Overlays

STATIC_DIR = REPO / "static"
CHECKPOINT_REFRESH_S = 5.0


# ------------------------------------------------------------------------------ bodies
class _Body(BaseModel):
    model_config = ConfigDict(extra="forbid")


class PolicyIn(_Body):
    robot: int | Literal["all"] = Field("all", description="A robot index, or 'all'.")
    policy: str = Field(description="'straight', 'social_force', 'orca' or a checkpoint name (GET /api/checkpoints).")


class StepIn(_Body):
    steps: int = Field(1, ge=1, le=10_000, description="Steps to advance (fewer if the episode ends).")


class ResetIn(_Body):
    seed: int | None = Field(None, description="Seed of the new episode (default: the current seed).")


class SettingsIn(_Body):
    speed: float | None = Field(None, gt=0, le=100, description="Playback speed (x real time).")
    loop: bool | None = Field(None, description="Start the next episode when one ends.")
    selected: int | None = Field(None, ge=0, description="The robot whose view the scene shows.")


class LoadIn(_Body):
    name: str = Field(description="A scenario in the scenarios folder.")


class ObstacleIn(_Body):
    kind: Literal["obstacle"]
    x: float
    y: float
    radius: float = Field(0.4, gt=0, le=5.0, description="(m)")


class AgentIn(_Body):
    kind: Literal["human", "robot"]
    start: tuple[float, float]
    goal: tuple[float, float]


class WallIn(_Body):
    kind: Literal["wall"]
    start: tuple[float, float]
    end: tuple[float, float]


EntityIn = Annotated[ObstacleIn | AgentIn | WallIn, Field(discriminator="kind")]


def unprocessable(loc: list, msg: str) -> HTTPException:
    """A 422 shaped like FastAPI's own validation errors."""
    return HTTPException(422, detail=[{"loc": loc, "msg": msg, "type": "value_error"}])


def _name(name: str) -> str:
    try:
        return check_name(name)
    except ScenarioError as e:
        raise unprocessable(["path", "name"], str(e)) from None


# -------------------------------------------------------------------------------- app
class TickThread(threading.Thread):
    """Runs ``sandbox.tick()`` at ``speed / dt`` Hz; also refreshes the checkpoint list."""

    def __init__(self, sandbox: Sandbox, on_refresh=None):
        super().__init__(name="hamron-sandbox-tick", daemon=True)
        self.sb = sandbox
        self.on_refresh = on_refresh
        self.stopping = threading.Event()

    def run(self) -> None:
        next_t = time.perf_counter()
        last_refresh = time.perf_counter()
        while not self.stopping.is_set():
            now = time.perf_counter()
            if now >= next_t:
                try:
                    self.sb.tick()
                except Exception as e:  # keep the loop alive; say what went wrong
                    with self.sb.lock:
                        self.sb.playing = False
                    self.sb._message("error", f"simulation stopped: {type(e).__name__}: {e}")
                next_t = max(next_t + self.sb.tick_interval(), now - 0.25)
            if self.on_refresh is not None and now - last_refresh > CHECKPOINT_REFRESH_S:
                last_refresh = now
                with contextlib.suppress(Exception):
                    self.on_refresh()
            self.stopping.wait(max(0.0, min(next_t - time.perf_counter(), 0.05)))

    def stop(self) -> None:
        self.stopping.set()
        self.join(timeout=5.0)


def resolve_scenario(scenario: str | Path | Scenario, catalog: Catalog) -> Scenario:
    if isinstance(scenario, Scenario):
        return scenario
    s = str(scenario)
    if s.endswith(".json") or Path(s).is_file() or (catalog.scenario_dir / f"{s}.json").is_file():
        return load_scenario(s, catalog.scenario_dir)
    return load_scenario(s, SCENARIO_DIR)


def create_app(
    scenario: str | Path | Scenario = DEFAULT_SCENARIO,
    *,
    policy: str | None = None,
    seed: int = 0,
    host: str = "127.0.0.1",
    viser_port: int = 8080,
    viser_host: str | None = None,
    scenario_dir: Path | None = None,
    checkpoint_dir: Path | None = None,
    runs_dir: Path | None = None,
    shipped: frozenset[str] | None = None,
    overlays: Overlays | None = None,
    tick: bool = True,
    autoplay: bool = False,
) -> FastAPI:
    """The sandbox app. ``scenario``: a name, a JSON file or a Scenario; ``policy``: the policy of
    every robot (default: the best shipped one, see :meth:`Catalog.best_checkpoint`); folders
    default to the repository's ``scenarios/``, ``checkpoints/`` and ``runs/``; ``shipped``
    names need confirming to overwrite (default: hamron's own scenarios). The viser server
    (``viser_host`` defaults to ``host``) starts in the lifespan, as does the tick thread
    (``tick=False`` leaves stepping to the API, for tests)."""
    cat = Catalog()
    if scenario_dir is not None:
        cat.scenario_dir = Path(scenario_dir)
    if checkpoint_dir is not None:
        cat.checkpoint_dir = Path(checkpoint_dir)
    if runs_dir is not None:
        cat.runs_dir = Path(runs_dir)
    cat.shipped = shipped_scenarios() if shipped is None else frozenset(shipped)
    sb = Sandbox(resolve_scenario(scenario, cat), catalog=cat, policy=policy, seed=seed)

    @contextlib.asynccontextmanager
    async def lifespan(app: FastAPI):
        import viser

        from .gui import SandboxGui
        from .scene import SceneView

        server = viser.ViserServer(host=viser_host or host, port=viser_port, label="hamron sandbox", verbose=False)
        scene = SceneView(server, overlays)
        gui = SandboxGui(server, sb, scene)
        with sb.lock:
            sb.listeners += [scene.update, gui.refresh]
            sb.message_listeners.append(lambda level, text: gui._report(level, text, None))
            sb._publish()
            if autoplay:
                sb.playing = True
        thread = TickThread(sb, on_refresh=gui.refresh_lists) if tick else None
        if thread:
            thread.start()
        app.state.viser = server
        app.state.scene = scene
        app.state.gui = gui
        app.state.viser_port = server.get_port()
        try:
            yield
        finally:
            if thread:
                thread.stop()
            with sb.lock:
                sb.listeners.clear()
                sb.message_listeners.clear()
            server.stop()

    app = FastAPI(
        title="hamron sandbox",
        description="Scenarios, checkpoints, recordings and the live simulation of the hamron sandbox.",
        version="0.1.0",
        lifespan=lifespan,
    )
    app.state.sandbox = sb
    app.state.catalog = cat
    app.state.host = host
    app.state.viser_host = viser_host or host

    def viser_url() -> str:
        h = app.state.viser_host
        h = "127.0.0.1" if h in ("0.0.0.0", "::", "") else h
        return f"http://{h}:{getattr(app.state, 'viser_port', viser_port)}"

    # -------------------------------------------------------------------- pages
    if STATIC_DIR.is_dir():
        app.mount("/static", StaticFiles(directory=STATIC_DIR), name="static")

    @app.get("/", include_in_schema=False)
    def index():
        page = STATIC_DIR / "index.html"
        if not page.is_file():
            return JSONResponse({"viser_url": viser_url(), "docs": "/docs"})
        return FileResponse(page)

    @app.get("/api/info", summary="Where the scene is, what is loaded")
    def info() -> dict[str, Any]:
        return {"viser_url": viser_url(), "viser_port": getattr(app.state, "viser_port", None), "scenario": sb.scenario.name, "docs": "/docs"}

    # ---------------------------------------------------------------- scenarios
    @app.get("/api/scenarios", summary="Scenario files in the scenarios folder")
    def scenarios() -> list[dict]:
        return cat.scenarios()

    @app.get("/api/scenarios/{name}", summary="One scenario file")
    def get_scenario(name: str) -> dict:
        path = cat.scenario_path(_name(name))
        if not path.is_file():
            raise HTTPException(404, f"unknown scenario {name!r}")
        try:
            return load_scenario(name, cat.scenario_dir).model_dump(mode="json")
        except ScenarioError as e:
            raise HTTPException(500, str(e)) from None

    @app.put("/api/scenarios/{name}", summary="Write a scenario file (atomic)", status_code=200)
    def put_scenario(
        name: str,
        scenario: Scenario,
        overwrite: Annotated[bool, Query(description="Confirm overwriting a shipped scenario.")] = False,
    ) -> JSONResponse:
        _name(name)
        if scenario.name != name:
            raise unprocessable(["body", "name"], f"the body's name {scenario.name!r} differs from the path's {name!r}")
        try:
            editor.check_layout(scenario)
            editor.check_generation(scenario)
        except EditError as e:
            raise unprocessable(["body"], str(e)) from None
        path = cat.scenario_path(name)
        existed = path.exists()
        if existed and name in cat.shipped and not overwrite:
            raise HTTPException(409, f"{name} is a shipped scenario: pass overwrite=true to replace it")
        path = save_scenario(scenario, cat.scenario_dir, name)
        return JSONResponse({"name": name, "path": str(path), "created": not existed}, status_code=200 if existed else 201)

    @app.delete("/api/scenarios/{name}", summary="Delete a scenario file")
    def delete_scenario(
        name: str, force: Annotated[bool, Query(description="Confirm deleting a shipped scenario.")] = False
    ) -> dict:
        path = cat.scenario_path(_name(name))
        if not path.is_file():
            raise HTTPException(404, f"unknown scenario {name!r}")
        if name in cat.shipped and not force:
            raise HTTPException(409, f"{name} is a shipped scenario: pass force=true to delete it")
        path.unlink()
        return {"deleted": name}

    @app.get("/api/scenario", summary="The live scenario (as the editor holds it)")
    def live_scenario() -> dict:
        with sb.lock:
            return sb.scenario.model_dump(mode="json")

    @app.post("/api/scenario/load", summary="Load a scenario file into the sandbox")
    def load_live(body: LoadIn) -> dict:
        _name_in_body(body.name)
        if not cat.scenario_path(body.name).is_file():
            raise HTTPException(404, f"unknown scenario {body.name!r}")
        try:
            sb.load(load_scenario(body.name, cat.scenario_dir))
        except (ScenarioError, EditError) as e:
            raise unprocessable(["body", "name"], str(e)) from None
        return sb.state_json()

    def _name_in_body(name: str) -> None:
        try:
            check_name(name)
        except ScenarioError as e:
            raise unprocessable(["body", "name"], str(e)) from None

    # ------------------------------------------------------------- checkpoints
    @app.get("/api/checkpoints", summary="Policy checkpoints (checkpoints/NAME/policy.pt)")
    def checkpoints() -> list[dict]:
        return cat.checkpoints()

    @app.get("/api/policies", summary="Policies a robot can run")
    def policies() -> dict:
        return {"policies": cat.policy_names(), "best": sb.best_policy()}

    @app.get("/api/recordings", summary="Rerun recordings (.rrd) of training runs and checkpoints")
    def recordings() -> list[dict]:
        return cat.recordings()

    # -------------------------------------------------------------------- state
    @app.get("/api/state", summary="The live world")
    def state() -> dict:
        return sb.state_json()

    @app.post("/api/sim/play", summary="Start playback")
    def play() -> dict:
        try:
            sb.play()
        except EditError as e:  # the next episode could not be drawn
            raise unprocessable(["body"], str(e)) from None
        return sb.state_json()

    @app.post("/api/sim/pause", summary="Pause playback")
    def pause() -> dict:
        sb.pause()
        return sb.state_json()

    @app.post("/api/sim/step", summary="Advance the simulation")
    def step(body: Annotated[StepIn | None, Body()] = None) -> dict:
        n = sb.step((body or StepIn()).steps)
        return sb.state_json() | {"stepped": n}

    @app.post("/api/sim/reset", summary="Start the episode again")
    def reset(body: Annotated[ResetIn | None, Body()] = None) -> dict:
        try:
            sb.reset((body or ResetIn()).seed)
        except EditError as e:
            raise unprocessable(["body", "seed"], str(e)) from None
        return sb.state_json()

    @app.post("/api/sim/settings", summary="Playback speed, looping, selected robot")
    def settings(body: SettingsIn) -> dict:
        if body.selected is not None:
            try:
                sb.select(body.selected)
            except IndexError as e:
                raise unprocessable(["body", "selected"], str(e)) from None
        if body.speed is not None:
            sb.set_speed(body.speed)
        if body.loop is not None:
            with sb.lock:
                sb.loop = body.loop
        return sb.state_json()

    @app.post("/api/policy", summary="Set the policy of one robot or of all")
    def set_policy(body: PolicyIn) -> dict:
        robot = None if body.robot == "all" else body.robot
        try:
            name = sb.set_policy(robot, body.policy)
        except KeyError as e:
            raise unprocessable(["body", "policy"], str(e.args[0])) from None
        except IndexError as e:
            raise unprocessable(["body", "robot"], str(e)) from None
        except (ValueError, CheckpointError) as e:
            raise unprocessable(["body", "policy"], str(e)) from None
        return {"robot": body.robot, "policy": name, "policies": list(sb.policy_specs)}

    # ----------------------------------------------------------------- editing
    @app.post("/api/entities", summary="Place an entity (as the editor does)", status_code=201)
    def add_entity(body: Annotated[EntityIn, Body()]) -> dict:
        try:
            if body.kind == "obstacle":
                sc = sb.edit(lambda s: editor.add_obstacle(s, body.x, body.y, body.radius))
                index = len(sc.obstacles.fixed) - 1
            elif body.kind == "wall":
                sc = sb.edit(lambda s: editor.add_wall(s, body.start, body.end))
                index = len(sc.walls) - 1
            else:
                op = editor.add_human if body.kind == "human" else editor.add_robot
                sc = sb.edit(lambda s: op(s, body.start, body.goal))
                index = len((sc.humans if body.kind == "human" else sc.robots).fixed) - 1
        except EditError as e:
            raise unprocessable(["body"], str(e)) from None
        return {"kind": body.kind, "index": index, "scenario": sc.model_dump(mode="json")}

    @app.delete("/api/entities/{kind}/{index}", summary="Delete an entity of the live scenario")
    def delete_entity(kind: Literal["obstacle", "wall", "human", "robot"], index: int) -> dict:
        try:
            editor.entity_point(sb.editable_scenario(), (kind, index))
        except EditError as e:
            raise HTTPException(404, str(e)) from None
        try:
            sc = sb.edit(lambda s: editor.delete(s, (kind, index)))
        except EditError as e:
            raise HTTPException(409, str(e)) from None
        return {"deleted": [kind, index], "scenario": sc.model_dump(mode="json")}

    @app.post("/api/scenario/randomise", summary="A new random draw from the generation parameters")
    def randomise(body: Annotated[ResetIn | None, Body()] = None) -> dict:
        try:
            sb.randomise((body or ResetIn()).seed)
        except EditError as e:
            raise unprocessable(["body"], str(e)) from None
        return sb.state_json()

    return app


__all__ = ["create_app", "TickThread"]
