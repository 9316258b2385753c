"""Who closed in: for every collision of a robot with a human in an evaluation, how fast the robot
and the human were moving toward each other in the step of the contact.

The humans of the shipped scenes do not see robots (the paper's setting), so a robot can be run
into by a human it could not outrun. Prints, per policy and scenario, the collisions, the mean
speeds toward each other (the robot's commanded velocity; the human's social-force velocity),
the share where the robot was not closing in at all (at most 0.05 m/s toward the human) and the
share where the human closed in faster than the robot. Run::

    python bench/collision_approach.py hamron_generalist_3r:dense_crowd hamron_paper_default_3r:paper_default orca:dense_crowd
"""

from __future__ import annotations

import numpy as np
from policy_pairs import parse_pairs

from hamron.evaluate import evaluate
from hamron.policy.registry import load_policy
from hamron.sim.dynamics import robot_velocity
from hamron.sim.scenario import load_scenario
from hamron.sim.state import COLLISION_HUMAN, State

NOT_CLOSING = 0.05  # m/s toward the human: the robot was standing or turning away


def approaches(policy_name: str, scenario_name: str, episodes: int, seed: int) -> tuple[np.ndarray, int]:
    """``[k, 2]`` (robot toward the human, human toward the robot; m/s) for the k robot-human
    collisions, and the robot-episodes."""
    sc = load_scenario(scenario_name)
    policy = load_policy(policy_name, sc.sim)
    rows = []

    def watch(before: State, after: State, actions: np.ndarray, info: dict, running: np.ndarray) -> None:
        hit = (info["outcome"] == COLLISION_HUMAN) & running[:, None]
        if not hit.any():
            return
        v = np.empty(actions.shape)  # the robots' commanded world-frame velocities of the step
        robot_velocity(np.ascontiguousarray(actions, np.float64), before.robot_yaw, before.robot_speed, before.robot_active, v)
        for e, k in zip(*np.nonzero(hit), strict=True):
            d = before.human_pos[e] - before.robot_pos[e, k]
            h = int(np.argmin(np.linalg.norm(d, axis=-1) - before.human_radius[e]))  # the human it met
            u = d[h] / np.linalg.norm(d[h])  # robot -> human
            rows.append((float(v[e, k] @ u), float(-after.human_vel[e, h] @ u)))

    log = evaluate(policy, sc, episodes, seed=seed, watch=watch)
    return np.array(rows).reshape(-1, 2), len(log)


def main() -> None:
    pairs, args = parse_pairs(__doc__)
    for policy_name, scenario_name in pairs:
        a, n = approaches(policy_name, scenario_name, args.episodes, args.seed)
        if not len(a):
            print(f"{policy_name} on {scenario_name} (seed {args.seed}): no collision with a human in {n} robot-episodes")
            continue
        print(
            f"{policy_name} on {scenario_name} (seed {args.seed}): {len(a)} collisions with humans in {n} robot-episodes;"
            f" toward each other: robot {a[:, 0].mean():.2f} m/s, human {a[:, 1].mean():.2f} m/s;"
            f" robot not closing in: {np.mean(a[:, 0] <= NOT_CLOSING):.2f}; human closing faster: {np.mean(a[:, 1] > a[:, 0]):.2f}"
        )


if __name__ == "__main__":
    main()
