"""Recording: the rerun entities and blueprint shared by the headless runner and the demo server.

The control step never calls rerun. The headless runner writes its whole log in columns after the
run (`write_run`); the server hands `Tick`s to a publisher thread that calls `TickLogger.log`.
Entities (the paper's Fig. 6 plots, plus the 3D scene):

    /plots/distance, /plots/d_min, /plots/velocity (d-dot), /plots/acceleration (d-ddot),
    /plots/critical_link/robot, /plots/critical_link/human, /plots/active, /plots/phi,
    /plots/replan/internal, /plots/replan/host (1 on the ticks of a replan),
    /plots/jerk/j1 .. j6 (deg/s^3), /plots/loop/... (server only),
    /world/robot/capsules, /world/human/capsules, /world/obstacles, /world/critical_pair
"""

from __future__ import annotations

import warnings
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import pinocchio as pin
import rerun as rr
import rerun.blueprint as rrb

if TYPE_CHECKING:  # pragma: no cover
    from .controller import Tick
    from .geometry import Obstacle
    from .simulation import RunLog

SCALAR_ENTITIES = [
    "/plots/distance", "/plots/velocity", "/plots/acceleration", "/plots/critical_link/robot",
    "/plots/critical_link/human", "/plots/active", "/plots/phi",
    "/plots/replan/internal", "/plots/replan/host",
] + [f"/plots/jerk/j{i}" for i in range(1, 7)]

ROBOT_COLOR = [245, 194, 33]
HUMAN_COLOR = [70, 110, 190]
ACTIVE_COLOR = [230, 40, 40]
PAIR_COLOR = [40, 180, 80]
_Z = np.array([0.0, 0.0, 1.0])


def blueprint() -> rrb.Blueprint:
    """The layout of the paper's Fig. 6: the scene beside the stacked profile plots."""
    plots = rrb.Vertical(
        rrb.TimeSeriesView(origin="/plots", name="distance (m)", contents=["/plots/distance", "/plots/d_min"]),
        rrb.TimeSeriesView(origin="/plots", name="relative velocity d-dot (m/s)", contents=["/plots/velocity"]),
        rrb.TimeSeriesView(origin="/plots", name="relative acceleration d-ddot (m/s^2)", contents=["/plots/acceleration"]),
        rrb.TimeSeriesView(origin="/plots/critical_link", name="critical link id"),
        rrb.TimeSeriesView(origin="/plots", name="JSSA active / phi / replans",
                           contents=["/plots/active", "/plots/phi", "/plots/replan/**"]),
        rrb.TimeSeriesView(origin="/plots/jerk", name="joint jerk (deg/s^3)"),
    )
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Spatial3DView(origin="/world", name="cell"),
            rrb.Tabs(plots, rrb.TimeSeriesView(origin="/plots/loop", name="control loop (ms)")),
            column_shares=[2, 3],
        ),
        collapse_panels=True,
    )


def _capsule_arrays(segments: np.ndarray):
    """Rerun capsules start at `translation` and run `length` along the rotated +z."""
    axes = segments[:, 1] - segments[:, 0]
    lengths = np.linalg.norm(axes, axis=1)
    quats = []
    for ax, n in zip(axes, lengths):
        q = pin.Quaternion.FromTwoVectors(_Z, ax) if n > 1e-12 else pin.Quaternion(1, 0, 0, 0)
        quats.append(q.coeffs())  # x, y, z, w
    return lengths, segments[:, 0], np.asarray(quats)


