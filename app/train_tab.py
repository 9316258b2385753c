"""The GUI's "Train" tab: start a training run on the scene being edited (or a saved scenario),
follow it live (its numbers and a success/collision curve), stop it, resume it, let the robots
run its latest checkpoint, and open its live Rerun viewer.

Runs are the run manager's (:mod:`app.runs`): the tab reads their status and never keeps its
own; the tick thread calls :meth:`TrainPanel.refresh` about once a second.
"""

from __future__ import annotations

from argparse import ArgumentTypeError
from collections.abc import Callable

import numpy as np
import viser

from hamron import palette
from hamron.train.cli import parse_steps
from hamron.workspace import timestamped_name

from .runs import LIVE, RunError, RunManager, RunStatus, request_config
from .sandbox import Sandbox

LIVE_LABEL = "live (the scene being edited)"
NO_RUN = "(no run yet)"
Notify = Callable[..., None]  # (level, text, client=None)


def duration(seconds: float) -> str:
    """'42 s', '3.5 min', '1.2 h'."""
    if seconds < 120:
        return f"{seconds:.0f} s"
    return f"{seconds / 60:.1f} min" if seconds < 7200 else f"{seconds / 3600:.1f} h"


def run_text(st: RunStatus, viewer: str | None) -> str:
    """The status lines of one run (markdown)."""
    p = st.progress
    lines = [f"**{st.name}**: {st.status}" + (" (stopping: saving a checkpoint)" if st.stop_requested else "")]
    if p is not None:
        pct = 100.0 * p.step / p.total_steps if p.total_steps else 0.0
        lines.append(f"step {p.step:,} / {p.total_steps:,} ({pct:.0f}%) · update {p.update} / {p.num_updates}")
        fmt = lambda v, f: "n/a" if v is None else f.format(v)  # noqa: E731
        lines.append(f"success {fmt(p.success_rate, '{:.2f}')} · collision {fmt(p.collision_rate, '{:.2f}')} (last updates)")
        eta = f" · ETA {duration(p.eta_s)}" if st.status == "running" and p.eta_s is not None else ""
        lines.append(f"{fmt(p.sps, '{:.0f}')} steps/s{eta} · last checkpoint at step {fmt(p.last_checkpoint_step, '{:,}')}")
    elif st.status == "running":
        lines.append("starting (importing and compiling: the first update takes a few seconds)")
    if st.has_policy:
        lines.append(f"robots can run its latest checkpoint: policy `run:{st.name}`")
    if st.status == "failed" and st.log_tail:
        lines.append("last lines of train.log:\n```\n" + "\n".join(st.log_tail[-8:]) + "\n```")
    if viewer:
        lines.append(f"[Live Rerun viewer]({viewer})")
    return "  \n".join(lines)


