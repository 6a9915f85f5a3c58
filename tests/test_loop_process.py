"""The control loop in a process of its own (app.loop_process): the shared pose board, the people
as the control process sees them, and the server's handle on a real spawned control process."""

from __future__ import annotations

import dataclasses
import math
import multiprocessing
import os
import signal
import sys
import time

import numpy as np
import pytest

from app.control import FaultEvent, ControllerBuilder, Recipe, SetPaused, SetSafety, TickRecord
from app.inputs import HumanInput, People
from app.loop_process import SERVER_NICE, BoardPeople, PoseBoard, ProcessLoop
from app.world import RobotSpec, default_scenario, load_cell, with_people
from jssa.guard import default_params
from jssa.human import HumanPose, HumanShape
from jssa.scenario import pose_at


def wait_until(what: str, predicate, timeout: float = 30.0):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        got = predicate()
        if got:
            return got
        time.sleep(0.01)
    raise AssertionError(f"timed out waiting for {what}")


def _writer(raw, stop) -> None:
    """Another process writing poses whose x, y and yaw are always the same number."""
    board = PoseBoard(raw)
    k = 0
    while not stop.is_set():
        k += 1
        board.write(0, HumanPose(k, k, k, np.array([k, k, k], float)), None, 0.0, False)


def test_a_reader_never_takes_half_of_a_pose_another_process_is_writing():
    ctx = multiprocessing.get_context("fork")  # (a plain writer: nothing to re-import)
    board = PoseBoard.create(ctx)
    stop = ctx.Event()
    writer = ctx.Process(target=_writer, args=(board.raw, stop), daemon=True)
    writer.start()
    try:
        wait_until("the first pose", lambda: board.read(0)[3].x > 0)
        seen = set()
        for _ in range(20000):
            _, _, _, p = board.read(0)
            assert p.x == p.y == p.yaw and np.all(p.right_hand == p.x), p
            seen.add(p.x)
        assert len(seen) > 100  # (it read while the writer wrote)
    finally:
        stop.set()
        writer.join(5)


def _board_and_input(scenario):
    board = PoseBoard.create(multiprocessing.get_context("spawn"))
    human = HumanInput(HumanShape(), scenario.human_pose(0.0))
    People([human]).attach(board)
    return board, human


def test_the_control_process_follows_a_playing_path_until_a_drag_or_a_reset_takes_over():
    sc = load_cell("pick_place", RobotSpec(), None)
    board, human = _board_and_input(sc)
    seen = BoardPeople(board)
    human.play(sc, 2.0, 0, world=3)
    seen.follow(sc, 2.0, 3)
    for t in (2.0, 2.5, 4.0):  # the path at the tick's own time, as the server's input computes it
        assert seen.poses_at(t, 1)[0].x == pytest.approx(human.pose_at(t).x)
        assert seen.poses_at(t, 1)[0].y == pytest.approx(human.pose_at(t).y)
    assert seen.poses_at(4.0, 1)[0].y != seen.poses_at(2.0, 1)[0].y  # (it walks)

    human.clock = lambda: 4.0
    here = human.pose()
    assert human.move_body((here.x + 0.05, here.y, 0.0), (1.0, 0.0, 0.0, 0.0)).accepted
    for t in (4.0, 9.0):
        p = seen.poses_at(t, 1)[0]
        assert (p.x, p.y) == (here.x + 0.05, here.y)  # the drag's pose: the path no longer moves it

    human.play(sc, 10.0, 0, world=4)
    seen.follow(sc, 10.0, 4)
    assert seen.poses_at(11.0, 1)[0].y == pytest.approx(human.pose_at(11.0).y)
    human.reset(HumanPose(2.0, -1.0, math.pi))
    p = seen.poses_at(12.0, 1)[0]
    assert (p.x, p.y) == (2.0, -1.0)


def test_at_a_swap_the_new_paths_start_before_the_server_writes_the_new_cell():
    """The control process swaps cells between two ticks and starts the new paths at once; the
    server writes the new cell to the board a little later. In between, the old cell's entry
    on the board must not steer the person, and a drag in between still takes over."""
    sc = load_cell("pick_place", RobotSpec(), None)
    board, human = _board_and_input(sc)
    seen = BoardPeople(board)
    human.play(sc, 0.0, 0, world=1)  # the old cell plays
    seen.follow(sc, 0.0, 1)
    seen.follow(sc, 5.0, 2)          # the swap to cell 2 at t0 = 5 s; the board still says cell 1 from 0 s
    expected = pose_at(sc.path, sc.right_hand, 1.0)
    assert seen.poses_at(6.0, 1)[0].y == pytest.approx(expected.y)  # 1 s into the new path, not 6
    human.play(sc, 5.0, 0, world=2)  # the server catches up
    assert seen.poses_at(6.0, 1)[0].y == pytest.approx(expected.y)

    seen.follow(sc, 8.0, 3)          # another swap, and a drag before the server writes it
    human.clock = lambda: 8.0
    here = human.pose()
    assert human.move_body((here.x, here.y + 0.05, 0.0), (1.0, 0.0, 0.0, 0.0)).accepted
    p = seen.poses_at(9.0, 1)[0]
    assert (p.x, p.y) == (here.x, here.y + 0.05)


