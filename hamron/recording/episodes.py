"""Sandbox episode recordings, ``recordings/NAME.rrd`` (rerun-sdk 0.41): every frame the sandbox
shows, drawn as training's evaluation episodes are (:mod:`hamron.recording.world`), on the
``sim_time`` timeline, one subtree per episode, with each reward term per robot as a scalar
(layout in :mod:`hamron.recording.layout`), and the sandbox blueprint
(:func:`~hamron.recording.blueprint.sandbox_blueprint`).

The file is written under a temporary name beside ``path`` (``.NAME.rrd.*.tmp``, the names
:func:`hamron.files.remove_stale_temporaries` cleans up after a killed writer) and renamed into
place by :meth:`EpisodeRecorder.close`, so ``path`` only ever holds a complete recording. A
recorder dropped without ``close`` removes its temporary file.

Unlike a training recording's walls and obstacles (static, once per episode), the sandbox's are
logged on ``sim_time`` whenever they change: the editor moves them during an episode, and a
static value would show the latest layout at every time of the episode.

Cost: one ``log`` per drawn entity and one per reward term (all robots in one ``rr.Scalars``,
a series each) per frame, into a file batcher that coalesces chunks; no per-robot calls.
"""

from __future__ import annotations

import math
import os
import tempfile
import threading
import uuid
import weakref
from pathlib import Path

import numpy as np
import rerun as rr

from hamron.files import temporary_prefix
from hamron.recording.blueprint import REWARD_TERM_NAMES, sandbox_blueprint
from hamron.recording.layout import REWARD, SANDBOX_APPLICATION_ID, SIM_TIME, episode_prefix
from hamron.recording.world import WorldFrame, frame_archetypes, static_archetypes

FILE_BATCHER = dict(flush_tick=5.0, flush_num_bytes=8 << 20)  # coalesce file chunks (s, bytes)


def _discard(rec: rr.RecordingStream, tmp: Path) -> None:
    """What an abandoned (never closed) recorder leaves: nothing."""
    try:
        rec.disconnect()
    finally:
        tmp.unlink(missing_ok=True)


class EpisodeRecorder:
    """Records sandbox frames into ``path`` (see the module docstring); thread-safe.

    Args:
        path: the ``.rrd`` file to write; an existing one is replaced on :meth:`close` (the
            caller picks a fresh name).
        name: the recording's name, shown by the viewer.
    """

    def __init__(self, path: Path, name: str):
        self.path = Path(path)
        if self.path.suffix != ".rrd":
            raise ValueError(f"path: {self.path} must end in .rrd")
        if not isinstance(name, str) or not name.strip():
            raise ValueError("name: must be a non-empty string")
        self.name = name
        self.frames = 0  # frames logged so far
        self.recording_id = str(uuid.uuid4())
        self._lock = threading.Lock()
        self._closed = False
        self._prefix: str | None = None  # the episode being logged
        self._layout: tuple[bytes, bytes] | None = None  # walls and obstacles last logged
        self._series_robots = -1  # robots named in the reward series of this episode
        self._episodes: list[str] = []  # episode roots, in order of first appearance
        self.path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=self.path.parent, prefix=temporary_prefix(self.path), suffix=".tmp")
        os.close(fd)
        self._tmp = Path(tmp)
        self._rec = rr.RecordingStream(
            SANDBOX_APPLICATION_ID, recording_id=self.recording_id, batcher_config=rr.ChunkBatcherConfig(**FILE_BATCHER)
        )
        self._finalizer = weakref.finalize(self, _discard, self._rec, self._tmp)
        try:
            rr.set_sinks(rr.FileSink(str(self._tmp)), recording=self._rec)
            self._rec.send_recording_name(name)
        except BaseException:
            self._finalizer()
            raise

    @property
    def closed(self) -> bool:
        return self._closed

    def log_frame(self, episode: int, sim_time: float, frame: WorldFrame, terms: np.ndarray | None = None) -> None:
        """One frame of sandbox episode ``episode`` at ``sim_time`` seconds into it.

        Args:
            terms: ``[R, len(REWARD_TERMS)]`` the reward terms each robot got on the step that
                led to this frame (``hamron.sim.simulator.REWARD_TERMS`` order); None (the first
                frame of an episode): none logged.
        """
        if isinstance(episode, bool) or not isinstance(episode, int | np.integer) or episode < 0:
            raise ValueError(f"episode: expected an integer >= 0, got {episode!r}")
        t = float(sim_time)
        if not math.isfinite(t) or t < 0:
            raise ValueError(f"sim_time: expected a finite number of seconds >= 0, got {sim_time!r}")
        R = len(frame.robot_pos)
        if terms is not None:
            terms = np.asarray(terms, np.float64)
            if terms.shape != (R, len(REWARD_TERM_NAMES)):
                raise ValueError(f"terms: expected shape {(R, len(REWARD_TERM_NAMES))} (robots x reward terms), got {terms.shape}")
        prefix = episode_prefix(int(episode))
        temporal = frame_archetypes(frame)
        layout = (frame.walls.tobytes(), frame.obstacles.tobytes())
        with self._lock:
            if self._closed:
                raise RuntimeError(f"EpisodeRecorder of {self.path} is closed")
            rec = self._rec
            new_episode = prefix != self._prefix
            if new_episode:
                self._prefix = prefix
                if prefix not in self._episodes:
                    self._episodes.append(prefix)
            if new_episode or R != self._series_robots:
                names = [f"r{i}" for i in range(R)]
                for term in REWARD_TERM_NAMES:
                    rec.log(f"{prefix}/{REWARD}/{term}", rr.SeriesLines(names=names), static=True)
                self._series_robots = R
            rec.reset_time()
            rec.set_time(SIM_TIME, duration=t)
            if new_episode or layout != self._layout:
                for name, arch in static_archetypes(frame).items():
                    rec.log(f"{prefix}/{name}", arch)
                self._layout = layout
            for name, arch in temporal.items():
                rec.log(f"{prefix}/{name}", arch)
            if terms is not None:
                for j, term in enumerate(REWARD_TERM_NAMES):
                    rec.log(f"{prefix}/{REWARD}/{term}", rr.Scalars(terms[:, j]))
            rec.reset_time()
            self.frames += 1

    def close(self) -> None:
        """Add the blueprint, finish the file and rename it to ``path``. Idempotent."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
            self._finalizer.detach()
            done = False
            try:
                try:
                    blueprint = sandbox_blueprint(f"{p}/robots" for p in self._episodes)
                    self._rec.send_blueprint(blueprint, make_active=True, make_default=True)
                    self._rec.flush()
                finally:
                    self._rec.disconnect()  # finalises the file (footer)
                with open(self._tmp, "rb") as f:
                    os.fsync(f.fileno())
                os.chmod(self._tmp, 0o644)  # mkstemp made it private; the file is meant to be shared
                os.replace(self._tmp, self.path)
                done = True
            finally:
                if not done:
                    self._tmp.unlink(missing_ok=True)

    def __enter__(self) -> EpisodeRecorder:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
