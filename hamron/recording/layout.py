"""The names a training recording is made of, shared by its writer and its reader.

Layout of a recording (application id ``hamron-train``):

- Scalars: entity path = the scalar's name (``charts/success_rate``, ``losses/policy_loss``,
  ``reward/collision``), ``rr.Scalars`` on the ``step`` timeline (sequence = training step).
- Evaluation worlds: one subtree per evaluation episode, ``eval/step_{S:08d}`` (and
  ``/ep_{k}`` when an episode number is given), each frame on two timelines: ``sim_time`` (a
  duration, seconds into the episode) and ``step`` (the training step S of the evaluation, the
  same for all its frames). Under it: the entities of :mod:`hamron.recording.world`. Pick an
  episode's subtree in the viewer and scrub ``sim_time``; the ``step`` timeline shows the last
  frame of every evaluation up to that step.

Layout of a sandbox recording (application id ``hamron-sandbox``, :mod:`hamron.recording.episodes`):
one subtree per sandbox episode, ``episodes/ep_{k:04d}``, each frame on the ``sim_time`` timeline
only; under it the same entities of :mod:`hamron.recording.world`, and ``reward/{term}`` (term =
the last part of each name in ``hamron.sim.simulator.REWARD_TERMS``): ``rr.Scalars`` with one value
per robot (series ``r0``, ``r1``, ...).

Both carry a blueprint (:mod:`hamron.recording.blueprint`) built from these names.
"""

from __future__ import annotations

APPLICATION_ID = "hamron-train"
STEP = "step"  # timeline: training step (robot-steps)
SIM_TIME = "sim_time"  # timeline: seconds into an evaluation episode
SANDBOX_APPLICATION_ID = "hamron-sandbox"
EVAL_ROOT = "eval"  # parent of every evaluation episode of a training recording
EPISODES_ROOT = "episodes"  # parent of every episode of a sandbox recording
REWARD = "reward"  # a sandbox episode's reward terms: {episode}/reward/{term}


def eval_prefix(step: int, episode: int | None = None) -> str:
    """Entity path of the evaluation episode drawn at training ``step``."""
    return f"{EVAL_ROOT}/step_{int(step):08d}" + ("" if episode is None else f"/ep_{int(episode)}")


def episode_prefix(episode: int) -> str:
    """Entity path of sandbox episode ``episode``."""
    return f"{EPISODES_ROOT}/ep_{int(episode):04d}"


def episode_roots(paths) -> list[str]:
    """The episode subtrees (``eval/step_S[/ep_k]`` or ``episodes/ep_k``) that ``paths`` (entity
    paths, with or without a leading '/') fall under, sorted. An episode's root is the parent of
    its ``robots`` entity: every drawn frame has one."""
    roots = set()
    for p in paths:
        parts = str(p).strip("/").split("/")
        if parts[0] in (EVAL_ROOT, EPISODES_ROOT) and "robots" in parts[1:]:
            roots.add("/".join(parts[: parts.index("robots", 1)]))
    return sorted(roots)
