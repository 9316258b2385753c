"""Property tests of scenario files (hypothesis): near-valid documents are refused by name, or run.

A document starts from a valid scenario (the shipped ones, small fixed-entity ones), written out
with every field (the simulator settings too), and gets one field broken: a wrong type, a
non-finite number (written as JSON's ``NaN``/``Infinity`` literals, which Python's parser reads),
a negative, huge or tiny value, the largest or smallest value the schema allows, a point out of the arena, one entity put on another, an unknown
key; a few are left valid or nudged. Each document is then either

- refused: :class:`ScenarioError` whose message names the broken field (or, for a world check,
  the entities it concerns), or a :class:`GenerationError` at reset that says why; or
- run: it loads, resets and steps 50 steps with finite state, observations and rewards.

Anything else (another exception, a NaN anywhere) fails. Deterministic (``derandomize``).
"""

from __future__ import annotations

import copy
import json
import math
import typing
from dataclasses import fields

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from pydantic import BaseModel

from hamron.sim.scenario import Scenario, ScenarioError, load_scenario, parse_scenario
from hamron.sim.simulator import Simulator
from hamron.sim.spawn import GenerationError

SHIPPED = ["paper_default", "open_crossing", "corridor", "doorway", "dense_crowd", "office"]
STEPS = 50
SMALL_CASES = 1200  # small fixed-entity documents
SHIPPED_CASES = 300  # the shipped scenarios (bigger: fewer runs)
GROUP_WORDS = ("robots", "humans", "obstacles", "walls", "arena", "crowded")


def small_documents() -> list[dict]:
    """Small valid scenarios: few fixed entities (cheap to step), one with random parts."""
    fixed = {
        "name": "small_fixed",
        "walls": [{"start": [-2.0, 4.0], "end": [2.0, 4.0]}],
        "obstacles": {"fixed": [{"x": 1.5, "y": 1.5, "radius": 0.4}, {"x": -2.0, "y": -2.0, "radius": 0.5}]},
        "humans": {"mode": "static", "fixed": [{"start": [0.0, -3.0], "goal": [0.0, 3.0]}, {"start": [3.0, 0.0], "goal": [-3.0, 0.0]}]},
        "robots": {"fixed": [{"start": [-4.5, 0.0], "goal": [4.5, 0.0]}, {"start": [-4.5, -4.0], "goal": [4.5, 4.5]}]},
    }
    drawn = {
        "name": "small_drawn",
        "obstacles": {"random": {"count": 3, "radius_min": 0.2, "radius_max": 0.5}},
        "humans": {"mode": "circle_crossing", "count": 3},
        "robots": {"count": 2},
    }
    return [full_document(d) for d in (fixed, drawn)]


def full_document(data: dict) -> dict:
    """The document with every field written out (defaults included), as JSON data."""
    return json.loads(parse_scenario(json.dumps(data)).model_dump_json())


def shipped_documents() -> list[dict]:
    return [json.loads(load_scenario(name).model_dump_json()) for name in SHIPPED]


def leaves(doc, path=()) -> list[tuple]:
    """Paths to every scalar in a JSON document (list items by index)."""
    if isinstance(doc, dict):
        return [p for k, v in doc.items() for p in leaves(v, (*path, k))]
    if isinstance(doc, list):
        return [p for i, v in enumerate(doc) for p in leaves(v, (*path, i))]
    return [path]


def dicts(doc, path=()) -> list[tuple]:
    """Paths to every object in a JSON document (the root included)."""
    found = [path] if isinstance(doc, dict) else []
    children = doc.items() if isinstance(doc, dict) else enumerate(doc) if isinstance(doc, list) else ()
    return found + [p for k, v in children for p in dicts(v, (*path, k))]


def get(doc, path):
    for k in path:
        doc = doc[k]
    return doc


def put(doc, path, value) -> None:
    get(doc, path[:-1])[path[-1]] = value


