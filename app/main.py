"""`jssa-demo`: the interactive browser demo.

    jssa-demo [--host 127.0.0.1] [--port 8080] [--rerun-port 9090] [--rerun-grpc-port 9876]
              [--no-rerun] [--scenario FILE] [--record] [--recordings DIR] [--algo jssa|ssa|ssm|cbf|none]
              [--constraints single|all] [--paper] [--robot PATH.urdf [--capsules FILE] [--limits FILE]]

Open the printed address, drag the human toward the robot and watch the arm keep its distance;
the rerun web viewer plots the distance, velocity, critical links and activity live. `--robot`
runs another serial arm, loaded as `jssa run --robot` loads it.
Ctrl-C or SIGTERM stops it within a second: the arm is brought to rest, an open recording is
flushed and closed.
"""

from __future__ import annotations

import argparse
import os
import signal
import sys
import tempfile
import threading
import tomllib
from contextlib import contextmanager
from pathlib import Path

from jssa.multi import CONSTRAINTS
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
    p.add_argument("--constraints", choices=CONSTRAINTS, default=None,
                   help="the paper's filter (implies --paper) on the critical pair only (single, the paper) or on "
                        "every pair within 0.5 m (all); default: the guard, or the scenario's [safety]")
    p.add_argument("--paper", action="store_true",
                   help="the paper's filter exactly: the critical pair (or --constraints all), its rules, no braking "
                        "shield (default: the guard: every meaningful pair, the shield)")
    p.add_argument("--robot", metavar="PATH.urdf", default=None,
                   help="another serial arm (default: the FANUC), as in `jssa run --robot`")
    p.add_argument("--capsules", metavar="FILE", default=None,
                   help="its collision capsules (TOML [[capsules]]); default: fitted to its collision geometry")
    p.add_argument("--limits", metavar="FILE", default=None,
                   help="its acceleration and jerk limits (TOML, deg); default: 2 v_max / s and 10 v_max / s^2")
    return p


@contextmanager
def _native_stderr():
    """Collect what native code writes straight to file descriptor 2 meanwhile (urdfdom reports a
    malformed URDF there); yields a list that holds the text afterwards."""
    sys.stderr.flush()
    saved = os.dup(2)
    text: list[str] = []
    with tempfile.TemporaryFile() as tmp:
        os.dup2(tmp.fileno(), 2)
        try:
            yield text
        finally:
            os.dup2(saved, 2)
            os.close(saved)
            tmp.seek(0)
            text.append(tmp.read().decode(errors="replace"))


def check_robot(args) -> None:
    """Load the arm of --robot once before anything serves: ValueError with one line naming the
    file and the problem (the library's message, with the URDF parser's own reason)."""
    if args.robot is None:
        if args.capsules or args.limits:
            raise ValueError("--capsules and --limits belong to --robot PATH.urdf")
        return
    for flag, value in (("--robot", args.robot), ("--capsules", args.capsules), ("--limits", args.limits)):
        if value is not None and not Path(value).is_file():
            raise ValueError(f"{flag} {value}: no such file")
    for flag, value in (("--capsules", args.capsules), ("--limits", args.limits)):
        if value is not None:  # (the library's message would name the URDF for these)
            try:
                with open(value, "rb") as f:
                    tomllib.load(f)
            except tomllib.TOMLDecodeError as e:
                raise ValueError(f"{flag} {value}: not a TOML file: {e}") from None
    from jssa.scenario import ScenarioError

    from .world import RobotSpec

    with _native_stderr() as native:
        try:
            RobotSpec(args.robot, args.capsules, args.limits).load()
            return
        except ScenarioError as e:
            error = str(e)
    reasons = [line.split("Error:", 1)[1].strip() for line in native[0].splitlines() if "Error:" in line]
    raise ValueError(error + (f" ({'; '.join(reasons)})" if reasons else ""))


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
        check_robot(args)
    except ValueError as e:
        print(f"jssa-demo: error: {e}", file=sys.stderr)
        return EXIT_USAGE
    if not is_loopback(args.host):
        print(f"jssa-demo: WARNING: serving on {args.host}: anyone who can reach port {args.port} there can "
              "steer the robot and the human. Use the default --host 127.0.0.1 to keep it on this machine.",
              file=sys.stderr)

    config = DemoConfig(host=args.host, port=args.port, rerun_port=args.rerun_port,
                        rerun_grpc_port=args.rerun_grpc_port, rerun=not args.no_rerun, scenario=args.scenario,
                        record=args.record, recordings_dir=Path(args.recordings), algorithm=args.algo,
                        robot=args.robot, capsules=args.capsules, limits=args.limits,
                        constraints=args.constraints, paper=args.paper)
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
                  f"jssa-demo:   replay the human motion headless:  {app.replay_command(result.toml)}", flush=True)
        st = app.loop.stats() if hasattr(app, "loop") else None
        if st is not None:
            print(f"jssa-demo: {st.ticks} ticks, {st.overruns} overruns, {st.missed} missed deadlines", flush=True)
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
