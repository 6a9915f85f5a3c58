"""jssa.bench: the step's figures case by case, the compiled step beside its reference in one
run, the native floor measured inside the step, and the planning ticks apart."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

import jssa.bench
from conftest import SHORT_SCENARIO
from jssa.bench import CASES, NativeClock, bench, case_scenario, format_bench
from jssa.robot import RobotModel


def test_bench_reports_the_planning_ticks_apart_from_the_others():
    result = bench(min_steps=1, cases=("ssa",))
    r = result["cases"]["ssa"]
    assert r["planning_ticks"] >= 10 and 0 < r["planning_share"] < 0.2
    assert r["planning_tick_us"]["n"] == r["planning_ticks"] == r["planning_us"]["n"]
    assert r["planning_tick_us"]["n"] + r["other_tick_us"]["n"] == r["tick_us"]["n"]
    # the planning is part of its tick
    assert 0 < r["planning_median_us"] < r["planning_tick_median_us"]
    assert r["planning_tick_p99_us"] >= r["planning_tick_median_us"]
    text = format_bench(result)
    assert "planning tick" in text and "- its planning" in text and "a quarter of tau, 2000" in text


@pytest.fixture
def short(tmp_path, monkeypatch):
    p = tmp_path / "short.toml"
    p.write_text(SHORT_SCENARIO + '\n[[obstacles]]\ntype = "box"\ncenter = [0.55, 0.0, 0.45]\nsize = [0.4, 1.2, 0.9]\n')
    monkeypatch.setattr(jssa.bench, "SCENARIOS", (str(p),))  # 150 ticks a run
    return p


def test_every_case_times_both_backends_on_the_same_ticks_with_the_floor_inside_the_step(short):
    result = bench(min_steps=1)
    assert list(result["cases"]) == [c.name for c in CASES]
    for name, r in result["cases"].items():
        ref = r["reference"]
        assert r["tick_us"]["n"] == ref["tick_us"]["n"] == 150, name
        for figures in (r, ref):
            # the native calls are part of the safety step, which is part of the tick
            assert 0 < figures["native_floor_us"]["median"] < figures["safety_step_us"]["median"], name
            assert figures["step_over_floor"] > 1 and figures["safety_step_median_us"] < figures["tick_us"]["median"]
        assert r["speedup_vs_reference"] == pytest.approx(ref["safety_step_median_us"] / r["safety_step_median_us"])
        for key in ("safety_step_median_us", "safety_step_p99_us", "reference_safety_step_median_us",
                    "speedup_vs_reference", "native_floor_median_us", "step_over_floor", "whole_tick_p99_us"):
            assert np.isfinite(r[key]), (name, key)
    text = format_bench(result)
    for c in CASES:
        assert f"{c.name}: {c.what}" in text


def test_the_cases_scenarios_have_the_people_and_fixtures_they_name(short):
    by = {c.name: c for c in CASES}
    two, bare = case_scenario(str(short), by["guard-2p"]), case_scenario(str(short), by["guard-no-table"])
    assert two.people == 2 and len(two.obstacles) == 1 and bare.people == 1 and bare.obstacles == []
    a, b = two.human_poses(0.6)
    assert abs(a.y - b.y) > 0.4 or abs(a.x - b.x) > 0.4  # (not one person twice)


def test_native_clock_times_the_library_calls_and_puts_them_back():
    robot = RobotModel()
    original = pin.framesForwardKinematics
    with NativeClock() as clock:
        assert pin.framesForwardKinematics is not original
        for _ in range(50):
            robot.forward(robot.home)
        assert clock.total > 0
        seen = clock.total
        np.linalg.norm(np.ones(3))  # (numpy is not a native library call of the step: not counted)
        assert clock.total == seen
    assert pin.framesForwardKinematics is original


def test_warm_up_loads_every_kernel_python_calls_so_neither_bench_nor_a_first_violation_compiles():
    """A kernel compiled while the native clock is installed sees its timing wrappers as callees
    and fails to type (and, in the demo, a first compile stalls the control loop for seconds):
    `jssa.compiled.warm_up` (which `bench` runs first, and `make install`) must reach every
    kernel that Python calls: each kernel of the four compiled modules that no other kernel calls
    (the who-moved test below d_min among them), and the ones that both do. Checked in a fresh
    process, where the kernels that warm_up did not reach have no signature."""
    import subprocess
    import sys

    code = ("from numba.core.registry import CPUDispatcher\n"
            "from jssa import compiled, compiled_plan, compiled_qp, compiled_step\n"
            "compiled.warm_up()\n"
            "mods = (compiled, compiled_plan, compiled_qp, compiled_step)\n"
            "kernels = {(m.__name__, n): v for m in mods for n, v in vars(m).items()\n"
            "           if isinstance(v, CPUDispatcher) and v.py_func.__module__ == m.__name__}\n"
            "called = set().union(*(v.py_func.__code__.co_names for v in kernels.values()))\n"
            "both = {'_critical_row', '_admissible_jerk', '_guard_rows', '_brake_clearance'}\n"
            "print(' '.join(f'{m}.{n}' for (m, n), v in kernels.items()\n"
            "               if (n not in called or n in both) and not v.signatures))\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.strip() == "", f"warm_up did not load: {out.stdout.strip()}"
