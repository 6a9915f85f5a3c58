"""The progress bars of the long commands (jssa.progress, tqdm): drawn on standard error when it
is a terminal, nothing extra without one, and standard output the same byte for byte either way."""

from __future__ import annotations

import fcntl
import io
import os
import pty
import struct
import subprocess
import sys
import termios
import time

import numpy as np
import pytest

from conftest import REPO, SHORT_SCENARIO
from jssa.cli import main
from jssa.progress import counting, progress_bar

BAR = "%|"  # tqdm's bar: "sweep: 100%|#####| 1/1 [00:01<00:00, 1.00s/run]"


class Terminal(io.StringIO):
    """A standard error that says it is a terminal."""

    def isatty(self) -> bool:
        return True


@pytest.fixture
def short(tmp_path):
    p = tmp_path / "short.toml"
    p.write_text(SHORT_SCENARIO)
    return p


def run_on(argv: list[str], stderr_tty: bool, timeout: float = 120.0) -> tuple[int, bytes, bytes]:
    """`python -m jssa.cli ARGV` of this tree, its standard error a pseudo-terminal (80 x 24) or a
    pipe; standard output always a pipe. Returns (status, stdout, stderr)."""
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")])}
    env.pop("COLUMNS", None)
    cmd = [sys.executable, "-m", "jssa.cli", *argv]
    if not stderr_tty:
        r = subprocess.run(cmd, capture_output=True, env=env, cwd=REPO, timeout=timeout, stdin=subprocess.DEVNULL,
                           check=False)
        return r.returncode, r.stdout, r.stderr
    master, slave = pty.openpty()
    fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", 24, 80, 0, 0))
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=slave, stdin=subprocess.DEVNULL, env=env, cwd=REPO)
    os.close(slave)
    err = bytearray()
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:  # read as it comes (a full pty would block the child)
        try:
            chunk = os.read(master, 4096)
        except OSError:  # EIO: the child closed the terminal
            break
        if not chunk:
            break
        err += chunk
    os.close(master)
    out = proc.stdout.read()
    proc.stdout.close()
    return proc.wait(timeout=max(1.0, deadline - time.monotonic())), out, bytes(err)


def test_a_sweep_on_a_terminal_draws_a_bar_and_without_one_prints_nothing_else(short, tmp_path):
    argv = ["sweep", str(short), "--lambda1", "6", "--lambda2", "6", "--workers", "1"]
    code, out_tty, err_tty = run_on(argv, stderr_tty=True)
    assert code == 0, err_tty.decode(errors="replace")
    text = err_tty.decode()
    assert "sweep" in text and BAR in text and "1/1" in text, text
    code, out_pipe, err_pipe = run_on(argv, stderr_tty=False)
    assert code == 0, err_pipe.decode(errors="replace")
    assert err_pipe == b""                    # no bar, nothing else
    assert out_tty == out_pipe                # the table, byte for byte
    assert out_pipe.startswith(b"Each cell:") and b"\r" not in out_pipe


# ---- in process: each command's bar, with a standard error that says it is a terminal --------------
def run_main(argv, capsys, tty: bool) -> tuple[str, str]:
    """cli.main(argv) with a standard error that is a terminal or not: (stdout, stderr)."""
    capsys.readouterr()
    err, kept = Terminal() if tty else io.StringIO(), sys.stderr
    sys.stderr = err
    try:
        assert main(argv) == 0
    finally:
        sys.stderr = kept
    return capsys.readouterr().out, err.getvalue()


def test_verify_index_and_its_grid_draw_their_bars_and_print_the_same(capsys):
    argv = ["verify-index", "--samples", "8", "--grid", "--grid-lambda1", "3", "6", "--grid-lambda2", "1"]
    out_tty, err_tty = run_main(argv, capsys, tty=True)
    assert "verify-index" in err_tty and "8/8" in err_tty and "state" in err_tty
    assert "feasibility grid" in err_tty and "2/2" in err_tty and BAR in err_tty
    out, err = run_main(argv, capsys, tty=False)
    assert err == "" and out == out_tty


