"""Recording: the rerun entities and blueprint shared by the headless runner and the demo server.

The control step never calls rerun. One writer, `TickWriter`, makes every recording: the headless
runner feeds it the rows of its finished log (`write_run`, one column batch), the demo's publisher
thread (app/streaming.py) each tick as it comes (batches of 16, with the loop's timing series).
Both draw the 3D scene of tick k the same way (`ArmDrawing.log`):
the arm at the state after the tick (Tick.q, as the demo's scene shows it and as the joint-velocity
series are stamped), the people and the critical pair as the tick saw them (x_k).
Entities (the paper's Fig. 6 plots, plus the 3D scene):

    /plots/distance, /plots/d_min, /plots/velocity (d-dot), /plots/acceleration (d-ddot),
    /plots/critical_link/robot, /plots/critical_link/human, /plots/active, /plots/phi,
    /plots/replan/internal, /plots/replan/host (1 on the ticks of a replan),
    /plots/joint_velocity/j1 .. j6 (deg/s, after the tick: the Tick's dq, as the scene's q),
    /plots/jerk/j1 .. j6 (deg/s^3), /plots/person/distance (the closest person, m),
    /plots/person/violation (below d_min: 1 human-, 2 robot-caused), /plots/loop/... (server only),
    /world/robot/capsules, /world/human/capsules, /world/obstacles, /world/critical_pair
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import pinocchio as pin
import rerun as rr
import rerun.blueprint as rrb

from .dynamics import TAU

if TYPE_CHECKING:  # pragma: no cover
    from .controller import Tick
    from .geometry import Obstacle
    from .simulation import RunLog

SCALAR_ENTITIES = [
    "/plots/distance", "/plots/velocity", "/plots/acceleration", "/plots/critical_link/robot",
    "/plots/critical_link/human", "/plots/active", "/plots/phi",
    "/plots/replan/internal", "/plots/replan/host", "/plots/person/distance", "/plots/person/violation",
] + [f"/plots/joint_velocity/j{i}" for i in range(1, 7)] + [f"/plots/jerk/j{i}" for i in range(1, 7)]

ROBOT_COLOR = [245, 194, 33]
ROBOT_CAPSULE_COLOR = [*ROBOT_COLOR, 70]  # translucent: the arm's meshes show inside
HUMAN_COLOR = [70, 110, 190]
ACTIVE_COLOR = [230, 40, 40]
PAIR_COLOR = [40, 180, 80]
SERIES_COLORS = {"black": [30, 30, 30], "red": [220, 30, 30], "blue": [40, 110, 220], "yellow": ROBOT_COLOR,
                 "green": [40, 170, 70], "purple": [150, 60, 190]}
"""The plots' trace colours, by the names the views' titles use."""
_Z = np.array([0.0, 0.0, 1.0])


FIG6_PANELS = [  # (view name, entities): the panels of the paper's Fig. 6, top to bottom
    ("distance d (black) and d_min (red), m", ["/plots/distance", "/plots/d_min"]),
    ("relative velocity d-dot, m/s", ["/plots/velocity"]),
    ("relative acceleration d-ddot, m/s^2", ["/plots/acceleration"]),
    ("critical link id: robot link (yellow), human link (blue)",
     ["/plots/critical_link/robot", "/plots/critical_link/human"]),
    ("JSSA active (red), phi (blue), replans: internal (green), host (purple)",
     ["/plots/active", "/plots/phi", "/plots/replan/**"]),
]
SAFETY_PANELS = [  # who moved: the standards' terms, beside the paper's figure
    ("closest person, m (blue), d_min (red)", ["/plots/person/distance", "/plots/d_min"]),
    ("below d_min: 1 the person moved in, 2 the arm did", ["/plots/person/violation"]),
]
LOOP_PANELS = [(f"control loop: {what}", [f"/plots/loop/{entity}"]) for what, entity in (
    ("period, ms", "period_ms"), ("lateness, ms", "lateness_ms"), ("step time, ms", "step_ms"),
    ("overruns", "overruns"))]
"""The demo's loop timing (app/streaming.py logs it), one series a plot."""
JERK_PANELS = [(f"j{i} jerk, deg/s^3", [f"/plots/jerk/j{i}"]) for i in range(1, 7)]
"""One small plot per joint: all six seen at once, each named in its title."""
VELOCITY_PANELS = [(f"j{i} velocity, deg/s", [f"/plots/joint_velocity/j{i}"]) for i in range(1, 7)]
"""The joint velocities the same way, in a tab of their own."""

