"""Does the live rerun stream's memory plateau at `server_memory_limit`?

    .venv/bin/python benchmarks/live_stream_memory.py [--limit 16MB] [--seconds 210] [--every 10]
                                                      [--sink grpc|file] [--file PATH] [--flush-tick S]
                                                      [--batch 16] [--trim] [--no-3d] [--json PATH]

A standalone stand-in for the demo's live stream (app/streaming.py): one `rr.RecordingStream`
with a `GrpcServerSink` on a free loopback port (nobody connects), fed at the demo's rates in
real time: 20 scalar series under the demo's entity paths, sent with `send_columns` in columns
of 16 ticks at 125 Hz (three time columns each, as RerunStream.flush_columns), and the three 3D
entities (robot and human capsules, critical pair line) logged row by row every 4 ticks. Static
series styles are logged once at the start. Prints the process's VmRSS every `--every` s (and,
with --trim, VmRSS after glibc malloc_trim(0), plus mallinfo2's in-use and free bytes, which
cover glibc's main arena only: rerun's native side allocates elsewhere). `--sink file` writes the
same stream to an .rrd file (no footer) with the gRPC sink's batcher (LOW_LATENCY, or
`--flush-tick`) and prints its bytes per second: the encoded size of what the server would keep.

Measured (rerun-sdk 0.41.0, 2 cores): the RSS grows ~21 MB/min until the limit is reached, then
stays flat: 16MB flat at +22 MB after ~50 s, 128MB at +141 MB after ~6.5 min (then +1.4 MB/min),
0B flat at +5 MB from the start.
"""

from __future__ import annotations

import argparse
import ctypes
import json
import math
import socket
import sys
import time

import numpy as np
import rerun as rr

TAU = 0.008
BATCH = 16
SCENE_EVERY = 4

SCALARS = (["/plots/distance", "/plots/d_min", "/plots/velocity", "/plots/acceleration",
            "/plots/critical_link/robot", "/plots/critical_link/human", "/plots/active", "/plots/phi",
            "/plots/replan/internal", "/plots/replan/host"]
           + [f"/plots/jerk/j{i + 1}" for i in range(6)]
           + ["/plots/loop/period_ms", "/plots/loop/lateness_ms", "/plots/loop/step_ms", "/plots/loop/overruns"])


class Mallinfo2(ctypes.Structure):
    _fields_ = [(n, ctypes.c_size_t) for n in
                ("arena", "ordblks", "smblks", "hblks", "hblkhd", "usmblks", "fsmblks", "uordblks", "fordblks",
                 "keepcost")]


LIBC = ctypes.CDLL("libc.so.6")
LIBC.mallinfo2.restype = Mallinfo2


