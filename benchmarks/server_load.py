"""Real time under load: the demo server's control loop while websocket clients drag and click.

    .venv/bin/python benchmarks/server_load.py [--clients 4] [--seconds 60] [--gui-rate 0]
                                               [--flood-sliders 0.1] [--no-live] [--keep] [--raw PATH.npz] [--json PATH]

Starts `jssa-demo` (python -m app.main) on free loopback ports with the live rerun stream on and
a recording running from the start (`--record`, into a temporary directory), connects `--clients`
websocket clients (app.probe, viser's protocol) that drag the human in and out of the arm's reach
at 30 messages/s and change a safety field every 2 s, and with `--gui-rate R` one more client, in
a process of its own, that sends R messages a second (a share `--flood-sliders` of them safety
field changes, the rest updates of the body gizmo). After `--seconds` the server gets SIGTERM
and the recording it wrote is read back.

Reported over the measured window (from the recording: every tick carries its wake-up time on
the `loop_clock` timeline and its period, lateness, step time and the overrun counter under
`/plots/loop/...`):
  - period, lateness (wake-up minus deadline) and step time: p50, p99, max;
  - ticks that started after the next deadline (lateness >= tau; the loop skips the deadlines it
    missed), and the loop's own overrun count (ticks whose work ran past the next deadline);
  - the server's memory (VmRSS from /proc/<pid>/status, sampled every second) and CPU time;
  - the machine's own stalls: a bare sleep loop on 1 ms absolute deadlines in another process,
    the kernel's CPU pressure (/proc/pressure/cpu) and steal time (/proc/stat), so the demo's
    lateness can be told from the machine's;
  - how the clients fared: messages sent, frames received, the time from a safety field change
    to the status panel showing it applied.
Loopback only; every loop is bounded by --seconds. Needs the test extras (websockets, zstandard,
pytest: the server is launched by tests/test_server.py's `Demo`). The figures in
docs/performance.md come from this script.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import math
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from app.inputs import yaw_quaternion  # noqa: E402
from app.probe import DemoClient  # noqa: E402
from jssa.dynamics import TAU  # noqa: E402
from tests.test_server import Demo  # noqa: E402  (the test suite's launcher of a jssa-demo process)

FACING_ROBOT = yaw_quaternion(math.pi)
WARMUP_S = 2.0
TARGET_P99_LATENESS_MS = 1.0


def human_path(t: float) -> tuple[float, float, float]:
    """Where every client drags the body at time t (s): in and out of the arm's reach, from
    x = 2.3 m to 0.7 m and back every 10 s, swaying in y. All clients follow the same path, so
    their messages agree and none is refused as a jump."""
    return (1.5 + 0.8 * math.cos(2 * math.pi * t / 10.0), 0.25 * math.sin(2 * math.pi * t / 7.0), 0.0)


# ---- the machine: a bare sleep loop in another process --------------------------------------------------------
SLEEPER = r"""
import json, signal, sys, time
stop = False
def on_term(*_):
    global stop
    stop = True