def points(doc) -> list[tuple]:
    """Paths to every [x, y] point and obstacle centre of a document."""
    found = [(*p, k) for p in dicts(doc) for k in ("start", "end", "goal") if k in get(doc, p)]
    return found + [p for p in dicts(doc) if {"x", "y", "radius"} <= set(get(doc, p))]


def bounds(path: tuple) -> tuple[float | None, float | None]:
    """The schema's (lowest, highest) allowed value of the number at ``path`` (None: unbounded)."""
    cls, field = Scenario, None
    for key in path:
        if isinstance(key, int):
            continue
        field = cls.model_fields[key]
        inner = typing.get_args(field.annotation) or (field.annotation,)
        cls = next((t for t in inner if isinstance(t, type) and issubclass(t, BaseModel)), None)
        if cls is None:
            break
    low = high = None
    for rule in field.metadata if field is not None else ():
        low = getattr(rule, "ge", getattr(rule, "gt", low))
        high = getattr(rule, "le", getattr(rule, "lt", high))
    return low, high


WRONG_TYPES = ["ten", None, True, [], {}, [1.0, 2.0, 3.0]]
NON_FINITE = [math.nan, math.inf, -math.inf]
HUGE = [1e300, 1e12, 10**30, 4097, 257]


@st.composite
def near_valid(draw, bases: list[dict]) -> tuple[dict, tuple, str]:
    """(document, the path broken, how): one base document with one field broken."""
    doc = copy.deepcopy(draw(st.sampled_from(bases)))
    how = draw(st.sampled_from(["type", "non_finite", "negative", "huge", "tiny", "extreme", "outside", "overlap", "unknown_key", "nudge", "valid"]))
    if how == "unknown_key":
        where = draw(st.sampled_from(dicts(doc)))
        key = draw(st.sampled_from(["colour", "radius_maximum", "cuont", "Robots"]))
        get(doc, where)[key] = 1
        return doc, (*where, key), how
    if how in ("outside", "overlap"):
        pts = points(doc)
        if not pts:
            return doc, (), "valid"
        where = draw(st.sampled_from(pts))
        half = doc["arena_size"] / 2
        if how == "outside":
            value = [draw(st.sampled_from([half + 0.01, -half - 1.0, 3 * half])), 0.0]
        else:  # onto another entity's point
            other = get(doc, draw(st.sampled_from(pts)))
            value = [other["x"], other["y"]] if isinstance(other, dict) else list(other)
        if isinstance(get(doc, where), dict):
            get(doc, where).update(x=value[0], y=value[1])
        else:
            put(doc, where, value)
        return doc, where, how
    numbers = [p for p in leaves(doc) if isinstance(get(doc, p), (int, float)) and not isinstance(get(doc, p), bool)]
    where = draw(st.sampled_from(numbers if how != "type" else leaves(doc)))
    old = get(doc, where)
    if how == "type":
        value = draw(st.sampled_from([v for v in WRONG_TYPES if type(v) is not type(old)]))
    elif how == "non_finite":
        value = draw(st.sampled_from(NON_FINITE))
    elif how == "negative":
        value = -abs(old) - draw(st.sampled_from([0, 1, 0.5]))
    elif how == "huge":
        value = draw(st.sampled_from(HUGE))
    elif how == "tiny":
        value = draw(st.sampled_from([0, 1e-300, 1e-6]))
    elif how == "extreme":  # the largest or smallest value the schema allows: must still run finite
        low, high = bounds(where)
        ends = [v for v in (high, low) if v is not None] or [old]
        value = draw(st.sampled_from(ends))
        value = (value + 1e-9 if value == 0 and isinstance(old, float) else value)
    elif how == "nudge":
        value = old * draw(st.sampled_from([0.9, 1.1, 2]))
        value = int(value) if isinstance(old, int) else value
    else:
        value = old
    put(doc, where, value)
    return doc, where, how


def names_the_field(message: str, path: tuple) -> bool:
    """The message names the broken field: its key, or its dotted path, or (a world check) the
    group of entities it concerns."""
    keys = [str(k) for k in path if isinstance(k, str)]
    dotted = ".".join(str(k) for k in path)
    return bool(keys) and (keys[-1] in message or dotted in message or any(w in message for w in GROUP_WORDS))