CELL_EYE = {"position": (2.9, -3.9, 2.5), "look_target": (0.8, 0.0, 0.55), "eye_up": (0.0, 0.0, 1.0)}
"""The 3D view's start: the whole cell (the arm on its pedestal, the person 2 m in front, the
table) seen from the arm's right front, above the floor."""
FLOOR_HALF = 2.5
"""Half the side of the floor grid logged under /world/floor (m)."""


def _series(name: str, contents) -> rrb.TimeSeriesView:
    # the view's title says what each trace is (and its colour): no legend inside the plot over the traces
    return rrb.TimeSeriesView(origin="/", name=name, contents=list(contents), plot_legend=rrb.PlotLegend(visible=False))


def blueprint() -> rrb.Blueprint:
    """The layout of the paper's Fig. 6: the cell in 3D (its floor, the arm's meshes) beside the
    profile plots in the figure's order; who moved when below d_min; the six joint velocities and
    the six joint jerks one plot each; the control loop. No plot shows a legend: every title names
    its traces (and their colours where it holds more than one)."""
    fig6 = rrb.Vertical(*[_series(n, c) for n, c in FIG6_PANELS], name="Fig. 6")
    velocity = rrb.Grid(*[_series(n, c) for n, c in VELOCITY_PANELS], grid_columns=2, name="joint velocity")
    jerk = rrb.Grid(*[_series(n, c) for n, c in JERK_PANELS], grid_columns=2, name="joint jerk")
    safety = rrb.Vertical(*[_series(n, c) for n, c in SAFETY_PANELS], name="who moved")
    loop = rrb.Grid(*[_series(n, c) for n, c in LOOP_PANELS], grid_columns=2, name="control loop")
    cell = rrb.Spatial3DView(origin="/world", name="cell", eye_controls=rrb.EyeControls3D(**CELL_EYE),
                             line_grid=rrb.LineGrid3D(visible=True, spacing=0.5))
    return rrb.Blueprint(
        rrb.Horizontal(cell, rrb.Tabs(fig6, safety, velocity, jerk, loop), column_shares=[1, 1]),
        collapse_panels=True,
    )


def log_floor(rec: rr.RecordingStream, half: float = FLOOR_HALF, step: float = 0.5) -> None:
    """The floor (z = 0) as a grid of lines, static: seen in any viewer, whatever its blueprint."""
    ticks = np.arange(-half, half + 1e-9, step)
    lines = [[[x, -half, 0.0], [x, half, 0.0]] for x in ticks] + [[[-half, y, 0.0], [half, y, 0.0]] for y in ticks]
    rec.log("/world/floor", rr.LineStrips3D(lines, colors=[[170, 170, 170]], radii=[0.002]), static=True)


def robot_visuals_or_none(robot):
    """The arm's meshes for the 3D view (jssa.meshes, the FANUC and its tool), or [] for an arm
    they do not fit."""
    from . import meshes

    try:
        visuals = list(meshes.robot_visuals(robot)) + [meshes.tool_visual()]
    except Exception:  # noqa: BLE001 - another arm: capsules only
        return []
    return [v for v in visuals if robot.model.existFrame(v.frame)]


def log_robot_meshes(rec: rr.RecordingStream, visuals) -> list[str]:
    """Each mesh under /world/robot/links/<frame> (static); returns the frames to pose each tick."""
    for i, v in enumerate(visuals):
        rec.log(f"/world/robot/links/{v.frame}/visual_{i}",
                rr.Mesh3D(vertex_positions=np.asarray(v.mesh.vertices, np.float32),
                          triangle_indices=np.asarray(v.mesh.faces, np.uint32),
                          albedo_factor=[*[int(c) for c in v.color], 255]), static=True)
    return list(dict.fromkeys(v.frame for v in visuals))