def rss_mb() -> float:
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    return float("nan")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def capsules(n: int, t: float, x0: float) -> rr.Capsules3D:
    k = np.arange(n)
    trans = np.column_stack([x0 + 0.1 * k, 0.05 * np.sin(t + k), 0.2 * k]).astype(np.float32)
    ang = 0.5 * (t + k)
    quats = np.column_stack([np.zeros(n), np.zeros(n), np.sin(ang), np.cos(ang)]).astype(np.float32)
    return rr.Capsules3D(lengths=np.full(n, 0.3), radii=np.full(n, 0.06), translations=trans, quaternions=quats,
                         colors=[[255, 140, 0]])


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--limit", default="16MB", help="server_memory_limit (default 16MB)")
    p.add_argument("--seconds", type=float, default=210.0)
    p.add_argument("--every", type=float, default=10.0)
    p.add_argument("--sink", choices=["grpc", "file"], default="grpc",
                   help="file: write the stream to --file (to measure its bytes per second) instead")
    p.add_argument("--file", default="/tmp/live_stream_memory.rrd")
    p.add_argument("--flush-tick", type=float, default=None,
                   help="the stream's batcher flush tick (s); default: the sink's own (gRPC: LOW_LATENCY)")
    p.add_argument("--batch", type=int, default=BATCH, help="ticks per send_columns column (default 16)")
    p.add_argument("--trim", action="store_true", help="also report RSS after malloc_trim(0) at each sample")
    p.add_argument("--no-3d", action="store_true", help="scalars only")
    p.add_argument("--json", default=None)
    a = p.parse_args()

    batcher = None
    if a.flush_tick is not None:
        batcher = rr.ChunkBatcherConfig.LOW_LATENCY()
        batcher.flush_tick = a.flush_tick
    elif a.sink == "file":  # the bytes the gRPC sink's own batcher (LOW_LATENCY) makes
        batcher = rr.ChunkBatcherConfig.LOW_LATENCY()
    rec = rr.RecordingStream("jssa-demo", recording_id="live-mem-test", batcher_config=batcher)
    if a.sink == "file":
        rec.set_sinks(rr.FileSink(a.file, write_footer=False))
    if a.sink == "grpc":
        port = free_port()
        rec.set_sinks(rr.GrpcServerSink(bind_ip="127.0.0.1", port=port, server_memory_limit=a.limit))
    for e in SCALARS:
        rec.log(e, rr.SeriesLines(names=e.rsplit("/", 1)[-1]), static=True)

    rng = np.random.default_rng(0)
    t0 = time.perf_counter()
    next_sample = 0.0
    samples = []
    k = 0
    ks: list[int] = []
    clock: list[float] = []
    print(f"sink={a.sink} limit={a.limit} 3d={not a.no_3d} trim={a.trim} batch={a.batch} flush_tick={a.flush_tick}",
          flush=True)
    while True:
        now = time.perf_counter() - t0
        if now >= next_sample:
            s = {"t": round(now, 1), "rss_mb": round(rss_mb(), 1)}
            if a.trim:
                mi = LIBC.mallinfo2()
                s["inuse_mb"] = round(mi.uordblks / 2**20, 1)
                s["free_mb"] = round(mi.fordblks / 2**20, 1)
                s["mmap_mb"] = round(mi.hblkhd / 2**20, 1)
                LIBC.malloc_trim(0)
                s["rss_trim_mb"] = round(rss_mb(), 1)
            samples.append(s)
            print(json.dumps(s), flush=True)
            next_sample += a.every
            if now >= a.seconds:
                break
        # one tick
        ks.append(k)
        clock.append(now)
        if not a.no_3d and k % SCENE_EVERY == 0:
            rec.set_time("tick", sequence=k)
            rec.set_time("sim_time", duration=k * TAU)
            rec.set_time("loop_clock", duration=now)
            t = k * TAU
            rec.log("/world/robot/capsules", capsules(8, t, 0.0))
            rec.log("/world/human/capsules", capsules(6, t, 1.5))
            rec.log("/world/critical_pair", rr.LineStrips3D([[[0.3, 0.0, 0.5], [1.2, 0.1, 1.0 + 0.1 * math.sin(t)]]],
                                                            colors=[[30, 30, 30]], radii=[0.006]))
        if len(ks) >= a.batch:
            kk = np.asarray(ks, dtype=np.int64)
            idx = [rr.TimeColumn("tick", sequence=kk), rr.TimeColumn("sim_time", duration=kk * TAU),
                   rr.TimeColumn("loop_clock", duration=np.asarray(clock))]
            for e in SCALARS:
                rec.send_columns(e, indexes=idx, columns=rr.Scalars.columns(scalars=rng.standard_normal(len(kk))))
            ks, clock = [], []
        k += 1
        delay = t0 + k * TAU - time.perf_counter()
        if delay > 0:
            time.sleep(delay)

    n = len(samples)
    half = samples[n // 2:]
    tt = np.array([s["t"] for s in half]) / 60.0
    rr_ = np.array([s["rss_mb"] for s in half])
    slope = float(np.polyfit(tt, rr_, 1)[0]) if len(half) >= 2 else float("nan")
    out = {"limit": a.limit, "sink": a.sink, "ticks": k, "samples": samples, "slope_second_half_mb_per_min": slope}
    if a.trim:
        rt = np.array([s["rss_trim_mb"] for s in half])
        out["slope_trim_second_half_mb_per_min"] = float(np.polyfit(tt, rt, 1)[0])
    print(json.dumps({kk: v for kk, v in out.items() if kk != "samples"}), flush=True)
    if a.json:
        with open(a.json, "w") as f:
            json.dump(out, f, indent=1)
    rec.disconnect()
    if a.sink == "file":
        import os
        size = os.path.getsize(a.file)
        print(json.dumps({"file_bytes": size, "kb_per_s": round(size / 1024 / a.seconds, 1),
                          "mb_per_min": round(size / 2**20 / a.seconds * 60, 2)}), flush=True)


if __name__ == "__main__":
    sys.exit(main())
