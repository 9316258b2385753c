"""The training run's Rerun recording (rerun-sdk 0.41): scalars, evaluation worlds, resume-append.

Layout of a recording (application id ``hamron-train``):

- Scalars: entity path = the scalar's name (``charts/success_rate``, ``losses/policy_loss``,
  ``reward/collision``), ``rr.Scalars`` on the ``step`` timeline (sequence = training step).
- Evaluation worlds: one subtree per evaluation episode, ``eval/step_{S:08d}`` (and
  ``/ep_{k}`` when ``log_world(..., episode=k)`` is given), each frame on two timelines:
  ``sim_time`` (a duration, seconds into the episode) and ``step`` (the training step S of the
  evaluation, the same for all its frames). Under it: ``walls`` and ``obstacles`` (static, logged
  once per episode), ``humans``, ``robots``, ``robots/heading``, ``goals`` (crosses), ``lidar``
  (hit points), ``attention`` (edges robot -> kept entity, coloured and thickened by weight).
  Pick an episode's subtree in the viewer and scrub ``sim_time``; the ``step`` timeline shows the
  last frame of every evaluation up to that step.

Resume-append. In 0.41 ``RecordingStream.save``/``FileSink`` truncates, and two .rrd streams
concatenated byte-wise are rejected by ``rr.chunk.RrdReader`` (with footers: "CRC check failed";
without: "unknown MessageHeader kind") and by ``rerun rrd verify``. So each session writes its own
sibling part file ``train.part-<pid>-<k>.rrd`` and folds it into ``train.rrd``:
``LazyChunkStream.merge(train.rrd, part).write_rrd(tmp)`` then ``os.replace(tmp, train.rrd)``, the
part deleted afterwards. ``flush()`` rotates the part (``rr.set_sinks(FileSink(next part))``, which
finalises the old one with its footer) and folds it, so ``train.rrd`` is complete and current after
every ``flush()``/``close()`` (call ``flush`` at checkpoint time: a fold rewrites the whole file).
A part left by a crashed session is folded in by the next ``resume=True`` session; a truncated
part that the Python reader rejects is salvaged first with the bundled ``rerun rrd merge
--continue-on-error`` (keeps every complete message). One writer per file (``flock`` on ``train.rrd.lock``, removed on close).

Cost. Scalars are buffered in Python and written with one ``send_columns`` per name every
``scalar_push_s`` seconds (and on flush/close): ~0.3 us a value, ~2.5 us with the push. Logging each as its
own chunk would cost ~30-80 us and about 1.2 KB of file per value and update. World frames go
through ``log`` with a file batcher that coalesces chunks for 10 s.

Live viewing (optional, beside the file): ``connect`` = the gRPC URL of a running viewer or
server (``rerun+http://127.0.0.1:9876/proxy``); ``serve_web=True`` starts the wheel's native
``rerun`` binary bound to 127.0.0.1 (``--serve-web --bind 127.0.0.1``), streams to it over gRPC and
prints the web viewer's URL; it is stopped by its PID on ``close``. Live data go through a second
``RecordingStream`` with the same recording id and rerun's default low-latency batcher, so a slow or
vanished viewer never touches the file. The live viewer sees only this session's data.
What 0.41 does with an unreachable gRPC URL: ``set_sinks`` blocks ~5 s, ``flush`` raises
``RuntimeError: gRPC has been unable to connect for Ns``, ``disconnect`` waits 5 s then drops the
messages. Hence ``connect`` is probed with a TCP connect first and fails at once with
``ConnectionError``; errors of the live stream later on are logged as warnings, never raised.
"""

from __future__ import annotations

import fcntl
import importlib.util
import logging
import math
import os
import shutil
import socket
import subprocess
import tempfile
import time
import weakref
from dataclasses import dataclass
from pathlib import Path
from urllib.parse import quote, urlparse

import numpy as np
import rerun as rr
from rerun.chunk import LazyChunkStream, RrdReader

