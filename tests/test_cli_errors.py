"""Every command-line mistake ends in one line naming the option or the path, exit status 2 and no
traceback, before any work (issue 13); a closed standard output ends a command quietly.

Each case is a real process (`python -m jssa.cli` / `python -m app.main`, as the console scripts
run them). Parse errors exit before anything is computed; the rest use the smallest inputs."""

from __future__ import annotations

import os
import socket
import subprocess
import sys

import pytest

from conftest import REPO, SHORT_SCENARIO

ENV = {**os.environ, "PYTHONPATH": str(REPO)}


def _run(module: str, args: list[str], cwd, stdout=subprocess.PIPE) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", module, *args], cwd=cwd, env=ENV, stdout=stdout,
                          stderr=subprocess.PIPE, text=True, timeout=120)


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    """Inputs for the cases: a short scenario, a scenario with the person inside the base, a file
    where a directory should be, a malformed URDF, a TOML file that is not a capsule list."""
    d = tmp_path_factory.mktemp("cli_errors")
    (d / "short.toml").write_text(SHORT_SCENARIO.replace("duration = 1.2", "duration = 0.2"))
    (d / "inside.toml").write_text(SHORT_SCENARIO.replace("[1.0, 0.75, 0.0, 3.1416]", "[1.0, 0.1, 0.0, 3.1416]"))
    (d / "plain").write_text("a file, not a directory\n")
    (d / "bad.urdf").write_text("<robot name='x'><link")
    (d / "caps.toml").write_text("nothing = 1\n")
    return d


# (argv with {d} for the directory of `files`, what the error line must name)
JSSA_CASES = [
    # no or unknown command, missing positional, not a number
    ([], "command"),
    (["frobnicate"], "frobnicate"),
    (["run"], "scenario"),
    (["bench", "--steps", "many"], "--steps"),
    # run: paths (checked before the run: nothing on stdout), files, values
    (["run", "{d}/short.toml", "--json", "{d}/plain/m.json"], "--json"),
    (["run", "{d}/short.toml", "--json", "{d}"], "--json"),
    (["run", "{d}/short.toml", "--record", "{d}/plain/r.rrd"], "--record"),
    (["run", "{d}/missing.toml"], "{d}/missing.toml"),
    (["run", "{d}/short.toml", "--robot", "{d}/missing.urdf"], "--robot"),
    (["run", "{d}/short.toml", "--robot", "{d}/bad.urdf"], "{d}/bad.urdf"),
    (["run", "{d}/short.toml", "--robot", "{d}/bad.urdf", "--capsules", "{d}/missing.toml"], "--capsules"),
    (["run", "{d}/short.toml", "--robot", "{d}/bad.urdf", "--limits", "{d}"], "--limits"),
    (["run", "{d}/short.toml", "--capsules", "{d}/caps.toml"], "--capsules"),
    (["run", "{d}/short.toml", "--human-velocity-clip", "0"], "--human-velocity-clip"),
    (["run", "{d}/short.toml", "--human-velocity-clip", "nan"], "--human-velocity-clip"),
    (["run", "{d}/short.toml", "--lambda1", "nan"], "lambda1"),
    (["run", "{d}/short.toml", "--lambda1", "-3"], "lambda1"),
    (["run", "{d}/short.toml", "--lambda2", "-1"], "lambda2"),
    (["run", "{d}/short.toml", "--dmin", "-0.1"], "d_min"),
    (["run", "{d}/short.toml", "--eta", "nan"], "eta"),
    (["run", "{d}/short.toml", "--kappa", "-1"], "kappa"),
    (["run", "{d}/inside.toml"], "human.path"),
    # sweep
    (["sweep", "{d}/short.toml", "--workers", "0"], "--workers"),
    (["sweep", "{d}/short.toml", "--dmin", "nan"], "--dmin"),
    (["sweep", "{d}/short.toml", "--lambda1", "-1"], "lambda1"),
    (["sweep", "{d}/short.toml", "--json", "{d}/plain/t.json"], "--json"),
    (["sweep", "{d}/short.toml", "--markdown", "{d}/plain/t.md"], "--markdown"),
    (["sweep", "{d}/missing.toml"], "{d}/missing.toml"),
    # compare
    (["compare", "{d}/short.toml", "--workers", "-1"], "--workers"),
    (["compare", "{d}/short.toml", "--png", "{d}/plain"], "--png"),
    (["compare", "{d}/short.toml", "--dmin", "-1"], "d_min"),
    (["compare", "{d}/short.toml", "--lambda1", "nan"], "lambda1"),
    (["compare", "{d}/short.toml", "--markdown", "{d}/plain/c.md"], "--markdown"),
    # bench
    (["bench", "--steps", "0"], "--steps"),
    (["bench", "--steps", "-5"], "--steps"),
    (["bench", "--tau", "0"], "--tau"),
    (["bench", "--tau", "nan"], "--tau"),
    (["bench", "--json", "{d}/plain/b.json"], "--json"),
    (["bench", "--cases", "guard", "fastest"], "--cases"),
    # campaign
    (["campaign", "--episodes", "0"], "--episodes"),
    (["campaign", "--workers", "0"], "--workers"),
    (["campaign", "--seed", "-1"], "--seed"),
    (["campaign", "--vmax", "0"], "--vmax"),
    (["campaign", "--vmax", "nan"], "--vmax"),
    (["campaign", "--dmin", "-1"], "--dmin"),
    (["campaign", "--out", "{d}/plain"], "--out"),
    (["campaign", "--json", "{d}/plain/c.json"], "--json"),
    # verify-index
    (["verify-index", "--samples", "0"], "--samples"),
    (["verify-index", "--seed", "-2"], "--seed"),
    (["verify-index", "--speed-fraction", "1.5"], "--speed-fraction"),
    (["verify-index", "--acc-fraction", "nan"], "--acc-fraction"),
    (["verify-index", "--human-speed", "-1"], "--human-speed"),
    (["verify-index", "--d-max", "0"], "--d-max"),
    (["verify-index", "--d-max", "0.01"], "--d-max"),
    (["verify-index", "--dmin", "-1"], "--dmin"),
    (["verify-index", "--lambda2", "nan"], "lambda"),
    (["verify-index", "--grid-lambda1", "inf"], "--grid-lambda1"),
    (["verify-index", "--json", "{d}/plain/v.json"], "--json"),
    # report
    (["report", "--samples", "0"], "--samples"),
    (["report", "--workers", "0"], "--workers"),
    (["report", "--out", "{d}/plain"], "--out"),
    # invariance
    (["invariance", "--episodes", "0"], "--episodes"),
    (["invariance", "--vmax", "nan"], "--vmax"),
    (["invariance", "--horizon", "0"], "--horizon"),
    (["invariance", "--per-episode", "-1"], "--per-episode"),
    (["invariance", "--workers", "0"], "--workers"),
    (["invariance", "--json", "{d}/plain/i.json"], "--json"),
]


