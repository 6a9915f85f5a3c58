"""rerun for the demo: a publisher thread fed by a queue, so the control thread never waits for
rerun or the disk.

The live stream is a rerun gRPC server (bound to the demo's --host) that the rerun web viewer
from the rerun-sdk wheel connects to. While a recording runs, the same entities go to
`recordings/<UTC time>-<algo>.rrd` as well, through a second recording stream of their own, so
starting and stopping a recording never touches the live stream. At the stop, the human motion
of the recorded span is written beside it as `recordings/<same name>.toml`, a scenario file that
`jssa run` replays headless (`app.export`).

Entities and blueprint are the library's (`jssa.recording`), plus `/plots/loop/...` (ms): the
control loop's period, lateness, step time and overrun count, and `/plots/person/...`: the closest
robot x person distance of every tick (m, whatever pair the filter guards) and who moved into
whom below d_min (0 nobody, 1 the person, 2 the robot; jssa.controller's violation codes).
"""

from __future__ import annotations

import math
import queue
import socket
import sys
import threading
import time
from concurrent.futures import Future
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path

import numpy as np
import rerun as rr

from jssa.dynamics import TAU
from jssa.human import HumanShape
from jssa.recording import TickWriter, blueprint, tick_scalars
from jssa.robot import RobotModel

from .control import FaultEvent, TickRecord
from .export import HumanPath, RecordingInfo, session_scenario_text

APPLICATION_ID = "jssa-demo"
LIVE_MEMORY_LIMIT = "32MB"
"""What the live gRPC server keeps for viewers that connect later; the oldest data goes first. It
bounds the live stream's memory: the server's history grows ~22 MB/min of RSS at the demo's rates
until it reaches the limit and then stays flat, at about 1.1-1.4 times the limit plus ~5 MB
(benchmarks/live_stream_memory.py).
32 MB fills in under two minutes; a viewer connecting later gets the last ~110 s of every series
(benchmarks/live_late_viewer.py). 128 MB held ~6 minutes but took ~6.5 to fill, so a 7-minute run
saw +23 MB/min throughout and it looked unbounded."""
QUEUE_LIMIT = 5000
"""Ticks waiting for the publisher (40 s) before new ones are dropped (and counted)."""


class PortTaken(RuntimeError):
    """A port the demo needs is in use."""


def check_port_free(host: str, port: int, what: str) -> None:
    """Raise PortTaken unless (host, port) can be bound right now."""
    with socket.socket(socket.AF_INET6 if ":" in host else socket.AF_INET, socket.SOCK_STREAM) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind((host, port))
        except OSError as e:
            raise PortTaken(f"{what} port {port} on {host} is not available ({e.strerror or e}); "
                            f"free it or choose another port") from None


@dataclass
class LiveStream:
    """The live rerun stream: gRPC server plus web viewer."""

    rec: rr.RecordingStream
    grpc_uri: str
    viewer_url: str

    @classmethod
    def start(cls, host: str, grpc_port: int, web_port: int) -> "LiveStream":
        """Serve the live stream on (host, grpc_port) and the web viewer on web_port. Raises
        PortTaken when either port is in use (rerun itself would only log an error for gRPC)."""
        check_port_free(host, grpc_port, "rerun gRPC")
        check_port_free("0.0.0.0", web_port, "rerun web viewer")
        rec = rr.RecordingStream(APPLICATION_ID, recording_id=f"live-{utc_stamp()}")
        sink = rr.GrpcServerSink(bind_ip=host, port=grpc_port, server_memory_limit=LIVE_MEMORY_LIMIT)
        rec.set_sinks(sink, default_blueprint=blueprint())
        uri = f"rerun+http://{display_host(host)}:{grpc_port}/proxy"
        try:
            rr.serve_web_viewer(web_port=web_port, open_browser=False, connect_to=uri)
        except RuntimeError as e:
            rec.disconnect()
            raise PortTaken(f"rerun web viewer port {web_port}: {e}") from None
        from urllib.parse import quote

        url = f"http://{display_host(host)}:{web_port}/?url={quote(uri, safe='')}"
        return cls(rec, uri, url)


def display_host(host: str) -> str:
    return "127.0.0.1" if host in ("0.0.0.0", "") else host


def utc_stamp(now: datetime | None = None) -> str:
    return (now or datetime.now(timezone.utc)).strftime("%Y%m%dT%H%M%SZ")