def log_link_poses(rec: rr.RecordingStream, model, data, frames: list[str]) -> None:
    """The placement of each frame (after pinocchio's framesForwardKinematics on `data`)."""
    for f in frames:
        M = data.oMf[model.getFrameId(f)]
        q = pin.Quaternion(M.rotation)
        rec.log(f"/world/robot/links/{f}", rr.Transform3D(translation=M.translation,
                                                          quaternion=[q.x, q.y, q.z, q.w]))


def _capsule_arrays(segments: np.ndarray):
    """Rerun capsules start at `translation` and run `length` along the rotated +z."""
    axes = segments[:, 1] - segments[:, 0]
    lengths = np.linalg.norm(axes, axis=1)
    quats = []
    for ax, n in zip(axes, lengths):
        q = pin.Quaternion.FromTwoVectors(_Z, ax) if n > 1e-12 else pin.Quaternion(1, 0, 0, 0)
        quats.append(q.coeffs())  # x, y, z, w
    return lengths, segments[:, 0], np.asarray(quats)


def log_static_scene(rec: rr.RecordingStream, obstacles: "list[Obstacle]", d_min: float, jerk_bound_deg: np.ndarray,
                     velocity_limit_deg: np.ndarray | None = None) -> None:
    """What does not change: the floor frame, obstacles, series styles (the joint velocities
    named with their limits when `velocity_limit_deg` is given, deg/s)."""
    rec.log("/world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    log_floor(rec)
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
    rec.log("/plots/distance", rr.SeriesLines(names="distance", colors=[SERIES_COLORS["black"]]), static=True)
    rec.log("/plots/d_min", rr.SeriesLines(names="d_min", colors=[SERIES_COLORS["red"]]), static=True)
    rec.log("/plots/velocity", rr.SeriesLines(names="d-dot"), static=True)
    rec.log("/plots/acceleration", rr.SeriesLines(names="d-ddot"), static=True)
    rec.log("/plots/critical_link/robot", rr.SeriesLines(names="robot link", colors=[SERIES_COLORS["yellow"]]),
            static=True)
    rec.log("/plots/critical_link/human", rr.SeriesLines(names="human link", colors=[SERIES_COLORS["blue"]]),
            static=True)
    rec.log("/plots/active", rr.SeriesLines(names="active", colors=[SERIES_COLORS["red"]]), static=True)
    rec.log("/plots/phi", rr.SeriesLines(names="phi", colors=[SERIES_COLORS["blue"]]), static=True)
    rec.log("/plots/replan/internal", rr.SeriesPoints(names="internal replan", marker_sizes=[3.0],
                                                      colors=[SERIES_COLORS["green"]]), static=True)
    rec.log("/plots/replan/host", rr.SeriesPoints(names="host replan", marker_sizes=[3.0],
                                                  colors=[SERIES_COLORS["purple"]]), static=True)
    rec.log("/plots/person/distance", rr.SeriesLines(names="closest person (m)", colors=[SERIES_COLORS["blue"]]),
            static=True)
    rec.log("/plots/person/violation", rr.SeriesLines(names="below d_min: 1 human-, 2 robot-caused",
                                                      colors=[SERIES_COLORS["red"]]), static=True)
    for i in range(len(jerk_bound_deg)):
        rec.log(f"/plots/jerk/j{i + 1}", rr.SeriesLines(names=f"j{i + 1} (bound {jerk_bound_deg[i]:.0f})"), static=True)
    if velocity_limit_deg is not None:
        for i, v in enumerate(velocity_limit_deg):
            rec.log(f"/plots/joint_velocity/j{i + 1}", rr.SeriesLines(names=f"j{i + 1} (limit {v:.0f})"), static=True)


class ArmDrawing:
    """The arm as both recordings draw it: its capsules and its link meshes at a joint vector,
    from one forward kinematics on a pinocchio Data of its own (never the controller's).
    `frames`: the link frames whose meshes were logged (`log_robot_meshes`), [] for capsules only."""

    def __init__(self, robot, frames: list[str]):
        self.robot = robot
        self.data = robot.model.createData()
        self.radii = np.array([c.radius for c in robot.capsules])
        self.frames = frames

    def log(self, rec: rr.RecordingStream, q: np.ndarray, human_segments: np.ndarray, human_radii,
            pair_points, active: bool) -> None:
        """The moving part of the 3D scene of one tick at the current time: the arm at `q` (the
        tick's state after the step, Tick.q), the people's capsules and the critical pair's
        surface points (`pair_points`) as the tick saw them."""
        model = self.robot.model
        pin.framesForwardKinematics(model, self.data, np.asarray(q, dtype=float))
        log_scene(rec, self.robot.capsule_segments(data=self.data), self.radii, human_segments, human_radii,
                  pair_points, active)
        if self.frames:
            log_link_poses(rec, model, self.data, self.frames)


def log_scene(rec, robot_segments, robot_radii, human_segments, human_radii, pair_points, active: bool) -> None:
    """The moving part of the 3D scene at the current time."""
    lengths, trans, quats = _capsule_arrays(robot_segments)
    rec.log("/world/robot/capsules", rr.Capsules3D(lengths=lengths, radii=robot_radii, translations=trans,
                                                   quaternions=quats, colors=[ROBOT_CAPSULE_COLOR]))
    lengths, trans, quats = _capsule_arrays(human_segments)
    rec.log("/world/human/capsules", rr.Capsules3D(lengths=lengths, radii=human_radii, translations=trans,
                                                   quaternions=quats, colors=[HUMAN_COLOR]))
    color = ACTIVE_COLOR if active else PAIR_COLOR
    rec.log("/world/critical_pair", rr.LineStrips3D([pair_points], colors=[color], radii=[0.006]))


def tick_scalars(tick: "Tick", d_min: float) -> dict[str, float]:
    """The scalar series of one tick, by entity (joint velocities after the tick in deg/s, jerks
    in deg/s^3): the one list of what a recording plots. `tick`: a Tick, or a `TickRow` of a log."""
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
        "/plots/person/distance": tick.d_person,
        "/plots/person/violation": float(tick.violation),
    }
    for i, v in enumerate(np.degrees(tick.dq)):
        out[f"/plots/joint_velocity/j{i + 1}"] = float(v)
    for i, j in enumerate(np.degrees(tick.u)):
        out[f"/plots/jerk/j{i + 1}"] = float(j)
    return out


