"""The files behind ``run:NAME`` policies: a run's ``policy.pt``, its versions, and loading one.

The trainer replaces ``runs/NAME/policy.pt`` by a rename at every checkpoint, so a reader never
sees half a file; a version is told apart by one stat (:data:`Stamp`). The sandbox
(:meth:`app.sandbox.Sandbox.check_runs`) keeps a :class:`RunWatch` per run policy in use.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from hamron.policy.base import Policy
from hamron.policy.checkpoint import CheckpointError, build_net, check_compatible, read_checkpoint, trained_planner
from hamron.policy.learned import LearnedPolicy
from hamron.policy.networks import DEFAULT_ARCH
from hamron.sim.config import SimConfig

RELOAD_MODES = ("episode", "now")  # when a new policy.pt of a run:NAME policy replaces the weights in use
MISSING = (-1, -1, -1)  # the stamp of a file that is not there
# A file's version, from one stat: (st_ino, st_mtime_ns, st_size). The inode tells apart two
# versions written within one tick of a coarse file-system clock: each write-then-rename
# brings a new file (created while the old one still exists, so never with its inode).
Stamp = tuple[int, int, int]


def stamp_of(st) -> Stamp:
    return st.st_ino, st.st_mtime_ns, st.st_size


def file_stamp(path: Path) -> Stamp:
    try:
        return stamp_of(path.stat())
    except OSError:
        return MISSING


@dataclass(frozen=True)
class RunVersion:
    """One version of a run's ``policy.pt``."""

    stamp: Stamp
    step: int | None  # progress.global_step of the export (None when the file has none)
    modified: float  # the file's mtime (s since the epoch)


@dataclass(frozen=True)
class RunWatch:
    """What the sandbox knows of the file behind one ``run:NAME`` policy. Replaced, never
    changed, so that a failed scenario swap can put the old table back as it was."""

    path: Path
    loaded: RunVersion  # the version whose weights the robots run
    pending: tuple[Policy, RunVersion] | None = None  # a newer version, loaded, waiting for the next episode
    failed: Stamp | None = None  # the newest version that failed to load (reported once)
    error: str | None = None  # why it failed

    def is_new(self, stamp: Stamp) -> bool:
        """Whether the file's version ``stamp`` is one not loaded, waiting or failed already."""
        return stamp not in (self.loaded.stamp, self.failed) and (self.pending is None or stamp != self.pending[1].stamp)


def load_run_policy(path: Path, sim: SimConfig, name: str) -> tuple[LearnedPolicy, RunVersion]:
    """A ready-to-act policy from a run's ``policy.pt`` and the version it came from, from one
    read of the file, with the global planner it was trained with (``Policy.planner``: a run
    trained with waypoints runs with them). CheckpointError (one line) when it cannot be used here."""
    try:
        st = path.stat()  # before the read: a rename in between shows as a newer version at the next check
    except OSError as e:
        raise CheckpointError(f"{path}: {e.strerror or e}") from None
    data = read_checkpoint(path)
    net = build_net(data, path)
    check_compatible(net.cfg, sim, path)
    policy = LearnedPolicy(sim, net, deterministic=True, name=f"{data.get('arch', DEFAULT_ARCH)}:{name}")
    policy.planner = trained_planner(data)
    progress = data.get("progress")
    step = progress.get("global_step") if isinstance(progress, dict) else None
    return policy, RunVersion(stamp_of(st), step if isinstance(step, int) else None, st.st_mtime)