def tick_values(r: TickRecord) -> dict[str, float]:
    """The scalar series of one tick: the entities of jssa.recording (`tick_scalars`, in the same
    units) and the loop's timing (ms)."""
    return {
        **tick_scalars(r.tick, r.applied.params.d_min),
        "/plots/loop/period_ms": r.period * 1e3,
        "/plots/loop/lateness_ms": r.lateness * 1e3,
        "/plots/loop/step_ms": r.step * 1e3,
        "/plots/loop/overruns": float(r.overruns),
    }


class RerunStream:
    """TickRecords into one recording stream (a recording, or the live stream) through the one
    writer of the recordings, `jssa.recording.TickWriter`: columns of BATCH ticks (row by row, the
    series of one tick cost about 1 ms of this thread at 125 Hz), the 3D scene every `scene_every`
    ticks, and besides the headless recordings' series the loop's timing, the `session_tick` and
    `loop_clock` timelines. Its `tick` timeline starts at `seq0`."""

    BATCH = 16  # ticks per column batch (0.128 s of live latency)

    def __init__(self, rec: rr.RecordingStream, robot: RobotModel, human_radii: np.ndarray, obstacles, d_min: float,
                 seq0: int = 0, tau: float = TAU, scene_every: int = 4):
        self.rec = rec
        self.seq0 = seq0
        self.writer = TickWriter(rec, robot, human_radii, obstacles, d_min, tau, scene_every, batch=self.BATCH)
        self._loop_styles()

    def _loop_styles(self) -> None:
        self.rec.log("/plots/loop/period_ms", rr.SeriesLines(names="period (ms)"), static=True)
        self.rec.log("/plots/loop/lateness_ms", rr.SeriesLines(names="lateness (ms)"), static=True)
        self.rec.log("/plots/loop/step_ms", rr.SeriesLines(names="step time (ms)"), static=True)
        self.rec.log("/plots/loop/overruns", rr.SeriesLines(names="overruns"), static=True)

    def static(self, obstacles, d_min: float) -> None:
        """Another cell from now on (the live stream outlives a scenario change)."""
        self.writer.restyle(obstacles, d_min)
        self._loop_styles()

    def log(self, r: TickRecord) -> None:
        self.writer.log(r.tick, r.seq - self.seq0, tick_values(r), session_tick=r.seq, clock=r.wake)

    def flush_columns(self) -> None:
        self.writer.flush_columns()

    def text(self, message: str, level: str = "ERROR") -> None:
        self.rec.log("/log", rr.TextLog(message, level=level))


@dataclass
class Recording:
    rrd: Path
    toml: Path
    rec: rr.RecordingStream
    stream: RerunStream | None
    path: HumanPath
    info: RecordingInfo
    started: datetime
    seq0: int | None = None
    ticks: int = 0


@dataclass
class RecordingResult:
    rrd: Path
    toml: Path
    ticks: int
    duration_s: float
    mcap: Path | None = None   # the HumanFrames received during it (jssa.human_record), with --human-udp


# ---- the publisher's commands: they go through its queue, between two ticks ---------------------
@dataclass
class SetWorld:
    """Another cell from the next tick: its obstacles and d_min (m)."""

    obstacles: list
    d_min: float


@dataclass
class StartRecording:
    """Open a recording; `done` gets the .rrd path (or the error)."""

    info: "RecordingInfo"
    done: Future


@dataclass
class StopRecording:
    """Close the recording; `done` gets a RecordingResult, or None when none ran."""

    done: Future


@dataclass
class ClosePublisher:
    """Publish what is queued (until the close's time is up), close the recording, end the
    thread; `done` gets the result."""

    done: Future


Command = SetWorld | StartRecording | StopRecording | ClosePublisher


