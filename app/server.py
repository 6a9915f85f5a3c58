"""The demo server: a thin shell of threads around the `jssa` library.

    GUI / gizmo callbacks (viser event loop) --> People (a HumanInput snapshot per person), commands
    control loop (app.control, 125 Hz) --------> Controller.step([HumanPose, ...]) -> TickRecord
      (in a process of its own by default: app.loop_process; the poses on a shared-memory board)
        latest TickRecord --> scene thread (app.scene, 30 Hz) --> browsers
        queue ------------> rerun publisher thread (app.streaming) --> live viewer, .rrd

The server adds no algorithm: all control is `jssa.controller.Controller`. The arm is the FANUC
or any serial arm from a URDF (`RobotSpec`, loaded by the library as `jssa run --robot` does); a
controller is built for the number of people in the cell (from a `Recipe`, by the loop's
`ControllerBuilder`), and adding or removing a person hands the arm over to a controller for the
new number (`ControlLoop.hand_over`).
"""

from __future__ import annotations

import asyncio
import dataclasses
import ipaddress
import math
import socket
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import viser

from jssa.controller import Controller, ControllerConfig
from jssa.human import HumanShape
from jssa.human_frame import HumanFrameReceiver
from jssa.human_record import FrameRecorder
from jssa.robot import RobotModel
from jssa.guard import default_params
from jssa.safety import IndexParams, InvalidParameter
from jssa.scenario import Scenario, ScenarioError

from .control import Applied, ControlLoop, ControllerBuilder, Recipe, Reset, SetPaused, SetSafety, SetTask
from .gui import DemoGui
from .inputs import MAX_PEOPLE, HumanInput, People
from .scene import Avatar, ScenePusher, SceneView
from .streaming import LiveStream, PortTaken, Publisher, RecordingInfo, check_port_free, display_host
from .world import (ALGORITHMS, D_MIN_LIMIT, GUARD_LABEL, TASKS, PickPlace, RobotSpec, World, guard_mode,
                    default_scenario, load_cell, newcomer_spot, safety_params, with_people)

SWAP_TIMEOUT = 10.0
"""Longest a GUI action waits for the arm to be handed to another controller (s); the control
loop itself gives up after SWAP_LIMIT_TICKS of simulated time."""

FANUC_LABEL = "FANUC LR Mate 200iD/7L"


@dataclass
class DemoConfig:
    host: str = "127.0.0.1"
    port: int = 8080
    rerun_port: int = 9090            # the rerun web viewer
    rerun_grpc_port: int = 9876       # the live stream the viewer reads
    rerun: bool = True
    scenario: str | None = None
    record: bool = False
    recordings_dir: Path = field(default_factory=lambda: Path("recordings"))
    algorithm: str = "jssa"
    robot: str | None = None          # another arm: its URDF (default: the FANUC)
    capsules: str | None = None       # its capsules (TOML [[capsules]]); default: fitted
    limits: str | None = None         # its acceleration and jerk limits (TOML, deg)
    constraints: str | None = None    # the paper's filter on: single (the critical pair) | all (every pair nearby);
                                      # None: the scenario's [safety] constraints (with its paper), else the guard
    paper: bool = False               # the paper's filter exactly (with `constraints`, else the critical pair)
    human_udp: int | None = None      # people from HumanFrames on this UDP port of `host` (jssa.human_frame)
    human_timeout: float = 0.2        # s without a frame placing a tracked person: lost tracking, the arm stops
    stream_motion: str | None = None  # HOST:PORT of a FANUC Stream Motion controller: the loop runs on its clock
    stream_lookahead: int = 2         # ticks computed ahead of the controller's last status
    backend: str = "compiled"         # the safety path: compiled (jssa.compiled) | reference (Python)
    loop: str = "process"             # the control loop: in a process of its own | a thread of the server's


def is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        try:
            return ipaddress.ip_address(socket.gethostbyname(host)).is_loopback
        except (OSError, ValueError):
            return False