def test_bench_draws_one_bar_of_every_runs_ticks(monkeypatch, capsys, short):
    import jssa.bench

    monkeypatch.setattr(jssa.bench, "SCENARIOS", (str(short),))  # 150 ticks a run, each backend
    argv = ["bench", "--steps", "1", "--cases", "ssa"]
    out_tty, err_tty = run_main(argv, capsys, tty=True)
    assert "bench" in err_tty and "300/300" in err_tty and "tick" in err_tty and "ssa" in err_tty
    out, err = run_main(argv, capsys, tty=False)
    assert err == ""
    for text in (out, out_tty):  # (the times differ from run to run: the same lines, no bar)
        assert text.startswith("tau = 8 ms") and "\r" not in text and BAR not in text
    assert [line.split()[:2] for line in out.splitlines()] == [line.split()[:2] for line in out_tty.splitlines()]


def test_campaign_draws_a_bar_of_its_runs(capsys, tmp_path):
    argv = ["campaign", "--episodes", "1", "--algos", "none", "--workers", "1", "--out", str(tmp_path / "c")]
    out_tty, err_tty = run_main(argv, capsys, tty=True)
    assert "campaign" in err_tty and "1/1" in err_tty and BAR in err_tty
    out, err = run_main(argv, capsys, tty=False)
    assert err == ""
    timed = "compute per episode"  # (the one line that differs from run to run)
    assert [x for x in out.splitlines() if timed not in x] == [x for x in out_tty.splitlines() if timed not in x]
    assert sum(timed in x for x in out.splitlines()) == 1


def test_the_report_counts_every_part_on_one_bar(monkeypatch, tmp_path):
    """make_report's one bar reaches its total: each run of the sweeps, comparisons and figures,
    each pair of the grid, the defaults' check and the certified line (the parts stubbed)."""
    from jssa import report

    def runs(n):
        def run(*args, progress, **kw):
            with counting(progress, n, "inner") as bar:
                bar.update(n)
            return []
        return run

    def grid(robot, l1s, l2s, samples, seed, progress):
        with counting(progress, len(l1s) * len(l2s), "inner") as bar:
            bar.update(len(l1s) * len(l2s))
        return np.zeros((len(l1s), len(l2s)))

    monkeypatch.setattr(report, "sweep", runs(4))                 # lambdas (6, 8): 2 x 2 cells
    monkeypatch.setattr(report, "compare", lambda s, algos, **kw: runs(len(algos))(progress=kw["progress"]))
    monkeypatch.setattr(report, "profile_figure", lambda *a, **kw: tmp_path / "figures" / "f.png")
    monkeypatch.setattr(report, "feasibility_grid", grid)
    monkeypatch.setattr(report, "verify_index", lambda *a, **kw: {})
    monkeypatch.setattr(report, "certified_line", dict)
    monkeypatch.setattr(report, "write_results", lambda out, results: True)
    err = Terminal()
    monkeypatch.setattr(sys, "stderr", err)
    report.make_report(tmp_path, lambdas=(6.0, 8.0), grid=((3.0, 6.0), (1.0, 6.0)))
    parts = 2 * 4 + 3 + 2 + 3 + 4 + 2
    assert "report" in err.getvalue() and f"{parts}/{parts}" in err.getvalue() and "inner" not in err.getvalue()


def test_a_bar_is_drawn_on_a_terminal_only_unless_forced():
    assert progress_bar(3, "x", stream=Terminal()).disable is False
    assert progress_bar(3, "x", stream=io.StringIO()).disable is True
    assert progress_bar(3, "x", True, stream=io.StringIO()).disable is False
    assert progress_bar(3, "x", False, stream=Terminal()).disable is True
    quiet = io.StringIO()
    with progress_bar(3, "x", stream=quiet) as bar:
        bar.update(3)
    assert quiet.getvalue() == ""
    open_bar = progress_bar(5, "outer", True, stream=io.StringIO())
    with counting(open_bar, 2, "inner") as inner:  # a caller's bar: counted on, left open
        inner.update(2)
    assert inner is open_bar and open_bar.n == 2 and not open_bar.disable
    open_bar.close()


def test_a_bar_starts_no_thread():
    import threading

    before = threading.active_count()
    with progress_bar(3, "x", True, stream=Terminal()) as bar:
        bar.update(3)
        assert threading.active_count() == before