from hamron.ports import free_port, listening, port_free
from hamron.sim.detection import node_positions
from hamron.sim.lidar import lidar_points

log = logging.getLogger(__name__)

APPLICATION_ID = "hamron-train"
STEP = "step"
SIM_TIME = "sim_time"
SCALARS_COLUMN = "Scalars:scalars"
ROW_ID_COLUMN = "rerun.controls.RowId"
GRPC_SCHEMES = {"rerun": 443, "rerun+http": 80, "rerun+https": 443}

# Colours (RGBA) and draw orders of the world drawing.
WALL_COLOR = (40, 40, 40, 255)
OBSTACLE_COLOR = (127, 127, 127, 255)
HUMAN_COLOR = (78, 121, 167, 255)
ROBOT_COLOR = (242, 142, 43, 255)
ROBOT_INACTIVE_COLOR = (242, 142, 43, 60)
HEADING_COLOR = (110, 60, 10, 255)
LIDAR_COLOR = (220, 40, 40, 255)
EDGE_LOW = np.array([255, 230, 80, 90], np.float64)  # attention weight 0
EDGE_HIGH = np.array([230, 30, 30, 255], np.float64)  # attention weight 1
GOAL_HALF = 0.15  # m: half size of a goal cross
LIDAR_POINT_RADIUS = 0.03  # m
WALL_RADIUS = 0.03  # m
EDGE_RADIUS = (0.01, 0.05)  # m: at weight 0 and 1

FILE_BATCHER = dict(flush_tick=10.0, flush_num_bytes=8 << 20)  # coalesce file chunks for 10 s
SCALAR_PUSH_S = 30.0  # s between pushes of buffered scalars to the file stream
SCALAR_MAX_BUFFER = 200_000  # buffered values that force a push
SERVER_START_S = 20.0  # s to wait for the native viewer server to listen
CLI_TIMEOUT_S = 300.0


def rerun_cli() -> Path:
    """The native ``rerun`` binary bundled with the wheel (``rerun_cli/rerun``)."""
    spec = importlib.util.find_spec("rerun_cli")
    if spec is None or not spec.submodule_search_locations:
        raise RuntimeError("the rerun_cli package (part of rerun-sdk) is not installed")
    exe = Path(next(iter(spec.submodule_search_locations))) / "rerun"
    if not exe.is_file():
        raise RuntimeError(f"native rerun binary not found at {exe}")
    return exe