class Publisher:
    """The rerun publisher thread. `put` never blocks (the control thread calls it); commands
    (world change, recording start / stop) go through the same queue, so they apply exactly
    between two ticks."""

    def __init__(self, robot: RobotModel, shape: HumanShape, obstacles, d_min: float, live: LiveStream | None,
                 recordings_dir: Path, tau: float = TAU, log=None):
        self.robot = robot
        self.shape = shape
        self.obstacles = list(obstacles)
        self.d_min = d_min
        self.live = live
        self.recordings_dir = Path(recordings_dir)
        self.tau = tau
        self.log = log or (lambda msg: print(msg, file=sys.stderr, flush=True))
        self.dropped = 0
        self.published = 0
        self.unwritten = 0   # ticks still queued when the close ran out of time
        self._close_by = math.inf  # (time.monotonic s) set by `close`
        self.recording: Recording | None = None
        self.last_result: RecordingResult | None = None
        self.errors = 0
        self._last_error_log = -1e9
        self._q: queue.Queue = queue.Queue()  # TickRecord | FaultEvent | Command
        self._thread = threading.Thread(target=self._run, name="jssa-rerun", daemon=True)
        self._live_stream: RerunStream | None = None
        self.frame_recorder = None  # a jssa.human_record.FrameRecorder (--human-udp): <recording>.mcap

    # ---- any thread --------------------------------------------------------------------------
    def start(self) -> None:
        self._thread.start()

    def put(self, item) -> None:
        """From the control thread: a TickRecord or a FaultEvent. Never blocks; when the
        publisher is far behind, ticks are dropped and counted."""
        if isinstance(item, TickRecord) and self._q.qsize() >= QUEUE_LIMIT:
            self.dropped += 1
            return
        self._q.put_nowait(item)

    def set_world(self, obstacles, d_min: float) -> None:
        self._q.put_nowait(SetWorld(list(obstacles), d_min))

    def start_recording(self, info: RecordingInfo) -> Future:
        """Start writing a recording; the future gets the .rrd path (or an error)."""
        fut: Future = Future()
        self._q.put_nowait(StartRecording(info, fut))
        return fut

    def stop_recording(self) -> Future:
        """Stop the recording; the future gets a RecordingResult, or None if none ran."""
        fut: Future = Future()
        self._q.put_nowait(StopRecording(fut))
        return fut

    @property
    def recording_active(self) -> bool:
        return self.recording is not None

    def close(self, timeout: float = 1.0) -> RecordingResult | None:
        """Publish what is queued, close an open recording (flushed) and end the thread, within
        about `timeout` s: the ticks still queued after 60 % of it are not published (counted in
        `unwritten` and said once), so that the recording is closed whole. Returns the closed
        recording, if one was open."""
        if not self._thread.is_alive():
            return None
        fut: Future = Future()
        self._close_by = time.monotonic() + 0.6 * timeout  # (the thread skips ticks after it)
        self._q.put_nowait(ClosePublisher(fut))
        try:
            return fut.result(timeout)
        except Exception as e:  # noqa: BLE001
            self.log(f"jssa-demo: closing the rerun publisher: {e}")
            return None
        finally:
            self._thread.join(max(0.05, timeout / 4))

    # ---- the thread --------------------------------------------------------------------------
    def _run(self) -> None:
        if self.live is not None:
            try:
                self._live_stream = RerunStream(self.live.rec, self.robot, self.shape.radii, self.obstacles, self.d_min)
            except Exception as e:  # noqa: BLE001
                self.log(f"jssa-demo: the live rerun stream failed: {e}")
                self._live_stream = None
        while True:
            try:
                item = self._q.get(timeout=0.1)
            except queue.Empty:  # quiet (paused): send what is batched
                for st in (self._live_stream, self.recording.stream if self.recording else None):
                    if st is not None:
                        st.flush_columns()
                continue
            try:
                if isinstance(item, TickRecord):
                    self._tick_or_skip(item)
                elif isinstance(item, FaultEvent):
                    self._fault(item)
                elif isinstance(item, SetWorld):
                    self.obstacles, self.d_min = item.obstacles, item.d_min
                    if self._live_stream is not None:
                        self._live_stream.static(item.obstacles, item.d_min)
                elif isinstance(item, StartRecording):
                    self._done(item.done, self._start(item.info))
                elif isinstance(item, StopRecording):
                    self._done(item.done, self._stop())
                elif isinstance(item, ClosePublisher):
                    self._drain()
                    if self.unwritten:
                        self.log(f"jssa-demo: the rerun publisher was {self.unwritten} ticks "
                                 f"({self.unwritten * self.tau:.1f} s) behind when the demo closed: "
                                 "the recording and the live stream end that much early")
                    res = self._stop()
                    if self._live_stream is not None:
                        try:
                            self._live_stream.flush_columns()
                            self._live_stream.rec.flush(timeout_sec=0.5)
                        except Exception:  # noqa: BLE001
                            pass
                    self._done(item.done, res)
                    return
            except Exception as e:  # noqa: BLE001 - a rerun or disk problem never ends the thread
                self.errors += 1
                now = time.monotonic()
                if now - self._last_error_log > 5.0:  # at most one line per 5 s, not one per tick
                    self._last_error_log = now
                    self.log(f"jssa-demo: rerun publisher: {type(e).__name__}: {e} ({self.errors} errors so far)")
                done = getattr(item, "done", None)
                if isinstance(done, Future) and not done.done():
                    done.set_exception(e)

    @staticmethod
    def _done(fut: Future, value) -> None:
        if isinstance(value, Exception):
            fut.set_exception(value)
        else:
            fut.set_result(value)

    def _drain(self) -> None:
        """Publish every tick still queued (at close; `_tick_or_skip`)."""
        while True:
            try:
                item = self._q.get_nowait()
            except queue.Empty:
                return
            if isinstance(item, TickRecord):
                self._tick_or_skip(item)
            elif isinstance(getattr(item, "done", None), Future) and not item.done.done():
                item.done.set_exception(RuntimeError("the publisher is closing"))

    def _tick_or_skip(self, r: TickRecord) -> None:
        """Publish a tick, unless a close is under way and its time is up (then count it)."""
        if self.unwritten or time.monotonic() > self._close_by:
            self.unwritten += 1
        else:
            self._tick(r)

    def _tick(self, r: TickRecord) -> None:
        if self._live_stream is not None:
            self._live_stream.log(r)
        rc = self.recording
        if rc is not None:
            if rc.seq0 is None:
                rc.seq0 = r.seq
                rc.path.seq0 = r.seq
                rc.stream = RerunStream(rc.rec, self.robot, self.shape.radii, rc.info.obstacles,
                                        r.applied.params.d_min, seq0=r.seq, tau=self.tau)
            rc.stream.log(r)
            rc.path.add(r.seq, r.pose)
            rc.ticks += 1
        self.published += 1

    def _fault(self, ev: FaultEvent) -> None:
        self.log(f"jssa-demo: control tick {ev.seq} failed, stopping the arm: {ev.message}\n{ev.traceback}")
        for s in (self._live_stream, self.recording.stream if self.recording else None):
            if s is not None:
                s.text(f"control tick failed, arm stopping: {ev.message}")

    def _start(self, info: RecordingInfo):
        if self.recording is not None:
            return RuntimeError(f"already recording to {self.recording.rrd}")
        self.recordings_dir.mkdir(parents=True, exist_ok=True)
        started = datetime.now(timezone.utc)
        stem = f"{utc_stamp(started)}-{info.algorithm}"
        rrd = self.recordings_dir / f"{stem}.rrd"
        n = 2
        while rrd.exists() or rrd.with_suffix(".toml").exists() or rrd.with_suffix(".mcap").exists():
            rrd = self.recordings_dir / f"{stem}-{n}.rrd"
            n += 1
        rec = rr.RecordingStream(APPLICATION_ID, recording_id=rrd.stem)
        # No footer: rerun's file sink keeps the footer's manifest (a row per chunk, about 1 KB) in
        # memory until the file closes, which grew the demo by ~10 MB per minute of recording.
        # The file stays a valid .rrd (as a killed recording's is); readers scan it whole.
        rec.save(str(rrd), default_blueprint=blueprint(), write_footer=False)
        rc = Recording(rrd=rrd, toml=rrd.with_suffix(".toml"), rec=rec, stream=None,
                       path=HumanPath(0, self.shape, self.tau), info=info, started=started)
        if self.frame_recorder is not None:  # the received HumanFrames beside the .rrd, from now on
            self.frame_recorder.open(rrd.with_suffix(".mcap"))
        self.recording = rc
        return rrd

    def _stop(self):
        rc = self.recording
        if rc is None:
            return None
        self.recording = None
        mcap = self.frame_recorder.close() if self.frame_recorder is not None else None
        rec = rc.rec
        if rc.stream is None:  # no tick arrived: still a valid (static-only) recording
            RerunStream(rec, self.robot, self.shape.radii, rc.info.obstacles, self.d_min)
        else:
            rc.stream.flush_columns()
        rec.flush(timeout_sec=2.0)
        rec.disconnect()
        path, hand, duration = rc.path.finish()
        if len(path) == 0:
            path = np.zeros((1, 4))
            duration = self.tau
        rc.toml.write_text(session_scenario_text(rc.info, rc.toml, rc.started, path, hand, duration))
        res = RecordingResult(rc.rrd, rc.toml, rc.ticks, duration, mcap)
        self.last_result = res
        return res
