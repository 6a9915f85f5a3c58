"""`jssa-demo`: the interactive browser demo.

    jssa-demo [--host 127.0.0.1] [--port 8080] [--rerun-port 9090] [--rerun-grpc-port 9876]
              [--no-rerun] [--scenario FILE] [--record] [--recordings DIR] [--algo jssa|ssa|ssm|cbf|none]
              [--constraints single|all] [--paper] [--robot PATH.urdf [--capsules FILE] [--limits FILE]]
              [--human-udp PORT [--human-timeout S]] [--stream-motion HOST:PORT [--stream-lookahead N]]

Open the printed address, drag the human toward the robot and watch the arm keep its distance;
the rerun web viewer plots the distance, velocity, critical links and activity live. `--robot`
runs another serial arm, loaded as `jssa run --robot` loads it. `--human-udp PORT` takes the people
from a pose tracker instead: HumanFrame datagrams (jssa.human_frame) on that UDP port of --host.
`--stream-motion HOST:PORT` drives the arm of a FANUC Stream Motion controller (or
`jssa-fanuc-sim`): the control loop runs on its clock, the scene shows the joints it reports
(app.stream_link).
Ctrl-C or SIGTERM stops it within a second: the arm is brought to rest, an open recording is
flushed and closed. A mistake on the command line (a bad port number, a taken port, a bad
--recordings directory, a missing --robot file) is one line naming the option and exit status 2,
before anything serves.
"""

from __future__ import annotations

import argparse
import os
import signal
import socket
import sys
import threading
import tomllib
from pathlib import Path

from jssa.multi import CONSTRAINTS
from jssa.scenario import ALGORITHMS

EXIT_USAGE = 2
EXIT_BROKEN_PIPE = 141  # standard output went away (`jssa-demo | head`): stopped quietly, as `jssa` does


class _Parser(argparse.ArgumentParser):
    """argparse with its errors on one line, as `jssa`'s."""

    def error(self, message: str):
        self.exit(EXIT_USAGE, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def _port_number(text: str) -> int:
    """argparse type: a TCP port 1..65535."""
    try:
        v = int(text)
    except ValueError:
        v = 0
    if not 1 <= v <= 65535:
        raise argparse.ArgumentTypeError(f"must be a port number 1..65535, got {text!r}")
    return v


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="jssa-demo", description=(
        "Interactive JSSA demo: a FANUC LR Mate 200iD/7L in the browser (viser), a draggable human, "
        "the jerk-based safe set algorithm in a 125 Hz control thread, live rerun plots and recordings."))
    p.add_argument("--host", default="127.0.0.1",
                   help="interface to serve on (default 127.0.0.1; another one lets anyone who can reach it steer the robot)")
    p.add_argument("--port", type=_port_number, default=8080, help="port of the demo page (default 8080)")
    p.add_argument("--rerun-port", type=_port_number, default=9090, help="port of the rerun web viewer (default 9090)")
    p.add_argument("--rerun-grpc-port", type=_port_number, default=9876,
                   help="port of the live rerun stream the viewer reads (default 9876)")
    p.add_argument("--no-rerun", action="store_true", help="no live rerun stream (recordings still work)")
    p.add_argument("--scenario", metavar="FILE", default=None,
                   help="start from a scenario (.toml file or shipped name): its cell, task and the human's path")
    p.add_argument("--record", action="store_true", help="start a recording at once")
    p.add_argument("--recordings", metavar="DIR", default=None,
                   help="where recordings go (default ./recordings); checked at start with --record or when given")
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
    p.add_argument("--human-udp", type=int, default=None, metavar="PORT",
                   help="people from a pose tracker: HumanFrame JSON datagrams on this UDP port of --host "
                        "(0: any free one, printed; id 1 and 2 are person 1 and 2; their gizmos are hidden)")
    p.add_argument("--human-timeout", type=float, default=0.2, metavar="S",
                   help="with --human-udp: no frame placing a person for S seconds is lost tracking, the arm "
                        "stops (default 0.2)")
    p.add_argument("--stream-motion", metavar="HOST:PORT", default=None,
                   help="drive the arm of a FANUC Stream Motion controller (or jssa-fanuc-sim) at HOST:PORT: the "
                        "control loop runs on its clock (each status a tick), the scene shows the joints it reports; "
                        "the stop packet at the end")
    p.add_argument("--backend", choices=("compiled", "reference"), default="compiled",
                   help="the safety path of every filter: compiled (numba kernels, default) or the Python reference "
                        "(the same commands)")
    p.add_argument("--loop", choices=("process", "thread"), default="process",
                   help="the 125 Hz control loop in a process of its own (default: out of the web server's "
                        "interpreter lock) or a thread of the server's")
    p.add_argument("--stream-lookahead", type=int, default=2, metavar="N",
                   help="with --stream-motion: ticks computed ahead of the controller's last status (default 2; "
                        "a tracker's pose reaches the arm up to N cycles later)")
    return p