# ---------------------------------------------------------------------------------- world frame
@dataclass
class WorldFrame:
    """Everything drawn for one frame of one environment, world frame (m)."""

    walls: np.ndarray  # [W, 4] segments (x1, y1, x2, y2)
    obstacles: np.ndarray  # [O, 3] circles (x, y, r)
    human_pos: np.ndarray  # [H, 2]
    human_radius: np.ndarray  # [H]
    robot_pos: np.ndarray  # [R, 2]
    robot_radius: np.ndarray  # [R]
    robot_yaw: np.ndarray  # [R] rad
    robot_active: np.ndarray  # [R] bool
    robot_goal: np.ndarray  # [R, 2]
    lidar_hits: np.ndarray  # [M, 2] end points of the rays of active robots that hit something
    edges: np.ndarray  # [K, 2, 2] attention edges: observer robot -> kept entity
    edge_weight: np.ndarray  # [K] attention weight (1 when only a keep mask was given)
    edge_robot: np.ndarray  # [K] int: the observer robot of each edge

    @classmethod
    def from_state(
        cls,
        sim,
        state,
        env: int,
        lidar: np.ndarray | None,
        attention: np.ndarray | None = None,
        keep: np.ndarray | None = None,
    ) -> WorldFrame:
        """Frame of environment ``env`` of a ``Simulator`` ``state``.

        Args:
            lidar: ``[R, n]`` ranges (``obs.lidar[env]``); rays at ``max_range`` did not hit and are
                not drawn. None: no LiDAR.
            attention: ``[R, N]`` weight of each node of each robot's graph (node order as in
                ``observation``; node 0 is the ego robot and gets no edge).
            keep: ``[R, N]`` bool, the nodes each robot keeps; None: nodes with attention > 0.
                Dropped nodes get no edge. Edges to inactive robots are left out.
        """
        e = int(env)
        if not 0 <= e < state.num_envs:
            raise IndexError(f"env {env} out of range for {state.num_envs} environments")
        R, N = sim.R, sim.N
        pos = np.array(state.robot_pos[e], np.float64)
        yaw = np.array(state.robot_yaw[e], np.float64)
        active = np.array(state.robot_active[e], bool)
        human_pos = np.array(state.human_pos[e], np.float64)

        hits = np.zeros((0, 2))
        if lidar is not None:
            ranges = np.asarray(lidar, np.float64)
            if ranges.shape != (R, len(sim.ray_angles)):
                raise ValueError(f"lidar: expected shape {(R, len(sim.ray_angles))}, got {ranges.shape}")
            pts = lidar_points(pos[active], yaw[active], ranges[active], sim.ray_angles)  # [Ra, n, 2]
            hit = ranges[active] < sim.cfg.lidar.max_range * (1.0 - 1e-6)
            hits = pts[hit]

        edges, weight, observer = np.zeros((0, 2, 2)), np.zeros(0), np.zeros(0, np.int64)
        if attention is not None or keep is not None:
            att = None if attention is None else np.asarray(attention, np.float64)
            if att is not None and att.shape != (R, N):
                raise ValueError(f"attention: expected shape {(R, N)}, got {att.shape}")
            kept = (att > 0) if keep is None else np.asarray(keep, bool)
            if kept.shape != (R, N):
                raise ValueError(f"keep: expected shape {(R, N)}, got {kept.shape}")
            kind, index = sim.node_table  # [R, N] each: 0 ego, 1 robot, 2 human; entity index
            target = node_positions(kind, index, pos, human_pos)
            exists = np.ones((R, N), bool)
            exists[kind == 1] = active[index[kind == 1]]
            sel = kept & exists & active[:, None]
            sel[:, 0] = False  # the ego node
            i, n = np.nonzero(sel)
            edges = np.stack([pos[i], target[i, n]], axis=1)
            weight = np.ones(len(i)) if att is None else np.nan_to_num(att[i, n], nan=0.0, posinf=1.0, neginf=0.0)
            observer = i.astype(np.int64)

        return cls(
            walls=np.array(state.walls[e], np.float64),
            obstacles=np.array(state.obstacles[e], np.float64),
            human_pos=human_pos,
            human_radius=np.array(state.human_radius[e], np.float64),
            robot_pos=pos,
            robot_radius=np.array(state.robot_radius[e], np.float64),
            robot_yaw=yaw,
            robot_active=active,
            robot_goal=np.array(state.robot_goal[e], np.float64),
            lidar_hits=hits,
            edges=edges,
            edge_weight=weight,
            edge_robot=observer,
        )


