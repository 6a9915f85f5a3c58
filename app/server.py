"""The demo server: a thin shell of threads around the `jssa` library.

    GUI / gizmo callbacks (viser event loop) --> HumanInput snapshot, commands
    control thread (app.control, 125 Hz) ------> Controller.step(HumanPose) -> TickRecord
        latest TickRecord --> scene thread (app.scene, 30 Hz) --> browsers
        queue ------------> rerun publisher thread (app.streaming) --> live viewer, .rrd

The server adds no algorithm: all control is `jssa.controller.Controller`.
"""

from __future__ import annotations

import asyncio
import dataclasses
import functools
import ipaddress
import socket
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import viser

from jssa.human import HumanShape
from jssa.robot import RobotModel
from jssa.safety import IndexParams, InvalidParameter
from jssa.scenario import ScenarioError, load_scenario

from .control import ControlLoop
from .gui import DemoGui
from .inputs import HumanInput
from .scene import ScenePusher, SceneView
from .streaming import LiveStream, PortTaken, Publisher, RecordingInfo, check_port_free, display_host
from .world import (ALGORITHMS, D_MIN_LIMIT, TASKS, PickPlace, World, build_controller,
                    default_scenario, give_task, safety_params)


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

    # ---- start -------------------------------------------------------------------------------
    def start(self) -> None:
        cfg = self.config
        if cfg.algorithm not in ALGORITHMS:
            raise InvalidParameter(f"unknown algorithm {cfg.algorithm!r} (choose one of {', '.join(ALGORITHMS)})")
        scenario = load_scenario(cfg.scenario) if cfg.scenario else default_scenario()
        algo_override, params = safety_params(scenario, IndexParams())
        self.algorithm = algo_override or cfg.algorithm
        self.params = params
        self.pick_place = PickPlace.load()

        # every port first, so a taken one stops the demo before anything runs
        check_port_free(cfg.host, cfg.port, "viser (web page)")
        if cfg.rerun:
            check_port_free(cfg.host, cfg.rerun_grpc_port, "rerun gRPC")
            check_port_free("0.0.0.0", cfg.rerun_port, "rerun web viewer")
        server = viser.ViserServer(host=cfg.host, port=cfg.port, label="JSSA demo: FANUC LR Mate 200iD/7L",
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
        self.robot = RobotModel()  # for display and rerun; each controller has its own
        self.world = World(scenario, 0, task=scenario.task, obstacles=list(scenario.obstacles))
        self.task = scenario.task
        self.waypoints_deg = list(scenario.waypoints_deg) if scenario.task == "waypoints" else []
        self.segment_time = scenario.segment_time
        self.human = HumanInput(self.shape, self.world.start_pose)
        controller = build_controller(scenario, self.algorithm, self.params)
        self.publisher = Publisher(self.robot, self.shape, self.world.obstacles, self.params.d_min, self.live,
                                   cfg.recordings_dir)
        self.loop = ControlLoop(controller, self.human, self.publisher.put, world=0, task=self.task)
        if cfg.scenario:
            self.human.play(scenario, 0.0)
        self.scene_view = SceneView(server, self.robot, self.shape)
        self.scene_view.set_obstacles(self.world.obstacles)
        self.gui = DemoGui(server, self)
        self.gui.set_viewer_link(self.viewer_url)
        self.scene_view.body_gizmo.on_update(self._on_body)
        self.scene_view.hand_gizmo.on_update(self._on_hand)
        self.pusher = ScenePusher(self.scene_view, self._scene_state, self.gui.refresh_status)

        self.publisher.start()
        self.loop.start()
        self.pusher.start()
        if cfg.record:
            fut = self.publisher.start_recording(self._recording_info())
            path = fut.result(5.0)
            self.gui.show_recording(True, f"recording to `{path}`")

    def _scene_state(self):
        return self.loop.latest, self.human.pose(), self.human.hand_position(), self.human.revision

    # ---- gizmos ------------------------------------------------------------------------------
    async def _on_body(self, event) -> None:
        key = (event.client_id, "body")
        if event.phase == "start":
            self.scene_view.dragging.add(key)
            return
        if event.phase == "end":
            self.scene_view.dragging.discard(key)
        g = self.scene_view.body_gizmo
        verdict = self.human.move_body(g.position, g.wxyz)
        if verdict.corrected:
            # after viser's own echo of the raw pose to the other tabs (it runs right after
            # this callback), so every tab, the sender too, gets the corrected one
            asyncio.get_running_loop().call_soon(lambda: self.scene_view.place_body_gizmo(self.human.pose()))

    async def _on_hand(self, event) -> None:
        key = (event.client_id, "hand")
        if event.phase == "start":
            self.scene_view.dragging.add(key)
            return
        if event.phase == "end":
            self.scene_view.dragging.discard(key)
        g = self.scene_view.hand_gizmo
        verdict = self.human.move_hand(g.position)
        if verdict.corrected:
            asyncio.get_running_loop().call_soon(lambda: self.scene_view.place_hand_gizmo(self.human.hand_position()))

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
            p = self.params
            values = {"algorithm": self.algorithm, "lambda1": p.lambda1, "lambda2": p.lambda2, "d_min": p.d_min}
            values[key] = value
            return await self.apply_safety(**values)

    async def apply_safety(self, algorithm, lambda1, lambda2, d_min) -> tuple[bool, str]:
        """Validate and apply the safety filter's settings; invalid ones are refused with the
        reason and change nothing."""
        if algorithm not in ALGORITHMS:
            return False, f"refused: unknown algorithm {algorithm!r} (choose one of {', '.join(ALGORITHMS)})"
        for name, v in (("lambda1", lambda1), ("lambda2", lambda2), ("d_min", d_min)):
            if isinstance(v, bool) or not isinstance(v, (int, float)):
                return False, f"refused: {name} must be a number, got {v!r}"
        if d_min > D_MIN_LIMIT:
            return False, f"refused: d_min = {d_min:g} m is more than this cell allows ({D_MIN_LIMIT:g} m)"
        try:  # the other fields (eta, ...) stay as they are
            params = dataclasses.replace(self.params, d_min=float(d_min), lambda1=float(lambda1),
                                         lambda2=float(lambda2))
        except InvalidParameter as e:
            return False, f"refused: {e}"
        try:
            await self._run(lambda loop: loop.set_safety(algorithm, params))
        except Exception as e:  # noqa: BLE001
            return False, f"refused: {e}"
        self.algorithm, self.params = algorithm, params
        return True, (f"applied: {algorithm}, lambda1 = {params.lambda1:g} s, lambda2 = {params.lambda2:g} s^2, "
                      f"d_min = {params.d_min:g} m")

    async def set_task(self, label: str) -> tuple[bool, str]:
        task = TASKS.get(label)
        if task is None:
            return False, f"refused: unknown task {label!r} (choose one of {', '.join(TASKS)})"
        if task == "handover":
            self.human.ensure_hand()
        give = functools.partial(give_task, pick_place=self.pick_place)
        try:
            await self._run(lambda loop: loop.set_task(task, give))
        except Exception as e:  # noqa: BLE001
            return False, f"refused: task {label}: {e}"
        self.task = task
        if task == "waypoints":
            self.waypoints_deg = [np.degrees(w) for w in self.pick_place.waypoints]
            self.segment_time = self.pick_place.segment_time
        return True, f"task: {label}" + (" (drag the small gizmo to move the hand)" if task == "handover" else "")

    async def toggle_pause(self) -> bool:
        paused = not self.loop.paused
        await self._run(lambda loop: loop.set_paused(paused))
        return paused

    async def reset(self) -> None:
        self.human.reset(self.world.start_pose)
        give = functools.partial(give_task, pick_place=self.pick_place)
        await self._run(lambda loop: (loop.reset(give), loop.set_paused(False)))

    async def play(self, name: str) -> tuple[bool, str]:
        """Rebuild the cell from a shipped scenario and let the avatar follow its path."""
        try:
            sc = load_scenario(name)
            algo_override, params = safety_params(sc, self.params)
        except (ScenarioError, InvalidParameter) as e:
            return False, f"refused: {e}"
        algorithm = algo_override or self.algorithm
        controller = await asyncio.to_thread(build_controller, sc, algorithm, params)
        world = World(sc, self.world.generation + 1, task=sc.task, obstacles=list(sc.obstacles))

        def swap(loop: ControlLoop) -> None:
            loop.swap(controller, world.generation, sc.task)
            loop.set_paused(False)
            self.human.play(sc, 0.0)

        await self._run(swap)
        self.world, self.algorithm, self.params, self.task = world, algorithm, params, sc.task
        self.waypoints_deg = list(sc.waypoints_deg) if sc.task == "waypoints" else []
        self.segment_time = sc.segment_time
        self.scene_view.set_obstacles(world.obstacles)
        self.publisher.set_world(world.obstacles, params.d_min)
        return True, f"playing {sc.name} ({sc.duration:g} s): the avatar follows its path until you drag it"

    @property
    def recording_active(self) -> bool:
        return self.publisher.recording_active

    def _recording_info(self) -> RecordingInfo:
        rec = self.loop.latest
        q = rec.tick.q if rec is not None else np.radians(self.world.start_deg)
        return RecordingInfo(algorithm=self.algorithm, params=self.params, task=self.task,
                             start_deg=np.degrees(q), waypoints_deg=list(self.waypoints_deg),
                             segment_time=self.segment_time, obstacles=list(self.world.obstacles),
                             host_delay=float(self.world.scenario.safety.get("host_delay", 0.1)))

    async def start_recording(self) -> tuple[bool, str]:
        try:
            path = await asyncio.wrap_future(self.publisher.start_recording(self._recording_info()))
        except Exception as e:  # noqa: BLE001
            return False, f"could not start the recording: {e}"
        return True, f"recording to `{path}`"

    async def stop_recording(self) -> tuple[bool, str]:
        try:
            res = await asyncio.wrap_future(self.publisher.stop_recording())
        except Exception as e:  # noqa: BLE001
            return False, f"could not close the recording: {e}"
        if res is None:
            return False, "not recording"
        return True, (f"saved `{res.rrd}` ({res.ticks} ticks, {res.duration_s:.1f} s) and `{res.toml.name}`. "
                      f"Open: `rerun {res.rrd}`; replay: `jssa run {res.toml}`")

    # ---- shutdown ----------------------------------------------------------------------------
    def shutdown(self):
        """Stop the arm, close the recording, stop serving. Returns the closed recording."""
        result = None
        if hasattr(self, "pusher"):
            self.pusher.stop(0.2)
        if hasattr(self, "loop"):
            self.loop.stop(0.8)
        if hasattr(self, "publisher"):
            result = self.publisher.close(1.0)
        if self.live is not None:
            try:
                self.live.rec.disconnect()
            except Exception:  # noqa: BLE001
                pass
        if self.server is not None:
            self.server.stop()
        return result

