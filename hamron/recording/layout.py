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
"""

from __future__ import annotations

APPLICATION_ID = "hamron-train"
STEP = "step"  # timeline: training step (robot-steps)
SIM_TIME = "sim_time"  # timeline: seconds into an evaluation episode


def eval_prefix(step: int, episode: int | None = None) -> str:
    """Entity path of the evaluation episode drawn at training ``step``."""
    return f"eval/step_{int(step):08d}" + ("" if episode is None else f"/ep_{int(episode)}")
