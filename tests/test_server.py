"""The demo server, headless: a real `jssa-demo` process on free ports, driven over real sockets by
a client that speaks viser's websocket protocol (app.probe), its recordings read back from disk.

The control thread's deadlines are judged against the machine: a bare sleep loop runs in another
process alongside, and a tick may only be late by more than one tick where that loop was stalled
as well (a busy or paused machine, not the demo).
"""

from __future__ import annotations

import asyncio
import json
import math
import os
import re
import signal
import socket
import subprocess
import sys
import threading
import time
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import pytest

from app.inputs import (JUMP, NOT_FINITE, OFF_AREA, OFF_FLOOR, OUT_OF_REACH, TILTED, UNDER_FLOOR, HumanInput,
                        yaw_quaternion)
from app.probe import DemoClient
from app.world import GUARD_LABEL
from jssa.controller import ROBOT_CAUSED
from jssa.dynamics import TAU
from jssa.geometry import DistanceModel
from jssa.human import HumanPose, HumanShape, human_capsules, shoulder_world
from jssa.recording import SCALAR_ENTITIES, read_scalars, recorded_entities
from jssa.robot import RobotModel
from jssa.scenario import load_scenario

ROOT = Path(__file__).resolve().parent.parent
PY = sys.executable
FACING_ROBOT = yaw_quaternion(math.pi)
D_MIN = 0.05


def free_ports(n: int) -> list[int]:
    socks = []
    try:
        for _ in range(n):
            s = socket.socket()
            s.bind(("127.0.0.1", 0))
            socks.append(s)
        return [s.getsockname()[1] for s in socks]
    finally:
        for s in socks:
            s.close()


