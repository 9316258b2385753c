"""The sandbox's Record toggle: while it is on, every frame the sandbox shows goes into
``WORKSPACE/recordings/NAME.rrd``, drawn as training's evaluation episodes are
(:mod:`hamron.recording.world`, :class:`~hamron.recording.episodes.EpisodeRecorder`).

A :class:`SandboxRecorder` is a frame hook of the sandbox (:meth:`Sandbox.on_frame`: called for
every step and episode start, with the sandbox's lock held, so the world it reads is the
frame's). The file appears, complete, when the recording stops.
"""

from __future__ import annotations

import threading
from pathlib import Path

import numpy as np

from hamron.recording.episodes import EpisodeRecorder
from hamron.recording.world import WorldFrame
from hamron.sim.scenario import check_name
from hamron.workspace import timestamped_name

from .sandbox import Sandbox, WorldSnapshot


class RecordingError(ValueError):
    """A recording that cannot start; the message says why."""


class BadRecordingName(RecordingError):
    """The name is not a plain name (letters, digits, '_' and '-')."""


class RecordingConflict(RecordingError):
    """The name is taken, or a recording is already running."""


class SandboxRecorder:
    """Starts and stops the recording of one sandbox's frames into ``directory``."""

    def __init__(self, sandbox: Sandbox, directory: Path):
        self.sb = sandbox
        self.directory = Path(directory)
        self.lock = threading.Lock()
        self._rec: EpisodeRecorder | None = None
        self._last: tuple | None = None  # (layout, episode, t) of the last frame logged

    @property
    def current(self) -> EpisodeRecorder | None:
        """The recording in progress (None when not recording)."""
        return self._rec

    def start(self, name: str | None = None) -> Path:
        """Record from the frame shown now into ``recordings/NAME.rrd`` (a new name)."""
        name = name or timestamped_name(self.sb.scenario.name)
        try:
            check_name(name)
        except ValueError as e:
            raise BadRecordingName(str(e)) from None
        path = self.directory / f"{name}.rrd"
        with self.lock:
            if self._rec is not None:
                raise RecordingConflict(f"already recording {self._rec.path.name}: stop it first")
            if path.exists():
                raise RecordingConflict(f"{path.name} exists: choose another name")
            self._rec = EpisodeRecorder(path, name)
            self._last = None
            self.sb.on_frame(self)  # only while recording: a hook costs a snapshot per step
        with self.sb.lock:  # the frame shown now is the first one
            self(self.sb.snapshot())
        return path

    def stop(self) -> EpisodeRecorder | None:
        """Finish the file (it appears at its name now); the recorder, or None when not recording."""
        with self.lock:
            rec, self._rec = self._rec, None
        self.sb.remove_frame_hook(self)
        if rec is not None:
            rec.close()
        return rec

    def __call__(self, snap: WorldSnapshot) -> None:
        """The frame hook (the sandbox's lock is held)."""
        rec = self._rec
        if rec is None:
            return
        key = (snap.layout, snap.episode, snap.t)
        if key == self._last:
            return
        self._last = key
        sb = self.sb
        learned = snap.learned[:, None]
        attention = keep = None
        if snap.learned.any():  # edges only for the robots whose policy has an interaction filter
            attention = np.where(learned, np.nan_to_num(snap.attention), 0.0)
            keep = learned & (np.nan_to_num(snap.keep) > 0.5)
        frame = WorldFrame.from_state(sb.sim, sb.state, 0, snap.lidar, attention, keep, nodes=sb.obs.nodes[0], mask=sb.obs.mask[0])
        terms = snap.terms[-1] if snap.t > 0 and len(snap.terms) else None
        try:
            rec.log_frame(snap.episode, snap.t * snap.dt, frame, terms)
        except Exception as e:  # a full disk: stop recording, keep the sandbox running
            self._rec = None
            sb.remove_frame_hook(self)
            try:
                rec.close()
            except Exception:
                pass
            sb.notify("error", f"recording {rec.path.name} stopped: {type(e).__name__}: {e}")
