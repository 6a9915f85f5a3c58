"""`jssa-demo --human-udp`: a real demo process on free ports, its person from HumanFrame datagrams
over real loopback UDP (hand-made ones and `jssa send-humans`), read back from the status panel
through the viser websocket (app.probe). Every wait polls the panel for the state it needs."""

from __future__ import annotations

import asyncio
import math
import re
import socket
import subprocess
import textwrap

import pytest

from test_human_frame import MALFORMED_CASES, PY, frame_bytes
from test_server import Demo, client, run

from conftest import REPO
from jssa.human import HumanPose

SCENARIO = """\
name = "walk_in_front"
duration = 3.0
[robot]
task = "home"
[human]
path = [[0.0, 2.0, 0.6, 3.14159], [2.0, 1.4, 0.6, 3.14159]]
"""


def _frames_row(c) -> str:
    return c.status().get("human frames", "")


def _dropped(c) -> dict[str, int]:
    m = re.search(r"dropped \d+ \(([^)]*)\)", _frames_row(c))
    return {} if m is None else {k: int(v) for k, v in (p.rsplit(" ", 1) for p in m.group(1).split(", "))}


def test_demo_follows_a_tracked_person_counts_bad_frames_and_says_when_tracking_is_lost(tmp_path):
    scenario = tmp_path / "walk.toml"
    scenario.write_text(textwrap.dedent(SCENARIO))
    demo = Demo(tmp_path, "--no-rerun", "--human-udp", "0").start()
    port = int(re.search(r"HumanFrames on UDP 127\.0\.0\.1:(\d+)", demo.output).group(1))
    to = ("127.0.0.1", port)

    async def session():
        c = await client(demo)
        # before any frame: not tracked yet (lost), the gizmos hidden
        await c.wait_for(lambda: "tracking lost" in c.status()["human"], 10)
        await c.wait_for(lambda: c.visible.get("/gizmo/body") is False and c.visible.get("/gizmo/hand") is False, 10)
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            # a first frame, then every malformed case, a frame out of order and a jump
            s.sendto(frame_bytes(5, HumanPose(2.0, 0.6, math.pi)), to)
            await c.wait_for(lambda: "(tracked)" in c.status()["human"], 10)
            assert c.human_xy()[:2] == (2.0, 0.6)
            for data, _ in MALFORMED_CASES:
                s.sendto(data, to)
            s.sendto(frame_bytes(5, HumanPose(2.0, 0.6, math.pi)), to)
            s.sendto(frame_bytes(6, HumanPose(0.5, 0.6, math.pi)), to)
            want = {}
            for _, reason in MALFORMED_CASES:
                want[reason] = want.get(reason, 0) + 1
            want.update({"out of order": 1, "jump": 1})
            await c.wait_for(lambda: _dropped(c) == want, 10)
            assert c.human_xy()[:2] == (2.0, 0.6)  # nothing of them taken
        # no more frames: lost tracking; the loop goes on
        await c.wait_for(lambda: "tracking lost" in c.status()["human"], 10)
        ticks = c.number("ticks")
        await c.wait_for(lambda: c.number("ticks") > ticks + 25 and c.status()["loop"] == "running", 10)
        # a tracker (frame numbers from 0 again: followed, as the old sender is lost) walks the person
        sender = subprocess.Popen([PY, "-m", "jssa.cli", "send-humans", str(scenario), "--to", f"127.0.0.1:{port}"],
                                  cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        try:
            await c.wait_for(lambda: "(tracked)" in c.status()["human"] and c.human_xy()[0] < 1.9, 30)
            await c.wait_for(lambda: abs(c.human_xy()[0] - 1.4) < 1e-3 and "(tracked)" in c.status()["human"], 30)
            x, y, heading = c.human_xy()
            assert abs(y - 0.6) < 1e-3 and abs(abs(heading) - 180.0) < 0.1
            assert c.visible.get("/gizmo/body") is False  # still hidden
            out, err = sender.communicate(timeout=30)
            assert sender.returncode == 0, err
        finally:
            if sender.poll() is None:
                sender.kill()
                sender.wait(5)
        await c.wait_for(lambda: "tracking lost" in c.status()["human"], 10)
        ticks = c.number("ticks")
        await c.wait_for(lambda: c.number("ticks") > ticks + 25, 10)
        final = c.status()
        await c.close()
        return final, out

    try:
        final, out = run(session())
    finally:
        demo.stop()
    sent = int(re.search(r"sent (\d+) of", out).group(1))
    received = int(re.search(r"received (\d+)", final["human frames"]).group(1))
    assert received == 1 + len(MALFORMED_CASES) + 2 + sent  # every datagram seen (loopback drops none)
    assert final["loop"] == "running" and final["below d_min"].startswith("0 robot-caused")
    assert "jssa-demo: stopping" in demo.output


WALK_IN = """\
name = "walk_into_the_arm"
duration = 3.0
[robot]
task = "home"
[human]
path = [[0.0, 2.0, 0.6, 3.14159], [2.0, 0.6, 0.0, 3.14159]]
"""


@pytest.mark.parametrize("loop", ["process", "thread"])
def test_with_a_scenario_the_tracked_person_is_where_the_tracker_says_not_on_its_path(tmp_path, loop):
    """`--human-udp --scenario`: the scenario gives the cell, the tracker the people. Its path
    walks the person into the arm within 2 s; the tracker keeps them 3.2 m away. The guard (the
    control loop, in its own process) must see the tracked person: the closest distance it
    reports stays that of a person who never came near."""
    scenario = tmp_path / "walk_in.toml"
    scenario.write_text(textwrap.dedent(WALK_IN))
    demo = Demo(tmp_path, "--no-rerun", "--human-udp", "0", "--scenario", str(scenario), "--loop", loop).start()
    port = int(re.search(r"HumanFrames on UDP 127\.0\.0\.1:(\d+)", demo.output).group(1))
    far = HumanPose(3.2, 0.6, math.pi)

    async def session():
        c = await client(demo)
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            k = 0
            s.sendto(frame_bytes(k, far), ("127.0.0.1", port))
            await c.wait_for(lambda: "(tracked)" in c.status()["human"], 10)
            ticks = c.number("ticks")
            while c.number("ticks") < ticks + 3.0 / 0.008:  # 3 s of ticks: the path is long over
                k += 1
                s.sendto(frame_bytes(k, far), ("127.0.0.1", port))  # (30 frames/s: never lost)
                await asyncio.sleep(1 / 30)
            final = c.status()
        await c.close()
        return final

    try:
        final = run(session())
    finally:
        demo.stop()
    assert final["human"].startswith("x 3.200 m, y 0.600 m"), final["human"]
    distance = float(final["distance"].split()[0])
    closest = float(final["min distance"].split()[0])
    assert distance > 2.0, final          # the tick's person is the tracked one, 3.2 m out
    assert closest > 0.9, final           # and never the path's, which ends 0.6 m from the base