def _edge_style(weight: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    w = np.clip(weight, 0.0, 1.0)[:, None]
    colors = np.rint(EDGE_LOW + (EDGE_HIGH - EDGE_LOW) * w).astype(np.uint8)
    radii = EDGE_RADIUS[0] + (EDGE_RADIUS[1] - EDGE_RADIUS[0]) * w[:, 0]
    return colors, radii


def _static_archetypes(frame: WorldFrame) -> dict[str, object]:
    return {
        "walls": rr.LineStrips2D(frame.walls.reshape(-1, 2, 2), radii=WALL_RADIUS, colors=WALL_COLOR, draw_order=10.0),
        "obstacles": rr.Points2D(
            frame.obstacles[:, :2], radii=frame.obstacles[:, 2], colors=OBSTACLE_COLOR, draw_order=20.0
        ),
    }


def _frame_archetypes(frame: WorldFrame) -> dict[str, object]:
    R = len(frame.robot_pos)
    robot_colors = np.where(frame.robot_active[:, None], ROBOT_COLOR, ROBOT_INACTIVE_COLOR).astype(np.uint8)
    heading = np.stack([np.cos(frame.robot_yaw), np.sin(frame.robot_yaw)], -1) * (1.5 * frame.robot_radius[:, None])
    d = GOAL_HALF
    g = frame.robot_goal
    crosses = np.concatenate(
        [np.stack([g + (-d, -d), g + (d, d)], 1), np.stack([g + (-d, d), g + (d, -d)], 1)]
    )  # [2R, 2, 2]
    edge_colors, edge_radii = _edge_style(frame.edge_weight)
    return {
        "humans": rr.Points2D(frame.human_pos, radii=frame.human_radius, colors=HUMAN_COLOR, draw_order=50.0),
        "robots": rr.Points2D(
            frame.robot_pos,
            radii=frame.robot_radius,
            colors=robot_colors,
            labels=[f"r{i}" for i in range(R)],
            show_labels=False,
            draw_order=60.0,
        ),  # fmt: skip
        "robots/heading": rr.Arrows2D(
            origins=frame.robot_pos, vectors=heading, colors=HEADING_COLOR, radii=0.02, draw_order=61.0
        ),
        "goals": rr.LineStrips2D(
            crosses, radii=0.03, colors=np.concatenate([robot_colors, robot_colors]), draw_order=55.0
        ),
        "lidar": rr.Points2D(frame.lidar_hits, radii=LIDAR_POINT_RADIUS, colors=LIDAR_COLOR, draw_order=40.0),
        "attention": rr.LineStrips2D(frame.edges, radii=edge_radii, colors=edge_colors, draw_order=30.0),
    }


# -------------------------------------------------------------------------------- CLI helpers
class _CliHome:
    """A private config/data home for the native binary, analytics disabled (nothing in ~)."""

    def __init__(self):
        self.dir: Path | None = None

    def env(self) -> dict[str, str]:
        if self.dir is None:
            self.dir = Path(tempfile.mkdtemp(prefix="hamron-rerun-"))
            env = self._env()
            subprocess.run(
                [str(rerun_cli()), "analytics", "disable"], env=env, stdin=subprocess.DEVNULL,
                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, timeout=60, check=False,
            )  # fmt: skip
        return self._env()

    def _env(self) -> dict[str, str]:
        assert self.dir is not None
        env = dict(os.environ)
        env["XDG_CONFIG_HOME"] = str(self.dir / "config")
        env["XDG_DATA_HOME"] = str(self.dir / "data")
        env["XDG_CACHE_HOME"] = str(self.dir / "cache")
        return env

    def cleanup(self) -> None:
        if self.dir is not None:
            shutil.rmtree(self.dir, ignore_errors=True)
            self.dir = None


def _salvage(part: Path, out: Path, home: _CliHome) -> None:
    """Rewrite a possibly truncated .rrd keeping every complete message (``rerun rrd merge``)."""
    res = subprocess.run(
        [str(rerun_cli()), "rrd", "merge", "--continue-on-error", str(part), "-o", str(out)],
        env=home.env(), stdin=subprocess.DEVNULL, capture_output=True, text=True, timeout=CLI_TIMEOUT_S,
    )  # fmt: skip
    if res.returncode != 0 or not out.exists():
        raise RuntimeError(f"could not salvage {part}: rerun rrd merge exited {res.returncode}: {res.stderr[-2000:]}")


def _stop_process(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(5)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(5)


def check_grpc_url(url: str, timeout: float = 2.0) -> None:
    """Raise ValueError for a malformed viewer URL, ConnectionError when nothing listens there."""
    u = urlparse(url)
    if u.scheme not in GRPC_SCHEMES or not u.hostname or u.path.rstrip("/") != "/proxy":
        raise ValueError(f"bad viewer URL {url!r}: expected rerun+http://HOST:PORT/proxy (or rerun://, rerun+https://)")
    port = u.port or GRPC_SCHEMES[u.scheme]
    try:
        socket.create_connection((u.hostname, port), timeout=timeout).close()
    except OSError as err:
        raise ConnectionError(
            f"no Rerun viewer/server listening at {url} ({err}); start one first, e.g. `rerun --port {port}`"
        ) from err


# ---------------------------------------------------------------------------------- recorder
class TrainRecorder:
    """Writes a training run's recording to ``path`` (see the module docstring).

    Args:
        path: the run's ``train.rrd``.
        recording_id: kept across resumed sessions (store it with the checkpoint).
        resume: True: keep what ``path`` holds (its recording id must match) and append;
            False: start a new file (an existing one and stale part files are removed).
        connect: gRPC URL of a running viewer/server to stream to as well.
        serve_web: start the native rerun binary serving the web viewer on 127.0.0.1.
        web_port, grpc_port: its ports (0: pick free ones).
        scalar_push_s: seconds between writes of buffered scalars to the file stream.
        print_url: print the web viewer URL when ``serve_web``.
    """

    def __init__(
        self,
        path: Path,
        recording_id: str,
        *,
        resume: bool,
        connect: str | None = None,
        serve_web: bool = False,
        web_port: int = 9090,
        grpc_port: int = 9876,
        scalar_push_s: float = SCALAR_PUSH_S,
        print_url: bool = True,
    ):
        self.path = Path(path)
        self.recording_id = str(recording_id)
        self.scalar_push_s = float(scalar_push_s)
        self.web_url: str | None = None
        self.grpc_url: str | None = None  # of the served web viewer's gRPC proxy
        self._closed = False
        self._home = _CliHome()
        self._server: subprocess.Popen | None = None
        self._server_log = None
        self._rec: rr.RecordingStream | None = None
        self._live: rr.RecordingStream | None = None
        self._finalizer = None
        self._buf: dict[str, tuple[list[int], list[float]]] = {}
        self._buf_rows = 0
        self._last_push = time.monotonic()
        self._dirty = False  # anything written to the current part since it was opened
        self._world_prefix: str | None = None
        self._part_k = 0
        self._part: Path | None = None

        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._lock_fd = os.open(f"{self.path}.lock", os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(self._lock_fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError as err:
            os.close(self._lock_fd)
            raise RuntimeError(f"another TrainRecorder is writing {self.path}") from err
        try:
            self._open(resume, connect, serve_web, web_port, grpc_port, print_url)
        except BaseException:
            if getattr(self, "_rec", None) is not None:
                self._rec.disconnect()
                if self._part is not None:
                    self._part.unlink(missing_ok=True)
            self._abort()
            raise

    def _open(self, resume, connect, serve_web, web_port, grpc_port, print_url) -> None:
        # Live viewing first: a bad URL or a busy port fails before the file is touched.
        sinks = []
        if connect:
            check_grpc_url(connect)
            sinks.append(rr.GrpcSink(connect))
        if serve_web:
            self._start_server(web_port, grpc_port)
            sinks.append(rr.GrpcSink(self.grpc_url))
            self._finalizer = weakref.finalize(self, _stop_process, self._server)  # even without close()

        stale = self._stale_parts()
        if resume:
            if self.path.exists():
                rid = recording_id_of(self.path)
                if rid != self.recording_id:
                    raise ValueError(
                        f"{self.path} holds recording {rid!r}, not {self.recording_id!r}: cannot resume it"
                    )
            if stale:
                log.warning("folding %d part file(s) left by an earlier session into %s", len(stale), self.path)
                self._fold(stale)
        else:
            for p in [self.path, *stale]:
                if p.exists():
                    log.warning("resume=False: removing %s", p)
                    p.unlink()

        name = self.path.parent.name or self.path.stem
        self._rec = rr.RecordingStream(
            APPLICATION_ID, recording_id=self.recording_id, batcher_config=rr.ChunkBatcherConfig(**FILE_BATCHER)
        )
        self._part = self._next_part()
        rr.set_sinks(rr.FileSink(str(self._part)), recording=self._rec)
        self._rec.send_recording_name(name)
        if sinks:
            self._live = rr.RecordingStream(APPLICATION_ID, recording_id=self.recording_id)
            rr.set_sinks(*sinks, recording=self._live)
            self._live.send_recording_name(name)
        if self.web_url and print_url:
            print(f"Rerun web viewer: {self.web_url}", flush=True)

    # ------------------------------------------------------------------------------ logging
    def log_scalars(self, step: int, scalars: dict[str, float]) -> None:
        """One value per name at training ``step`` (entity path = the name)."""
        self._check_open()
        step = int(step)
        for name, value in scalars.items():
            b = self._buf.get(name)
            if b is None:
                b = self._buf[name] = ([], [])
            b[0].append(step)
            b[1].append(float(value))
        self._buf_rows += len(scalars)
        if self._live is not None:
            try:
                self._live.reset_time()
                self._live.set_time(STEP, sequence=step)
                for name, value in scalars.items():
                    self._live.log(name, rr.Scalars(float(value)))
            except Exception as err:  # the live view never stops training
                log.warning("live viewer logging failed: %s", err)
        if self._buf_rows >= SCALAR_MAX_BUFFER or time.monotonic() - self._last_push >= self.scalar_push_s:
            self._push_scalars()

    def log_world(self, sim_time: float, frame: WorldFrame, step: int, *, episode: int | None = None) -> None:
        """One frame of the evaluation episode at training ``step`` (``episode``: several per step)."""
        self._check_open()
        prefix = f"eval/step_{int(step):08d}" + ("" if episode is None else f"/ep_{int(episode)}")
        new_episode = prefix != self._world_prefix
        self._world_prefix = prefix
        statics = _static_archetypes(frame) if new_episode else {}
        temporal = _frame_archetypes(frame)
        for rec in self._streams():
            try:
                for name, arch in statics.items():
                    rec.log(f"{prefix}/{name}", arch, static=True)
                rec.reset_time()
                rec.set_time(STEP, sequence=int(step))
                rec.set_time(SIM_TIME, duration=float(sim_time))
                for name, arch in temporal.items():
                    rec.log(f"{prefix}/{name}", arch)
                rec.reset_time()
            except Exception as err:
                if rec is self._rec:
                    raise
                log.warning("live viewer logging failed: %s", err)
        self._dirty = True

    def flush(self, *, fold: bool = True) -> None:
        """Write everything buffered; with ``fold`` make ``path`` complete and current (rewrites it)."""
        self._check_open()
        self._push_scalars()
        self._rec.flush()
        if fold and self._dirty:
            old = self._part
            self._part = self._next_part()
            rr.set_sinks(rr.FileSink(str(self._part)), recording=self._rec)  # finalises `old`
            self._dirty = False
            self._fold([old])
        self._flush_live()

    def close(self) -> None:
        """Flush, fold this session into ``path``, stop the live viewer. Idempotent."""
        if self._closed:
            return
        self._push_scalars()
        self._rec.flush()
        self._rec.disconnect()  # finalises the part file (footer)
        part = self._part
        self._part = None
        self._closed = True
        try:
            if part is not None and part.exists():
                self._fold([part])
        finally:
            self._abort()

    def __enter__(self) -> TrainRecorder:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # ----------------------------------------------------------------------------- internals
    def _streams(self) -> list[rr.RecordingStream]:
        return [self._rec] if self._live is None else [self._rec, self._live]

    def _check_open(self) -> None:
        if self._closed:
            raise RuntimeError("TrainRecorder is closed")

    def _push_scalars(self) -> None:
        for name, (steps, values) in self._buf.items():
            self._rec.send_columns(
                name,
                indexes=[rr.TimeColumn(STEP, sequence=np.asarray(steps, np.int64))],
                columns=rr.Scalars.columns(scalars=np.asarray(values, np.float64)),
            )
        if self._buf:
            self._dirty = True
        self._buf.clear()
        self._buf_rows = 0
        self._last_push = time.monotonic()

    def _next_part(self) -> Path:
        self._part_k += 1
        return self.path.with_name(f"{self.path.stem}.part-{os.getpid()}-{self._part_k}{self.path.suffix}")

    def _stale_parts(self) -> list[Path]:
        return sorted(self.path.parent.glob(f"{self.path.stem}.part-*{self.path.suffix}"))

    def _fold(self, parts: list[Path]) -> None:
        """Merge ``parts`` into ``path`` (temp file + rename), then delete them."""
        tmp = self.path.with_name(f".{self.path.name}.tmp-{os.getpid()}")
        salvaged: list[Path] = []
        sources = [self.path] if self.path.exists() else []
        try:
            for p in parts:
                state = _rrd_state(p)
                if state == "ok":
                    sources.append(p)
                elif state == "bad":
                    fixed = p.with_name(p.name + ".salvaged")
                    log.warning("%s is truncated (crashed session?): salvaging its complete messages", p)
                    _salvage(p, fixed, self._home)
                    if _rrd_state(fixed) == "ok":
                        salvaged.append(fixed)
                        sources.append(fixed)
                # "empty" / "missing": nothing to keep
            if sources and sources != [self.path]:
                if len(sources) == 1:  # the first session: nothing to merge with
                    os.replace(sources[0], self.path)
                else:
                    LazyChunkStream.merge(*[RrdReader(s).stream() for s in sources]).write_rrd(
                        tmp, application_id=APPLICATION_ID, recording_id=self.recording_id
                    )
                    os.replace(tmp, self.path)
            for p in parts:
                p.unlink(missing_ok=True)
        finally:
            tmp.unlink(missing_ok=True)
            for s in salvaged:
                s.unlink(missing_ok=True)

    def _start_server(self, web_port: int, grpc_port: int) -> None:
        web_port = web_port or free_port()
        grpc_port = grpc_port or free_port()
        for p in (web_port, grpc_port):
            if not port_free(p):
                raise RuntimeError(f"port {p} on 127.0.0.1 is in use: pick other web_port/grpc_port (0 = any free)")
        env = self._home.env()
        self._server_log = open(self._home.dir / "viewer.log", "wb")  # noqa: SIM115 (closed in _abort)
        cmd = [
            str(rerun_cli()), "--serve-web", "--bind", "127.0.0.1", "--web-viewer-port", str(web_port),
            "--port", str(grpc_port), "--server-memory-limit", "1GiB",
        ]  # fmt: skip
        self._server = subprocess.Popen(
            cmd, env=env, stdin=subprocess.DEVNULL, stdout=self._server_log, stderr=subprocess.STDOUT
        )
        deadline = time.monotonic() + SERVER_START_S
        while not (listening("127.0.0.1", web_port) and listening("127.0.0.1", grpc_port)):
            if self._server.poll() is not None or time.monotonic() > deadline:
                out = (self._home.dir / "viewer.log").read_text(errors="replace")[-2000:]
                raise RuntimeError(f"the rerun web viewer server did not start ({' '.join(cmd)}):\n{out}")
            time.sleep(0.05)
        self.grpc_url = f"rerun+http://127.0.0.1:{grpc_port}/proxy"
        self.web_url = f"http://127.0.0.1:{web_port}/?url={quote(self.grpc_url, safe='')}"

    def _flush_live(self, timeout: float = 2.0) -> None:
        if self._live is not None:
            try:
                self._live.flush(timeout_sec=timeout)
            except Exception as err:
                log.warning("live viewer flush failed: %s", err)

    def _abort(self) -> None:
        """Release everything but the file stream's data (used by close and failed inits)."""
        if self._live is not None:
            self._flush_live(5.0)
            try:
                self._live.disconnect()
            except Exception as err:
                log.warning("live viewer disconnect failed: %s", err)
            self._live = None
        if self._server is not None:
            _stop_process(self._server)
            self._server = None
        if self._finalizer is not None:
            self._finalizer.detach()
            self._finalizer = None
        if self._server_log is not None:
            self._server_log.close()
            self._server_log = None
        self._home.cleanup()
        if self._lock_fd is not None:
            Path(f"{self.path}.lock").unlink(missing_ok=True)  # while still holding it
            os.close(self._lock_fd)  # releases the flock
            self._lock_fd = None
        self._closed = True


def _rrd_state(path: Path) -> str:
    """'missing', 'empty' (no recording store: nothing was logged), 'ok', or 'bad' (unreadable)."""
    if not path.exists():
        return "missing"
    try:
        return "ok" if RrdReader(path).recordings() else "empty"
    except Exception:
        return "bad"


# ------------------------------------------------------------------------------------ readers
def recording_id_of(path: Path) -> str:
    recs = RrdReader(Path(path)).recordings()
    if not recs:
        raise ValueError(f"{path} holds no recording")
    return recs[0].recording_id


def entity_paths(path: Path) -> set[str]:
    """Every entity path with data in the recording (without the leading '/')."""
    return {c.entity_path.lstrip("/") for c in RrdReader(Path(path)).stream().to_chunks() if not c.is_empty}


def read_scalars(path: Path) -> dict[str, list[tuple[int, float]]]:
    """Entity path -> [(step, value)] of every ``Scalars`` on the ``step`` timeline, sorted by
    step, then by logging order (a step logged again after a resume from an older checkpoint
    appears twice, the later value last). Duplicate rows (same row id) are dropped."""
    rows: dict[str, dict[bytes, tuple[int, float]]] = {}
    for chunk in RrdReader(Path(path)).stream().to_chunks():
        if chunk.is_static:
            continue
        rb = chunk.to_record_batch()
        names = rb.schema.names
        if SCALARS_COLUMN not in names or STEP not in names:
            continue
        out = rows.setdefault(chunk.entity_path.lstrip("/"), {})
        for rid, step, val in zip(
            rb.column(ROW_ID_COLUMN).to_pylist(),
            rb.column(STEP).to_pylist(),
            rb.column(SCALARS_COLUMN).to_pylist(),
            strict=True,
        ):
            if step is None or not val or val[0] is None:
                continue
            out[rid] = (int(step), float(val[0]))
    return {
        name: [r[1] for r in sorted(d.items(), key=lambda kv: (kv[1][0], kv[0]))] for name, d in sorted(rows.items())
    }


def _json_float(x: float) -> float | None:
    return x if math.isfinite(x) else None


def summarize_recording(path: Path) -> dict:
    """A small JSON-safe summary: ``{"recording_id", "application_id", "scalars": {name: {"count",
    "first_step", "last_step", "last", "min", "max"}}}`` (non-finite values as None; min/max over
    the finite values)."""
    recs = RrdReader(Path(path)).recordings()
    scalars = {}
    for name, series in read_scalars(path).items():
        vals = np.array([v for _, v in series])
        finite = vals[np.isfinite(vals)]
        scalars[name] = {
            "count": len(series),
            "first_step": series[0][0],
            "last_step": series[-1][0],
            "last": _json_float(series[-1][1]),
            "min": float(finite.min()) if len(finite) else None,
            "max": float(finite.max()) if len(finite) else None,
        }
    return {
        "recording_id": recs[0].recording_id if recs else None,
        "application_id": recs[0].application_id if recs else None,
        "scalars": scalars,
    }