def test_a_tracked_person_reaches_the_control_process_and_is_lost_there_after_the_timeout():
    """--human-udp: each frame the tracker takes puts its fit on the board; the control process
    holds it, and says tracking is lost once no frame placed the person for the timeout (the
    tracker's own clock, time.monotonic, is the same in both processes)."""
    from jssa.human_frame import FrameTracker, encode_frame, pose_keypoints

    shape = HumanShape()
    tracker = FrameTracker(shape, timeout=0.2)
    board = PoseBoard.create(multiprocessing.get_context("spawn"))
    human = HumanInput(shape, HumanPose(3.0, 0.0, 0.0))
    human.track(tracker, 1)
    People([human]).attach(board)
    seen = BoardPeople(board, tracking_timeout=0.2)
    assert seen.tracking_lost(1)  # no fit yet
    tracker.feed(encode_frame(0.0, 1, {1: pose_keypoints(HumanPose(1.8, 0.4, math.pi), shape)}))
    human.publish_fit()
    assert not seen.tracking_lost(1)
    p = seen.poses_at(0.0, 1)[0]
    assert (p.x, p.y) == pytest.approx((1.8, 0.4), abs=1e-6)
    wait_until("the timeout to pass", lambda: seen.tracking_lost(1), 5)
    assert BoardPeople(board, tracking_timeout=0.2).tracking_lost(1) == tracker.lost(1)
    untracked = BoardPeople(PoseBoard.create(multiprocessing.get_context("spawn")), tracking_timeout=0.2)
    assert not untracked.tracking_lost(2)  # nobody tracked: never lost


def test_a_tracked_person_is_where_the_tracker_says_even_when_the_cell_plays_its_paths():
    """jssa-demo --human-udp --scenario: the scenario gives the cell, the tracker moves the people.
    The control process starts following the paths (or a play does) before the board says who is
    tracked; from then it must take the tracker's fit, as the server's HumanInput does, never the
    path (which walked the person somewhere the tracker did not see them)."""
    from jssa.human_frame import FrameTracker, encode_frame, pose_keypoints

    sc = load_cell("pick_place", RobotSpec(), None)
    shape = HumanShape()
    tracker = FrameTracker(shape, timeout=5.0)
    board = PoseBoard.create(multiprocessing.get_context("spawn"))
    seen = BoardPeople(board, tracking_timeout=5.0)
    seen.follow(sc, 0.0, 0)  # the control process's start with a scenario
    human = HumanInput(shape, pose_at(sc.path, sc.right_hand, 0.0))
    human.track(tracker, 1)
    People([human]).attach(board)
    tracker.feed(encode_frame(0.0, 1, {1: pose_keypoints(HumanPose(2.2, -1.3, 0.5), shape)}))
    human.publish_fit()
    for t in (0.5, 3.0, 6.0):  # the path has moved on by then; the tracked person stands still
        p = seen.poses_at(t, 1)[0]
        assert (p.x, p.y) == pytest.approx((2.2, -1.3), abs=1e-6), t
        assert (p.x, p.y) == pytest.approx((human.pose_at(t).x, human.pose_at(t).y))
    seen.follow(sc, 7.0, 1)  # a scenario played from the page
    p = seen.poses_at(8.0, 1)[0]
    assert (p.x, p.y) == pytest.approx((2.2, -1.3), abs=1e-6)


def test_the_server_steers_a_spawned_control_process_and_sees_it_die():
    """A real control process: its ticks come back with the pose the board gave it, a command is
    applied before its future resolves, a hand-over to two people swaps at rest, pausing stops
    the ticks; then SIGKILL: the handle says so, refuses commands, and the sink heard it."""
    sc = default_scenario()
    builder = ControllerBuilder(RobotSpec())
    params = default_params("jssa", False)
    first = HumanInput(HumanShape(), HumanPose(1.4, 0.3, math.pi))
    people = People([first])
    got: list = []
    loop = ProcessLoop(builder, Recipe(sc, "jssa", params, "guard"), people, got.append, task=sc.task)
    try:
        loop.start()
        if sys.platform == "linux":   # the server's threads (this process's) yield the CPU to the ticks
            control = os.getpriority(os.PRIO_PROCESS, loop.process.pid)
            server = [os.getpriority(os.PRIO_PROCESS, int(tid)) for tid in os.listdir("/proc/self/task")]
            assert min(server) >= min(control + SERVER_NICE, 19) > control
        rec = wait_until("the first ticks", lambda: loop.latest is not None and loop.latest.seq > 10 and loop.latest)
        assert (rec.pose.x, rec.pose.y) == (1.4, 0.3)
        assert first.move_body((1.35, 0.25, 0.0), (0.0, 0.0, 0.0, 1.0)).accepted
        wait_until("the dragged pose in a tick", lambda: (loop.latest.pose.x, loop.latest.pose.y) == (1.35, 0.25))

        loop.submit(SetSafety("jssa", dataclasses.replace(params, lambda1=2.5))).result(10)
        assert loop.applied.params.lambda1 == 2.5  # (already when the future resolved)

        people.add(HumanInput(HumanShape(), HumanPose(0.0, 2.5, 0.0)))
        loop.hand_over(Recipe(with_people(sc, people.poses()), "jssa", loop.applied.params, "guard")).result(20)
        assert loop.guarded == 2
        wait_until("two people in a tick", lambda: len(loop.latest.poses) == 2 and loop.latest.poses[1].y == 2.5)

        loop.submit(SetPaused(True)).result(10)
        assert loop.paused and loop.state == "paused"
        seq = loop.seq
        time.sleep(0.1)  # (a paused loop makes no ticks: nothing to wait for)
        assert loop.seq == seq
        assert any(isinstance(r, TickRecord) for r in got)

        os.kill(loop.process.pid, signal.SIGKILL)
        wait_until("the handle to see it", lambda: not loop.alive)
        assert loop.state == "stopped: the control process exited (code -9)"
        with pytest.raises(RuntimeError, match="not running"):
            loop.submit(SetPaused(False)).result(5)
        assert any(isinstance(r, FaultEvent) and "code -9" in r.message for r in got)
    finally:
        loop.stop(1.0)
