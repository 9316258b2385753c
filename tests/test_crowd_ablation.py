"""bench/crowd_ablation.py: the crowd taken apart, and the crowd's own flow."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import numpy as np

from hamron.sim.scenario import load_scenario

BENCH = Path(__file__).resolve().parents[1] / "bench"
sys.path.insert(0, str(BENCH))  # the script imports its sibling policy_pairs, as it does when run
_SPEC = importlib.util.spec_from_file_location("crowd_ablation", BENCH / "crowd_ablation.py")
crowd_ablation = importlib.util.module_from_spec(_SPEC)
_SPEC.loader.exec_module(crowd_ablation)


def test_each_variant_takes_out_one_part_of_the_crowd_and_keeps_the_rest():
    sc = load_scenario("doorway")
    v = crowd_ablation.variants(sc)
    assert list(v) == [
        "as it is", "without the fixed walkers", "without the random humans", "without any human", "with one robot",
        "with humans who see robots", "... and keep apart (V0 = 10)",
    ]  # fmt: skip
    assert v["as it is"] == sc
    assert v["without the fixed walkers"].humans.fixed == [] and v["without the fixed walkers"].humans.count == sc.humans.count
    assert v["without the random humans"].humans.count == 0 and v["without the random humans"].humans.fixed == sc.humans.fixed
    assert v["without any human"].humans.count == 0 and not v["without any human"].humans.fixed
    one = v["with one robot"]
    assert one.robots.count + len(one.robots.fixed) == 1 and one.walls == sc.walls and one.humans == sc.humans
    seeing = v["with humans who see robots"]
    assert seeing.sim.human.see_robots and seeing.model_copy(update={"sim": sc.sim}) == sc  # that setting alone
    firm = v["... and keep apart (V0 = 10)"].sim.human
    assert firm.see_robots and firm.social_force.v0 == 10.0 and firm.social_force.sigma == sc.sim.human.social_force.sigma
    # a scene without walkers offers no walker variant
    assert list(crowd_ablation.variants(load_scenario("paper_default"))) == [
        "as it is", "without the random humans", "with one robot", "with humans who see robots", "... and keep apart (V0 = 10)",
    ]  # fmt: skip


def test_the_doorway_walkers_jam_in_the_door_after_their_first_seconds():
    flow = crowd_ablation.crowd_flow(load_scenario("doorway"), episodes=8, seed=0)
    assert set(flow) == {"walkers"}  # doorway's random humans stand still: no flow of theirs
    walkers = flow["walkers"]
    assert len(walkers) == 5 and np.all((walkers >= 0) & (walkers <= 1.5))
    assert walkers[0] > 0.7  # walking freely towards the door
    assert walkers[1:].max() < 0.5  # then stuck in it, with every robot standing aside


def test_human_overlaps_counts_bodies_that_overlap():
    from tests.helpers import make_scenario

    # Two humans walking head-on along one line stop face to face 0.30 m apart (bodies of 0.3 m):
    # both overlap, one pair per step from then on; a third far off never does.
    sc = make_scenario(
        robots=[((-5.0, 5.0), (5.0, 5.0))], humans=[((-2.0, 0.0), (2.0, 0.0)), ((2.0, 0.0), (-2.0, 0.0)), ((-5.0, -5.0), (-5.0, -5.0))],
        max_steps=40,
    )
    ever, pairs = crowd_ablation.human_overlaps(sc, episodes=2, seed=0)
    assert ever == 2 / 3
    assert 0.5 < pairs < 1.0  # overlapping for the later part of the episode only
    apart = make_scenario(robots=[((-5.0, 5.0), (5.0, 5.0))], humans=[((-2.0, 0.0), (-2.0, 0.0)), ((2.0, 0.0), (2.0, 0.0))], max_steps=10)
    assert crowd_ablation.human_overlaps(apart, episodes=1, seed=0) == (0.0, 0.0)