def check_stream_motion(args) -> None:
    """--stream-motion HOST:PORT: a port number and a host that resolves (ValueError)."""
    if args.stream_motion is None:
        return
    import socket

    from jssa.stream_motion import parse_address

    try:
        host, port = parse_address(args.stream_motion)
    except ValueError as e:
        raise ValueError(f"--stream-motion {e}") from None
    try:
        socket.getaddrinfo(host, port, socket.AF_INET, socket.SOCK_DGRAM)
    except (socket.gaierror, UnicodeError) as e:
        raise ValueError(f"--stream-motion {args.stream_motion}: cannot resolve {host!r} ({e})") from None
    if not 0 <= args.stream_lookahead <= 10:
        raise ValueError(f"--stream-lookahead must be 0..10 ticks, got {args.stream_lookahead}")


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
    from jssa.robot import native_stderr
    from jssa.scenario import ScenarioError

    from .world import RobotSpec

    with native_stderr() as native:
        try:
            RobotSpec(args.robot, args.capsules, args.limits).load()
            return
        except ScenarioError as e:
            error = str(e)
    reasons = [line.split("Error:", 1)[1].strip() for line in native[0].splitlines() if "Error:" in line]
    raise ValueError(error + (f" ({'; '.join(reasons)})" if reasons else ""))


def check_recordings(args) -> None:
    """--recordings DIR (or ./recordings with --record) must be a directory the demo can write
    into, or one it can create: ValueError naming the flag otherwise, before anything serves."""
    if args.recordings is None and not args.record:
        return  # the default, not asked for yet: a Start in the page reports a problem there
    path = Path(args.recordings or "recordings")
    flag = f"--recordings {path}" if args.recordings is not None else f"--record (into {path})"
    probe = path
    while not probe.exists() and probe != probe.parent:
        probe = probe.parent
    if not probe.is_dir():
        raise ValueError(f"{flag}: {probe} is not a directory")
    if not os.access(probe, os.W_OK | os.X_OK):
        raise ValueError(f"{flag}: {probe} is not writable")


PORT_FLAGS = (("--port", "port", "the demo page"), ("--rerun-grpc-port", "rerun_grpc_port", "the live rerun stream"),
              ("--rerun-port", "rerun_port", "the rerun web viewer"))


def check_ports(args) -> None:
    """Each port the demo will serve on can be bound now; ValueError naming the flag otherwise.
    (The rerun web viewer binds on all interfaces, rerun-sdk's choice.)"""
    for flag, attr, what in PORT_FLAGS if not args.no_rerun else PORT_FLAGS[:1]:
        port = getattr(args, attr)
        host = "0.0.0.0" if attr == "rerun_port" else args.host
        try:
            with socket.socket(socket.AF_INET6 if ":" in host else socket.AF_INET, socket.SOCK_STREAM) as s:
                s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
                s.bind((host, port))
        except OSError as e:
            raise ValueError(f"{flag}: port {port} of {what} on {host} is not available ({e.strerror or e}); "
                             f"free it or choose another with {flag} N") from None


def _flag_of(message: str) -> str:
    """The option that sets the port a PortTaken message of the server names."""
    for flag, key in (("--rerun-grpc-port", "rerun gRPC"), ("--rerun-port", "rerun web viewer"), ("--port", "viser")):
        if key in message:
            return flag
    return "--port, --rerun-port or --rerun-grpc-port"


def _say(text: str) -> bool:
    """Print a line of the demo's own; False once standard output has gone away."""
    try:
        print(text, flush=True)
        return True
    except BrokenPipeError:
        try:
            devnull = os.open(os.devnull, os.O_WRONLY)
            os.dup2(devnull, sys.stdout.fileno())
            os.close(devnull)
        except (OSError, ValueError, AttributeError):
            pass
        return False


