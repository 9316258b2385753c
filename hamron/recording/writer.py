"""A training run's recording, ``train.rrd`` (rerun-sdk 0.41): scalars, evaluation worlds,
resume-append, live streaming. The names it writes are :mod:`hamron.recording.layout`'s.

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
--continue-on-error`` (keeps every complete message). One writer per file (``flock`` on
``train.rrd.lock``, removed on close).

Blueprint. ``LazyChunkStream.write_rrd`` writes one recording store and nothing else: a blueprint
store in a part file does not survive it (nor does ``merge``, which streams recording stores
only). So a fold writes ``train.rrd`` through a ``RecordingStream`` with a ``FileSink`` instead:
the merged chunks with ``send_chunks`` (row ids, hence the order of repeated steps, are kept;
``send_properties=False``: no extra properties chunk), then
:func:`~hamron.recording.blueprint.training_blueprint` of the entity paths that went through,
as the file's one blueprint store. The first session's fold goes the same way, so every
``train.rrd`` carries one, current with its evaluation episodes. The live viewer gets the
blueprint when the recorder opens, and an updated default (not forced on the user's layout:
"reset blueprint" in the viewer picks it up) when a new evaluation episode starts.

Cost. Scalars are buffered in Python and written with one ``send_columns`` per name every
``scalar_push_s`` seconds (and on flush/close), far cheaper than a chunk per value
(``docs/training.md``, "Speed", has the figures). World frames go through ``log`` with a
file batcher that coalesces chunks for 10 s.

Live viewing (optional, beside the file): ``connect`` = the gRPC URL of a running viewer or
server (``rerun+http://127.0.0.1:9876/proxy``), probed first (:func:`~hamron.recording.viewer.
check_grpc_url`); ``serve_web=True`` starts a :class:`~hamron.recording.viewer.WebViewer`,
streams to it and prints its URL, and stops it on ``close``. Live data go through a second
``RecordingStream`` with the same recording id and rerun's default low-latency batcher, so a
slow or vanished viewer never touches the file: its errors are logged as warnings, never
raised. The live viewer sees only this session's data.
"""

from __future__ import annotations

import fcntl
import logging
import os
import subprocess
import time
from pathlib import Path

import numpy as np
import rerun as rr
from rerun.chunk import LazyChunkStream, RrdReader

from hamron.recording.blueprint import training_blueprint
from hamron.recording.layout import APPLICATION_ID, SIM_TIME, STEP, eval_prefix
from hamron.recording.reader import recording_id_of, rrd_state
from hamron.recording.viewer import CliHome, WebViewer, check_grpc_url, rerun_cli
from hamron.recording.world import WorldFrame, frame_archetypes, static_archetypes

log = logging.getLogger(__name__)

FILE_BATCHER = dict(flush_tick=10.0, flush_num_bytes=8 << 20)  # coalesce file chunks for 10 s
SCALAR_PUSH_S = 30.0  # s between pushes of buffered scalars to the file stream
SCALAR_MAX_BUFFER = 200_000  # buffered values that force a push
CLI_TIMEOUT_S = 300.0


