"""What the crowd costs a policy: one scenario evaluated as it is and with parts of its crowd
taken out, and how fast the crowd itself moves.

For each ``POLICY:SCENARIO`` prints success / collision / timeout (95% Wilson intervals) on the
same episodes for the scenario as it is, without its fixed walkers (``humans.fixed``), without
its randomly drawn humans (``humans.count``), without any human, with one robot, with humans who
see the robots (``sim.human.see_robots``), and with humans who see them and keep apart (the
social force's V0 at 10 instead of 2.1). Then the crowd's own flow with every robot
standing still: the walkers' and the random humans' mean speed as a share of their preferred
speed, in 5 s blocks of the episode. A share that falls and stays low is a jam of the crowd's
own making (the humans do not see robots), which no policy can clear. Last, how often the humans
overlap one another (centres closer than two radii, what would be a collision for a robot): the
share of humans that do so at least once in an episode, and the overlapping pairs per step, with
the scenario's V0 and with 10. Run::

    python bench/crowd_ablation.py hamron_generalist_3r:doorway hamron_generalist_3r:dense_crowd
"""

from __future__ import annotations

import numpy as np
from policy_pairs import parse_pairs

from hamron.evaluate import evaluate
from hamron.policy.registry import load_policy
from hamron.sim.env import VectorEnv
from hamron.sim.scenario import Robots, Scenario, load_scenario

BLOCK_S = 5.0  # s: the crowd's flow is averaged over blocks of this length
FIRM_V0 = 10.0  # m^2/s^2: a repulsion at which humans keep apart (CrowdNav's social-force policy's V0)


def variants(sc: Scenario) -> dict[str, Scenario]:
    """The scenario as it is and with parts of its crowd (or all robots but one) taken out."""
    humans = sc.humans
    out = {"as it is": sc}
    if humans.fixed:
        out["without the fixed walkers"] = sc.model_copy(update={"humans": humans.model_copy(update={"fixed": []})})
    if humans.count:
        out["without the random humans"] = sc.model_copy(update={"humans": humans.model_copy(update={"count": 0})})
    if humans.fixed and humans.count:
        out["without any human"] = sc.model_copy(update={"humans": humans.model_copy(update={"count": 0, "fixed": []})})
    if sc.robots.count + len(sc.robots.fixed) > 1:
        out["with one robot"] = sc.model_copy(update={"robots": Robots(count=1)})
    if humans.count or humans.fixed:
        if not sc.sim.human.see_robots:
            out["with humans who see robots"] = sc.with_crowd(see_robots=True)
        out[f"... and keep apart (V0 = {FIRM_V0:g})"] = sc.with_crowd(see_robots=True, v0=FIRM_V0)
    return {name: v.revalidate() for name, v in out.items()}


def crowd_with_robots_standing(sc: Scenario, episodes: int, seed: int):
    """The humans' states ``(env, positions [E, H, 2], velocities [E, H, 2])`` after each step of
    one episode per environment, every robot standing still."""
    env = VectorEnv(sc, num_envs=episodes, seed=seed, end_mode="remove")
    env.reset()
    still = np.zeros((episodes, env.num_robots, 2))
    for _ in range(sc.sim.max_steps):
        env.step(still)
        yield env, env.state.human_pos, env.state.human_vel


def crowd_flow(sc: Scenario, episodes: int, seed: int) -> dict[str, np.ndarray]:
    """Mean speed over preferred speed of the moving humans, per block of ``BLOCK_S``, with the
    robots standing still: ``{"walkers": [blocks], "random humans": [blocks]}`` (a group the
    scenario lacks, or one that stands still, is left out)."""
    steps = sc.sim.max_steps
    per_block = max(1, round(BLOCK_S / sc.sim.dt))
    share = []
    for env, _, vel in crowd_with_robots_standing(sc, episodes, seed):
        share.append(np.linalg.norm(vel, axis=-1) / np.maximum(env.state.human_speed, 1e-9))
    share = np.stack(share)  # [steps, E, H]
    moving = env.state.human_speed[0] > 0  # [H]: humans that walk at all
    walkers = np.arange(share.shape[2]) < len(sc.humans.fixed)  # the fixed humans come first
    n_blocks = steps // per_block
    out = {}
    for name, members in (("walkers", walkers), ("random humans", ~walkers)):
        sel = members & moving
        if sel.any():
            out[name] = share[: n_blocks * per_block, :, sel].reshape(n_blocks, -1).mean(axis=1)
    return out


def human_overlaps(sc: Scenario, episodes: int, seed: int) -> tuple[float, float]:
    """How much the humans overlap one another, robots standing: the share of humans whose body
    overlaps another's at least once in the episode, and the mean number of overlapping pairs
    per step."""
    touch = 2 * sc.sim.human.radius
    ever, pairs, steps = None, 0, 0
    for _, pos, _ in crowd_with_robots_standing(sc, episodes, seed):
        d = np.linalg.norm(pos[:, :, None] - pos[:, None], axis=-1)  # [E, H, H]
        close = d < touch
        close[:, np.arange(d.shape[1]), np.arange(d.shape[1])] = False
        ever = close.any(2) if ever is None else ever | close.any(2)
        pairs += close.sum() / 2
        steps += 1
    if ever is None or ever.size == 0:
        return 0.0, 0.0
    return float(ever.mean()), float(pairs / (steps * len(pos)))


def main() -> None:
    pairs, args = parse_pairs(__doc__)
    for policy_name, scenario_name in pairs:
        sc = load_scenario(scenario_name)
        policy = load_policy(policy_name, sc.sim)
        print(f"{policy_name} on {scenario_name}, seed {args.seed}, {args.episodes} episodes (success / collision / timeout):")
        for name, v in variants(sc).items():
            s = evaluate(policy, v, args.episodes, seed=args.seed).summary()
            print(f"  {name:28s} {s['success']} / {s['collision']} / {s['timeout']}")
        for name, blocks in crowd_flow(sc, args.episodes, args.seed).items():
            shares = ", ".join(f"{b:.2f}" for b in blocks)
            print(f"  {name}' speed / preferred speed, robots standing, per {BLOCK_S:g} s: {shares}")
        for label, crowd in (("", sc), (f" (V0 = {FIRM_V0:g})", sc.with_crowd(v0=FIRM_V0))):
            ever, pairs = human_overlaps(crowd, args.episodes, args.seed)
            print(f"  humans overlapping another{label}, robots standing: {ever:.2f} of them in an episode, {pairs:.2f} pairs per step")


if __name__ == "__main__":
    main()
