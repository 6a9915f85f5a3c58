"""The interactive demo on a Stream Motion controller at the real 8 ms wall clock, over loopback.

    .venv/bin/python benchmarks/cell_demo_wallclock.py [--walks 3] [--sessions 3] [--lookahead N]
                                                       [--loop process|thread] [--json PATH]

The loopback test's cell (`tests/test_cell_loopback.py`): `jssa-fanuc-sim` (its console script),
`jssa-demo --stream-motion ... --human-udp ...` running the pick-and-place waypoints, and `jssa
send-humans` walking a person at 1.0 m/s into the working arm (6 s a walk, `--walks` walks one
after the other). Unlike the test, the simulator runs its **wall** clock, as a real controller:
a status every 8 ms whether or not the command came (the test's `--paced` clock waits for a slow
client instead). Per session, printed (and --json): the simulator's summary (cycles, commands,
missed cycles and %, alarms, how the session ended), the demo's own link row (re-anchors after
missed commands) and its guard figures (the closest distance, ticks below d_min by cause).
A benchmark, not a test: nothing is asserted.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import re
import sys
import tempfile
import textwrap
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests"))

from test_cell_loopback import SCENARIO, WAIT, _figures, _human_port, _sender  # noqa: E402
from test_server import PY, Demo, client  # noqa: E402


def start_sim(summary: Path):
    """`python -m jssa.fanuc_sim --port 0 --once --json SUMMARY` (the wall clock) and its port."""
    import subprocess
    import threading

    proc = subprocess.Popen([PY, "-m", "jssa.fanuc_sim", "--port", "0", "--once", "--json", str(summary)], cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    err: list[str] = []
    port: list[int] = []
    got = threading.Event()

    def read():
        for line in proc.stderr:
            err.append(line.rstrip("\n"))
            m = re.search(r"listening on 127\.0\.0\.1:(\d+)", line)
            if m:
                port.append(int(m.group(1)))
                got.set()

    threading.Thread(target=read, daemon=True).start()
    if not got.wait(WAIT):
        proc.kill()
        raise TimeoutError("jssa-fanuc-sim did not start:\n" + "\n".join(err))
    return proc, port[0], err


def one_session(walks: int, lookahead: int, loop: str = "process") -> dict:
    work = Path(tempfile.mkdtemp(prefix="jssa-cell-demo-"))
    scenario = work / "walk.toml"
    scenario.write_text(textwrap.dedent(SCENARIO))
    sim, port, sim_log = start_sim(work / "summary.json")
    demo = Demo(work, "--no-rerun", "--human-udp", "0", "--stream-motion", f"127.0.0.1:{port}",
                "--scenario", str(scenario), "--stream-lookahead", str(lookahead), "--loop", loop).start(timeout=WAIT)
    fig: dict = {}
    t0 = time.monotonic()
    try:
        async def run():
            c = await client(demo)
            await c.wait_for(lambda: "cycles" in c.status().get("stream motion", ""), WAIT)
            for _ in range(walks):
                if "ended" in c.status().get("stream motion", ""):
                    break
                sender = _sender(scenario, _human_port(demo))
                await asyncio.to_thread(sender.communicate, timeout=WAIT)
            await asyncio.sleep(1.0)
            out = _figures(c)
            await c.close()
            return out

        fig = asyncio.run(run())
    finally:
        demo.stop()
        try:
            sim.wait(WAIT)
        except Exception:  # noqa: BLE001
            sim.kill()
    summary = json.loads((work / "summary.json").read_text())
    cycles = max(summary.get("cycles", 0), 1)
    return {
        "wall_s": round(time.monotonic() - t0, 1), "cycles": summary.get("cycles"), "commands": summary.get("commands"),
        "missed_cycles": summary.get("missed_cycles"), "missed_pct": round(100 * summary.get("missed_cycles", 0) / cycles, 3),
        "late_cycles": summary.get("late_cycles"), "seq_errors": summary.get("seq_errors"),
        "alarms": [a["code"] + ": " + a["message"] for a in summary.get("alarms", [])], "end": summary.get("end"),
        "demo_link": fig.get("link"), "demo_loop": fig.get("loop"), "min_distance_m": fig.get("min_distance_m"),
        "robot_caused_ticks": fig.get("robot_caused"), "human_caused_ticks": fig.get("human_caused"),
        "switches": fig.get("switches"), "simulator_log_tail": sim_log[-5:],
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--walks", type=int, default=3, help="walks of the person (6 s each) per session")
    ap.add_argument("--sessions", type=int, default=3)
    ap.add_argument("--lookahead", type=int, default=2, help="the demo's --stream-lookahead (ticks computed ahead)")
    ap.add_argument("--loop", choices=("process", "thread"), default="process",
                    help="where the demo runs its control loop (jssa-demo --loop; default process)")
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    load0 = Path("/proc/loadavg").read_text().split()[:3]
    runs = []
    for i in range(args.sessions):
        r = one_session(args.walks, args.lookahead, args.loop)
        runs.append(r)
        print(f"session {i + 1}: {r['cycles']} cycles, {r['missed_cycles']} missed ({r['missed_pct']} %), "
              f"{len(r['alarms'])} alarms, ended: {r['end']}; {r['demo_link']}; min distance {r['min_distance_m']} m, "
              f"robot-caused {r['robot_caused_ticks']}, human-caused {r['human_caused_ticks']}", flush=True)
        for a in r["alarms"]:
            print(f"  alarm {a}")
    res = {"load_average_before": load0, "load_average_after": Path("/proc/loadavg").read_text().split()[:3],
           "walks": args.walks, "lookahead": args.lookahead, "loop": args.loop, "runs": runs}
    print(f"load average {' '.join(res['load_average_before'])} before, {' '.join(res['load_average_after'])} after")
    if args.json:
        Path(args.json).write_text(json.dumps(res, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
