"""The Rerun blueprints (``rerun.blueprint``, rerun-sdk 0.41) that make a recording open readable
rather than as the viewer's automatic grid of one small panel per entity.

- :func:`training_blueprint` (``train.rrd``, application id ``hamron-train``): a "Training" tab
  (success, collision, timeout, return, SPS, reward terms, intrusion), a "Losses" tab (one plot
  per ``losses/*`` name, learning rate) and an "Episodes" tab (one 2D view per evaluation episode,
  the newest first).
- :func:`sandbox_blueprint` (``recordings/NAME.rrd``, ``hamron-sandbox``): an "Episodes" tab, one
  sub-tab per episode with its 2D view and its reward terms as time series.

Facts of 0.41 these follow. The time panel (its timeline and slider) is one for the whole viewer,
not one per tab or view, and a time series view is empty on a timeline its scalars are not logged
on. So a training recording opens on the ``step`` timeline, where the charts read, with the
cursor following the latest step (a file otherwise starts playing from its first step, where the
later episodes have not happened yet); in the Episodes tab each episode shows its last frame
there, and switching the time panel to ``sim_time`` scrubs it. A sandbox recording opens on ``sim_time``. Each episode gets its own view
(origin = its subtree): one view over all of them would draw every episode on top of the others,
since they share ``sim_time``. Only the newest :data:`MAX_EPISODE_VIEWS` get a view; older ones
stay in the recording (streams panel). A blueprint is sent as its own store in the file
(``RrdReader(path).blueprints()``); the writers add it when they finish a file, from the entity
paths the file holds (:func:`~hamron.recording.layout.episode_roots`).
"""

from __future__ import annotations

from collections.abc import Iterable

import rerun.blueprint as rrb
from rerun.encodings import TimeRange, TimeRangeBoundary

from hamron.recording.layout import EPISODES_ROOT, EVAL_ROOT, REWARD, SIM_TIME, STEP, episode_roots
from hamron.sim.simulator import REWARD_TERMS

MAX_EPISODE_VIEWS = 12  # newest episodes that get a view of their own
REWARD_TERM_NAMES = tuple(t.split("/", 1)[1] for t in REWARD_TERMS)  # "collision", ...: the sandbox's per-term entities
# The trainer's scalars (hamron/train/ppo.py), grouped into the plots of the Training tab.
TRAINING_PLOTS = (
    ("Success rate", ("charts/success_rate",)),
    ("Collision rate", ("charts/collision_rate", "charts/collision_human_rate", "charts/collision_robot_rate",
                        "charts/collision_obstacle_rate", "charts/collision_wall_rate")),
    ("Timeout rate", ("charts/timeout_rate",)),
    ("Episodic return", ("charts/episodic_return",)),
    ("SPS (robot-steps/s)", ("charts/SPS",)),
    ("Reward terms (per robot-step)", tuple(f"{REWARD}/{t}" for t in REWARD_TERM_NAMES)),
    ("Intrusion ratio (%)", ("charts/intrusion_ratio", "charts/intrusion_ratio_pred")),
)  # fmt: skip
LOSSES = ("policy_loss", "value_loss", "entropy", "approx_kl", "clipfrac", "grad_norm", "explained_variance")
LOSSES_ROOT = "losses"
LEARNING_RATE = "charts/learning_rate"


def _slash(path: str) -> str:
    return "/" + path.strip("/")


# A plot shows its whole timeline (the run so far), not a window around the time cursor.
WHOLE_RUN = rrb.archetypes.TimeAxis(view_range=TimeRange(start=TimeRangeBoundary.infinite(), end=TimeRangeBoundary.infinite()))


def _plot(name: str, paths: Iterable[str]) -> rrb.TimeSeriesView:
    return rrb.TimeSeriesView(origin="/", contents=[_slash(p) for p in paths], name=name, axis_x=WHOLE_RUN)


def _loss_names(paths: Iterable[str]) -> list[str]:
    """The ``losses/*`` names: the trainer's known ones, then any other the recording holds."""
    found = {p.strip("/").split("/", 1)[1] for p in paths if p.strip("/").startswith(LOSSES_ROOT + "/")}
    return [*LOSSES, *sorted(found - set(LOSSES))]


def _episode_label(root: str) -> str:
    """``eval/step_00040000/ep_1`` -> ``step 40,000 ep 1``; ``episodes/ep_0003`` -> ``episode 3``."""
    parts = root.split("/")
    if parts[0] == EVAL_ROOT:
        label = f"step {int(parts[1].removeprefix('step_')):,}"
        return label + (f" ep {parts[2].removeprefix('ep_')}" if len(parts) > 2 else "")
    return f"episode {int(parts[-1].removeprefix('ep_'))}"


def _newest(roots: list[str]) -> list[str]:
    """The newest :data:`MAX_EPISODE_VIEWS` roots, newest first (zero-padded names sort by time)."""
    return sorted(roots, reverse=True)[:MAX_EPISODE_VIEWS]


def _world_view(root: str, name: str) -> rrb.Spatial2DView:
    return rrb.Spatial2DView(origin=_slash(root), contents=["$origin/**", f"- $origin/{REWARD}/**"], name=name)


def training_blueprint(paths: Iterable[str] = ()) -> rrb.Blueprint:
    """The blueprint of a training recording that holds the entity ``paths`` (none: the layout
    for a recording that has no evaluation episode yet)."""
    paths = list(paths)
    roots = _newest([r for r in episode_roots(paths) if r.startswith(EVAL_ROOT + "/")])
    training = rrb.Grid(*[_plot(name, names) for name, names in TRAINING_PLOTS], grid_columns=3, name="Training")
    losses = rrb.Grid(
        *[_plot(n, [f"{LOSSES_ROOT}/{n}"]) for n in _loss_names(paths)], _plot("learning rate", [LEARNING_RATE]),
        grid_columns=3, name="Losses",
    )  # fmt: skip
    if roots:
        episodes = rrb.Tabs(*[_world_view(r, _episode_label(r)) for r in roots], active_tab=0, name="Episodes")
    else:
        episodes = rrb.Spatial2DView(origin=_slash(EVAL_ROOT), name="Episodes")
    return rrb.Blueprint(
        rrb.Tabs(training, losses, episodes, active_tab=0),
        rrb.TimePanel(timeline=STEP, play_state="following", expanded=True),  # at the latest step: every episode drawn
        collapse_panels=False,
    )


def sandbox_blueprint(paths: Iterable[str] = ()) -> rrb.Blueprint:
    """The blueprint of a sandbox recording that holds the entity ``paths``: per episode (the
    newest first) its 2D view beside one time series per reward term (a line per robot)."""
    roots = _newest([r for r in episode_roots(paths) if r.startswith(EPISODES_ROOT + "/")])
    tabs = [
        rrb.Horizontal(
            _world_view(r, _episode_label(r)),
            rrb.Vertical(*[rrb.TimeSeriesView(origin=f"{_slash(r)}/{REWARD}/{t}", name=t) for t in REWARD_TERM_NAMES]),
            column_shares=[3, 2],
            name=_episode_label(r),
        )
        for r in roots
    ]
    episodes = rrb.Tabs(*tabs, active_tab=0, name="Episodes") if tabs else rrb.Spatial2DView(origin=_slash(EPISODES_ROOT), name="Episodes")
    return rrb.Blueprint(rrb.Tabs(episodes, active_tab=0), rrb.TimePanel(timeline=SIM_TIME, expanded=True), collapse_panels=False)
