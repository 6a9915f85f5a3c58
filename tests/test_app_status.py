"""The demo's status panel (`app.gui.status_markdown`) and the rerun publisher's queue
(`app.streaming.Publisher`), without a browser or a server: a real control loop stepped by hand
and a publisher whose thread is started only when the test says so."""

from __future__ import annotations

import dataclasses
import time
from types import SimpleNamespace

import numpy as np
import pytest

from app.control import ControlLoop, FaultEvent, SafetyCounts
from app.gui import ALARM_STYLE, status_markdown
from app.inputs import HumanInput, People
from app.streaming import QUEUE_LIMIT, Publisher
from jssa.controller import Controller, ControllerConfig
from jssa.human import HumanPose, HumanShape


def rows(md: str) -> dict[str, str]:
    """The status table's rows, {label: value}."""
    out = {}
    for line in md.splitlines()[2:]:
        _, k, v, _ = line.split("|")
        out[k.strip()] = v.strip()
    return out


@pytest.fixture
def demo(robot):
    """(app stand-in, loop) with a person walking up to the arm and the loop stepped 60 ticks."""
    shape = HumanShape()
    people = People([HumanInput(shape, HumanPose(0.9, 0.0, np.pi))])
    ctrl = Controller(robot, "home", ControllerConfig())
    loop = ControlLoop(ctrl, people)
    for _ in range(60):
        loop._step_once(0.008, 0.0001, time.perf_counter())
    app = SimpleNamespace(loop=loop, people=people, publisher=SimpleNamespace(dropped=0), robot_label="FANUC",
                          receiver=None, streaming=False)
    return app, loop


def test_the_status_shows_the_last_tick_and_the_counts_since_the_start(demo):
    app, loop = demo
    rec = loop.latest
    r = rows(status_markdown(app))
    assert r["distance"] == f"{rec.tick.d:.3f} m" and r["phi"] == f"{rec.tick.phi:.4f}"
    assert r["safe control"] == ("**ACTIVE**" if rec.tick.active else "idle")
    assert r["min distance"] == f"{rec.counts.min_distance:.3f} m"
    assert r["below d_min"] == "0 robot-caused, 0 human-caused ticks"
    assert r["ticks"] == "60" and r["people"] == "1" and r["loop"] == "running"
    assert "rerun dropped" not in r and "planner" not in r
    p = loop.controller.config.params
    assert r["applied"] == (f"jssa, lambda1 {p.lambda1:g}, lambda2 {p.lambda2:g}, d_min {p.d_min:g}, task home, "
                            "the guard: every pair + brake shield")


def test_the_status_shows_a_robot_caused_tick_in_red_a_planner_error_and_dropped_ticks(demo):
    app, loop = demo
    loop.latest = dataclasses.replace(loop.latest, counts=SafetyCounts(0.01, 2, 3, 1, True),
                                      planner_error="no plan | within the limits")
    app.publisher.dropped = 7
    r = rows(status_markdown(app))
    assert r["below d_min"] == f'<span style="{ALARM_STYLE}">2 robot-caused</span>, 3 human-caused ticks'
    assert r["planner"] == "no plan / within the limits"   # a | would break the table
    assert r["rerun dropped"] == "7 ticks"


def test_the_status_before_the_first_tick_says_so(robot):
    shape = HumanShape()
    people = People([HumanInput(shape, HumanPose(0.9, 0.0, np.pi))])
    ctrl = Controller(robot, "home")
    app = SimpleNamespace(loop=ControlLoop(ctrl, people), people=people, publisher=SimpleNamespace(dropped=0),
                          robot_label="FANUC", receiver=None, streaming=False)
    r = rows(status_markdown(app))
    assert r["distance"] == "-" and r["ticks"] == "0"


def test_the_publisher_drops_and_counts_ticks_beyond_its_queue_and_keeps_every_other_item(demo, robot, tmp_path):
    """`put` never blocks: with QUEUE_LIMIT ticks waiting, a new tick is dropped and counted; a
    fault event still goes in; once the thread runs it publishes what was queued."""
    _, loop = demo
    logged = []
    pub = Publisher(robot, HumanShape(), [], 0.05, None, tmp_path, log=logged.append)
    rec = loop.latest
    for _ in range(QUEUE_LIMIT + 25):
        pub.put(rec)
    assert pub.dropped == 25
    pub.put(FaultEvent(1, "boom", "traceback"))
    assert pub.dropped == 25 and pub._q.qsize() == QUEUE_LIMIT + 1
    pub.start()
    pub.close(timeout=30.0)
    assert pub.published == QUEUE_LIMIT