class TrainPanel:
    """The Train tab's inputs and views; built inside the tab's ``with`` block."""

    def __init__(self, gui: viser.GuiApi, sandbox: Sandbox, runs: RunManager, notify: Notify, viewer_url: Callable[[], str | None] = lambda: None):
        self.sb, self.runs, self.notify, self.viewer_url = sandbox, runs, notify, viewer_url
        cat = sandbox.catalog
        gui.add_markdown("Train HAMRON (IPPO) on the scene you built, in a process of its own; watch it learn here and in Rerun.")
        self.name = gui.add_text("Run name", initial_value=timestamped_name(sandbox.scenario.name))
        self.scenario = gui.add_dropdown("Scenario", options=[LIVE_LABEL, *cat.scenario_names()], initial_value=LIVE_LABEL)
        self.robots = gui.add_number("Robots", initial_value=0, min=0, max=64, step=1, hint="robots per environment; 0: the scene's")
        self.steps = gui.add_text("Steps", initial_value="200k", hint="the budget in robot-steps: 200k, 2M")
        self.seed = gui.add_number("Seed", initial_value=0, min=0, step=1)
        gui.add_button("Train", icon=viser.Icon.BARBELL, color="green").on_click(lambda e: self.start(e.client))
        self.run = gui.add_dropdown("Run", options=[NO_RUN], initial_value=NO_RUN)
        self.status = gui.add_markdown("No run yet.")
        z = np.zeros(2)
        self.plot = gui.add_uplot(
            (np.arange(2, dtype=np.float64), z, z),
            ({"label": "step"}, *({"label": k, "stroke": c, "width": 1.5} for k, c in zip(("success", "collision"), palette.TRAINING_RATES, strict=True))),
            title="Training success / collision", aspect=1.8, scales={"x": {"time": False}, "y": {"range": [0.0, 1.0]}},
        )  # fmt: skip
        gui.add_button("Stop", icon=viser.Icon.PLAYER_STOP).on_click(lambda e: self._act("stop", e.client))
        gui.add_button("Resume", icon=viser.Icon.PLAYER_PLAY).on_click(lambda e: self._act("resume", e.client))
        gui.add_button("Robots run this run", icon=viser.Icon.ROBOT).on_click(lambda e: self.watch(e.client))
        self._shown: tuple | None = None
        self.refresh()

    # ----------------------------------------------------------------- actions
    def start(self, client=None) -> RunStatus | None:
        """Start a run from the tab's inputs; errors go to the user, nothing starts."""
        scenario = LIVE if self.scenario.value == LIVE_LABEL else self.scenario.value
        try:
            steps = parse_steps(self.steps.value)
            config, live = request_config(
                self.sb.catalog, scenario, int(self.robots.value) or None, steps, {"seed": int(self.seed.value)}, self.sb.editable_scenario
            )
            st = self.runs.start(self.name.value.strip(), config, live_scenario=live)
        except (RunError, ValueError, ArgumentTypeError) as e:  # parse_steps raises ArgumentTypeError
            self.notify("error", f"training refused: {e}", client)
            return None
        self.notify("info", f"training {st.name} on {config.scenario} for {config.total_steps:,} steps", client)
        self.name.value = timestamped_name(self.sb.scenario.name)
        self.refresh(select=st.name)
        return st

    def _selected(self) -> str | None:
        return None if self.run.value == NO_RUN else self.run.value

    def _act(self, what: str, client=None) -> None:
        name = self._selected()
        if name is None:
            self.notify("error", "no run selected", client)
            return
        try:
            getattr(self.runs, what)(name)
        except (RunError, ValueError) as e:  # ValueError: a setting a resumed run keeps
            self.notify("error", f"{what} refused: {e}", client)
            return
        self.notify("info", f"{name}: {'stop sent (it saves and exits)' if what == 'stop' else 'resumed'}", client)
        self.refresh()

    def watch(self, client=None) -> None:
        """Every robot runs the selected run's latest checkpoint (``run:NAME``)."""
        name = self._selected()
        if name is None:
            self.notify("error", "no run selected", client)
            return
        try:
            self.sb.set_policy(None, f"run:{name}")
        except (KeyError, ValueError, IndexError) as e:
            self.notify("error", f"policy refused: {e}", client)
            return
        self.notify("info", f"every robot now runs the latest checkpoint of {name}", client)

    # ----------------------------------------------------------------- views
    def refresh(self, select: str | None = None) -> None:
        """Mirror the runs (the tick thread calls this about once a second)."""
        statuses = {st.name: st for st in self.runs.statuses()}
        names = list(statuses) or [NO_RUN]
        if list(self.run.options) != names:
            self.run.options = names
        if select is not None and select in names:
            self.run.value = select
        elif self.run.value not in names:
            running = [n for n, st in statuses.items() if st.status == "running"]
            self.run.value = running[-1] if running else names[-1]
        options = [LIVE_LABEL, *self.sb.catalog.scenario_names()]
        if list(self.scenario.options) != options:
            self.scenario.options = options
        st = statuses.get(self.run.value)
        if st is None:
            return
        p = st.progress
        shown = (st.name, st.status, st.stop_requested, p and p.updated_at)
        if shown == self._shown:
            return  # nothing new: leave the widgets (and the clients) alone
        self._shown = shown
        self.status.content = run_text(st, self.viewer_url())
        history = p.history if p is not None else []
        if len(history) >= 2:
            h = np.array([[s, np.nan if a is None else a, np.nan if b is None else b] for s, a, b in history], dtype=np.float64)
            self.plot.data = (h[:, 0], h[:, 1], h[:, 2])
        else:
            z = np.zeros(2)
            self.plot.data = (np.arange(2, dtype=np.float64), z, z)


__all__ = ["TrainPanel", "run_text"]