class DemoApp:
    """All the parts of one demo session. Build with `start()`, end with `shutdown()`."""

    def __init__(self, config: DemoConfig):
        self.config = config
        self.server: viser.ViserServer | None = None
        self.live: LiveStream | None = None
        self.viewer_url: str | None = None
        self.url = f"http://{display_host(config.host)}:{config.port}"
        self._lock: asyncio.Lock | None = None
        self.receiver: HumanFrameReceiver | None = None

    # ---- start -------------------------------------------------------------------------------
    def start(self) -> None:
        cfg = self.config
        if cfg.algorithm not in ALGORITHMS:
            raise InvalidParameter(f"unknown algorithm {cfg.algorithm!r} (choose one of {', '.join(ALGORITHMS)})")
        if cfg.loop not in ("process", "thread"):
            raise InvalidParameter(f"unknown control loop {cfg.loop!r} (choose process or thread)")
        self.robot_spec = RobotSpec(cfg.robot, cfg.capsules, cfg.limits)
        self.robot = self.robot_spec.load()  # for display and rerun; each controller has its own
        scenario = load_cell(cfg.scenario, self.robot_spec, self.robot) if cfg.scenario else default_scenario()
        self._check_people(scenario)
        # the settings the first controller is built with; from then on they are its (`applied`)
        algorithm = scenario.safety.get("algorithm") or cfg.algorithm
        # what jssa guards (GUARD_LABEL: checked by argparse, the scenario's parser and the controller)
        mode = self._mode(cfg.paper, cfg.constraints, scenario)
        _, params = safety_params(scenario, default_params(algorithm, mode != "guard"))
        self.pick_place = None if self.robot_spec.custom else PickPlace.load()
        self.task_labels = tuple(k for k, v in TASKS.items() if v != "waypoints" or self.pick_place is not None)
        self.robot_label = (FANUC_LABEL if not self.robot_spec.custom else
                            f"{self.robot.model.name} ({Path(cfg.robot).name}, {self.robot.nq} joints)")

        # every port first, so a taken one stops the demo before anything runs
        check_port_free(cfg.host, cfg.port, "viser (web page)")
        if cfg.human_udp is not None:
            try:  # bound now (the port is ours from here), started with the other threads
                self.receiver = HumanFrameReceiver(cfg.host, cfg.human_udp, shape=HumanShape(), people=MAX_PEOPLE,
                                                   timeout=cfg.human_timeout)
            except OSError as e:
                raise PortTaken(f"human UDP port {cfg.human_udp} on {cfg.host} is not available "
                                f"({e.strerror or e}); free it or choose another port with --human-udp") from None
        if cfg.rerun:
            check_port_free(cfg.host, cfg.rerun_grpc_port, "rerun gRPC")
            check_port_free("0.0.0.0", cfg.rerun_port, "rerun web viewer")
        server = viser.ViserServer(host=cfg.host, port=cfg.port, label=f"JSSA demo: {self.robot_label}",
                                   verbose=False)
        if server.get_port() != cfg.port:  # viser moves on silently when the port is taken
            got = server.get_port()
            server.stop()
            raise PortTaken(f"viser (web page) port {cfg.port} on {cfg.host} is taken (viser would have served on "
                            f"{got} instead); free it or choose another port with --port")
        if cfg.rerun:
            try:
                self.live = LiveStream.start(cfg.host, cfg.rerun_grpc_port, cfg.rerun_port)
            except Exception:
                server.stop()
                raise
            self.viewer_url = self.live.viewer_url
        self.server = server

        self.shape = HumanShape()
        self.world = self._world(scenario, 0)
        self.people = People([self._new_input(pose, p) for p, pose in enumerate(scenario.human_poses(0.0))])
        self._crowd_recorded = False
        self.builder = ControllerBuilder(self.robot_spec, cfg.backend, self.pick_place, tracked=self.receiver is not None)
        self.publisher = Publisher(self._rerun_robot(), self.shape, self.world.obstacles, params.d_min, self.live,
                                   cfg.recordings_dir)
        if self.receiver is not None:  # a recording also writes the HumanFrames taken (jssa.human_record)
            self.publisher.frame_recorder = FrameRecorder()
            self.receiver.on_taken = self._on_frame
        if self.in_process:  # (its warm-up and first controller are built there, while this process serves)
            from .loop_process import ProcessLoop

            self.loop = ProcessLoop(self.builder, Recipe(scenario, algorithm, params, mode), self.people,
                                    self.publisher.put, task=scenario.task, follow=bool(cfg.scenario),
                                    tracking_timeout=cfg.human_timeout if self.receiver is not None else math.inf,
                                    stream=(cfg.stream_motion, cfg.stream_lookahead) if self.streaming else None)
        elif cfg.stream_motion is None:
            self.loop = ControlLoop(self._build(scenario, algorithm, params, mode), self.people, self.publisher.put,
                                    world=0, task=scenario.task, builder=self.builder)
        else:  # the arm of a Stream Motion controller (app.stream_link): its statuses are the clock
            from .stream_link import StreamControlLoop

            self.loop = StreamControlLoop(self._build(scenario, algorithm, params, mode), self.people, cfg.stream_motion, self.publisher.put, world=0,
                                          task=scenario.task, give=self.builder.give, lookahead=cfg.stream_lookahead,
                                          builder=self.builder)
        if cfg.scenario:
            for p, human in enumerate(self.people):
                human.play(scenario, 0.0, p)
        self.scene_view = SceneView(server, self.robot, self.shape, own_meshes=not self.robot_spec.custom)
        self.scene_view.set_obstacles(self.world.obstacles)
        self.gui = DemoGui(server, self)
        self.gui.set_viewer_link(self.viewer_url)
        self._bind(self.scene_view.avatars[0])
        self._sync_avatars()
        self.pusher = ScenePusher(self.scene_view, self._scene_state, self.gui.refresh_status)

        self.publisher.start()
        if not self.in_process:
            self._warm_up(scenario)  # (the first ticks of a process would miss their deadlines)
        if not self.streaming:
            self.loop.start()
        self.pusher.start()
        if self.receiver is not None:
            self.receiver.start()
        if self.streaming:  # the start packet last: from the first status on, every cycle must be answered
            self.loop.start()
        if cfg.record:
            fut = self.publisher.start_recording(self._recording_info())
            path = fut.result(5.0)
            self.gui.show_recording(True, f"recording to `{path}`")

    def _on_frame(self, data: bytes, t_ns: int, frame: int) -> None:
        """A HumanFrame the tracker took (its thread): into the recording, the fits to the board."""
        self.publisher.frame_recorder.write(data, t_ns, frame)
        for human in self.people:
            human.publish_fit()

    def _new_input(self, pose, index: int) -> HumanInput:
        """Person `index` (0: person 1) standing at `pose`; with --human-udp driven by the
        tracker's id index + 1."""
        human = HumanInput(self.shape, pose)
        if self.receiver is not None:
            human.track(self.receiver, index + 1)
        return human

    @property
    def applied(self) -> Applied:
        """The settings the running controller applies (`ControlLoop.applied`, refreshed by the
        control thread): the only copy; the GUI and the status panel show this."""
        return self.loop.applied

    @property
    def human(self) -> HumanInput:
        """The first person."""
        return self.people[0]

    def _world(self, scenario: Scenario, generation: int) -> World:
        return World(scenario, generation, obstacles=list(scenario.obstacles),
                     home_deg=np.degrees(self.robot.home))

    def _build(self, scenario: Scenario, algorithm: str, params: IndexParams, mode: str) -> Controller:
        """A controller for the scenario's cell and people, on its own model of the demo's arm,
        in guard `mode` (GUARD_LABEL)."""
        return self.builder.build(Recipe(scenario, algorithm, params, mode))

    def _recipe(self, scenario: Scenario) -> Recipe:
        """The running controller's settings for another cell or number of people."""
        a = self.applied
        return Recipe(scenario, a.algorithm, a.params, a.mode)

    @staticmethod
    def _mode(paper: bool, constraints: str | None, scenario: Scenario) -> str:
        """The guard mode: the command line's, else the scenario's [safety] paper and constraints."""
        if paper or constraints:
            return guard_mode(paper, constraints)
        return guard_mode(scenario.safety.get("paper", False), scenario.safety.get("constraints"))

    def _rerun_robot(self) -> RobotModel:
        """The arm for the rerun publisher. jssa.recording.log_static_scene styles the series of
        j1..j6 from the jerk bounds, so an arm of fewer joints gets NaN bounds for the missing
        ones (labels only: their series stay empty) until the library takes any joint count."""
        robot = self.robot_spec.load()
        missing = 6 - robot.nq
        if missing > 0:
            robot.limits = dataclasses.replace(robot.limits, jerk=np.concatenate([robot.limits.jerk,
                                                                                  np.full(missing, np.nan)]))
        return robot

    @staticmethod
    def _check_people(scenario: Scenario) -> None:
        if scenario.people > MAX_PEOPLE:
            raise ScenarioError(f"{scenario.source}: {scenario.people} people; the demo shows at most {MAX_PEOPLE}")

    def _warm_up(self, scenario: Scenario) -> None:
        """The compiled kernels loaded before the control loop starts (ControllerBuilder.warm_up)."""
        self.builder.warm_up(self._recipe(scenario))

    @property
    def in_process(self) -> bool:
        """Whether the control loop runs in a process of its own (app.loop_process)."""
        return self.config.loop == "process"

    @property
    def streaming(self) -> bool:
        """Whether the arm is a Stream Motion controller's (--stream-motion)."""
        return self.config.stream_motion is not None

    def _scene_state(self):
        rec = self.loop.latest
        if rec is not None and self.streaming:  # the scene draws the joints the controller reports
            reported = self.loop.reported_q
            if reported is not None:
                rec = dataclasses.replace(rec, tick=dataclasses.replace(rec.tick, q=reported))
        return rec, [(h.pose(), h.hand_position(), h.revision) for h in self.people]

    # ---- gizmos ------------------------------------------------------------------------------
    def _bind(self, avatar: Avatar) -> None:
        """Route the avatar's gizmo messages to its person's input checks."""
        person = avatar.index

        async def on_body(event) -> None:
            await self._on_body(person, event)

        async def on_hand(event) -> None:
            await self._on_hand(person, event)

        avatar.body_gizmo.on_update(on_body)
        avatar.hand_gizmo.on_update(on_hand)

    def _sync_avatars(self) -> None:
        """One avatar per person (after a change of the people)."""
        view = self.scene_view
        while len(view.avatars) < len(self.people):
            self._bind(view.add_avatar())
        while len(view.avatars) > len(self.people):
            view.remove_avatar()
        for i, human in enumerate(self.people):  # a tracked person has no gizmos
            view.set_gizmos_visible(i, not human.tracked)

    def _person(self, person: int) -> tuple[HumanInput, Avatar] | None:
        avatars = self.scene_view.avatars
        if person >= len(self.people) or person >= len(avatars):
            return None  # (a message for a person who has just left)
        return self.people[person], avatars[person]

    async def _on_body(self, person: int, event) -> None:
        key = (event.client_id, person, "body")
        if event.phase == "start":
            self.scene_view.dragging.add(key)
            return
        if event.phase == "end":
            self.scene_view.dragging.discard(key)
        found = self._person(person)
        if found is None:
            return
        human, avatar = found
        if human.tracked:
            return  # (its gizmos are hidden; the tracker moves it)
        g = avatar.body_gizmo
        verdict = human.move_body(g.position, g.wxyz)
        if verdict.corrected:
            # after viser's own echo of the raw pose to the other tabs (it runs right after
            # this callback), so every tab, the sender too, gets the corrected one
            asyncio.get_running_loop().call_soon(lambda: self.scene_view.place_body_gizmo(human.pose(), person))

    async def _on_hand(self, person: int, event) -> None:
        key = (event.client_id, person, "hand")
        if event.phase == "start":
            self.scene_view.dragging.add(key)
            return
        if event.phase == "end":
            self.scene_view.dragging.discard(key)
        found = self._person(person)
        if found is None:
            return
        human, avatar = found
        if human.tracked:
            return
        verdict = human.move_hand(avatar.hand_gizmo.position)
        if verdict.corrected:
            asyncio.get_running_loop().call_soon(
                lambda: self.scene_view.place_hand_gizmo(human.hand_position(), person))

    # ---- GUI actions (async: awaited on viser's event loop) ----------------------------------
    async def _run(self, fn):
        return await asyncio.wrap_future(self.loop.submit(fn))

    @property
    def gui_lock(self) -> asyncio.Lock:
        """Serializes the GUI actions (each viser message runs as its own task on the event
        loop, so two quick edits would otherwise both start from the same old values)."""
        if self._lock is None:
            self._lock = asyncio.Lock()
        return self._lock

    async def change_safety(self, key: str, value) -> tuple[bool, str]:
        """One GUI field changed: the applied settings with that one value replaced."""
        async with self.gui_lock:
            a = self.applied
            p = a.params
            values = {"algorithm": a.algorithm, "lambda1": p.lambda1, "lambda2": p.lambda2, "d_min": p.d_min,
                      "constraints": a.mode}
            values[key] = value
            return await self.apply_safety(**values)

    async def apply_safety(self, algorithm, lambda1, lambda2, d_min, constraints=None) -> tuple[bool, str]:
        """Validate and apply the safety filter's settings (`constraints`: the guard mode of
        GUARD_LABEL, what jssa guards; None keeps it); invalid ones are refused with the reason
        and change nothing; the reply shows what the controller applied."""
        before = self.applied
        constraints = before.mode if constraints is None else constraints
        if algorithm not in ALGORITHMS:
            return False, f"refused: unknown algorithm {algorithm!r} (choose one of {', '.join(ALGORITHMS)})"
        if constraints not in GUARD_LABEL:
            return False, f"refused: unknown guard {constraints!r} (choose one of {', '.join(GUARD_LABEL)})"
        for name, v in (("lambda1", lambda1), ("lambda2", lambda2), ("d_min", d_min)):
            if isinstance(v, bool) or not isinstance(v, (int, float)):
                return False, f"refused: {name} must be a number, got {v!r}"
        if d_min > D_MIN_LIMIT:
            return False, f"refused: d_min = {d_min:g} m is more than this cell allows ({D_MIN_LIMIT:g} m)"
        try:  # the other fields (eta, ...) stay as they are
            params = dataclasses.replace(before.params, d_min=float(d_min), lambda1=float(lambda1),
                                         lambda2=float(lambda2))
        except InvalidParameter as e:
            return False, f"refused: {e}"
        try:
            await self._run(SetSafety(algorithm, params, constraints))
        except Exception as e:  # noqa: BLE001
            return False, f"refused: {e}"
        a = self.applied  # (refreshed on the control thread before the command's future was done)
        p = a.params
        return True, (f"applied: {a.algorithm}, lambda1 = {p.lambda1:g} s, lambda2 = {p.lambda2:g} s^2, "
                      f"d_min = {p.d_min:g} m" + (f", {GUARD_LABEL[a.mode]}" if a.algorithm == "jssa" else ""))

    async def set_task(self, label: str) -> tuple[bool, str]:
        task = TASKS.get(label) if label in self.task_labels else None
        if task is None:
            return False, f"refused: unknown task {label!r} (choose one of {', '.join(self.task_labels)})"
        if task == "handover":
            self.human.ensure_hand()
        try:
            await self._run(SetTask(task))
        except Exception as e:  # noqa: BLE001
            return False, f"refused: task {label}: {e}"
        return True, f"task: {label}" + (" (drag the small gizmo to move the hand)" if task == "handover" else "")

    async def toggle_pause(self) -> bool:
        paused = not self.loop.paused
        await self._run(SetPaused(paused))
        return paused

    async def reset(self) -> str | None:
        """People back, arm home (with --stream-motion: at rest only, where it is); a refusal's reason."""
        def people_back() -> None:
            for p, human in enumerate(self.people):
                human.reset(self.world.start_pose if p == 0 else None)

        if not self.streaming:  # (the people first: the controller's reset then takes their new poses)
            people_back()
        try:
            await self._run(Reset())
        except RuntimeError as e:  # --stream-motion while the arm moves: nothing changed
            return f"refused: {e}"
        if self.streaming:
            people_back()
        return None

    # ---- people (call with gui_lock held) ----------------------------------------------------
    async def _hand_over(self, recipe: Recipe, on_swap=None) -> None:
        """The arm to a controller built from `recipe`, at its next rest (see ControlLoop.hand_over)."""
        fut = self.loop.hand_over(recipe, on_swap)
        await asyncio.wait_for(asyncio.wrap_future(fut), SWAP_TIMEOUT)

    async def add_person(self) -> tuple[bool, str]:
        """One more person, standing clear of everyone and out of reach: the arm stops (bounded
        jerk) and a controller guarding everyone takes over from rest; only then does the
        newcomer appear and become draggable."""
        n = len(self.people)
        if n >= MAX_PEOPLE:
            return False, f"refused: the demo shows at most {MAX_PEOPLE} people"
        spot = newcomer_spot(self.people.poses())
        recipe = self._recipe(with_people(self.world.scenario, self.people.poses() + [spot]))
        self.people.add(self._new_input(spot, n))  # the control thread reads it once the new controller runs
        try:
            await self._hand_over(recipe)
        except Exception as e:  # noqa: BLE001 - the old controller goes on with the old people
            self.people.truncate(n)
            return False, f"refused: {e}"
        self._sync_avatars()
        if self.recording_active:
            self._crowd_recorded = True
        return True, (f"person {n + 1} added at x {spot.x:g} m, y {spot.y:g} m "
                      f"(agents {10 * n + 1}..{10 * n + 6}): "
                      + (f"the tracker's id {n + 1}" if self.receiver is not None else "drag its gizmos"))

    async def remove_person(self) -> tuple[bool, str]:
        """The last person leaves: guarded until a controller for the others has taken over the
        arm (at rest, as for adding one)."""
        n = len(self.people)
        if n <= 1:
            return False, "refused: the first person stays"
        try:
            await self._hand_over(self._recipe(with_people(self.world.scenario, self.people.poses()[:n - 1])),
                                  lambda: self.people.truncate(n - 1))
        except Exception as e:  # noqa: BLE001
            return False, f"refused: {e}"
        self._sync_avatars()
        return True, f"person {n} removed"

    async def play(self, name: str) -> tuple[bool, str]:
        """Rebuild the cell from a shipped scenario and let the avatars follow its paths."""
        a = self.applied
        try:
            sc = load_cell(name, self.robot_spec, self.robot)
            self._check_people(sc)
            algo_override, params = safety_params(sc, a.params)
        except (ScenarioError, InvalidParameter) as e:
            return False, f"refused: {e}"
        algorithm = algo_override or a.algorithm
        constraints = self._mode(False, None, sc) if ("paper" in sc.safety or "constraints" in sc.safety) else a.mode
        world = self._world(sc, self.world.generation + 1)
        starts = sc.human_poses(0.0)

        def follow(t0: float) -> None:
            # at the swap: the people of the new cell follow its paths from the first tick it runs (t0, s)
            for pose in starts[len(self.people):]:
                self.people.add(self._new_input(pose, len(self.people)))
            self.people.truncate(len(starts))
            for p, human in enumerate(self.people):
                human.play(sc, t0, p, world.generation)

        try:
            await asyncio.wrap_future(self.loop.play(Recipe(sc, algorithm, params, constraints), world.generation, follow))
        except Exception as e:  # noqa: BLE001 - the running cell goes on
            return False, f"refused: {e}"
        self._sync_avatars()
        self.world = world
        self.scene_view.set_obstacles(world.obstacles)
        self.publisher.set_world(world.obstacles, params.d_min)
        return True, f"playing {sc.name} ({sc.duration:g} s): the avatar follows its path until you drag it"

    @property
    def recording_active(self) -> bool:
        return self.publisher.recording_active

    def _recording_info(self) -> RecordingInfo:
        rec = self.loop.latest
        a = self.applied
        q = rec.tick.q if rec is not None else np.radians(self.world.start_deg)
        return RecordingInfo(algorithm=a.algorithm, params=a.params, task=a.task,
                             start_deg=np.degrees(q), waypoints_deg=list(a.waypoints_deg),
                             segment_time=a.segment_time, obstacles=list(self.world.obstacles),
                             host_delay=float(self.world.scenario.safety.get("host_delay", ControllerConfig.host_delay)),
                             constraints=a.mode)

    async def start_recording(self) -> tuple[bool, str]:
        try:
            path = await asyncio.wrap_future(self.publisher.start_recording(self._recording_info()))
        except Exception as e:  # noqa: BLE001
            return False, f"could not start the recording: {e}"
        self._crowd_recorded = len(self.people) > 1
        return True, f"recording to `{path}`"

    def replay_command(self, toml: Path) -> str:
        """How to replay a recording's .toml headless with this demo's arm."""
        return f"jssa run {toml}{self.robot_spec.replay_options()}"

    async def stop_recording(self) -> tuple[bool, str]:
        try:
            res = await asyncio.wrap_future(self.publisher.stop_recording())
        except Exception as e:  # noqa: BLE001
            return False, f"could not close the recording: {e}"
        if res is None:
            return False, "not recording"
        note = " (the .toml holds the first person's motion only)" if self._crowd_recorded else ""
        frames = "" if res.mcap is None else f", `{res.mcap.name}` (the HumanFrames: `--humans {res.mcap}`)"
        return True, (f"saved `{res.rrd}` ({res.ticks} ticks, {res.duration_s:.1f} s) and `{res.toml.name}`{frames}{note}. "
                      f"Open: `rerun {res.rrd}`; replay: `{self.replay_command(res.toml)}`")

    # ---- shutdown ----------------------------------------------------------------------------
    def shutdown(self):
        """Stop the arm, close the recording, stop serving. Returns the closed recording."""
        result = None
        if hasattr(self, "pusher"):
            self.pusher.stop(0.2)
        if hasattr(self, "loop"):
            self.loop.stop(None if self.streaming else 0.8)  # (streaming: the arm to rest, then the stop packet)
        if hasattr(self, "publisher"):
            result = self.publisher.close(1.0)
        if self.receiver is not None:
            self.receiver.stop(0.5)
        if self.live is not None:
            try:
                self.live.rec.disconnect()
            except Exception:  # noqa: BLE001
                pass
        if self.server is not None:
            self.server.stop()
        return result