def salvage_rrd(part: Path, out: Path) -> None:
    """Rewrite a possibly truncated .rrd keeping every complete message (``rerun rrd merge``)."""
    with CliHome() as home:
        res = subprocess.run(
            [str(rerun_cli()), "rrd", "merge", "--continue-on-error", str(part), "-o", str(out)],
            env=home.env, stdin=subprocess.DEVNULL, capture_output=True, text=True, timeout=CLI_TIMEOUT_S,
        )  # fmt: skip
    if res.returncode != 0 or not out.exists():
        raise RuntimeError(f"could not salvage {part}: rerun rrd merge exited {res.returncode}: {res.stderr[-2000:]}")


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
        self.viewer: WebViewer | None = None  # the served web viewer (serve_web)
        self._closed = False
        self._rec: rr.RecordingStream | None = None
        self._live: rr.RecordingStream | None = None
        self._buf: dict[str, tuple[list[int], list[float]]] = {}
        self._buf_rows = 0
        self._last_push = time.monotonic()
        self._dirty = False  # anything written to the current part since it was opened
        self._world_prefix: str | None = None
        self._live_episodes: list[str] = []  # this session's evaluation episodes (the live blueprint)
        self._part_k = 0
        self._part: Path | None = None

        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._lock_fd: int | None = os.open(f"{self.path}.lock", os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(self._lock_fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError as err:
            os.close(self._lock_fd)
            raise RuntimeError(f"another TrainRecorder is writing {self.path}") from err
        try:
            self._open(resume, connect, serve_web, web_port, grpc_port, print_url)
        except BaseException:
            if self._rec is not None:
                self._rec.disconnect()
                if self._part is not None:
                    self._part.unlink(missing_ok=True)
            self._abort()
            raise

    @property
    def web_url(self) -> str | None:
        """The served web viewer's URL (None without ``serve_web``)."""
        return None if self.viewer is None else self.viewer.web_url

    def _open(self, resume, connect, serve_web, web_port, grpc_port, print_url) -> None:
        # Live viewing first: a bad URL or a busy port fails before the file is touched.
        sinks = []
        if connect:
            check_grpc_url(connect)
            sinks.append(rr.GrpcSink(connect))
        if serve_web:
            self.viewer = WebViewer(web_port, grpc_port)
            sinks.append(rr.GrpcSink(self.viewer.grpc_url))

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
            self._live.send_blueprint(training_blueprint(), make_active=True, make_default=True)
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
        prefix = eval_prefix(step, episode)
        new_episode = prefix != self._world_prefix
        self._world_prefix = prefix
        statics = static_archetypes(frame) if new_episode else {}
        temporal = frame_archetypes(frame)
        if new_episode and self._live is not None:
            self._live_episodes.append(f"{prefix}/robots")
            try:
                self._live.send_blueprint(training_blueprint(self._live_episodes), make_active=False, make_default=True)
            except Exception as err:
                log.warning("live viewer blueprint failed: %s", err)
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
                state = rrd_state(p)
                if state == "ok":
                    sources.append(p)
                elif state == "bad":
                    fixed = p.with_name(p.name + ".salvaged")
                    log.warning("%s is truncated (crashed session?): salvaging its complete messages", p)
                    salvage_rrd(p, fixed)
                    if rrd_state(fixed) == "ok":
                        salvaged.append(fixed)
                        sources.append(fixed)
                # "empty" / "missing": nothing to keep
            if sources and sources != [self.path]:
                self._write_merged(sources, tmp)
                os.replace(tmp, self.path)
            for p in parts:
                p.unlink(missing_ok=True)
        finally:
            tmp.unlink(missing_ok=True)
            for s in salvaged:
                s.unlink(missing_ok=True)

    def _write_merged(self, sources: list[Path], out: Path) -> None:
        """Write the recording stores of ``sources``, merged, and the training blueprint of
        their entity paths to ``out`` (see "Blueprint" in the module docstring)."""
        paths: set[str] = set()

        def chunks():
            for chunk in LazyChunkStream.merge(*[RrdReader(s).stream() for s in sources]):
                paths.add(chunk.entity_path)
                yield chunk

        rec = rr.RecordingStream(APPLICATION_ID, recording_id=self.recording_id, send_properties=False)
        try:
            rr.set_sinks(rr.FileSink(str(out)), recording=rec)
            rec.send_chunks(chunks())
            rec.send_blueprint(training_blueprint(paths), make_active=True, make_default=True)
            rec.flush()
        finally:
            rec.disconnect()  # finalises the file (footer)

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
        if self.viewer is not None:
            self.viewer.stop()
        if self._lock_fd is not None:
            Path(f"{self.path}.lock").unlink(missing_ok=True)  # while still holding it
            os.close(self._lock_fd)  # releases the flock
            self._lock_fd = None
        self._closed = True