def _deg(q) -> str:
    import math

    return " ".join(f"{math.degrees(v):.1f}" for v in q)


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    # the control thread must get the GIL back soon after its sleep: switch threads every 0.5 ms
    sys.setswitchinterval(0.0005)

    from jssa.safety import InvalidParameter
    from jssa.scenario import ScenarioError

    try:  # the command line's own mistakes first, before the server's imports (a second or more)
        if args.human_udp is not None and not 0 <= args.human_udp <= 65535:  # (0: any free port, printed)
            raise ValueError(f"--human-udp must be a port number 0..65535, got {args.human_udp}")
        if not (args.human_timeout > 0 and args.human_timeout < 60):  # (NaN fails too)
            raise ValueError(f"--human-timeout must be a time in (0, 60) s, got {args.human_timeout}")
        if not args.no_rerun and len({args.port, args.rerun_port, args.rerun_grpc_port}) < 3:
            raise ValueError("--port, --rerun-port and --rerun-grpc-port must be three different ports")
        check_recordings(args)
        check_robot(args)
        check_stream_motion(args)
    except ValueError as e:
        print(f"jssa-demo: error: {e}", file=sys.stderr)
        return EXIT_USAGE

    from jssa.stream_client import StreamLinkError

    from .server import DemoApp, DemoConfig, is_loopback
    from .streaming import PortTaken

    if not is_loopback(args.host):
        print(f"jssa-demo: WARNING: serving on {args.host}: anyone who can reach port {args.port} there can "
              "steer the robot and the human. Use the default --host 127.0.0.1 to keep it on this machine.",
              file=sys.stderr)
    try:
        check_ports(args)
    except ValueError as e:
        print(f"jssa-demo: error: {e}", file=sys.stderr)
        return EXIT_USAGE

    config = DemoConfig(host=args.host, port=args.port, rerun_port=args.rerun_port,
                        rerun_grpc_port=args.rerun_grpc_port, rerun=not args.no_rerun, scenario=args.scenario,
                        record=args.record, recordings_dir=Path(args.recordings or "recordings"), algorithm=args.algo,
                        robot=args.robot, capsules=args.capsules, limits=args.limits,
                        constraints=args.constraints, paper=args.paper, human_udp=args.human_udp,
                        human_timeout=args.human_timeout, stream_motion=args.stream_motion,
                        stream_lookahead=args.stream_lookahead, backend=args.backend,
                        loop=args.loop)
    stop = threading.Event()

    def on_signal(signum, frame):
        stop.set()

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)

    app = DemoApp(config)
    try:
        app.start()
    except PortTaken as e:  # taken since check_ports looked (another program was quicker)
        print(f"jssa-demo: error: {e} ({_flag_of(str(e))})", file=sys.stderr)
        app.shutdown()
        return EXIT_USAGE
    except (ScenarioError, InvalidParameter) as e:
        print(f"jssa-demo: error: {e}", file=sys.stderr)
        app.shutdown()
        return EXIT_USAGE
    except StreamLinkError as e:
        print(f"jssa-demo: error: --stream-motion {args.stream_motion}: {e}", file=sys.stderr)
        app.shutdown()
        return EXIT_USAGE
    except OSError as e:
        print(f"jssa-demo: error: cannot serve on {args.host}: {e}", file=sys.stderr)
        app.shutdown()
        return EXIT_USAGE

    lines = [f"jssa-demo: open {app.url}  (the demo page)"]
    if app.receiver is not None:
        lines.append(f"jssa-demo: people from HumanFrames on UDP {args.host}:{app.receiver.port} "
                     f"(lost tracking after {args.human_timeout:g} s without a frame)")
    if args.stream_motion is not None:
        lines.append(f"jssa-demo: the arm of the Stream Motion controller at {args.stream_motion}: the control loop "
                     f"runs on its clock (first status: joints {_deg(app.loop.q0)} deg)")
    if app.in_process:
        lines.append(f"jssa-demo: the control loop runs in a process of its own (pid {app.loop.process.pid}; "
                     "--loop thread runs it in this one)")
    if app.viewer_url:
        lines.append(f"jssa-demo: rerun web viewer: {app.viewer_url}")
        lines.append(f"jssa-demo:   (rerun-sdk serves the viewer's static page on all interfaces; the data "
                     f"stream is on {args.host}:{args.rerun_grpc_port} only)")
    lines.append("jssa-demo: Ctrl-C to stop")
    heard = _say("\n".join(lines))
    if not heard:  # nobody reads what it prints (`jssa-demo | head -1`): stop as Ctrl-C does
        stop.set()

    said_ended = False
    try:
        while not stop.wait(0.1):
            if args.stream_motion is not None and not said_ended and not app.loop.alive:
                said_ended = True  # (the page stays up and says so too)
                print(f"jssa-demo: the Stream Motion session ended: {app.loop.state}; "
                      f"{app.loop.link_text()}", flush=True)
    finally:
        _say("jssa-demo: stopping: bringing the arm to rest ...")
        result = app.shutdown()
        if result is not None:
            _say(f"jssa-demo: recording saved: {result.rrd} ({result.ticks} ticks, {result.duration_s:.1f} s)\n"
                 f"jssa-demo:   open it with:  rerun {result.rrd}\n"
                 f"jssa-demo:   replay the human motion headless:  {app.replay_command(result.toml)}")
            if result.mcap is not None:
                _say(f"jssa-demo:   the HumanFrames received:  {result.mcap} "
                     f"(replay them: jssa run {result.toml} --humans {result.mcap})")
        st = app.loop.stats() if hasattr(app, "loop") else None
        if st is not None and args.stream_motion is not None:
            _say(f"jssa-demo: {st.ticks} ticks; stream motion {app.loop.link_text()}")
        elif st is not None:
            _say(f"jssa-demo: {st.ticks} ticks, {st.overruns} overruns, {st.missed} missed deadlines")
    return 0 if heard else EXIT_BROKEN_PIPE


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