@dataclass(frozen=True, slots=True)
class PairRow:
    """What a recording reads of a tick's critical pair."""

    robot_link: int
    agent_id: int
    robot_surface: np.ndarray
    agent_surface: np.ndarray


@dataclass(frozen=True, slots=True)
class TickRow:
    """Row i of a RunLog with the names of a Tick's fields: what `tick_scalars` and the scene
    read, so that a headless log and a live tick are written by the same code."""

    q: np.ndarray
    dq: np.ndarray
    u: np.ndarray
    d: float
    d_dot: float
    d_ddot: float
    phi: float
    active: bool
    internal_replan: bool
    host_replan: bool
    d_person: float
    violation: int
    pair: PairRow
    human_segments: np.ndarray | None

    @classmethod
    def of(cls, log: "RunLog", i: int) -> "TickRow":
        return cls(log.q[i], log.dq[i], log.u[i], float(log.d[i]), float(log.d_dot[i]), float(log.d_ddot[i]),
                   float(log.phi[i]), bool(log.active[i]), bool(log.internal_replan[i]), bool(log.host_replan[i]),
                   float(log.d_person[i]), int(log.violation[i]),
                   PairRow(int(log.robot_link[i]), int(log.agent_id[i]), log.robot_surface[i], log.agent_surface[i]),
                   None if log.human_segments is None else log.human_segments[i])