signal.signal(signal.SIGTERM, on_term)
period = 0.001
late = []          # (deadline, wake-up minus deadline) of every iteration (s)
stalls = []        # (deadline, wake) of the iterations late by more than 0.5 ms
print("ready", flush=True)
t0 = time.perf_counter()
k = 1
while not stop:
    deadline = t0 + k * period
    now = time.perf_counter()
    if deadline > now:
        time.sleep(deadline - now)
    now = time.perf_counter()
    lateness = now - deadline
    late.append((round(deadline, 4), round(lateness, 7)))
    if lateness > 0.0005:
        stalls.append((deadline, now))
    k += max(1, int(lateness // period) + 1) if lateness >= period else 1
print(json.dumps({"late": late, "stalls": stalls}), flush=True)
"""


# ---- the server's memory, from inside (--mem-probe): app.main under a sampling thread ------------------------
# Every JSSA_MEMPROBE_PERIOD s: RSS, glibc's malloc statistics (mallinfo2: bytes in use, free but kept, mmapped),
# Python's allocated blocks and the objects the garbage collector tracks; with JSSA_MEMPROBE_TRIM=1 the RSS
# again after malloc_trim(0) (what the process would hold if glibc returned its free pages); with
# JSSA_MEMPROBE_TRACEMALLOC=1 a tracemalloc snapshot at JSSA_MEMPROBE_T1 and JSSA_MEMPROBE_T2 (s after the
# start) and their difference by line. Written as JSON to JSSA_MEMPROBE at every sample. tracemalloc slows
# every allocation: its runs are for the memory only, not for the timing.
MEMPROBE = r"""
import ctypes, gc, json, os, runpy, sys, threading, time
out, period = os.environ["JSSA_MEMPROBE"], float(os.environ.get("JSSA_MEMPROBE_PERIOD", "5"))
trim = os.environ.get("JSSA_MEMPROBE_TRIM") == "1"
trace = os.environ.get("JSSA_MEMPROBE_TRACEMALLOC") == "1"
t1, t2 = float(os.environ.get("JSSA_MEMPROBE_T1", "20")), float(os.environ.get("JSSA_MEMPROBE_T2", "60"))
libc = ctypes.CDLL("libc.so.6")
class MallInfo2(ctypes.Structure):
    _fields_ = [(n, ctypes.c_size_t) for n in
                ("arena", "ordblks", "smblks", "hblks", "hblkhd", "usmblks", "fsmblks", "uordblks", "fordblks", "keepcost")]
libc.mallinfo2.restype = MallInfo2
if trace:
    import tracemalloc
    tracemalloc.start(int(os.environ.get("JSSA_MEMPROBE_FRAMES", "8")))
def rss():
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
def sample(t):
    m = libc.mallinfo2()
    s = {"t": round(t, 2), "rss_mb": rss(), "malloc_in_use_mb": (m.uordblks + m.hblkhd) / 2**20,
         "malloc_free_kept_mb": m.fordblks / 2**20, "malloc_mmapped_mb": m.hblkhd / 2**20, "malloc_arena_mb": m.arena / 2**20,
         "py_blocks": sys.getallocatedblocks(), "gc_objects": len(gc.get_objects()), "threads": threading.active_count()}
    if trace:
        s["traced_mb"] = tracemalloc.get_traced_memory()[0] / 2**20
    if trim:
        libc.malloc_trim(0)
        s["rss_after_trim_mb"] = rss()
    return s
def probe():
    t0, res, snaps = time.monotonic(), {"samples": []}, {}
    while True:
        t = time.monotonic() - t0
        res["samples"].append(sample(t))
        if trace:
            for name, at in (("t1", t1), ("t2", t2)):
                if name not in snaps and t >= at:
                    snaps[name] = tracemalloc.take_snapshot()
                    if name == "t2" and "t1" in snaps:
                        for key in ("lineno", "traceback"):
                            diff = snaps["t2"].compare_to(snaps["t1"], key)[:25]
                            res["tracemalloc_diff_" + key] = [
                                {"kb": d.size_diff / 1024, "count": d.count_diff,
                                 "where": [f"{fr.filename}:{fr.lineno}" for fr in d.traceback][-8:]} for d in diff]
        with open(out + ".tmp", "w") as f:
            json.dump(res, f, indent=1)
        os.replace(out + ".tmp", out)
        time.sleep(period)
threading.Thread(target=probe, name="memprobe", daemon=True).start()
sys.argv = ["app.main", *sys.argv[1:]]
runpy.run_module("app.main", run_name="__main__", alter_sys=True)
"""


def cpu_pressure_us() -> int | None:
    try:
        with open("/proc/pressure/cpu") as f:
            return int(f.readline().split("total=")[1])
    except (OSError, IndexError, ValueError):
        return None


def cpu_jiffies() -> tuple[int, int]:
    """(total, steal) jiffies of all CPUs from /proc/stat."""
    with open("/proc/stat") as f:
        v = [int(x) for x in f.readline().split()[1:]]
    return sum(v[:8]), v[7]


def rss_mb(pid: int) -> float:
    with open(f"/proc/{pid}/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    return math.nan


def cpu_seconds(pid: int | None) -> float:
    if pid is None:
        return 0.0
    with open(f"/proc/{pid}/stat") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def control_process(pid: int) -> int | None:
    """The demo's control process (`--loop process`): the server's child that runs app.loop_process."""
    children = []
    for task in Path(f"/proc/{pid}/task").glob("*"):  # (a child is listed under the thread that started it)
        try:
            children += [int(c) for c in (task / "children").read_text().split()]
        except OSError:
            pass
    for c in children:
        try:
            with open(f"/proc/{c}/cmdline", "rb") as f:
                if b"spawn_main" in f.read():  # (not multiprocessing's resource tracker)
                    return c
        except OSError:
            pass
    return None


# ---- clients --------------------------------------------------------------------------------------------------
class ClientStats:
    def __init__(self, index: int):
        self.index = index
        self.sent = 0
        self.round_trips: list[float] = []   # s, safety field change -> shown as applied
        self.timeouts = 0
        self.errors: list[str] = []
        self.frames = 0


async def drag_loop(c: DemoClient, st: ClientStats, t_ref: float, t_end: float) -> None:
    from viser import _messages as M

    while time.perf_counter() < t_end:
        await c.send(M.TransformControlsDragStartMessage("/gizmo/body"))
        st.sent += 1
        seg_end = min(t_end, time.perf_counter() + 3.0)
        while time.perf_counter() < seg_end:
            await c.move("/gizmo/body", human_path(time.perf_counter() - t_ref), FACING_ROBOT)
            st.sent += 1
            await asyncio.sleep(1 / 30)
        await c.send(M.TransformControlsDragEndMessage("/gizmo/body"))
        st.sent += 1
        await asyncio.sleep(0.2)


async def slider_loop(c: DemoClient, st: ClientStats, t_end: float) -> None:
    """Client 0 changes lambda1 and times until the status shows it applied; the others change
    d_min (no two clients write the same field, so client 0 can see its own value land)."""
    n = 0
    while time.perf_counter() + 2.0 < t_end:
        await asyncio.sleep(2.0)
        n += 1
        if st.index == 0:
            v = 3.0 + 0.1 * (n % 2) + 0.01 * (n % 7)
            t0 = time.perf_counter()
            await c.set_value("lambda1", v)
            st.sent += 1
            try:
                await c.wait_for(lambda: f"lambda1 {v:g}," in c.status().get("applied", ""), 10.0)
                st.round_trips.append(time.perf_counter() - t0)
            except TimeoutError:
                st.timeouts += 1
        else:
            await c.set_value("d_min", 0.05 + 0.005 * (n % 3))
            st.sent += 1


async def run_clients(url: str, n: int, seconds: float, t_ref: float, on_window, start_flood=None):
    """Connect n clients, start their drags and clicks (and the flooder), warm up, measure."""
    clients = [await DemoClient(url).connect(timeout=30) for _ in range(n)]
    stats = [ClientStats(i) for i in range(n)]
    if start_flood is not None:
        await start_flood()
    t_start = time.perf_counter() + WARMUP_S
    t_end = t_start + seconds
    tasks = []
    for c, st in zip(clients, stats):
        tasks.append(asyncio.create_task(drag_loop(c, st, t_ref, t_end)))
        tasks.append(asyncio.create_task(slider_loop(c, st, t_end)))
    await asyncio.sleep(WARMUP_S)
    window = await on_window(t_start, t_end)
    results = await asyncio.gather(*tasks, return_exceptions=True)
    for r in results:
        if isinstance(r, BaseException):
            stats[0].errors.append(f"{type(r).__name__}: {r}")
    window["status_at_end"] = clients[0].status()
    for c, st in zip(clients, stats):
        st.frames = c.frames
        await c.close()
    return stats, window


# ---- the flooding client (its own process, so the rate does not depend on the others) ---------------------
async def flood(url: str, rate: float, seconds: float, slider_share: float, t_ref: float) -> dict:
    from viser import _messages as M

    c = await DemoClient(url).connect(timeout=30)
    fields = [("lambda2", [0.9, 1.0, 1.1]), ("d_min", [0.05, 0.055, 0.06])]
    uuids = [(c.widget(label)["uuid"], values) for label, values in fields]
    print("ready", flush=True)
    t0 = time.perf_counter()
    t_end = t0 + seconds
    sent = sliders = 0
    every = max(1, round(1 / slider_share)) if slider_share > 0 else 0
    closed = None
    try:
        while True:
            now = time.perf_counter()
            if now >= t_end:
                break
            due = min(int(rate * (now - t0)) - sent, int(rate * 0.05) + 1)  # no burst after a stall
            for _ in range(max(0, due)):
                if every and sent % every == 0:
                    uuid, values = uuids[sliders % 2]
                    await c.send(M.GuiUpdateMessage(uuid, {"value": values[(sliders // 2) % 3]}))
                    sliders += 1
                else:
                    await c.move("/gizmo/body", human_path(time.perf_counter() - t_ref), FACING_ROBOT)
                sent += 1
            await asyncio.sleep(0.002)
    except Exception as e:  # noqa: BLE001 - the server dropped us: report it
        closed = f"{type(e).__name__}: {e}"
    elapsed = time.perf_counter() - t0
    frames = c.frames
    await c.close()
    return {"sent": sent, "slider_messages": sliders, "seconds": elapsed, "rate": sent / elapsed,
            "frames_received": frames, "dropped_by_server": closed}


# ---- reading the recording ------------------------------------------------------------------------------------
LOOP_SERIES = {"/plots/loop/period_ms": "period_ms", "/plots/loop/lateness_ms": "lateness_ms",
               "/plots/loop/step_ms": "step_ms", "/plots/loop/overruns": "overruns",
               "/plots/active": "active", "/plots/distance": "distance"}


def read_loop(rrd: Path) -> dict[str, np.ndarray]:
    """Per tick of the recording: tick, wake (s, loop_clock) and the LOOP_SERIES values."""
    import warnings

    from rerun.chunk import RrdReader

    parts: dict[str, list] = {}
    with warnings.catch_warnings():   # the demo writes its recordings without the footer (app/streaming.py)
        warnings.filterwarnings("ignore", message="RRD file has no footer")
        chunks = list(RrdReader(str(rrd)).stream().to_chunks())
    for chunk in chunks:
        name = LOOP_SERIES.get(str(chunk.entity_path))
        if name is None:
            continue
        b = chunk.to_record_batch()
        if "loop_clock" not in b.schema.names:  # the static series style
            continue
        tick = np.asarray(b.column("tick").to_numpy(zero_copy_only=False), dtype=np.int64)
        wake = b.column("loop_clock").to_numpy(zero_copy_only=False).astype("timedelta64[ns]").astype(float) * 1e-9
        vals = np.array([v[0] if v else np.nan for v in b.column("Scalars:scalars").to_pylist()], dtype=float)
        parts.setdefault(name, []).append((tick, wake, vals))
    out: dict[str, np.ndarray] = {}
    for name, p in parts.items():
        tick = np.concatenate([x[0] for x in p])
        order = np.argsort(tick, kind="stable")
        out[name] = np.concatenate([x[2] for x in p])[order]
        if "tick" not in out:
            out["tick"] = tick[order]
            out["wake"] = np.concatenate([x[1] for x in p])[order]
    return out


def pct(x: np.ndarray) -> dict:
    if x.size == 0:
        return {"p50": math.nan, "p99": math.nan, "max": math.nan}
    return {"p50": float(np.percentile(x, 50)), "p99": float(np.percentile(x, 99)), "max": float(np.max(x))}


def loop_report(loop: dict, t_start: float, t_end: float, stalls: list, tau: float = TAU) -> dict:
    sel = (loop["wake"] >= t_start) & (loop["wake"] <= t_end)
    wake, late = loop["wake"][sel], loop["lateness_ms"][sel] * 1e-3
    ticks = loop["tick"][sel]
    over = loop["overruns"][sel]
    late_tick = late >= tau
    over_1ms = np.flatnonzero(late > TARGET_P99_LATENESS_MS * 1e-3)
    # the machine's part of a late tick: how much of the time it waited the bare sleep loop (another
    # process, no GIL shared with the demo) was stalled as well
    st = np.array(stalls, dtype=float).reshape(-1, 2)
    machine_ticks, waited, machine_time = 0, 0.0, 0.0
    for i in over_1ms:
        lo, hi = wake[i] - late[i], wake[i]
        ov = 0.0
        if st.size:
            m = (st[:, 0] < hi) & (st[:, 1] > lo)
            ov = float(np.sum(np.minimum(st[m, 1], hi) - np.maximum(st[m, 0], lo)))
        ov = min(ov, hi - lo)
        waited += hi - lo
        machine_time += ov
        if ov >= 0.5 * (hi - lo):
            machine_ticks += 1
    # the same deadlines for a bare loop: a deadline inside a stall of the bare sleep loop would have
    # been met when that stall ended; the demo's own lateness: the ticks whose wait overlapped no stall
    deadline = wake - late
    bare_at_deadlines = np.zeros_like(late)
    clear = np.ones(late.size, dtype=bool)
    if st.size:
        order = np.argsort(st[:, 0])
        d0, d1 = st[order, 0], st[order, 1]
        j = np.searchsorted(d0, deadline, "right") - 1
        inside = (j >= 0) & (d1[np.maximum(j, 0)] > deadline)
        bare_at_deadlines[inside] = d1[j[inside]] - deadline[inside]
        # no stall overlapping [deadline, wake]: the last stall starting before the wake ended before the deadline
        k = np.searchsorted(d0, wake, "left") - 1
        clear = (k < 0) | (d1[np.maximum(k, 0)] <= deadline)
    own = late[clear]
    return {
        "ticks": int(sel.sum()),
        "ticks_expected": int(round((t_end - t_start) / tau)),
        "ticks_missing_in_recording": int(np.sum(np.diff(ticks) - 1)) if ticks.size > 1 else 0,
        "period_ms": pct(loop["period_ms"][sel]),
        "lateness_ms": pct(late * 1e3),
        "step_ms": pct(loop["step_ms"][sel]),
        "ticks_late_by_a_tick_or_more": int(late_tick.sum()),
        "deadlines_skipped": int(np.sum(np.floor(late[late_tick] / tau))),
        "loop_overruns": int(over[-1] - over[0]) if over.size else 0,
        "ticks_late_over_1ms": int(over_1ms.size),
        "of_those_mostly_while_the_machine_stalled": int(machine_ticks),
        "share_of_their_lateness_while_the_machine_stalled": machine_time / waited if waited else math.nan,
        "bare_loop_at_these_deadlines_ms": pct(bare_at_deadlines * 1e3),
        "ticks_while_the_machine_ran": int(clear.sum()),
        "lateness_while_the_machine_ran_ms": pct(own * 1e3),
        "late_over_1ms_while_the_machine_ran": int(np.sum(own > 1e-3)),
        "late_by_a_tick_while_the_machine_ran": int(np.sum(own >= tau)),
        "active_share": float(np.mean(loop["active"][sel])) if "active" in loop else math.nan,
        "min_distance_m": float(np.min(loop["distance"][sel])) if "distance" in loop else math.nan,
    }


# ---- the run --------------------------------------------------------------------------------------------------
def run(args) -> dict:
    tmp = Path(tempfile.mkdtemp(prefix="jssa-load-"))
    demo = Demo(tmp, "--record", "--loop", args.loop,
                *(["--no-rerun"] if args.no_live else []))  # the live stream is on by default
    if args.mem_probe:  # the same server under the sampling thread of MEMPROBE (the environment says what to sample)
        assert demo.cmd[1:3] == ["-m", "app.main"], demo.cmd
        demo.cmd[1:3] = ["-c", MEMPROBE]
        os.environ["JSSA_MEMPROBE"] = str(Path(args.mem_probe).resolve())
    sleeper = subprocess.Popen([sys.executable, "-c", SLEEPER], stdout=subprocess.PIPE, text=True)
    assert sleeper.stdout.readline().strip() == "ready"
    flooder = None
    try:
        demo.start()
        pid = demo.proc.pid
        loop_pid = control_process(pid) if args.loop == "process" else None
        rss_samples: list[tuple[float, float]] = []
        machine: dict = {}

        async def on_window(t_start: float, t_end: float) -> dict:
            psi0, (tot0, steal0), cpu0, me0 = cpu_pressure_us(), cpu_jiffies(), cpu_seconds(pid), cpu_seconds(os.getpid())
            loop0 = cpu_seconds(loop_pid)
            while True:
                now = time.perf_counter()
                rss_samples.append((now - t_start, rss_mb(pid)))
                if now >= t_end:
                    break
                await asyncio.sleep(min(1.0, t_end - now))
            psi1, (tot1, steal1), cpu1, me1 = cpu_pressure_us(), cpu_jiffies(), cpu_seconds(pid), cpu_seconds(os.getpid())
            machine["control_process_cpu_share_of_one_core"] = (cpu_seconds(loop_pid) - loop0) / (t_end - t_start)
            machine["cpu_pressure_share"] = ((psi1 - psi0) * 1e-6 / (t_end - t_start)) if psi0 is not None else None
            machine["steal_share"] = (steal1 - steal0) / max(1, tot1 - tot0)
            machine["server_cpu_share_of_one_core"] = (cpu1 - cpu0) / (t_end - t_start)
            machine["clients_cpu_share_of_one_core"] = (me1 - me0) / (t_end - t_start)  # this process's clients
            return {"t_start": t_start, "t_end": t_end}

        t_ref = time.perf_counter()
        start_flood = None
        if args.gui_rate > 0:
            def launch():
                nonlocal flooder
                flooder = subprocess.Popen(
                    [sys.executable, __file__, "--flood-worker", demo.url, str(args.gui_rate),
                     str(args.seconds + WARMUP_S + 1.0), str(args.flood_sliders), repr(t_ref)],
                    stdout=subprocess.PIPE, text=True, cwd=ROOT)
                line = flooder.stdout.readline().strip()
                if line != "ready":
                    raise RuntimeError(f"the flooding client did not connect: {line!r}")

            async def start_flood():
                await asyncio.to_thread(launch)

        stats, window = asyncio.run(asyncio.wait_for(
            run_clients(demo.url, args.clients, args.seconds, t_ref, on_window, start_flood), args.seconds + 180))
        flood_result = None
        if flooder is not None:
            out, _ = flooder.communicate(timeout=60)
            flood_result = json.loads(out.strip().splitlines()[-1])
        alive = demo.proc.poll() is None
    finally:
        demo.stop()
        if flooder is not None and flooder.poll() is None:
            flooder.kill()
        sleeper.send_signal(signal.SIGTERM)
        sleep_out, _ = sleeper.communicate(30)
    sleep = json.loads(sleep_out.strip().splitlines()[-1])
    rrds = sorted(tmp.glob("*.rrd"))
    loop = read_loop(rrds[0])
    t_start, t_end = window["t_start"], window["t_end"]
    stalls = [s for s in sleep["stalls"] if t_start - 1 <= s[1] <= t_end + 1]
    bare = np.array(sleep["late"], dtype=float).reshape(-1, 2)
    bare_late = bare[(bare[:, 0] >= t_start) & (bare[:, 0] <= t_end), 1] * 1e3
    rss = np.array(rss_samples)
    slope = float(np.polyfit(rss[:, 0], rss[:, 1], 1)[0] * 60) if len(rss) > 2 else math.nan
    half = rss[rss[:, 0] >= rss[-1, 0] / 2]
    slope2 = float(np.polyfit(half[:, 0], half[:, 1], 1)[0] * 60) if len(half) > 2 else math.nan
    summary_line = next((line for line in demo.lines if "overruns" in line and "missed" in line), None)
    round_trips = np.array([r for s in stats for r in s.round_trips])
    result = {
        "loop_in": args.loop, "clients": args.clients, "seconds": args.seconds, "gui_rate": args.gui_rate, "live_stream": not args.no_live,
        "flood_sliders": args.flood_sliders if args.gui_rate > 0 else None,
        "machine": {"cpus": os.cpu_count(), **machine,
                    "bare_sleep_loop_lateness_ms": pct(bare_late),
                    "bare_sleep_loop_stalls_over_0.5ms": len(stalls),
                    "bare_sleep_loop_stalls_over_1ms": sum(1 for a, b in stalls if b - a > 0.001)},
        "loop": loop_report(loop, t_start, t_end, stalls),
        "memory_mb": {"start": float(rss[0, 1]), "end": float(rss[-1, 1]), "growth": float(rss[-1, 1] - rss[0, 1]),
                      "max": float(rss[:, 1].max()), "slope_mb_per_min": slope,
                      "slope_second_half_mb_per_min": slope2, "samples": rss[:, 1].round(1).tolist()},
        "clients_detail": {
            "messages_sent": [s.sent for s in stats], "frames_received": [s.frames for s in stats],
            "safety_change_to_applied_s": pct(round_trips), "safety_change_timeouts": sum(s.timeouts for s in stats),
            "errors": [e for s in stats for e in s.errors],
        },
        "flood": flood_result,
        "lateness_p99_over_bare_loop_p99": None,
        "server_alive_at_end": alive,
        "server_exit_code": demo.proc.returncode,
        "server_summary": summary_line,
        "status_at_end": window.get("status_at_end"),
        "recording": str(rrds[0]) if args.keep else None,
    }
    # the figure: the demo loop's p99 lateness over the bare sleep loop's, the same run
    bare_p99 = result["machine"]["bare_sleep_loop_lateness_ms"]["p99"]
    result["lateness_p99_over_bare_loop_p99"] = result["loop"]["lateness_ms"]["p99"] / bare_p99 if bare_p99 else math.nan
    if args.raw:
        np.savez_compressed(args.raw, t_start=t_start, t_end=t_end, bare=bare, stalls=np.array(stalls).reshape(-1, 2),
                            rss=rss, **{k: v for k, v in loop.items()})
    if not args.keep:
        shutil.rmtree(tmp, ignore_errors=True)
    return result


def format_report(r: dict) -> str:
    L = r["loop"]
    m = r["machine"]
    mem = r["memory_mb"]
    c = r["clients_detail"]

    def row(name, d, unit="ms"):
        return f"  {name:34s} {d['p50']:8.3f} {d['p99']:8.3f} {d['max']:8.3f}   {unit}"

    lines = [
        f"jssa-demo under load: {r['clients']} clients" + (f" + 1 client at {r['gui_rate']:g} messages/s" if r["gui_rate"] else "")
        + f", {r['seconds']:g} s, " + ("rerun live stream + recording on" if r["live_stream"] else "recording only (--no-rerun)")
        + f"; the control loop in {'its own process' if r['loop_in'] == 'process' else 'a thread of the server'}"
        + f"; machine: {m['cpus']} CPUs",
        f"  {'':34s} {'p50':>8s} {'p99':>8s} {'max':>8s}",
        row("period", L["period_ms"]),
        row("lateness", L["lateness_ms"]),
        row("step time", L["step_ms"]),
        row("bare sleep loop, 1 ms deadlines", m["bare_sleep_loop_lateness_ms"]),
        row("bare sleep loop at these deadlines", L["bare_loop_at_these_deadlines_ms"]),
        row(f"lateness, {L['ticks_while_the_machine_ran']} ticks w/o a stall", L["lateness_while_the_machine_ran_ms"]),
        f"  lateness p99 / the bare sleep loop's p99 (1 ms deadlines, same run): {r['lateness_p99_over_bare_loop_p99']:.2f}",
        f"  ticks {L['ticks']} (expected {L['ticks_expected']}), missing from the recording {L['ticks_missing_in_recording']}",
        f"  ticks that started after the next deadline: {L['ticks_late_by_a_tick_or_more']} "
        f"({L['deadlines_skipped']} deadlines skipped); loop overruns (work past the next deadline): {L['loop_overruns']}",
        f"  ticks late > 1 ms: {L['ticks_late_over_1ms']}; the bare sleep loop was stalled during "
        f"{100 * L['share_of_their_lateness_while_the_machine_stalled']:.0f}% of their lateness (more than half of it for "
        f"{L['of_those_mostly_while_the_machine_stalled']} of them); bare loop stalls > 0.5 ms: "
        f"{m['bare_sleep_loop_stalls_over_0.5ms']}, > 1 ms: {m['bare_sleep_loop_stalls_over_1ms']}",
        f"  while the bare loop ran (no stall during the wait): {L['late_over_1ms_while_the_machine_ran']} ticks late > 1 ms, "
        f"{L['late_by_a_tick_while_the_machine_ran']} late by a tick or more",
        f"  CPU: server {100 * m['server_cpu_share_of_one_core']:.0f}% of one core"
        + (f", its control process {100 * m['control_process_cpu_share_of_one_core']:.0f}%"
           if r["loop_in"] == "process" else "") + ", the clients (this process) "
        f"{100 * m['clients_cpu_share_of_one_core']:.0f}%; steal {100 * m['steal_share']:.1f}%; "
        + (f"CPU pressure (some task waiting) {100 * m['cpu_pressure_share']:.1f}% of the time"
           if m["cpu_pressure_share"] is not None else "no CPU pressure counter"),
        f"  filter active on {100 * L['active_share']:.0f}% of ticks; min distance {L['min_distance_m']:.3f} m",
        f"  server RSS: {mem['start']:.1f} MB at start, {mem['end']:.1f} MB at end (growth {mem['growth']:+.1f} MB, "
        f"slope {mem['slope_mb_per_min']:+.1f} MB/min, second half {mem['slope_second_half_mb_per_min']:+.1f} MB/min)",
        f"  clients: sent {c['messages_sent']} messages, received {c['frames_received']} frames; safety change -> "
        f"applied p50 {c['safety_change_to_applied_s']['p50']:.3f} s, max {c['safety_change_to_applied_s']['max']:.3f} s, "
        f"{c['safety_change_timeouts']} timeouts" + (f"; errors {c['errors']}" if c["errors"] else ""),
    ]
    f = r["flood"]
    if f:
        lines.append(f"  flood client: {f['sent']} messages in {f['seconds']:.1f} s ({f['rate']:.0f}/s), "
                     f"{f['slider_messages']} of them safety field changes; dropped by the server: {f['dropped_by_server']}")
    lines.append(f"  server: {r['server_summary']}; exit code {r['server_exit_code']}")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv and argv[0] == "--flood-worker":
        url, rate, seconds, share, t_ref = argv[1], float(argv[2]), float(argv[3]), float(argv[4]), float(argv[5])
        res = asyncio.run(asyncio.wait_for(flood(url, rate, seconds, share, t_ref), seconds + 120))
        print(json.dumps(res), flush=True)
        return 0
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--clients", type=int, default=4, help="websocket clients that drag and click (default 4)")
    p.add_argument("--loop", choices=("process", "thread"), default="process",
                   help="where the demo runs its control loop (jssa-demo --loop; default process)")
    p.add_argument("--seconds", type=float, default=60.0, help="measured window (default 60)")
    p.add_argument("--gui-rate", type=float, default=0.0,
                   help="one more client sending this many messages a second (default 0: none)")
    p.add_argument("--flood-sliders", type=float, default=0.1,
                   help="share of the flood that are safety field changes; the rest move the body gizmo (default 0.1)")
    p.add_argument("--no-live", action="store_true",
                   help="start the demo with --no-rerun (recording only), to tell the live stream's share apart")
    p.add_argument("--raw", metavar="PATH.npz", default=None,
                   help="also save the per-tick timing, the bare loop's samples and the RSS samples")
    p.add_argument("--keep", action="store_true", help="keep the server's recording (its path is in the JSON)")
    p.add_argument("--json", metavar="PATH", default=None, help="write the figures as JSON")
    p.add_argument("--mem-probe", metavar="PATH.json", default=None,
                   help="sample the server's memory from inside (RSS, malloc statistics, Python objects; "
                        "JSSA_MEMPROBE_TRIM=1: RSS after malloc_trim; JSSA_MEMPROBE_TRACEMALLOC=1: tracemalloc diff "
                        "between JSSA_MEMPROBE_T1 and _T2 s) into this file; see MEMPROBE")
    args = p.parse_args(argv)
    if args.clients < 1 or not 1 <= args.seconds <= 3600 or args.gui_rate < 0 or not 0 <= args.flood_sliders <= 1:
        p.error("--clients >= 1, 1 <= --seconds <= 3600, --gui-rate >= 0, 0 <= --flood-sliders <= 1")
    result = run(args)
    print(format_report(result))
    if args.json:
        out = Path(args.json)
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(json.dumps(result, indent=2) + "\n")
        print(f"figures: {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