def log_static_scene(rec: rr.RecordingStream, obstacles: "list[Obstacle]", d_min: float, jerk_bound_deg: np.ndarray) -> None:
    """What does not change: the floor frame, obstacles, series styles."""
    rec.log("/world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    boxes = [o for o in obstacles if o.kind == "box"]
    if boxes:
        rec.log("/world/obstacles/boxes", rr.Boxes3D(centers=[b.center for b in boxes],
                                                     sizes=[b.size for b in boxes], colors=[[150, 120, 90]]),
                static=True)
    caps = [o for o in obstacles if o.kind == "capsule"]
    if caps:
        seg = np.array([[c.a, c.b] for c in caps], dtype=float)
        lengths, trans, quats = _capsule_arrays(seg)
        rec.log("/world/obstacles/capsules", rr.Capsules3D(lengths=lengths, radii=[c.radius for c in caps],
                                                           translations=trans, quaternions=quats,
                                                           colors=[[150, 120, 90]]), static=True)
    rec.log("/plots/distance", rr.SeriesLines(names="distance", colors=[[30, 30, 30]]), static=True)
    rec.log("/plots/d_min", rr.SeriesLines(names="d_min", colors=[[220, 30, 30]]), static=True)
    rec.log("/plots/velocity", rr.SeriesLines(names="d-dot"), static=True)
    rec.log("/plots/acceleration", rr.SeriesLines(names="d-ddot"), static=True)
    rec.log("/plots/critical_link/robot", rr.SeriesLines(names="robot link"), static=True)
    rec.log("/plots/critical_link/human", rr.SeriesLines(names="human link"), static=True)
    rec.log("/plots/active", rr.SeriesLines(names="active", colors=[[220, 30, 30]]), static=True)
    rec.log("/plots/phi", rr.SeriesLines(names="phi"), static=True)
    rec.log("/plots/replan/internal", rr.SeriesPoints(names="internal replan", marker_sizes=[3.0]), static=True)
    rec.log("/plots/replan/host", rr.SeriesPoints(names="host replan", marker_sizes=[3.0]), static=True)
    for i in range(6):
        rec.log(f"/plots/jerk/j{i + 1}", rr.SeriesLines(names=f"j{i + 1} (bound {jerk_bound_deg[i]:.0f})"), static=True)


def log_scene(rec, robot_segments, robot_radii, human_segments, human_radii, pair_points, active: bool) -> None:
    """The moving part of the 3D scene at the current time."""
    lengths, trans, quats = _capsule_arrays(robot_segments)
    rec.log("/world/robot/capsules", rr.Capsules3D(lengths=lengths, radii=robot_radii, translations=trans,
                                                   quaternions=quats, colors=[ROBOT_COLOR]))
    lengths, trans, quats = _capsule_arrays(human_segments)
    rec.log("/world/human/capsules", rr.Capsules3D(lengths=lengths, radii=human_radii, translations=trans,
                                                   quaternions=quats, colors=[HUMAN_COLOR]))
    color = ACTIVE_COLOR if active else PAIR_COLOR
    rec.log("/world/critical_pair", rr.LineStrips3D([pair_points], colors=[color], radii=[0.006]))


def tick_scalars(tick: "Tick", d_min: float) -> dict[str, float]:
    """The scalar series of one tick, by entity (jerks in deg/s^3)."""
    out = {
        "/plots/distance": tick.d,
        "/plots/d_min": d_min,
        "/plots/velocity": tick.d_dot,
        "/plots/acceleration": tick.d_ddot,
        "/plots/critical_link/robot": float(tick.pair.robot_link),
        "/plots/critical_link/human": float(tick.pair.agent_id),
        "/plots/active": 1.0 if tick.active else 0.0,
        "/plots/phi": tick.phi,
        "/plots/replan/internal": 1.0 if tick.internal_replan else 0.0,
        "/plots/replan/host": 1.0 if tick.host_replan else 0.0,
    }
    for i, j in enumerate(np.degrees(tick.u)):
        out[f"/plots/jerk/j{i + 1}"] = float(j)
    return out


class TickLogger:
    """Row-by-row logging of `Tick`s (the server's publisher thread). Time is per thread in
    rerun: construct and use it in the thread that logs."""

    def __init__(self, rec: rr.RecordingStream, robot, human_radii: np.ndarray, d_min: float, scene_every: int = 4):
        self.rec = rec
        self.robot = robot
        self.robot_radii = np.array([c.radius for c in robot.capsules])
        self.human_radii = np.asarray(human_radii)
        self.d_min = d_min
        self.scene_every = scene_every

    def log(self, tick: "Tick", robot_segments: np.ndarray | None = None) -> None:
        rec = self.rec
        rec.set_time("tick", sequence=tick.k)
        rec.set_time("sim_time", duration=tick.t)
        for entity, value in tick_scalars(tick, self.d_min).items():
            rec.log(entity, rr.Scalars(value))
        if robot_segments is not None and tick.k % self.scene_every == 0:
            log_scene(rec, robot_segments, self.robot_radii, tick.human_segments, self.human_radii,
                      [tick.pair.robot_surface, tick.pair.agent_surface], tick.active)


def write_run(path: Path | str, log: "RunLog", robot, human_radii, obstacles, d_min: float,
              application_id: str = "jssa", scene_every: int = 4) -> Path:
    """Write a finished headless run as an .rrd file (columns for the plots, the 3D scene every
    `scene_every` ticks)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    rec = rr.RecordingStream(application_id, recording_id=f"{application_id}-{path.stem}")
    rec.save(str(path), default_blueprint=blueprint())
    log_static_scene(rec, obstacles, d_min, np.degrees(robot.limits.jerk))
    idx = [rr.TimeColumn("tick", sequence=log.k), rr.TimeColumn("sim_time", duration=log.t)]
    series = {
        "/plots/distance": log.d,
        "/plots/d_min": np.full(len(log.t), d_min),
        "/plots/velocity": log.d_dot,
        "/plots/acceleration": log.d_ddot,
        "/plots/critical_link/robot": log.robot_link.astype(float),
        "/plots/critical_link/human": log.agent_id.astype(float),
        "/plots/active": log.active.astype(float),
        "/plots/phi": log.phi,
        "/plots/replan/internal": log.internal_replan.astype(float),
        "/plots/replan/host": log.host_replan.astype(float),
    }
    jerk = np.degrees(log.u)
    for i in range(jerk.shape[1]):
        series[f"/plots/jerk/j{i + 1}"] = jerk[:, i]
    for entity, values in series.items():
        rec.send_columns(entity, indexes=idx, columns=rr.Scalars.columns(scalars=np.asarray(values, dtype=float)))
    robot_radii = np.array([c.radius for c in robot.capsules])
    for k in range(0, len(log.t), scene_every):
        rec.set_time("tick", sequence=int(log.k[k]))
        rec.set_time("sim_time", duration=float(log.t[k]))
        log_scene(rec, log.robot_segments[k], robot_radii, log.human_segments[k], human_radii,
                  [log.robot_surface[k], log.agent_surface[k]], bool(log.active[k]))
    rec.flush()
    rec.disconnect()
    return path


def read_scalars(path: Path | str) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Every scalar series of an .rrd file: {entity: (tick, value)}, sorted by tick."""
    from rerun.chunk import RrdReader

    found: dict[str, list[tuple[np.ndarray, np.ndarray]]] = {}
    with warnings.catch_warnings():  # the demo writes without the footer (app/streaming.py): a scan is expected
        warnings.filterwarnings("ignore", message="RRD file has no footer")
        reader = RrdReader(str(path))
    for chunk in reader.stream().to_chunks():
        batch = chunk.to_record_batch()
        names = batch.schema.names
        col = next((n for n in names if n.endswith("Scalars:scalars")), None)
        if col is None or "tick" not in names:
            continue
        ticks = np.asarray(batch.column("tick").to_numpy(zero_copy_only=False), dtype=np.int64)
        vals = batch.column(col).to_pylist()
        values = np.array([v[0] if v else np.nan for v in vals], dtype=float)
        found.setdefault(str(chunk.entity_path), []).append((ticks, values))
    out = {}
    for entity, parts in found.items():
        t = np.concatenate([p[0] for p in parts])
        v = np.concatenate([p[1] for p in parts])
        order = np.argsort(t, kind="stable")
        out[entity] = (t[order], v[order])
    return out


def recorded_entities(path: Path | str) -> set[str]:
    """Every entity path that holds data in an .rrd file."""
    from rerun.chunk import RrdReader

    return {str(chunk.entity_path) for chunk in RrdReader(str(path)).stream().to_chunks()}