class TickWriter:
    """The one writer of the recordings (headless and live) and of the demo's live stream: the
    static scene and the series' styles once, then per tick its scalars (`values`, by entity),
    sent in columns of `batch` ticks on the timelines `tick` (k), `sim_time` (k tau) and, when
    given, `session_tick` and `loop_clock`, and the 3D scene every `scene_every` ticks
    (`ArmDrawing`: the arm at tick.q, the people and the pair as the tick saw them)."""

    def __init__(self, rec: rr.RecordingStream, robot, human_radii, obstacles, d_min: float, tau: float,
                 scene_every: int = 4, batch: int = 16):
        self.rec = rec
        self.robot = robot
        self.human_radii = np.asarray(human_radii)
        self.tau = tau
        self.scene_every = scene_every
        self.batch = batch
        self.jerk_deg = np.degrees(robot.limits.jerk)
        self.velocity_deg = np.degrees(robot.limits.velocity)
        self._k: list[int] = []
        self._session: list[int] = []
        self._clock: list[float] = []
        self._values: dict[str, list[float]] = {}
        log_static_scene(rec, obstacles, d_min, self.jerk_deg, self.velocity_deg)
        self.arm = ArmDrawing(robot, log_robot_meshes(rec, robot_visuals_or_none(robot)))

    def restyle(self, obstacles, d_min: float) -> None:
        """Another cell (obstacles, d_min) from now on: the static scene logged again."""
        self.rec.log("/world/obstacles", rr.Clear(recursive=True), static=True)
        log_static_scene(self.rec, obstacles, d_min, self.jerk_deg, self.velocity_deg)

    def log(self, tick, k: int, values: dict[str, float], human_segments: np.ndarray | None = None,
            session_tick: int | None = None, clock: float | None = None) -> None:
        """Tick k (a Tick or a TickRow) with its scalar `values`; the scene needs the people's
        capsules (`human_segments`, default tick.human_segments)."""
        self._k.append(k)
        if session_tick is not None:
            self._session.append(session_tick)
        if clock is not None:
            self._clock.append(clock)
        for entity, v in values.items():
            self._values.setdefault(entity, []).append(v)
        if k % self.scene_every == 0:
            rec = self.rec
            rec.set_time("tick", sequence=k)
            if session_tick is not None:
                rec.set_time(SESSION_TICK, sequence=session_tick)
            rec.set_time("sim_time", duration=k * self.tau)
            if clock is not None:
                rec.set_time(LOOP_CLOCK, duration=clock)
            segments = tick.human_segments if human_segments is None else human_segments
            self.arm.log(rec, tick.q, segments, self.human_radii, [tick.pair.robot_surface, tick.pair.agent_surface],
                         bool(tick.active))
        if len(self._k) >= self.batch:
            self.flush_columns()

    def flush_columns(self) -> None:
        """Send the ticks batched so far."""
        if not self._k:
            return
        k = np.asarray(self._k, dtype=np.int64)
        idx = [rr.TimeColumn("tick", sequence=k), rr.TimeColumn("sim_time", duration=k * self.tau)]
        if len(self._session) == len(k):
            idx.append(rr.TimeColumn(SESSION_TICK, sequence=np.asarray(self._session, dtype=np.int64)))
        if len(self._clock) == len(k):
            idx.append(rr.TimeColumn(LOOP_CLOCK, duration=np.asarray(self._clock)))
        for entity, values in self._values.items():
            self.rec.send_columns(entity, indexes=idx, columns=rr.Scalars.columns(scalars=np.asarray(values, float)))
        self._k, self._session, self._clock, self._values = [], [], [], {}


LOOP_CLOCK = "loop_clock"
"""A timeline of the demo's recordings besides `tick` and `sim_time`: when the control thread woke
for the tick (time.perf_counter, s), to line a tick up with other clocks of the machine."""

SESSION_TICK = "session_tick"
"""A timeline of the demo's recordings: the tick's number in the session (the status panel's
"ticks"); `tick` counts from the recording's first tick, `session_tick` from the loop's start."""


def write_run(path: Path | str, log: "RunLog", robot, human_radii, obstacles, d_min: float,
              application_id: str = "jssa", scene_every: int = 4, tau: float | None = None) -> Path:
    """Write a finished headless run as an .rrd file: every row of the log through `TickWriter`
    (the plots in one column batch, the 3D scene every `scene_every` ticks)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    rec = rr.RecordingStream(application_id, recording_id=f"{application_id}-{path.stem}")
    rec.save(str(path), default_blueprint=blueprint())
    n = len(log.t)
    if tau is None:
        tau = float(log.t[1] - log.t[0]) if n > 1 else TAU
    writer = TickWriter(rec, robot, human_radii, obstacles, d_min, tau, scene_every, batch=max(n, 1))
    for i in range(n):
        row = TickRow.of(log, i)
        writer.log(row, int(log.k[i]), tick_scalars(row, d_min))
    writer.flush_columns()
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
