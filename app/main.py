"""`jssa-demo`: the interactive browser demo.

    jssa-demo [--host 127.0.0.1] [--port 8080] [--rerun-port 9090] [--rerun-grpc-port 9876]
              [--no-rerun] [--scenario FILE] [--record] [--recordings DIR] [--algo jssa|ssa|ssm|cbf|none]

Open the printed address, drag the human toward the robot and watch the arm keep its distance;
the rerun web viewer plots the distance, velocity, critical links and activity live.
Ctrl-C or SIGTERM stops it within a second: the arm is brought to rest, an open recording is
flushed and closed.
"""

from __future__ import annotations

import argparse
import signal
import sys
import threading
from pathlib import Path

from jssa.scenario import ALGORITHMS

EXIT_USAGE = 2


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="jssa-demo", description=(
        "Interactive JSSA demo: a FANUC LR Mate 200iD/7L in the browser (viser), a draggable human, "
        "the jerk-based safe set algorithm in a 125 Hz control thread, live rerun plots and recordings."))
    p.add_argument("--host", default="127.0.0.1",
                   help="interface to serve on (default 127.0.0.1; another one lets anyone who can reach it steer the robot)")
    p.add_argument("--port", type=int, default=8080, help="port of the demo page (default 8080)")
    p.add_argument("--rerun-port", type=int, default=9090, help="port of the rerun web viewer (default 9090)")
    p.add_argument("--rerun-grpc-port", type=int, default=9876,
                   help="port of the live rerun stream the viewer reads (default 9876)")
    p.add_argument("--no-rerun", action="store_true", help="no live rerun stream (recordings still work)")
    p.add_argument("--scenario", metavar="FILE", default=None,
                   help="start from a scenario (.toml file or shipped name): its cell, task and the human's path")
    p.add_argument("--record", action="store_true", help="start a recording at once")
    p.add_argument("--recordings", metavar="DIR", default="recordings",
                   help="where recordings go (default ./recordings)")
    p.add_argument("--algo", choices=ALGORITHMS, default="jssa", help="safety filter at start (default jssa)")
    return p


def _port(value: int, name: str) -> None:
    if not 1 <= value <= 65535:
        raise ValueError(f"{name} must be a port number 1..65535, got {value}")


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    # the control thread must get the GIL back soon after its sleep: switch threads every 0.5 ms
    sys.setswitchinterval(0.0005)

    from jssa.safety import InvalidParameter
    from jssa.scenario import ScenarioError

    from .server import DemoApp, DemoConfig, is_loopback
    from .streaming import PortTaken

    try:
        for value, name in ((args.port, "--port"), (args.rerun_port, "--rerun-port"),
                            (args.rerun_grpc_port, "--rerun-grpc-port")):
            _port(value, name)
        if not args.no_rerun and len({args.port, args.rerun_port, args.rerun_grpc_port}) < 3:
            raise ValueError("--port, --rerun-port and --rerun-grpc-port must be three different ports")
    except ValueError as e:
        print(f"jssa-demo: error: {e}", file=sys.stderr)
        return EXIT_USAGE
    if not is_loopback(args.host):
        print(f"jssa-demo: WARNING: serving on {args.host}: anyone who can reach port {args.port} there can "
              "steer the robot and the human. Use the default --host 127.0.0.1 to keep it on this machine.",
              file=sys.stderr)

    config = DemoConfig(host=args.host, port=args.port, rerun_port=args.rerun_port,
                        rerun_grpc_port=args.rerun_grpc_port, rerun=not args.no_rerun, scenario=args.scenario,
                        record=args.record, recordings_dir=Path(args.recordings), algorithm=args.algo)
    stop = threading.Event()

    def on_signal(signum, frame):  # noqa: ARG001
        stop.set()

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)

    app = DemoApp(config)
    try:
        app.start()
    except (PortTaken, ScenarioError, InvalidParameter) as e:
        print(f"jssa-demo: error: {e}", file=sys.stderr)
        app.shutdown()
        return EXIT_USAGE
    except OSError as e:
        print(f"jssa-demo: error: cannot serve on {args.host}: {e}", file=sys.stderr)
        app.shutdown()
        return EXIT_USAGE

    lines = [f"jssa-demo: open {app.url}  (the demo page)"]
    if app.viewer_url:
        lines.append(f"jssa-demo: rerun web viewer: {app.viewer_url}")
        lines.append(f"jssa-demo:   (rerun-sdk serves the viewer's static page on all interfaces; the data "
                     f"stream is on {args.host}:{args.rerun_grpc_port} only)")
    lines.append("jssa-demo: Ctrl-C to stop")
    print("\n".join(lines), flush=True)

    try:
        while not stop.wait(0.1):
            pass
    finally:
        print("jssa-demo: stopping: bringing the arm to rest ...", flush=True)
        result = app.shutdown()
        if result is not None:
            print(f"jssa-demo: recording saved: {result.rrd} ({result.ticks} ticks, {result.duration_s:.1f} s)\n"
                  f"jssa-demo:   open it with:  rerun {result.rrd}\n"
                  f"jssa-demo:   replay the human motion headless:  jssa run {result.toml}", flush=True)
        st = app.loop.stats() if hasattr(app, "loop") else None
        if st is not None:
            print(f"jssa-demo: {st.ticks} ticks, {st.overruns} overruns, {st.missed} missed deadlines", flush=True)
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