def _one_line(r: subprocess.CompletedProcess, prog: str, *names: str) -> str:
    assert "Traceback" not in r.stderr, r.stderr
    assert r.returncode == 2, (r.returncode, r.stderr)
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1, r.stderr
    assert lines[0].startswith(f"{prog}: error: "), lines[0]
    for name in names:
        assert name in lines[0], (name, lines[0])
    return lines[0]


@pytest.mark.parametrize("argv, names", JSSA_CASES, ids=[" ".join(a).replace("{d}/", "") or "(none)" for a, _ in JSSA_CASES])
def test_a_bad_jssa_command_line_is_one_line_and_exit_2_before_any_work(files, argv, names):
    argv = [a.format(d=files) for a in argv]
    r = _run("jssa.cli", argv, cwd=files)
    _one_line(r, "jssa", names.format(d=files))
    assert r.stdout == ""  # refused before anything ran (no table, no progress)


def test_a_person_inside_the_base_is_refused_with_the_time_and_the_depth(files):
    r = _run("jssa.cli", ["run", str(files / "inside.toml")], cwd=files)
    line = _one_line(r, "jssa", str(files / "inside.toml"), "human.path", "core_body", "inside the robot's base")
    assert "from t = " in line and "m deep" in line


@pytest.mark.parametrize("argv", [["--help"], ["run", "{d}/short.toml"], ["run", "{d}/short.toml", "--json", "-"]],
                         ids=["help", "run", "run-json-stdout"])
def test_a_closed_stdout_ends_the_command_quietly(files, argv):
    """`jssa ... | head`: the reader is gone before the first line; no traceback, nothing on
    stderr, and 141 (128 + SIGPIPE, what `cat` gives the shell) once output was lost."""
    read, write = os.pipe()
    os.close(read)
    try:
        r = _run("jssa.cli", [a.format(d=files) for a in argv], cwd=files, stdout=write)
    finally:
        os.close(write)
    assert r.stderr == "", r.stderr
    assert r.returncode in ((0, 141) if argv == ["--help"] else (141,))


# ---- jssa-demo: what it checks before it serves ------------------------------------------------
DEMO_CASES = [
    (["--port", "0"], "--port"),
    (["--port", "nan"], "--port"),
    (["--rerun-port", "70000"], "--rerun-port"),
    (["--rerun-grpc-port", "-1"], "--rerun-grpc-port"),
    (["--port", "9000", "--rerun-port", "9000"], "--rerun-port"),
    (["--recordings", "{d}/plain"], "--recordings"),
    (["--recordings", "{d}/plain/sub", "--record"], "--recordings"),
    (["--robot", "{d}/missing.urdf"], "--robot"),
    (["--capsules", "{d}/caps.toml"], "--capsules"),
    (["--algo", "mpc"], "--algo"),
]


@pytest.mark.parametrize("argv, names", DEMO_CASES, ids=[" ".join(a).replace("{d}/", "") for a, _ in DEMO_CASES])
def test_a_bad_demo_command_line_is_one_line_and_exit_2_before_it_serves(files, argv, names):
    r = _run("app.main", [a.format(d=files) for a in argv], cwd=files)
    _one_line(r, "jssa-demo", names)
    assert "open http" not in r.stdout


def test_a_taken_demo_port_names_its_flag(files):
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = busy.getsockname()[1]
        r = _run("app.main", ["--port", str(port), "--no-rerun", "--recordings", str(files / "rec")], cwd=files)
    line = _one_line(r, "jssa-demo", "--port", str(port))
    assert "not available" in line and "open http" not in r.stdout