def finite_state(state) -> list[str]:
    return [f.name for f in fields(state) if np.asarray(getattr(state, f.name)).dtype.kind == "f" and not np.isfinite(getattr(state, f.name)).all()]


def check_document(doc: dict, path: tuple, how: str, outcomes: dict) -> None:
    text = json.dumps(doc)  # non-finite numbers as the literals NaN / Infinity
    try:
        sc = parse_scenario(text, "fuzzed.json")
    except ScenarioError as e:
        assert names_the_field(str(e), path), (how, path, str(e))
        outcomes["refused"] = outcomes.get("refused", 0) + 1
        return
    assert how not in ("non_finite", "unknown_key"), (how, path, "loaded")  # the schema never lets these in
    sim = Simulator(sc, 1)
    rng = np.random.default_rng(0)
    try:
        state, obs = sim.reset(rng)
    except GenerationError as e:  # a world that the checks let through but cannot be drawn: says why
        assert str(e), (how, path)
        outcomes["not drawable"] = outcomes.get("not drawable", 0) + 1
        return
    speed = sc.sim.robot.pref_speed
    for t in range(STEPS):
        action = rng.uniform(-speed, speed, size=(1, sim.R, 2))
        state, out = sim.step(state, action, rng)
        assert finite_state(state) == [], (how, path, t, finite_state(state))
        for name in ("lidar", "state", "nodes"):
            assert np.isfinite(getattr(out.obs, name)).all(), (how, path, t, name)
        assert np.isfinite(out.reward).all(), (how, path, t)
    outcomes["ran"] = outcomes.get("ran", 0) + 1


def run_cases(bases: list[dict], examples: int) -> dict:
    outcomes: dict[str, int] = {}

    @settings(max_examples=examples, derandomize=True, deadline=None, database=None, suppress_health_check=list(HealthCheck))
    @given(case=near_valid(bases))
    def run(case) -> None:
        check_document(*case, outcomes)

    run()
    return outcomes


def test_small_near_valid_documents_are_refused_by_name_or_run():
    outcomes = run_cases(small_documents(), SMALL_CASES)
    assert sum(outcomes.values()) >= SMALL_CASES - 10  # hypothesis ran (about) every case
    assert outcomes.get("refused", 0) > SMALL_CASES / 2 and outcomes.get("ran", 0) > 50, outcomes


def test_shipped_near_valid_documents_are_refused_by_name_or_run():
    outcomes = run_cases(shipped_documents(), SHIPPED_CASES)
    assert sum(outcomes.values()) >= SHIPPED_CASES - 5
    assert outcomes.get("refused", 0) > SHIPPED_CASES / 2 and outcomes.get("ran", 0) > 5, outcomes


def test_the_breakages_are_caught_by_the_checks():
    # The property is not vacuous: each kind of breakage, applied where it must fail, is refused.
    doc = small_documents()[0]
    for path, value, word in [
        (("obstacles", "fixed", 0, "x"), math.nan, "finite"),
        (("robots", "fixed", 0, "start"), [math.inf, 0.0], "finite"),
        (("sim", "dt"), -0.25, "dt"),
        (("arena_size", ), 1e300, "arena_size"),
        (("sim", "lidar", "num_rays"), 10**9, "num_rays"),
        (("sim", "human", "social_force", "r"), 1e-6, "social_force.r"),  # made humans NaN on paper_default
        (("humans", "fixed", 0, "start"), [40.0, 0.0], "outside the arena"),
        (("robots", "fixed", 1, "start"), [-4.5, 0.0], "overlaps"),
    ]:  # fmt: skip
        broken = copy.deepcopy(doc)
        put(broken, path, value)
        try:
            parse_scenario(json.dumps(broken))
        except ScenarioError as e:
            assert word in str(e), (path, str(e))
        else:
            raise AssertionError(f"{path} = {value} was accepted")
