"""What a rerun viewer that connects late gets from the demo's live stream.

    .venv/bin/python benchmarks/live_late_viewer.py [--wait 150] [--listen 8]

Starts `jssa-demo` (live stream on, no recording), waits `--wait` s, then connects a client to the
gRPC server as a viewer would (`rerun <grpc uri> --save late.rrd`, which writes what the server
sends) for `--listen` s, and reads the file back: the span of the `tick` timeline it holds (the
history the server kept, plus what arrived while listening), its static entities, and the demo's
RSS before and after.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from jssa.dynamics import TAU  # noqa: E402
from tests.test_server import Demo  # noqa: E402


def rss_mb(pid: int) -> float:
    with open(f"/proc/{pid}/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    return float("nan")


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--wait", type=float, default=150.0)
    p.add_argument("--listen", type=float, default=8.0)
    a = p.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="jssa-late-"))
    demo = Demo(tmp).start()
    out = tmp / "late.rrd"
    try:
        t0 = time.monotonic()
        while time.monotonic() - t0 < a.wait:
            time.sleep(1.0)
        rss_before = rss_mb(demo.proc.pid)
        uri = f"rerun+http://127.0.0.1:{demo.grpc_port}/proxy"
        cli = Path(sys.executable).with_name("rerun")
        viewer = subprocess.Popen([str(cli), uri, "--save", str(out)], stdout=subprocess.DEVNULL,
                                  stderr=subprocess.PIPE, text=True)
        time.sleep(a.listen)
        viewer.terminate()
        try:
            viewer.wait(10)
        except subprocess.TimeoutExpired:
            viewer.kill()
        rss_after = rss_mb(demo.proc.pid)
    finally:
        demo.stop()

    from rerun.chunk import RrdReader

    ticks, static, entities = [], set(), set()
    if out.exists() and out.stat().st_size:
        for chunk in RrdReader(str(out)).stream().to_chunks():
            path = str(chunk.entity_path)
            entities.add(path)
            b = chunk.to_record_batch()
            if "tick" not in b.schema.names:
                static.add(path)
            elif path == "/plots/distance":
                ticks.append(np.asarray(b.column("tick").to_numpy(zero_copy_only=False), dtype=np.int64))
    ticks = np.concatenate(ticks) if ticks else np.zeros(0, dtype=np.int64)
    res = {
        "wait_s": a.wait, "listen_s": a.listen, "file_bytes": out.stat().st_size if out.exists() else 0,
        "rss_before_mb": round(rss_before, 1), "rss_after_mb": round(rss_after, 1),
        "distance_rows": int(len(ticks)),
        "tick_min": int(ticks.min()) if len(ticks) else None, "tick_max": int(ticks.max()) if len(ticks) else None,
        "window_s": round(float(ticks.max() - ticks.min()) * TAU, 1) if len(ticks) else 0.0,
        "entities": len(entities), "static_entities": sorted(static),
    }
    print(json.dumps(res, indent=1))


if __name__ == "__main__":
    main()