def test_a_publisher_far_behind_at_close_still_closes_a_whole_recording_and_says_how_much_is_missing(
        demo, robot, tmp_path):
    """Ctrl-C while the publisher is seconds behind (a saturated server): the close publishes
    what it can within its time, closes the recording so that it reads back, and says how many
    ticks (and seconds) the recording misses, once; nothing is lost silently."""
    from app.export import RecordingInfo
    from jssa.recording import read_scalars

    _, loop = demo
    logged = []
    pub = Publisher(robot, HumanShape(), [], 0.05, None, tmp_path, log=logged.append)
    info = RecordingInfo(algorithm="jssa", params=loop.applied.params, task="home", start_deg=np.zeros(6),
                         waypoints_deg=[], segment_time=1.0, obstacles=[])
    done = pub.start_recording(info)
    rec = loop.latest
    n = 4000  # 32 s of ticks queued before the thread runs
    for i in range(n):
        pub.put(dataclasses.replace(rec, seq=rec.seq + i))
    pub.start()
    path = done.result(30)
    result = pub.close(timeout=0.5)
    assert result is not None and result.rrd == path
    assert 0 < pub.unwritten < n and result.ticks + pub.unwritten == n
    said = [m for m in logged if "behind" in m]
    assert len(said) == 1 and f"{pub.unwritten} ticks" in said[0], logged
    ticks, _ = read_scalars(path)["/plots/loop/lateness_ms"]
    assert len(np.unique(ticks)) == result.ticks  # the recording reads back, every tick it says it holds


def test_the_applied_row_is_what_the_controller_runs_once_the_command_is_done(demo):
    """A settings change is a command to the control thread; by the time its future is done the
    loop's `applied` (the status panel's "applied" row, the next TickRecord's) reads the
    controller's new configuration, and nothing else holds a copy."""
    import dataclasses as dc

    app, loop = demo
    params = dc.replace(loop.controller.config.params, d_min=0.08)
    fut = loop.submit(lambda lp: lp.set_safety("jssa", params, "all"))
    assert "d_min 0.05" in rows(status_markdown(app))["applied"]  # not run yet: the old settings
    loop._drain_commands()
    fut.result(0)
    cfg = loop.controller.config
    assert cfg.params.d_min == 0.08 and cfg.paper and cfg.constraints == "all"
    assert loop.applied.params is cfg.params and loop.applied.mode == "all"
    assert rows(status_markdown(app))["applied"].endswith("d_min 0.08, task home, the paper: every nearby pair")
    loop._step_once(0.008, 0.0, time.perf_counter())
    assert loop.latest.applied is loop.applied


def test_applied_keeps_the_waypoints_while_a_stop_holds_the_arm(robot):
    """The waypoints a recording writes come from the controller's waypoint task; while a
    HoldTask stands in for it (a stop before a swap, a fault) the last ones are kept."""
    from app.control import Applied
    from jssa.tasks import HoldTask

    wp = [np.radians([30, 30, -10, 0, -80, 0]), robot.home]
    ctrl = Controller(robot, "waypoints", waypoints=wp, segment_time=1.5)
    a = Applied.of(ctrl, "waypoints", 0)
    np.testing.assert_allclose(a.waypoints_deg, [np.degrees(w) for w in wp])
    assert a.segment_time == 1.5
    ctrl.set_task(HoldTask(robot, ctrl.planner))
    held = Applied.of(ctrl, "waypoints", 0, a)
    assert held.waypoints_deg == a.waypoints_deg and held.segment_time == 1.5
    assert Applied.of(ctrl, "home", 0, a).waypoints_deg == ()


def test_the_scene_pusher_counts_visers_thread_race_silently_prints_other_errors_and_goes_on(capsys):
    """viser's message buffer can raise "deque mutated during iteration" into the pushing thread
    (an asyncio.Event set from it): counted as a race, nothing printed; any other error is printed
    (at most one line per 5 s); the thread keeps pushing after both."""
    import time

    from app.scene import ScenePusher

    class View:
        def __init__(self):
            self.calls = 0

        def update(self, rec, people):
            self.calls += 1
            if self.calls == 2:
                raise RuntimeError("deque mutated during iteration")
            if self.calls == 4:
                raise ValueError("a real bug")

    view = View()
    pusher = ScenePusher(view, lambda: (None, []), hz=200.0)
    pusher.start()
    end = time.monotonic() + 30.0
    while view.calls < 10 and time.monotonic() < end:  # the state it needs, not a fixed time
        time.sleep(0.01)
    pusher.stop()
    assert view.calls >= 10
    assert (pusher.races, pusher.errors) == (1, 1)
    err = capsys.readouterr().err
    assert "a real bug" in err and "mutated" not in err