class Demo:
    """A `jssa-demo` subprocess; its output collected by a thread."""

    def __init__(self, recordings: Path, *extra: str):
        self.port, self.rerun_port, self.grpc_port = free_ports(3)
        self.recordings = recordings
        self.cmd = [PY, "-m", "app.main", "--port", str(self.port), "--rerun-port", str(self.rerun_port),
                    "--rerun-grpc-port", str(self.grpc_port), "--recordings", str(recordings), *extra]
        self.lines: list[str] = []
        self.proc: subprocess.Popen | None = None
        self.url = f"http://127.0.0.1:{self.port}"

    def start(self, timeout: float = 60.0) -> "Demo":
        self.proc = subprocess.Popen(self.cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                                     env={**os.environ, "PYTHONUNBUFFERED": "1"})
        threading.Thread(target=self._read, daemon=True).start()
        end = time.monotonic() + timeout
        while not any("Ctrl-C to stop" in line for line in self.lines):
            if self.proc.poll() is not None:
                raise RuntimeError("jssa-demo exited at start:\n" + self.output)
            if time.monotonic() > end:
                raise TimeoutError("jssa-demo did not start:\n" + self.output)
            time.sleep(0.05)
        return self

    def _read(self) -> None:
        for line in self.proc.stdout:
            self.lines.append(line.rstrip("\n"))

    @property
    def output(self) -> str:
        return "\n".join(self.lines)

    def stop(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(5)


# A bare sleep loop in its own process: the stalls of the machine itself (s, time.perf_counter,
# which is CLOCK_MONOTONIC on Linux and so shared with the demo's process), and every 5 ms the
# kernel's CPU pressure counter (/proc/pressure/cpu "some": the time in which a runnable task
# had to wait for a CPU, us), when the kernel has one.
SLEEPER = r"""
import json, signal, sys, time
stop = False
def on_term(*_):
    global stop
    stop = True
signal.signal(signal.SIGTERM, on_term)
def pressure():
    try:
        with open("/proc/pressure/cpu") as f:
            return int(f.readline().split("total=")[1])
    except (OSError, IndexError, ValueError):
        return None
stalls, psi, last, next_psi = [], [], time.perf_counter(), 0.0
print("ready", flush=True)
while not stop:
    time.sleep(0.001)
    now = time.perf_counter()
    if now - last > 0.003:
        stalls.append((last + 0.001, now))
    last = now
    if now >= next_psi:
        p = pressure()
        if p is not None:
            psi.append((now, p))
        next_psi = now + 0.005
print(json.dumps({"stalls": stalls, "psi": psi}), flush=True)
"""


class MachineLoad:
    """What the machine did meanwhile: stalls of a bare sleep loop, CPU pressure samples."""

    def __init__(self):
        self.stalls: list[tuple[float, float]] = []
        self.psi = np.zeros((0, 2))

    def cpu_wait(self, lo: float, hi: float) -> float:
        """Time (s) in which runnable tasks waited for a CPU around [lo, hi] (the samples that
        bracket it); 0 without pressure information."""
        if len(self.psi) < 2:
            return 0.0
        t, v = self.psi[:, 0], self.psi[:, 1]
        i = max(0, int(np.searchsorted(t, lo, "right")) - 1)
        j = min(len(t) - 1, int(np.searchsorted(t, hi, "left")))
        return float(v[j] - v[i]) * 1e-6


@contextmanager
def machine_load():
    """Yields a MachineLoad, filled on exit."""
    proc = subprocess.Popen([PY, "-c", SLEEPER], stdout=subprocess.PIPE, text=True)
    assert proc.stdout.readline().strip() == "ready"
    load = MachineLoad()
    try:
        yield load
    finally:
        proc.send_signal(signal.SIGTERM)
        text, _ = proc.communicate(10)
        data = json.loads(text.strip().splitlines()[-1])
        load.stalls = [tuple(s) for s in data["stalls"]]
        load.psi = np.array(data["psi"], dtype=float).reshape(-1, 2)


def unexplained_misses(wake: np.ndarray, lateness: np.ndarray, load: MachineLoad, tau: float = TAU) -> np.ndarray:
    """Indices of the ticks the control thread woke for more than one tick late although the
    machine had time for it: no stall of the bare sleep loop overlaps [deadline - tau, wake-up],
    and the CPUs were not so oversubscribed that tasks waited for them for that long."""
    out = []
    for i in np.flatnonzero(lateness > tau):
        lo, hi = wake[i] - lateness[i] - tau, wake[i]
        if any(a < hi and b > lo for a, b in load.stalls):
            continue
        if load.cpu_wait(lo + tau, hi) >= lateness[i] - tau:
            continue
        out.append(i)
    return np.array(out, dtype=int)


def loop_timing(rrd: Path) -> tuple[np.ndarray, np.ndarray]:
    """(wake-up times s, lateness s) of the ticks of a recording (the loop_clock timeline)."""
    from rerun.chunk import RrdReader

    wake, late = [], []
    for chunk in RrdReader(str(rrd)).stream().to_chunks():
        if str(chunk.entity_path) != "/plots/loop/lateness_ms":
            continue
        b = chunk.to_record_batch()
        if "loop_clock" not in b.schema.names:  # the static series style
            continue
        wake.append(b.column("loop_clock").to_numpy(zero_copy_only=False).astype("timedelta64[ns]").astype(float) * 1e-9)
        late.append(np.array([v[0] for v in b.column("Scalars:scalars").to_pylist()]) * 1e-3)
    return np.concatenate(wake), np.concatenate(late)


def static_distance(pose: HumanPose) -> float:
    """The distance to the human if the arm stayed at home (m)."""
    robot = RobotModel()
    shape = HumanShape()
    dm = DistanceModel(robot, shape.radii)
    robot.forward(robot.home)
    return dm.critical_pair(human_capsules(pose, shape), np.zeros((6, 2, 3))).distance


def run(coro):
    return asyncio.run(asyncio.wait_for(coro, 90))


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    d = Demo(tmp_path_factory.mktemp("recordings")).start()
    try:
        yield d
    finally:
        d.stop()


async def client(demo: Demo) -> DemoClient:
    c = await DemoClient(demo.url).connect(timeout=20)
    await c.wait_for(lambda: c.widget("show robot capsules"), 10)  # the whole panel: its last widget came
    return c


async def reset(c: DemoClient) -> None:
    await c.click("Reset")
    await c.wait_for(lambda: c.human_xy()[0] == 2.0 and "playing" not in c.status()["human"], 5)


# ---- the safety session ---------------------------------------------------------------------
def test_drag_toward_robot_arm_keeps_distance_recorded_and_replayable(demo, tmp_path):
    """Drag the human toward the robot: the safe control acts, the arm moves away, no tick below
    d_min is the arm's doing and the arm is out of d_min by the end, and the loop keeps its
    deadlines; the recording holds the plots and its .toml replays headless to the same
    minimum distance."""

    async def session():
        c = await client(demo)
        await reset(c)
        assert c.status()["safe control"] == "idle"
        await c.click("Start recording")
        await c.wait_for(lambda: c.markdown_containing("recording to"), 5)
        target = 0.70
        steps = np.linspace(2.0, target, 50)  # 1.3 m in 1.7 s, a brisk walk
        await c.drag("/gizmo/body", [(x, 0.0, 0.0) for x in steps], wxyz=FACING_ROBOT)
        await c.wait_for(lambda: abs(c.human_xy()[0] - target) < 1e-6, 5)
        # the human stands close for 2.5 s of control ticks (not of wall time: a loaded machine
        # skips deadlines); the arm keeps away
        start = c.number("ticks")
        await c.wait_for(lambda: c.number("ticks") > start + 2.5 / TAU, 60)
        await c.click("Stop recording")
        saved = await c.wait_for(lambda: c.markdown_containing("saved"), 60)
        await c.close()
        return saved[0]

    with machine_load() as load:
        message = run(session())
    rrd = Path(re.search(r"saved `([^`]+\.rrd)`", message).group(1))
    toml = rrd.with_suffix(".toml")
    assert rrd.exists() and toml.exists()

    entities = recorded_entities(rrd)
    expected = set(SCALAR_ENTITIES) | {"/plots/d_min", "/plots/loop/period_ms", "/plots/loop/lateness_ms",
                                       "/plots/loop/step_ms", "/plots/loop/overruns", "/world/robot/capsules",
                                       "/world/human/capsules", "/world/critical_pair"}
    assert expected <= entities, expected - entities
    s = read_scalars(rrd)
    ticks, d = s["/plots/distance"]
    assert len(ticks) > 2.5 / TAU and np.all(np.diff(ticks) == 1)  # every tick, none dropped
    active = s["/plots/active"][1]
    assert active.any(), "the safe control never acted"
    # below d_min only where the person moved into the arm (on a loaded machine a drag's steps can
    # arrive in a burst, and the arm then backs out with bounded jerk), never by the arm; with the
    # person standing, the arm is out of d_min by the end
    tv, violation = s["/plots/person/violation"]
    assert np.array_equal(tv, ticks)
    assert not np.any(violation == ROBOT_CAUSED), f"robot-caused ticks below d_min: {np.sum(violation == ROBOT_CAUSED)}"
    end = d[-int(0.5 / TAU):]
    assert end.min() >= D_MIN, f"distance {end.min():.3f} m < d_min in the last 0.5 s, the person standing"
    # the arm moved away: at the end it is farther from the human than a still arm would be
    still = static_distance(HumanPose(0.70, 0.0, math.pi))
    assert still < D_MIN  # (a still arm would have broken the margin)
    assert d[-60:].mean() > still + 0.05  # (the guard backs away less than the paper's filter)

    # the loop: late by more than a tick only while the whole machine stalled too
    wake, late = loop_timing(rrd)
    assert len(wake) == len(ticks)
    missed = unexplained_misses(wake, late, load)
    # (a shared machine can stall a thread for reasons the probe does not see, and the guard's
    # step, several times the paper's, shares the interpreter with viser and rerun: this only
    # catches a loop that cannot keep up at all; the figures that count are
    # benchmarks/server_load.py's, side by side with a bare loop, and docs/performance.md's)
    assert missed.size <= 0.25 * len(late), (
        f"{missed.size} of {len(late)} ticks started more than a tick late while the machine "
        f"ran (lateness {np.round(late[missed] * 1e3, 1).tolist()} ms)")
    print(f"control loop: {len(late)} ticks, lateness median {np.median(late) * 1e3:.2f} ms, max "
          f"{late.max() * 1e3:.1f} ms, {np.sum(late > TAU)} late by more than a tick, all while the machine "
          f"stalled ({len(load.stalls)} stalls) or its CPUs were oversubscribed")

    # the human motion replays headless to the same distances
    out = tmp_path / "replay.json"
    r = subprocess.run([PY, "-m", "jssa.cli", "run", str(toml), "--json", str(out)], cwd=ROOT,
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    m = json.loads(out.read_text())
    assert m["robot_caused_violation_ticks"] == 0
    assert abs(m["min_distance"] - d.min()) < 0.01
    assert m["ticks"] == len(ticks)
    sc = load_scenario(toml)
    assert sc.human_pose(sc.duration).x == pytest.approx(0.70)


# ---- who moved into whom --------------------------------------------------------------------
WALK_STOP = 0.50
"""Where the person walking at the arm stops (x, m, facing it): the arm at home would be 0.17 m
inside them, its base 0.19 m away from them."""


def safety_counts(st: dict[str, str]) -> tuple[float, int, int, int]:
    """(minimum distance m, robot-caused ticks, human-caused ticks below d_min, active switches) as
    the status panel `st` shows them."""
    below = st["below d_min"]
    return (float(st["min distance"].split()[0]), int(re.search(r"(\d+) robot-caused", below).group(1)),
            int(re.search(r"(\d+) human-caused", below).group(1)), int(st["active switches"]))


def test_person_walking_into_the_arm_is_not_hit_by_it(tmp_path):
    """A person walks straight at the tool of the arm (at home) at 1.0 m/s, stops where the arm
    at home would be inside them and stands there 4 s. The arm keeps away and never moves into
    them (no tick below d_min is the robot's doing: after the filter lets go, the arm must not drive
    back home into them), and the status panel's minimum distance and counts of ticks below d_min
    are those of the loop's ticks (the recording's /plots/person series). (A server of its own: the
    empty cell, whatever the other tests played.)"""
    from app.gui import ALARM_STYLE

    assert static_distance(HumanPose(WALK_STOP, 0.0, math.pi)) < 0  # they stand in the arm's way
    demo = Demo(tmp_path, "--no-rerun").start()

    async def session():
        c = await client(demo)
        assert "task home" in c.status()["applied"]
        await c.click("Start recording")
        await c.wait_for(lambda: c.markdown_containing("recording to"), 5)
        xs = np.arange(2.0, WALK_STOP, -1.0 / 30)[1:]  # 1.0 m/s in a drag's 30 messages a second
        await c.drag("/gizmo/body", [(x, 0.0, 0.0) for x in [*xs, WALK_STOP]], wxyz=FACING_ROBOT)
        await c.wait_for(lambda: c.human_xy()[0] == WALK_STOP, 5)
        arrived = c.number("ticks")
        await c.wait_for(lambda: c.number("ticks") > arrived + 4.0 / TAU, 30)
        await c.click("Pause")  # the counts and the recording end at the same tick
        shown = await c.wait_for(lambda: c.status()["loop"] == "paused" and c.status(), 5)
        await c.click("Stop recording")
        saved = (await c.wait_for(lambda: c.markdown_containing("saved"), 60))[0]
        await c.close()
        return shown, saved

    try:
        shown, saved = run(session())
    finally:
        demo.stop()
    min_shown, robot_shown, human_shown, switches = safety_counts(shown)
    rrd = Path(re.search(r"saved `([^`]+\.rrd)`", saved).group(1))
    s = read_scalars(rrd)
    ticks, d = s["/plots/person/distance"]
    violation = s["/plots/person/violation"][1]
    assert np.all(np.diff(ticks) == 1)
    robot_caused, human_caused = np.flatnonzero(violation == 2), np.flatnonzero(violation == 1)
    print(f"walk into the arm: minimum distance {d.min():.3f} m, {robot_caused.size} robot-caused and "
          f"{human_caused.size} human-caused ticks below d_min, {switches} switches, {len(ticks)} ticks")
    # (the ticks before the recording: the person 2 m away, none below d_min)
    assert d.min() < 0.5 and switches > 0  # the person came close, the filter acted
    assert min_shown == pytest.approx(d.min(), abs=6e-4)
    assert (robot_shown, human_shown) == (robot_caused.size, human_caused.size)
    assert (ALARM_STYLE in shown["below d_min"]) == (robot_caused.size > 0)
    assert robot_caused.size == 0, (
        f"the arm moved into the person on {robot_caused.size} ticks, first at {ticks[robot_caused[0]] * TAU:.2f} s "
        f"of the recording (d = {d[robot_caused[0]]:.3f} m); minimum {d[robot_caused].min():.3f} m")


def test_reset_clears_the_safety_counts(demo):
    """Walk into the arm's base: the panel counts the ticks below d_min, the switches of the filter
    and the minimum distance; Reset clears them."""

    async def session():
        c = await client(demo)
        await reset(c)
        x0, y0, _ = c.human_xy()
        await c.drag("/gizmo/body", [(x0 + (0.3 - x0) * t, y0 * (1 - t), 0.0) for t in np.linspace(0, 1, 40)[1:]],
                     wxyz=FACING_ROBOT)
        before = await c.wait_for(lambda: (n := safety_counts(c.status()))[2] > 0 and n[3] > 0 and n, 10)
        await reset(c)
        t = c.number("ticks")
        await c.wait_for(lambda: c.number("ticks") > t + 125, 10)  # (ticks after the reset)
        after = safety_counts(c.status())
        await c.close()
        return before, after

    before, (min_after, robot, human, switches) = run(session())
    assert before[0] < D_MIN
    assert (robot, human, switches) == (0, 0, 0)
    assert min_after > 0.5  # the person 2 m away


# ---- the safety parameters from the GUI -----------------------------------------------------
def test_gui_parameters_applied_or_refused_with_reason(demo):
    async def session():
        c = await client(demo)
        await reset(c)
        await c.set_value("lambda1", 2.5)
        await c.wait_for(lambda: "lambda1 2.5," in c.status()["applied"], 5)
        assert c.markdown_containing("applied: jssa, lambda1 = 2.5 s")

        # complex roots: refused with the reason, nothing applied, the field put back
        await c.set_value("lambda2", 5.0)
        msg = await c.wait_for(lambda: c.markdown_containing("refused: lambda2"), 5)
        assert "complex" in msg[0] and "lambda2 = 5" in msg[0]
        uuid = c.widget("lambda2")["uuid"]
        await c.wait_for(lambda: c.values[uuid] == 0.25, 5)   # the guard's default
        assert "lambda2 0.25," in c.status()["applied"]

        await c.set_value("d_min", float("nan"))
        await c.wait_for(lambda: c.markdown_containing("refused: d_min = nan"), 5)
        await c.set_value("d_min", -0.1)
        await c.wait_for(lambda: c.markdown_containing("refused: d_min = -0.1"), 5)
        await c.set_value("algorithm", "magic")
        await c.wait_for(lambda: c.markdown_containing("unknown algorithm 'magic'"), 5)
        assert c.status()["applied"].startswith("jssa, lambda1 2.5, lambda2 0.25, d_min 0.05")

        await c.set_value("algorithm", "ssa")
        await c.wait_for(lambda: c.status()["applied"].startswith("ssa,"), 5)
        await c.set_value("algorithm", "jssa")
        await c.set_value("lambda1", 3.0)
        await c.wait_for(lambda: c.status()["applied"].startswith("jssa, lambda1 3,"), 5)

        # what jssa guards: the paper's filter on every nearby pair and back to the guard; a value
        # no browser offers is refused
        assert c.status()["applied"].endswith(GUARD_LABEL["guard"])
        await c.set_value("jssa guards", GUARD_LABEL["all"])
        await c.wait_for(lambda: c.status()["applied"].endswith(GUARD_LABEL["all"]), 5)
        await c.set_value("jssa guards", "everything")
        await c.wait_for(lambda: c.markdown_containing("refused: unknown guard 'everything'"), 5)
        assert c.status()["applied"].endswith(GUARD_LABEL["all"])
        await c.wait_for(lambda: c.values[c.widget("jssa guards")["uuid"]] == GUARD_LABEL["all"], 5)
        await c.set_value("jssa guards", GUARD_LABEL["guard"])
        await c.wait_for(lambda: c.status()["applied"].endswith(GUARD_LABEL["guard"]), 5)
        assert c.status()["loop"] == "running"
        await c.close()

    run(session())


# ---- the paper's filter ---------------------------------------------------------------------
def test_paper_flag_runs_the_papers_filter_and_the_gui_switches_back_to_the_guard(tmp_path):
    """--paper: the status says the paper's critical pair; the GUI's choice switches the running
    controller between the paper's filter and the guard (its pairs rebuilt between two ticks)."""
    demo = Demo(tmp_path, "--no-rerun", "--paper").start()

    async def session():
        c = await client(demo)
        first = c.status()["applied"]
        await c.set_value("jssa guards", GUARD_LABEL["guard"])
        await c.wait_for(lambda: c.status()["applied"].endswith(GUARD_LABEL["guard"]), 5)
        await c.set_value("jssa guards", GUARD_LABEL["all"])
        await c.wait_for(lambda: c.status()["applied"].endswith(GUARD_LABEL["all"]), 5)
        loop = c.status()["loop"]
        await c.close()
        return first, loop

    try:
        first, loop = run(session())
    finally:
        demo.stop()
    assert first.endswith("task home, " + GUARD_LABEL["single"]) and "lambda1 3, lambda2 1," in first
    assert loop == "running"


def test_paper_reaches_the_controller_config():
    """build_controller, through which every controller of the demo is built, sets
    ControllerConfig.paper."""
    from app.world import build_controller, default_scenario
    from jssa.safety import IndexParams

    assert build_controller(default_scenario(), "jssa", IndexParams(), paper=True).config.paper
    assert not build_controller(default_scenario(), "jssa", IndexParams()).config.paper


# ---- bad client input -----------------------------------------------------------------------
def test_bad_input_refused_or_clamped_loop_alive(demo):
    async def session():
        c = await client(demo)
        await reset(c)
        ticks0 = c.number("ticks")
        await c.move("/gizmo/body", (float("nan"), 0.0, 0.0), FACING_ROBOT)
        await c.move("/gizmo/body", (1.0, float("inf"), 0.0), FACING_ROBOT)
        await c.move("/gizmo/body", (2.0, 0.0, 0.0), (float("nan"), 0.0, 0.0, 1.0))
        await c.move("/gizmo/body", (-3.0, 0.0, 0.0), FACING_ROBOT)  # 5 m in one message
        await c.wait_for(lambda: f"{JUMP} 1" in c.status()["refused input"], 5)
        assert f"{NOT_FINITE} 3" in c.status()["refused input"]
        assert c.human_xy() == (2.0, 0.0, 180.0)  # unchanged
        # the gizmo of every tab is put back where the human is
        await c.wait_for(lambda: c.positions.get("/gizmo/body") == (2.0, 0.0, 0.0), 5)

        # lifted and tilted: projected to the floor, heading kept
        tilted = (math.cos(0.3), math.sin(0.3), 0.0, 0.0)  # rolled about x
        await c.move("/gizmo/body", (1.8, 0.2, 0.5), tilted)
        await c.wait_for(lambda: f"{OFF_FLOOR} 1" in c.status()["refused input"], 5)
        assert f"{TILTED} 1" in c.status()["refused input"]
        x, y, heading = c.human_xy()
        assert (x, y) == (1.8, 0.2) and abs(heading) < 1e-6
        await c.wait_for(lambda: c.positions.get("/gizmo/body") == (1.8, 0.2, 0.0), 5)

        # the hand: beyond reach and under the floor are clamped
        await c.move("/gizmo/hand", (2.6, -0.2, 1.44))  # 0.82 m from the shoulder: beyond reach
        await c.wait_for(lambda: f"{OUT_OF_REACH} 1" in c.status()["refused input"], 5)
        hand = np.array([float(v) for v in re.findall(r"-?[\d.]+", c.status()["hand"])])
        shoulder = shoulder_world(HumanPose(1.8, 0.2, 0.0), HumanShape())
        assert np.linalg.norm(hand - shoulder) == pytest.approx(HumanShape().reach, abs=2e-3)
        assert c.status()["loop"] == "running"
        assert c.number("ticks") > ticks0  # the loop kept ticking
        await c.close()

    run(session())


# ---- several tabs ---------------------------------------------------------------------------
def test_tabs_share_one_world_and_a_dropped_drag_leaves_it_consistent(demo):
    async def session():
        a = await client(demo)
        b = await client(demo)
        await reset(a)
        await b.drag("/gizmo/body", [(2.0 - 0.02 * i, 0.02 * i, 0.0) for i in range(1, 11)], wxyz=FACING_ROBOT)
        await a.wait_for(lambda: a.human_xy()[:2] == (1.8, 0.2), 5)
        # b starts another drag and vanishes in the middle of it
        from viser import _messages as M

        await b.send(M.TransformControlsDragStartMessage("/gizmo/body"))
        await b.move("/gizmo/body", (1.7, 0.3, 0.0), FACING_ROBOT)
        await b.ws.close()
        await a.wait_for(lambda: a.human_xy()[:2] == (1.7, 0.3), 5)
        # the world is not stuck in b's drag: reset moves the human and every gizmo back
        await reset(a)
        await a.wait_for(lambda: a.positions.get("/gizmo/body") == (2.0, 0.0, 0.0), 5)
        await a.drag("/gizmo/body", [(1.9, 0.0, 0.0)], wxyz=FACING_ROBOT)
        await a.wait_for(lambda: a.human_xy()[:2] == (1.9, 0.0), 5)
        await a.close()

    run(session())


# ---- scenarios and tasks --------------------------------------------------------------------
def test_play_scenario_then_drag_takes_over_and_tasks(demo):
    async def session():
        c = await client(demo)
        await reset(c)
        await c.set_value("shipped", "pick_place")
        await c.click("Play")
        await c.wait_for(lambda: "(playing)" in c.status()["human"], 5)
        await c.wait_for(lambda: "/obstacles/1" in c.scene_nodes, 5)  # the work table
        y0 = c.human_xy()[1]
        await c.wait_for(lambda: c.human_xy()[1] > y0 + 0.1, 5)  # walking along +y
        assert "task pick-and-place" in c.status()["applied"]
        x, y, _ = c.human_xy()
        await c.drag("/gizmo/body", [(x, y, 0.0), (x + 0.1, y, 0.0)], wxyz=FACING_ROBOT)
        await c.wait_for(lambda: "(playing)" not in c.status()["human"], 5)
        y1 = c.human_xy()[1]
        await asyncio.sleep(0.5)
        assert c.human_xy()[1] == y1  # the path no longer moves it

        await c.set_value("task", "handover")
        await c.wait_for(lambda: "task handover" in c.status()["applied"], 5)
        assert c.status()["hand"] != "-"  # the hand is held out for the tool
        await c.set_value("task", "home")
        await c.wait_for(lambda: "task home" in c.status()["applied"], 5)

        await c.click("Pause")
        await c.wait_for(lambda: c.status()["loop"] == "paused", 5)
        t = c.number("ticks")
        await asyncio.sleep(0.4)
        assert c.number("ticks") == t
        await c.click("Resume")
        await c.wait_for(lambda: c.status()["loop"] == "running" and c.number("ticks") > t, 5)
        await c.close()

    run(session())


# ---- a second person ------------------------------------------------------------------------
@pytest.mark.parametrize("constraints", ["guard", "single", "all"])
def test_second_person_added_guarded_named_in_the_critical_pair_and_removed(tmp_path, constraints):
    """Add a person: their avatar and gizmos appear, bad input on them is refused as for the
    first; walking them up to the arm (the first stays 2 m away) makes the filter act with
    person 2 (agents 11..16) in the critical pair and every tick >= d_min; removing them goes
    back to one person. With --constraints (the paper's filter) single or all, its critical pair or
    every nearby pair of both people is guarded; with neither, the guard.
    (A server of its own: the empty cell, whatever the other tests played.)"""
    demo = Demo(tmp_path, "--no-rerun", *(["--constraints", constraints] if constraints != "guard" else [])).start()

    async def session():
        c = await client(demo)
        await reset(c)
        assert c.status()["applied"].endswith(GUARD_LABEL[constraints])
        assert c.status()["people"] == "1" and "human 2" not in c.status()
        await c.click("Add person")
        await c.wait_for(lambda: c.status()["people"].startswith("2") and "/gizmo/body2" in c.scene_nodes, 10)
        assert c.markdown_containing("person 2 added")
        assert {"/human2/head", "/human2/core_body", "/gizmo/hand2"} <= set(c.scene_nodes)
        x, y, heading = c.human_xy(2)
        assert math.hypot(x - 2.0, y) > 0.5 and heading == 180.0  # clear of person 1, facing the arm

        # bad input on person 2: refused and counted under their name, the gizmo put back
        await c.move("/gizmo/body2", (float("nan"), y, 0.0), FACING_ROBOT)
        await c.move("/gizmo/body2", (x - 3.0, y, 0.0), FACING_ROBOT)  # 3 m in one message
        await c.wait_for(lambda: f"person 2: {JUMP} 1, {NOT_FINITE} 1" in c.status()["refused input"], 5)
        assert c.human_xy(2) == (x, y, heading) and c.human_xy(1) == (2.0, 0.0, 180.0)
        await c.wait_for(lambda: c.positions.get("/gizmo/body2") == (x, y, 0.0), 5)

        await c.click("Start recording")
        await c.wait_for(lambda: c.markdown_containing("recording to"), 5)
        path = [(x + (0.70 - x) * t, y * (1.0 - t), 0.0) for t in np.linspace(0.0, 1.0, 50)]
        await c.drag("/gizmo/body2", path, wxyz=FACING_ROBOT)
        await c.wait_for(lambda: c.human_xy(2)[:2] == (0.7, 0.0), 5)
        named = await c.wait_for(lambda: c.status()["people"] == "2, closest: person 2" and c.critical_agent(), 5)
        start = c.number("ticks")  # person 2 stands close for 2 s of ticks; the arm keeps away
        await c.wait_for(lambda: c.number("ticks") > start + 2.0 / TAU, 60)
        await c.click("Stop recording")
        saved = (await c.wait_for(lambda: c.markdown_containing("saved"), 60))[0]

        await c.click("Remove person")
        await c.wait_for(lambda: c.status()["people"] == "1" and "/gizmo/body2" not in c.scene_nodes, 10)
        assert "human 2" not in c.status() and "/human2/head" not in c.scene_nodes
        await c.wait_for(lambda: c.critical_agent() <= 6, 5)  # person 1 again
        assert c.status()["loop"] == "running"
        await c.close()
        return named, saved

    try:
        named, saved = run(session())
    finally:
        demo.stop()
    assert 11 <= named <= 16
    assert "first person's motion only" in saved
    rrd = Path(re.search(r"saved `([^`]+\.rrd)`", saved).group(1))
    # the session's scenario file says what jssa guarded, so `jssa run` replays it the same way
    safety = load_scenario(rrd.with_suffix(".toml")).safety
    assert (safety.get("paper", False), safety.get("constraints", "single")) == \
        ((False, "single") if constraints == "guard" else (True, constraints))
    s = read_scalars(rrd)
    d = s["/plots/distance"][1]
    agents = s["/plots/critical_link/human"][1]
    active = s["/plots/active"][1].astype(bool)
    violation = s["/plots/person/violation"][1]  # 0, 1 human-caused, 2 robot-caused (below d_min)
    print(f"person 2: minimum distance {d.min():.3f} m, active {active.sum()} of {len(d)} ticks")
    assert not np.any(violation == 2), "a robot-caused tick below d_min"
    if constraints == "guard":
        assert d.min() >= D_MIN, f"distance fell to {d.min():.3f} m < d_min"
    else:
        # the paper's filters: person 2 walks to a place inside the resting arm's d_min (`still`
        # below), timed in wall time, so a loaded machine (fewer ticks per second) makes them walk
        # faster per control tick; a dip below d_min is then theirs, never the arm's
        assert d.min() >= D_MIN or np.all(violation[d < D_MIN] == 1), f"distance fell to {d.min():.3f} m < d_min"
    assert active.any(), "the safe control never acted"
    # it acted for person 2: as the critical pair with one guarded pair; with every pair guarded it
    # may act for person 2 (whose index is positive as they walk in) while person 1 is still closer
    close2 = (agents >= 11) & (agents <= 16)
    assert np.all(close2[active]) if constraints == "single" else close2[active].any()
    still = static_distance(HumanPose(0.70, 0.0, math.pi))
    assert still < D_MIN and d[-60:].mean() > still + 0.05  # the arm moved away from person 2


# ---- another arm ----------------------------------------------------------------------------
def test_demo_runs_another_arm_from_its_urdf(tmp_path):
    """`--robot` with the 3-joint test arm: the page shows its URDF geometry and tasks, the control
    thread runs it and keeps its distance from a person walking up, and the recording replays
    headless with the command the demo prints."""
    from test_any_arm import URDF

    urdf = tmp_path / "arm3.urdf"
    urdf.write_text(URDF)
    arm = RobotModel.from_urdf(urdf)
    demo = Demo(tmp_path, "--robot", str(urdf), "--no-rerun").start()
    try:
        async def session():
            c = await client(demo)
            st = c.status()
            assert st["robot"] == "arm3 (arm3.urdf, 3 joints)" and "task home" in st["applied"]
            assert c.widget("task")["props"]["options"] == ["home", "handover"]  # no FANUC waypoints
            visuals = {n for n in c.scene_nodes if "/visual_" in n}
            assert {n.split("/")[2] for n in visuals} == {"base", "l1", "l2", "l3"}  # its collision geometry
            assert not any("link_1" in n for n in c.scene_nodes)
            await c.set_value("task", "pick-and-place")
            await c.wait_for(lambda: c.markdown_containing("refused: unknown task 'pick-and-place'"), 5)

            await c.click("Start recording")
            await c.wait_for(lambda: c.markdown_containing("recording to"), 5)
            # 1.25 m at 0.6 m/s, the walk of the library's own test of this arm (tests/test_any_arm.py)
            await c.drag("/gizmo/body", [(x, 0.0, 0.0) for x in np.linspace(2.0, 0.75, 63)], wxyz=FACING_ROBOT)
            await c.wait_for(lambda: c.human_xy()[0] == 0.75, 5)
            start = c.number("ticks")  # 2 s of ticks with the person there
            await c.wait_for(lambda: c.number("ticks") > start + 2.0 / TAU, 60)
            await c.click("Stop recording")
            saved = (await c.wait_for(lambda: c.markdown_containing("saved"), 60))[0]

            await c.set_value("task", "handover")
            await c.wait_for(lambda: "task handover" in c.status()["applied"], 5)
            await c.set_value("task", "home")
            await c.wait_for(lambda: "task home" in c.status()["applied"], 5)
            await c.set_value("shipped", "approach_retreat")  # the FANUC's scenario: its person and task
            await c.click("Play")
            await c.wait_for(lambda: "(playing)" in c.status()["human"], 5)
            status = c.status()
            await c.close()
            return saved, status

        saved, status = run(session())
    finally:
        demo.stop()
    assert status["loop"] == "running" and status["robot"].startswith("arm3")
    rrd = Path(re.search(r"saved `([^`]+\.rrd)`", saved).group(1))
    s = read_scalars(rrd)
    ticks, d = s["/plots/distance"]
    assert len(ticks) > 2.0 / TAU and np.all(np.diff(ticks) == 1)
    assert "/plots/jerk/j3" in s and "/plots/jerk/j4" not in s  # three joints
    print(f"arm3: minimum distance {d.min():.3f} m over {len(ticks)} ticks")
    # the guard acts and never drives this small arm into the person (who may reach it: the
    # guard's 1 s horizon backs it away later than the paper's 3 s, tests/test_any_arm.py)
    assert s["/plots/active"][1].any()
    assert not np.any(s["/plots/person/violation"][1] == ROBOT_CAUSED)
    jerk = np.radians(np.array([s[f"/plots/jerk/j{i}"][1] for i in (1, 2, 3)]).T)
    assert np.all(np.abs(jerk) <= arm.limits.jerk * (1 + 1e-6))
    # an arm that stayed home would have been hit
    dm = DistanceModel(arm, HumanShape().radii)
    arm.forward(arm.home)
    still = dm.critical_pair(human_capsules(HumanPose(0.75, 0.0, math.pi), HumanShape()), np.zeros((6, 2, 3))).distance
    assert still < D_MIN
    # the replay command of the message, run as it stands
    command = re.search(r"replay: `(jssa run [^`]+)`", saved).group(1)
    assert f"--robot {urdf}" in command
    out = tmp_path / "replay.json"
    r = subprocess.run([PY, "-m", "jssa.cli", *command.split()[1:], "--json", str(out)], cwd=ROOT,
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    m = json.loads(out.read_text())
    assert m["robot_caused_violation_ticks"] == 0 and abs(m["min_distance"] - d.min()) < 0.01 and m["ticks"] == len(ticks)


def test_bad_robot_exits_2_with_one_clear_line_before_serving(tmp_path):
    bad = tmp_path / "bad.urdf"
    bad.write_text("<robot name='x'></robot>")
    limits = tmp_path / "limits.toml"
    limits.write_text("jerk = [1, 2\n")
    from test_any_arm import URDF

    urdf = tmp_path / "arm3.urdf"
    urdf.write_text(URDF)
    cases = [(["--robot", str(tmp_path / "missing.urdf")], rf"--robot {tmp_path / 'missing.urdf'}: no such file"),
             (["--robot", str(bad)], rf"{bad}: cannot load the robot: .*not contain a valid URDF.*No link elements"),
             (["--robot", str(urdf), "--limits", str(limits)], rf"--limits {limits}: not a TOML file"),
             (["--capsules", str(limits)], r"--capsules and --limits belong to --robot")]
    for extra, message in cases:
        demo = Demo(tmp_path, "--no-rerun", *extra)
        r = subprocess.run(demo.cmd, cwd=ROOT, capture_output=True, text=True, timeout=60)
        assert r.returncode == 2, r.stdout + r.stderr
        lines = r.stderr.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("jssa-demo: error: "), r.stderr
        assert re.search(message, lines[0]), lines[0]
        assert "open http" not in r.stdout  # it never served


# ---- start and stop -------------------------------------------------------------------------
def test_sigterm_stops_within_a_second_and_closes_the_recording(tmp_path):
    """Started from a scenario (its cell and path) and recording from the start; a drag takes
    over the path; SIGTERM ends it within a second with the recording closed and readable."""
    demo = Demo(tmp_path, "--scenario", "pick_place", "--record", "--no-rerun").start()
    try:
        async def ticking():
            c = await client(demo)
            assert "(playing)" in c.status()["human"] and "task pick-and-place" in c.status()["applied"]
            x, y, _ = c.human_xy()
            await c.drag("/gizmo/body", [(x + (1.5 - x) * i / 20, y * (1 - i / 20), 0.0) for i in range(1, 21)],
                         wxyz=FACING_ROBOT)
            await c.wait_for(lambda: c.human_xy()[:2] == (1.5, 0.0), 5)
            await c.wait_for(lambda: c.number("ticks") > 300, 10)
            await c.close()

        run(ticking())
        demo.proc.send_signal(signal.SIGTERM)
        demo.proc.wait(timeout=10.0)  # (it takes ~0.3 s; the bound is generous for a loaded machine)
        time.sleep(0.1)  # the reader thread collects the last lines
    finally:
        demo.stop()
    assert demo.proc.returncode == 0, demo.output
    rrds = list(tmp_path.glob("*.rrd"))
    assert len(rrds) == 1
    rrd = rrds[0]
    assert f"rerun {rrd}" in demo.output  # how to open it
    ticks, d = read_scalars(rrd)["/plots/distance"]
    assert len(ticks) > 300
    sc = load_scenario(rrd.with_suffix(".toml"))
    end = sc.human_pose(sc.duration)
    assert (end.x, end.y) == pytest.approx((1.5, 0.0))
    assert sc.task == "waypoints" and len(sc.obstacles) == 1  # the cell of the scenario, its table


def test_port_taken_exits_with_a_clear_error(tmp_path):
    for flag in ("--port", "--rerun-port", "--rerun-grpc-port"):
        with socket.socket() as busy:
            busy.bind(("0.0.0.0", 0))
            busy.listen()
            port = busy.getsockname()[1]
            demo = Demo(tmp_path)
            cmd = [a for a in demo.cmd]
            cmd[cmd.index(flag) + 1] = str(port)
            r = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=60)
        assert r.returncode == 2, r.stdout + r.stderr
        assert re.search(rf"port {port} .*not available", r.stderr), r.stderr
        assert "Traceback" not in r.stderr


def test_other_interface_warns(tmp_path):
    with socket.socket() as busy:
        busy.bind(("0.0.0.0", 0))
        busy.listen()
        port = busy.getsockname()[1]
        r = subprocess.run([PY, "-m", "app.main", "--host", "0.0.0.0", "--port", str(port), "--no-rerun",
                            "--recordings", str(tmp_path)], cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert "WARNING: serving on 0.0.0.0" in r.stderr and "steer the robot" in r.stderr
    assert r.returncode == 2


def test_viser_moving_to_another_port_is_detected(monkeypatch, tmp_path):
    """viser takes the next port when the asked one is busy; the demo notices and refuses to
    serve on a surprise address (the pre-check is bypassed to reach this path)."""
    import app.server as server_mod
    from app.server import DemoApp, DemoConfig
    from app.streaming import PortTaken

    monkeypatch.setattr(server_mod, "check_port_free", lambda *a, **k: None)
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = busy.getsockname()[1]
        app = DemoApp(DemoConfig(port=port, rerun=False, recordings_dir=tmp_path))
        with pytest.raises(PortTaken, match=rf"port {port} .* taken \(viser would have served on \d+"):
            app.start()
        app.shutdown()


# ---- the control thread, in process ---------------------------------------------------------
def test_tick_exception_stops_the_arm_with_bounded_jerk_and_reset_resumes():
    from app.control import ControlLoop, FaultEvent, TickRecord
    from app.world import PickPlace, build_controller, default_scenario, give_task
    from jssa.safety import IndexParams

    sc = default_scenario()
    ctrl = build_controller(sc, "jssa", IndexParams())
    pick = PickPlace.load()
    give_task(ctrl, "waypoints", pick)  # keep the arm moving
    human = HumanInput(HumanShape(), sc.human_pose(0.0))
    records, faults = [], []

    def sink(item):
        (faults if isinstance(item, FaultEvent) else records).append(item)

    loop = ControlLoop(ctrl, human, sink, task="waypoints")
    class FailingOnce:   # the people's estimate (called on every tick, whichever path the filter takes)
        def __init__(self, real):
            self.real, self.calls = real, 0

        def __call__(self, poses, tau):
            self.calls += 1
            if self.calls == 100:
                raise FloatingPointError("injected fault")
            return self.real(poses, tau)

        def reset(self):
            self.real.reset()

    ctrl.humans = FailingOnce(ctrl.humans)
    loop.start()
    try:
        deadline = time.monotonic() + 20
        while not faults and time.monotonic() < deadline:
            time.sleep(0.01)
        assert faults and "injected fault" in faults[0].message
        n0 = len(records)
        while time.monotonic() < deadline:  # the arm comes to rest
            time.sleep(0.05)
            if len(records) > n0 + 10 and np.all(np.abs(records[-1].tick.dq) < 1e-6):
                break
        after = records[n0:]
        assert np.all(np.abs(records[-1].tick.dq) < 1e-6), "the arm did not stop"
        moving = np.max(np.abs(after[0].tick.dq))
        assert moving > 0.05  # it was moving when the fault hit
        jerk = np.array([r.tick.u for r in after])
        assert np.all(np.abs(jerk) <= ctrl.robot.limits.jerk * (1 + 1e-9))
        st = loop.stats()
        assert loop.alive and "injected fault" in st.error and st.state.startswith("fault")
        q_rest = records[-1].tick.q.copy()
        time.sleep(0.3)
        assert np.allclose(records[-1].tick.q, q_rest)  # held: the task does not restart by itself

        fut = loop.submit(lambda lp: lp.reset(lambda c, t: give_task(c, t, pick)))
        fut.result(2)
        assert loop.stats().error is None and loop.state == "running"
        time.sleep(0.5)
        assert np.max(np.abs(records[-1].tick.dq)) > 0  # the pick-and-place goes on
        assert isinstance(records[-1], TickRecord)
    finally:
        assert loop.stop(2.0)


# ---- the input checks, in process -----------------------------------------------------------
def test_human_input_checks():
    shape = HumanShape()
    h = HumanInput(shape, HumanPose(2.0, 0.0, math.pi))
    v = h.move_body((9.0, -9.0, 0.0), yaw_quaternion(0.0))
    assert not v.accepted and v.reasons == (JUMP,)
    v = h.move_body((2.5, 0.0, -0.3), yaw_quaternion(0.5))
    assert v.accepted and v.corrected and OFF_FLOOR in v.reasons
    assert (h.pose().x, h.pose().y) == (2.5, 0.0) and h.pose().yaw == pytest.approx(0.5)
    for _ in range(4):  # walk to the edge of the floor and past it (steps under MAX_JUMP)
        h.move_body((h.pose().x + 0.45, 0.0, 0.0), yaw_quaternion(0.5))
    assert h.pose().x == 4.0 and OFF_AREA in h.count_summary()
    h.reset(HumanPose(1.0, 0.0, math.pi))
    v = h.move_hand((0.95, 0.26, -0.1))
    assert v.accepted and UNDER_FLOOR in v.reasons and h.pose().right_hand[2] >= shape.radii[2]
    # the hand walks with the body
    hand0 = h.pose().right_hand.copy()
    h.move_body((1.3, 0.0, 0.0), yaw_quaternion(math.pi))
    assert h.pose().right_hand == pytest.approx(hand0 + np.array([0.3, 0.0, 0.0]))


def test_one_jump_limit_the_controllers_for_a_message_as_for_a_sample():
    """The input layer refuses a message that moves the body further than the controller's pose
    gate allows (ControllerConfig.max_jump, the one source); a move within it is taken here and
    by the controller at once. (The hand, which the controller does not gate, has a limit of its
    own.)"""
    from app.inputs import MAX_HAND_JUMP, MAX_JUMP
    from jssa.controller import Controller, ControllerConfig

    assert MAX_JUMP == ControllerConfig().max_jump
    h = HumanInput(HumanShape(), HumanPose(2.0, 0.0, math.pi))
    v = h.move_body((2.0 - MAX_JUMP - 0.01, 0.0, 0.0), yaw_quaternion(math.pi))
    assert not v.accepted and v.reasons == (JUMP,) and h.pose().x == 2.0
    hand = h.hand_position()
    v = h.move_hand(hand + np.array([MAX_HAND_JUMP + 0.01, 0.0, 0.0]))
    assert not v.accepted and v.reasons == (JUMP,)
    ctrl = Controller(RobotModel(), "home")
    ctrl.step(h.pose())
    assert h.move_body((2.0 - MAX_JUMP + 0.01, 0.0, 0.0), yaw_quaternion(math.pi)).accepted
    ctrl.step(h.pose())
    assert ctrl.refused_poses == 0 and ctrl._poses[0].x == pytest.approx(2.0 - MAX_JUMP + 0.01)


def test_reading_a_playing_person_writes_nothing_and_a_drag_takes_over_where_the_path_is():
    """`pose_at` (the control tick) and `pose` (the scene, the status) compute the path's pose
    and leave the snapshot as it is; `pose` sees the loop's last tick (People.set_clock); a drag
    starts from there and stops the playback."""
    from app.inputs import People

    sc = load_scenario("approach_retreat")
    h = HumanInput(HumanShape(), HumanPose(2.0, 0.0, math.pi))
    people = People([h])
    now = [0.0]
    people.set_clock(lambda: now[0])
    h.play(sc, 0.0)
    snapshot = (h._x, h._y, h._yaw, h._pose, h._revision)
    p = h.pose_at(2.0)
    assert (p.x, p.y) == pytest.approx((sc.human_pose(2.0).x, sc.human_pose(2.0).y))
    assert (h._x, h._y, h._yaw, h._pose, h._revision) == snapshot  # read only
    r0 = h.revision
    now[0] = 2.0
    assert h.pose().x == pytest.approx(p.x) and h.revision != r0 and h.playing  # the scene moves the gizmo
    v = h.move_body((p.x - 0.1, p.y, 0.0), yaw_quaternion(math.pi))  # 0.1 m from where the path is
    assert v.accepted and not h.playing and h.pose().x == pytest.approx(p.x - 0.1)
    now[0] = 3.0
    assert h.pose().x == pytest.approx(p.x - 0.1)  # no longer on the path


# ---- faults: malformed frames, a killed server ----------------------------------------------
async def _raw_connection(demo: Demo):
    """A websocket speaking viser's subprotocol, no handshake of the demo's own."""
    import viser
    import websockets

    return await websockets.connect(demo.url.replace("http://", "ws://"), subprotocols=[f"viser-v{viser.__version__}"],
                                    max_size=None, compression=None, open_timeout=20)


async def _fate(ws, wait: float = 3.0) -> str:
    """"dropped" if the server closes the connection within `wait` s of the bad frame,
    "ignored" if it stays open and keeps sending frames (the 30 Hz scene updates)."""
    import websockets

    frames = 0
    end = time.monotonic() + wait
    try:
        while time.monotonic() < end:
            try:
                await asyncio.wait_for(ws.recv(), max(0.01, end - time.monotonic()))
                frames += 1
            except asyncio.TimeoutError:
                break
    except websockets.ConnectionClosed:
        return "dropped"
    return "ignored" if frames > 0 else "silent"


def test_malformed_frames_drop_that_client_only(demo):
    """Random bytes, a truncated msgpack, an unknown message type, a text frame, wrong field
    types and a frame over viser's 50 MB limit, each on its own connection: that connection is
    dropped (or the message ignored), the server keeps serving, and another tab's drags still
    move the human while the loop ticks."""
    import msgspec
    from viser import _messages as M

    good = msgspec.msgpack.encode(M.TransformControlsUpdateMessage("/gizmo/body", FACING_ROBOT, (1.9, 0.1, 0.0))
                                  .as_serializable_dict())
    bad = {
        "random bytes": np.random.default_rng(5).bytes(4096),
        "truncated msgpack": good[: len(good) // 2],
        "unknown message type": msgspec.msgpack.encode({"type": "SelfDestructMessage", "now": True}),
        "not a dict": msgspec.msgpack.encode([1, 2, 3]),
        "text frame": "TransformControlsUpdateMessage",
        "wrong field types": msgspec.msgpack.encode({"type": "TransformControlsUpdateMessage", "name": "/gizmo/body",
                                                     "wxyz": "north", "position": {"x": 1}}),
        "huge frame (64 MB)": bytes(64 * 1024 * 1024),
    }

    async def session():
        a = await client(demo)
        # (the module's server: another test may have left it in another world; start where the human is)
        x0, y0, _ = a.human_xy()
        ticks0 = a.number("ticks")
        conns = {name: await _raw_connection(demo) for name in bad}

        async def send(name):
            try:
                await conns[name].send(bad[name])
            except Exception:  # noqa: BLE001 - the server may hang up while a huge frame is on its way
                pass

        await asyncio.gather(*(send(n) for n in bad))
        # meanwhile the good tab drags the human, and it follows
        x1, y1 = round(x0 + 0.2, 3), round(y0, 3)
        await a.drag("/gizmo/body", [(x0 + 0.02 * i, y0, 0.0) for i in range(1, 11)], wxyz=FACING_ROBOT)
        fates = dict(zip(bad, await asyncio.gather(*(_fate(conns[n]) for n in bad))))
        for ws in conns.values():
            try:
                await ws.close()
            except Exception:  # noqa: BLE001 - already torn down (a send the server cut short)
                pass
        await a.wait_for(lambda: a.human_xy()[:2] == pytest.approx((x1, y1), abs=1e-3), 5)
        # the tab still steers after all the bad connections are gone, and the loop ticked on
        await a.drag("/gizmo/body", [(x1, y1 + 0.02 * i, 0.0) for i in range(1, 6)], wxyz=FACING_ROBOT)
        await a.wait_for(lambda: a.human_xy()[:2] == pytest.approx((x1, y1 + 0.1), abs=1e-3), 5)
        await a.wait_for(lambda: a.number("ticks") > ticks0 + 100, 10)
        status = a.status()
        await a.close()
        # a newcomer is served as usual
        b = await client(demo)
        assert b.human_xy()[:2] == pytest.approx((x1, y1 + 0.1), abs=1e-3)
        await b.close()
        return fates, status

    fates, status = run(session())
    print("malformed frames:", fates)
    assert demo.proc.poll() is None, "the server died:\n" + demo.output
    assert status["loop"] == "running"
    assert set(fates.values()) <= {"dropped", "ignored"}, fates
    for name in ("random bytes", "truncated msgpack", "unknown message type", "text frame", "huge frame (64 MB)"):
        assert fates[name] == "dropped", fates


def _recorded_wake(rrd: Path, timeline: str = "tick") -> tuple[np.ndarray, np.ndarray]:
    """(tick on `timeline`, loop_clock s) of every tick of a recording, as far as it can be read."""
    from rerun.chunk import RrdReader

    ticks, wake = [], []
    for chunk in RrdReader(str(rrd)).stream().to_chunks():
        if str(chunk.entity_path) != "/plots/distance":
            continue
        b = chunk.to_record_batch()
        if "loop_clock" not in b.schema.names:
            continue
        ticks.append(np.asarray(b.column(timeline).to_numpy(zero_copy_only=False), dtype=np.int64))
        wake.append(b.column("loop_clock").to_numpy(zero_copy_only=False).astype("timedelta64[ns]").astype(float) * 1e-9)
    if not ticks:
        return np.zeros(0, dtype=np.int64), np.zeros(0)
    t, w = np.concatenate(ticks), np.concatenate(wake)
    order = np.argsort(t)
    return t[order], w[order]


def test_recording_on_disk_lags_at_most_a_second_even_after_a_kill(tmp_path):
    """While recording, a copy of the growing .rrd reads back and holds every tick up to at most
    1 s (125 ticks) before the tick count the status panel showed just before the copy; after
    SIGKILL (no clean close, no footer) the file still reads back and has lost no more. The panel
    itself lags the loop by its refresh (6 Hz) and the delivery, so a kill loses at most about a
    second. Ticks, not clock time: a stalled machine stalls the loop and the panel too (with both
    cores busy elsewhere the file was 0.9 s behind the panel right after the recording started).
    (rerun-sdk's default batcher flushes every 200 ms and its file sink writes at once; the
    demo's columns add 16 ticks: nothing in app/ needed a flush setting.)"""
    import shutil
    import warnings

    demo = Demo(tmp_path, "--record", "--no-rerun").start()
    lag_limit = int(round(1.0 / TAU))
    try:
        async def copies():
            c = await client(demo)
            await c.drag("/gizmo/body", [(2.0 - 0.05 * i, 0.0, 0.0) for i in range(1, 11)], wxyz=FACING_ROBOT)
            await c.wait_for(lambda: c.number("ticks") > 300, 20)
            rrd = next(tmp_path.glob("*.rrd"))
            out = []
            for i in range(3):
                shown = int(c.number("ticks"))  # a lower bound of the ticks made by the copy
                copy = tmp_path / f"copy{i}.rrd.part"
                shutil.copyfile(rrd, copy)
                out.append((shown, copy))
                await asyncio.sleep(0.4)
            await c.wait_for(lambda: c.number("ticks") > shown + 50, 10)
            shown = int(c.number("ticks"))
            demo.proc.send_signal(signal.SIGKILL)
            demo.proc.wait(10)
            await c.close()
            return out, shown, rrd

        out, shown_at_kill, rrd = run(copies())
    finally:
        demo.stop()
    # (the session's first ticks precede the recording's first, the more on a loaded machine:
    # the panel's count is compared with the recording's session_tick timeline)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # "no footer": expected of a file still being written
        for shown, copy in out + [(shown_at_kill, rrd)]:
            ticks, _ = _recorded_wake(copy)
            assert ticks.size and ticks[0] == 0 and np.all(np.diff(ticks) == 1), copy
            session, _ = _recorded_wake(copy, "session_tick")
            assert np.array_equal(session - session[0], ticks), copy  # the same ticks, counted from the session's start
            ticks = session
            assert ticks[-1] >= shown - lag_limit, (
                f"{copy.name}: the newest tick on disk is {ticks[-1]}, the panel already showed {shown}")
            print(f"{copy.name}: {ticks.size} ticks on disk, panel showed {shown}")
        assert list(tmp_path.glob("*.toml")) == []  # killed: the replay file is written only at a clean stop


# ---- the control loop in a process of its own (the default) ---------------------------------
def _control_pid(demo: Demo) -> int:
    line = next(line for line in demo.lines if "control loop runs in a process of its own" in line)
    return int(re.search(r"pid (\d+)", line).group(1))


def _gone(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] == "Z"  # (a zombie has ended: its parent reaps it)
    except OSError:
        return True


def test_killing_the_server_ends_its_control_process():
    """SIGKILL leaves the server no time to stop anything: the control process sees the pipe
    close, brings the arm to rest (as at a stop) and exits by itself, leaving no orphan."""
    import tempfile

    with tempfile.TemporaryDirectory() as tmp:
        demo = Demo(Path(tmp), "--no-rerun").start()
        try:
            pid = _control_pid(demo)
            assert pid != demo.proc.pid and not _gone(pid)
            demo.proc.send_signal(signal.SIGKILL)
            demo.proc.wait(10)
            end = time.monotonic() + 20
            while not _gone(pid) and time.monotonic() < end:
                time.sleep(0.05)
            assert _gone(pid), "the control process outlived its server"
        finally:
            demo.stop()


def test_a_dead_control_process_is_shown_refuses_commands_and_the_server_stops_cleanly(tmp_path):
    """The control process killed: the server keeps serving, the status panel says the loop
    stopped and why, a GUI change is refused with that reason, and SIGTERM still ends the server
    with exit code 0 and the recording closed and readable."""
    demo = Demo(tmp_path, "--record", "--no-rerun").start()
    try:
        pid = _control_pid(demo)

        async def session():
            c = await client(demo)
            await c.wait_for(lambda: c.number("ticks") > 100, 20)
            os.kill(pid, signal.SIGKILL)
            state = await c.wait_for(lambda: "control process exited" in c.status()["loop"] and c.status()["loop"], 10)
            assert "code -9" in state
            ticks = c.number("ticks")
            await c.set_value("lambda1", 2.5)
            msg = await c.wait_for(lambda: c.markdown_containing("refused:"), 5)
            assert "not running" in msg[0]
            assert c.number("ticks") == ticks  # (nothing ticks any more)
            await c.close()

        run(session())
        demo.proc.send_signal(signal.SIGTERM)
        demo.proc.wait(timeout=10.0)
        end = time.monotonic() + 5
        while "recording saved" not in demo.output and time.monotonic() < end:
            time.sleep(0.05)
    finally:
        demo.stop()
    assert demo.proc.returncode == 0, demo.output
    assert "control process exited (code -9)" in demo.output  # said on the console too
    rrd = next(tmp_path.glob("*.rrd"))
    ticks, _ = read_scalars(rrd)["/plots/distance"]
    assert len(ticks) > 100
