"""jssa.compiled: the compiled safety path (the guard's, and the critical point's row, U and
pairs of every other filter) gives what the Python reference gives, piece by piece on random
states and tick by tick on whole runs."""

from __future__ import annotations

import numpy as np
import pytest

from jssa import compiled
from jssa.baselines import CBFFilter
from jssa.campaign import CampaignConfig, episode
from jssa.controller import Controller, ControllerConfig
from jssa.geometry import DistanceModel, Obstacle
from jssa.guard import GUARD_INDEX, GuardFilter, GuardParams, receiving_hand_id
from jssa.human import HumanPose, human_capsules
from jssa.jpc import JerkPlanner, PlanningError
from jssa.multi import MultiJSSAFilter
from jssa.robot import RobotModel
from jssa.safety import IndexParams, InvalidParameter, JSSAFilter, admissible_jerk
from jssa.scenario import load_scenario
from jssa.shield import BrakingShield
from jssa.simulation import controller_for, run_scenario

from conftest import SCENARIOS

TABLE = Obstacle("box", center=np.array([0.55, 0.0, 0.45]), size=np.array([0.4, 1.2, 0.9]))


@pytest.fixture(scope="module")
def chain(robot):
    return compiled.SerialChain.from_robot(robot)


def _state(robot, rng, spread=0.8):
    return robot.home + rng.uniform(-spread, spread, 6), rng.uniform(-1.5, 1.5, 6), rng.uniform(-4, 4, 6)


def _person(rng):
    pose = HumanPose(rng.uniform(0.45, 1.0), rng.uniform(-0.5, 0.5), rng.uniform(-np.pi, np.pi),
                     right_hand=rng.uniform([0.3, -0.4, 0.8], [0.7, 0.4, 1.4]) if rng.random() < 0.5 else None)
    return pose


def test_the_chain_s_point_kinematics_are_pinocchio_s(robot, chain, rng):
    caps = np.arange(len(robot.capsules))
    for _ in range(30):
        q, dq, ddq = _state(robot, rng, 2.0)
        K = compiled.capsule_end_kinematics(chain, caps, q, dq, ddq)
        for i, c in enumerate(caps):
            for e, point in enumerate(robot.capsule_in_joint[c]):
                k = robot.point_kinematics(q, dq, ddq, robot.capsule_joint[c], point)
                ref = np.concatenate((k.p, k.v, k.a, k.drift, k.J.ravel()))
                np.testing.assert_allclose(K[i, e], ref, atol=1e-9)


def test_the_compiled_jerk_box_is_the_reference_s_bit_for_bit(robot, rng):
    for tau in (0.008, 0.001):
        box = compiled.JerkBox(robot.limits, tau)
        for _ in range(300):  # states across the range, at and beyond the speed and acceleration limits
            q = rng.uniform(robot.limits.lower - 0.05, robot.limits.upper + 0.05)
            dq = rng.uniform(-1.2, 1.2, 6) * robot.limits.velocity
            ddq = rng.uniform(-1.2, 1.2, 6) * robot.limits.acceleration
            lo, hi = box(q, dq, ddq)
            want_lo, want_hi = admissible_jerk(ddq, robot.limits, tau, q, dq)
            np.testing.assert_array_equal(lo, want_lo)
            np.testing.assert_array_equal(hi, want_hi)
            assert np.all(lo <= hi)


@pytest.mark.parametrize("credit, rate, kind", [("all", "fixed", JSSAFilter), ("robot", "closing", JSSAFilter),
                                               ("all", "fixed", CBFFilter)])
def test_the_critical_point_s_compiled_row_is_the_paper_filter_s(robot, shape, chain, rng, credit, rate, kind):
    """The row of the paper's switching bound (both credit rules) and of the CBF's barrier bound."""
    params = IndexParams(credit=credit, rate=rate)
    ref, fast = kind(robot, params, 0.008), kind(robot, params, 0.008)
    fast.use_compiled(chain)
    dist = DistanceModel(robot, shape.radii, [TABLE])
    positive = 0
    for _ in range(60):
        q, dq, ddq = _state(robot, rng)
        segs = human_capsules(_person(rng), shape)
        vel = rng.uniform(-1.0, 1.0, segs.shape)
        robot.prepare(q, dq, ddq)
        pair = dist.critical_pair(segs, vel)
        a, b = ref.constraint_row(q, dq, ddq, pair), fast.constraint_row(q, dq, ddq, pair)
        np.testing.assert_allclose(b[0], a[0], rtol=1e-9, atol=1e-12)     # L
        for x, y in zip(b[1:5], a[1:5]):                                       # S, phi, d-dot, d-ddot
            assert x == pytest.approx(y, rel=1e-9, abs=1e-12)
        np.testing.assert_allclose(b[5], a[5], atol=1e-12)                     # delta
        positive += a[2] > 0
    assert positive >= 2  # (the switching bound's branch is taken too)


def test_a_chain_with_a_joint_that_is_not_revolute_has_no_compiled_path(tmp_path):
    urdf = tmp_path / "slider.urdf"
    urdf.write_text("""<?xml version="1.0"?>
<robot name="slider">
  <link name="base"/>
  <joint name="j1" type="prismatic"><parent link="base"/><child link="l1"/><axis xyz="0 0 1"/>
    <limit lower="0" upper="0.5" velocity="0.5" effort="1"/></joint>
  <link name="l1"><collision><origin xyz="0 0 0.1"/><geometry><cylinder radius="0.05" length="0.2"/></geometry></collision></link>
  <joint name="j2" type="revolute"><parent link="l1"/><child link="l2"/><origin xyz="0 0 0.2"/><axis xyz="0 1 0"/>
    <limit lower="-2" upper="2" velocity="2" effort="1"/></joint>
  <link name="l2"><collision><origin xyz="0.15 0 0" rpy="0 1.5708 0"/><geometry><cylinder radius="0.03" length="0.3"/></geometry></collision></link>
</robot>
""")
    robot = RobotModel.from_urdf(urdf)
    assert compiled.SerialChain.from_robot(robot) is None
    ctrl = Controller(robot, "home", ControllerConfig(params=GUARD_INDEX))
    assert ctrl.chain is None and "reference step runs" in ctrl.backend_note


def test_an_unknown_backend_is_refused(robot):
    with pytest.raises(InvalidParameter, match="backend"):
        Controller(robot, "home", ControllerConfig(params=GUARD_INDEX, backend="gpu"))


def test_person_distances_and_the_critical_pair_match_coal(robot, shape, chain, rng):
    coal_dm = DistanceModel(robot, shape.radii, [TABLE], static_fixture_pairs=False)
    fast_dm = DistanceModel(robot, shape.radii, [TABLE], static_fixture_pairs=False, chain=chain)
    among = coal_dm.person_pair & coal_dm.movable_pair
    for _ in range(40):
        q, dq, ddq = _state(robot, rng)
        robot.prepare(q, dq, ddq)
        seg = human_capsules(_person(rng), shape)
        vel = rng.normal(size=seg.shape)
        a = coal_dm.critical_pair(seg, vel, among)
        b = fast_dm.critical_pair(seg, vel, among, q=q)
        np.testing.assert_allclose(fast_dm.distances(), coal_dm.distances(), atol=1e-9)
        assert (a.robot_link, a.agent_id) == (b.robot_link, b.agent_id)
        assert b.distance == pytest.approx(a.distance, abs=1e-9)
        # the witness points lie on the two surfaces, the pair's distance apart
        assert np.linalg.norm(b.agent_surface - b.robot_surface) == pytest.approx(abs(b.distance), abs=1e-9)
        np.testing.assert_allclose(b.agent_velocity, a.agent_velocity, atol=1e-6)


POST = Obstacle("capsule", a=np.array([0.3, -0.6, 0.0]), b=np.array([0.3, -0.6, 1.4]), radius=0.05)


def test_every_pair_s_distance_and_closest_points_match_coal_fixtures_included(robot, shape, chain, rng):
    """The paper's pair table (fixture pairs of the base kept): every pair's distance, closest
    points and M in its joint's frame, the table's and a post's pairs included; a posture with the
    tool in the table gets coal's penetration."""
    coal_dm = DistanceModel(robot, shape.radii, [TABLE, POST])
    fast_dm = DistanceModel(robot, shape.radii, [TABLE, POST], chain=chain)
    fixture = ~coal_dm.person_pair
    inside = 0
    for i in range(60):
        q, dq, ddq = _state(robot, rng, spread=1.5)
        robot.forward(q)
        seg = human_capsules(_person(rng), shape)
        vel = rng.normal(size=seg.shape)
        coal_dm.critical_pair(seg, vel)
        fast_dm.critical_pair(seg, vel, q=q)
        np.testing.assert_allclose(fast_dm.distances(), coal_dm.distances(), atol=1e-9)
        inside += int((coal_dm.distances()[fixture] < 0).any())
        for k in np.flatnonzero(fixture & coal_dm.movable_pair).tolist():
            a, b = coal_dm.pair(k, seg, vel), fast_dm.pair(k, seg, vel)
            if a.distance > 0:    # (inside, the points are coal's in both)
                np.testing.assert_allclose(b.robot_point, a.robot_point, atol=1e-8)
                np.testing.assert_allclose(b.agent_point, a.agent_point, atol=1e-8)
            np.testing.assert_allclose(b.point_in_joint, a.point_in_joint, atol=1e-8)
            np.testing.assert_array_equal(b.agent_velocity, np.zeros(3))
    assert inside >= 3   # the random postures put the arm into the table or the post now and then


def test_the_compiled_box_distance_is_the_exact_minimum_along_the_axis(rng):
    """`_segment_box` against a dense sampling of the segment: never above it, never below by
    more than the sampling step allows; an axis that crosses the box is at 0."""
    lo, hi = np.array([0.35, -0.6, 0.0]), np.array([0.75, 0.6, 0.9])
    s_grid = np.linspace(0.0, 1.0, 20001)
    for _ in range(200):
        a, b = rng.uniform(-1.0, 2.0, 3), rng.uniform(-1.0, 2.0, 3)
        s, g, _ = compiled._segment_box(a, b, lo, hi)
        pts = a + s_grid[:, None] * (b - a)
        sampled = np.linalg.norm(pts - np.clip(pts, lo, hi), axis=1).min()
        p = a + s * (b - a)
        assert g == pytest.approx(np.linalg.norm(p - np.clip(p, lo, hi)), abs=1e-12)
        assert g <= sampled + 1e-12
        assert g >= sampled - np.linalg.norm(b - a) / 20000
    s, g, _ = compiled._segment_box(np.array([0.5, 0.0, -1.0]), np.array([0.5, 0.0, 2.0]), lo, hi)
    assert g == 0.0


@pytest.mark.parametrize("kind", [JSSAFilter, CBFFilter])
def test_the_single_pair_tick_in_one_kernel_is_its_pieces(robot, shape, chain, rng, kind):
    """`SinglePairTick` (pairs, critical pair, row, U and the clipped nominal in one call) against
    the compiled pieces it replaces, on random states with the table: the same pair, command,
    index and U; the QP ticks and the ticks where coal answers a box pair included."""
    dm = DistanceModel(robot, shape.radii, [TABLE], chain=chain)
    f = kind(robot, IndexParams(), 0.008)
    f.use_compiled(chain)
    tick = f.compiled_tick(dm)
    assert tick is not None
    solved = coal = 0
    for i in range(80):
        q, dq, ddq = _state(robot, rng)
        if i % 10 == 0:   # the start posture of pick_place: the upper arm parallel to the table's top
            q = np.radians([0.0, 0.0, 0.0, 0.0, -90.0, 0.0])
        seg = human_capsules(_person(rng), shape)
        vel = rng.normal(scale=0.5, size=seg.shape)
        u_nom = rng.uniform(-1.0, 1.0, 6) * robot.limits.jerk
        pair, out, (lo, hi) = tick(q, dq, ddq, u_nom, seg, vel)
        d_fast = dm.distances().copy()
        coal += bool((dm._compiled[dm._box_k, 7] == compiled.COAL_ANSWERS).any())
        ref_pair = dm.critical_pair(seg, vel, q=q)
        ref = f(q, dq, ddq, u_nom, ref_pair, bounds=f.jerk_box(q, dq, ddq))
        np.testing.assert_allclose(d_fast, dm.distances(), atol=1e-12)
        assert (pair.robot_link, pair.agent_id, pair.joint_id) == (ref_pair.robot_link, ref_pair.agent_id,
                                                                   ref_pair.joint_id)
        for name in ("point_in_joint", "robot_point", "agent_point", "agent_velocity", "robot_surface", "agent_surface"):
            np.testing.assert_allclose(getattr(pair, name), getattr(ref_pair, name), atol=1e-12, err_msg=name)
        np.testing.assert_allclose(out.u, ref.u, atol=1e-9)
        assert (out.active, out.infeasible) == (ref.active, ref.infeasible)
        for name in ("d", "d_dot", "d_ddot", "phi", "rel_velocity", "rel_acceleration"):
            assert getattr(out, name) == pytest.approx(getattr(ref, name), abs=1e-12), name
        np.testing.assert_array_equal(lo, f.jerk_box(q, dq, ddq)[0])
        np.testing.assert_array_equal(hi, f.jerk_box(q, dq, ddq)[1])
        solved += bool(out.active and not np.array_equal(out.u, np.clip(u_nom, lo, hi)))
    assert solved >= 5 and coal >= 8


@pytest.mark.parametrize("people", [1, 2])
def test_the_every_pair_tick_in_one_kernel_is_its_pieces(robot, shape, chain, rng, people):
    """`EveryPairTick` (pairs, critical pair, candidates, their rows, U and the check of u0 in one
    call) against `MultiJSSAFilter.candidate_pairs` and `__call__` on the compiled pieces, on
    random states with the table (its pairs among the rows): the same pair, rows, command,
    telemetry and U."""
    dm = DistanceModel(robot, shape.radii, [TABLE], people=people, chain=chain)
    f = MultiJSSAFilter(robot, IndexParams(), 0.008, activation=0.5)
    f.use_compiled(chain)
    tick = f.compiled_tick(dm)
    acted = several = 0
    for i in range(60):
        q, dq, ddq = _state(robot, rng)
        if i % 3 == 0:   # slow: few candidates beyond the activation distance
            dq, ddq = 0.05 * dq, 0.05 * ddq
        near = [HumanPose(rng.uniform(0.3, 1.0), rng.uniform(-0.6, 0.6), rng.uniform(-np.pi, np.pi))
                for _ in range(people)]
        seg = np.concatenate([human_capsules(p, shape) for p in near])
        vel = rng.normal(scale=0.3, size=seg.shape)
        u_nom = rng.uniform(-1, 1, 6) * robot.limits.jerk
        pair, out, (lo, hi) = tick(q, dq, ddq, u_nom, seg, vel)
        rows = f.rows
        ref_pair = dm.critical_pair(seg, vel, q=q)
        robot.prepare(q, dq, ddq)
        others = f.candidate_pairs(dm, seg, vel, 0.5)
        bounds = f.jerk_box(q, dq, ddq)
        ref = f(q, dq, ddq, u_nom, ref_pair, others, bounds=bounds)
        assert (pair.robot_link, pair.agent_id) == (ref_pair.robot_link, ref_pair.agent_id)
        assert (out.active, out.infeasible, rows) == (ref.active, ref.infeasible, f.rows)
        np.testing.assert_allclose(out.u, ref.u, atol=1e-6 * robot.limits.jerk.max())
        for name in ("d", "d_dot", "d_ddot", "phi", "rel_velocity", "rel_acceleration"):
            assert getattr(out, name) == pytest.approx(getattr(ref, name), abs=1e-9), name
        np.testing.assert_array_equal(lo, bounds[0])
        np.testing.assert_array_equal(hi, bounds[1])
        acted += ref.active
        several += rows >= 3
    assert acted >= 10 and several >= 10


def test_the_guard_and_the_filters_of_the_paper_s_row_run_in_one_kernel(robot):
    """The guard, the paper's jssa (its single pair and every pair) and cbf (the same row, its own
    bound) do; ssa, ssm and the reference run the pieces."""
    one = {}
    for algo, paper, constraints, backend in [("jssa", True, "single", "compiled"), ("jssa", True, "all", "compiled"),
                                              ("jssa", False, "single", "compiled"), ("cbf", False, "single", "compiled"),
                                              ("ssa", False, "single", "compiled"), ("ssm", False, "single", "compiled"),
                                              ("jssa", True, "single", "reference"),
                                              ("jssa", False, "single", "reference")]:
        ctrl = Controller(robot, "home", ControllerConfig(algorithm=algo, paper=paper, constraints=constraints,
                                                          backend=backend), [TABLE])
        one[(algo, paper, constraints, backend)] = ctrl._compiled_tick is not None
    assert [k for k, v in one.items() if v] == [("jssa", True, "single", "compiled"),
                                                ("jssa", True, "all", "compiled"),
                                                ("jssa", False, "single", "compiled"),
                                                ("cbf", False, "single", "compiled")]


def test_the_guard_s_rows_and_command_match_the_reference(robot, shape, chain, rng):
    dm = DistanceModel(robot, shape.radii, [TABLE], static_fixture_pairs=False)
    among = dm.person_pair & dm.movable_pair
    ref = GuardFilter(robot, GUARD_INDEX, 0.008, GuardParams())
    fast = GuardFilter(robot, GUARD_INDEX, 0.008, GuardParams(), chain=chain)
    acted = 0
    for i in range(80):
        hand = receiving_hand_id() if i % 2 else None
        ref.receiving_hand = fast.receiving_hand = hand
        q, dq, ddq = _state(robot, rng)
        robot.prepare(q, dq, ddq)
        seg = human_capsules(_person(rng), shape)
        vel = rng.normal(scale=0.5, size=seg.shape)
        pair = dm.critical_pair(seg, vel, among)
        bounds = admissible_jerk(ddq, robot.limits, 0.008, q, dq)
        u_nom = rng.uniform(-1, 1, 6) * robot.limits.jerk
        a = ref(q, dq, ddq, u_nom, pair, dm, seg, vel, bounds)
        b = fast(q, dq, ddq, u_nom, pair, dm, seg, vel, bounds)
        assert (a.active, a.infeasible, ref.rows) == (b.active, b.infeasible, fast.rows)
        np.testing.assert_allclose(b.u, a.u, atol=1e-6 * robot.limits.jerk.max())
        assert (b.d_dot, b.d_ddot, b.phi) == pytest.approx((a.d_dot, a.d_ddot, a.phi), abs=1e-9)
        acted += a.active
    assert acted >= 10  # the states exercise the rows, not only the skip


@pytest.mark.parametrize("people", [1, 2])
def test_the_guard_s_tick_in_one_kernel_is_its_pieces(robot, shape, chain, rng, people):
    """`GuardTick` (pairs, critical pair, U, the reach of a row, the fixture pairs, the person,
    hand and fixture rows and the check of u0 in one call) against the compiled pieces it replaces,
    on random states with the table, the receiving hand on every other state: the same pair,
    command, telemetry, row count and U."""
    dm = DistanceModel(robot, shape.radii, [TABLE], people=people, static_fixture_pairs=False, chain=chain)
    among = dm.person_pair & dm.movable_pair
    f = GuardFilter(robot, GUARD_INDEX, 0.008, GuardParams(), chain=chain)
    f.use_compiled(chain)
    tick = f.compiled_tick(dm)
    acted = fixture_rows = 0
    for i in range(80):
        f.receiving_hand = receiving_hand_id() if i % 2 else None
        q, dq, ddq = _state(robot, rng)
        if i % 4 < 2:    # a slow arm and people: the reach of a row (`reach_limit`) near the activation distance
            dq, ddq = 0.02 * dq, 0.02 * ddq
        near = [HumanPose(rng.uniform(0.25, 0.8), rng.uniform(-0.5, 0.5), rng.uniform(-np.pi, np.pi))
                for _ in range(people)]      # (closer than _person: capsules between activation / 2 and it)
        seg = np.concatenate([human_capsules(p, shape) for p in near])
        vel = rng.normal(scale=0.5 if i % 4 >= 2 else 0.01, size=seg.shape)
        u_nom = rng.uniform(-1, 1, 6) * robot.limits.jerk
        pair, out, (lo, hi) = tick(q, dq, ddq, u_nom, seg, vel)
        rows = f.rows
        ref_pair = dm.critical_pair(seg, vel, among, q=q)
        bounds = f.jerk_box(q, dq, ddq)
        ref = f(q, dq, ddq, u_nom, ref_pair, dm, seg, vel, bounds)
        ref_rows = f.constraint_rows(q, dq, ddq, ref_pair, dm, seg, vel)
        if ref_rows is None:
            assert len(tick.last_rows) == 0
        else:   # every row, the fixtures' and the hand's included, in the same order
            L, S, ds, _, _ = ref_rows
            np.testing.assert_allclose(tick.last_rows[:, :6], L, rtol=1e-9, atol=1e-9)
            np.testing.assert_allclose(tick.last_rows[:, 6], S, rtol=1e-9, atol=1e-12)
            np.testing.assert_allclose(tick.last_rows[:, 7], ds, atol=1e-9)
        assert (pair.robot_link, pair.agent_id) == (ref_pair.robot_link, ref_pair.agent_id)
        np.testing.assert_allclose(pair.agent_velocity, ref_pair.agent_velocity, atol=1e-12)
        assert (out.active, out.infeasible, rows) == (ref.active, ref.infeasible, f.rows)
        np.testing.assert_allclose(out.u, ref.u, atol=1e-9)
        for name in ("d", "d_dot", "d_ddot", "phi", "rel_velocity", "rel_acceleration"):
            assert getattr(out, name) == pytest.approx(getattr(ref, name), abs=1e-9), name
        np.testing.assert_array_equal(lo, bounds[0])
        np.testing.assert_array_equal(hi, bounds[1])
        acted += ref.active
        fixture_rows += len(f.fixture_pairs(dm, seg, vel, dq, ddq))
    assert acted >= 10 and fixture_rows >= 10   # the rows act, the table's among them


def test_the_shield_s_brake_clearance_matches_the_reference(robot, shape, chain, rng):
    dm = DistanceModel(robot, shape.radii)
    ref = BrakingShield(robot, dm.movable, dm.human_radii, 0.05, 0.01, 0.008)
    fast = BrakingShield(robot, dm.movable, dm.human_radii, 0.05, 0.01, 0.008, chain=chain)
    finite = 0
    for _ in range(60):
        q, dq, ddq = _state(robot, rng)
        seg = human_capsules(_person(rng), shape)
        vel = rng.normal(scale=0.5, size=seg.shape)
        per_a, per_b = np.empty(len(seg)), np.empty(len(seg))
        a = ref.brake_clearance(q, dq, ddq, seg, vel, 0.0, 1.0, per_a)
        b = fast.brake_clearance(q, dq, ddq, seg, vel, 0.0, 1.0, per_b)
        assert b == pytest.approx(a, abs=1e-9)
        np.testing.assert_allclose(per_b, per_a, atol=1e-9)    # person capsule by capsule, as the shield compares
        assert per_a.min() == pytest.approx(a, abs=1e-12)
        finite += np.isfinite(a)
        qs = q + rng.normal(scale=0.3, size=(4, 6))
        np.testing.assert_allclose(fast.segments(qs), ref.segments(qs), atol=1e-12)
    assert finite == 60


def test_the_compiled_several_row_qp_is_the_reference_s(robot):
    """jssa.compiled_qp against MultiRowQP on random QPs (tests/test_multi.py's): the same flag
    and, where every row can be met, the same command to 1e-9 rad/s^3; the relaxed problems
    (slacks weighted up to 1e4 against the jerks: ill-conditioned) to 1e-6 of the limits."""
    from jssa.compiled_qp import CompiledMultiRowQP
    from jssa.multi import MultiRowQP
    from test_multi import _random_qp

    jmax = robot.limits.jerk
    ref = MultiRowQP(6, jmax)
    fast = CompiledMultiRowQP(ref)
    rng = np.random.default_rng(11)
    flagged = 0
    for _ in range(500):
        problem = _random_qp(rng, jmax)
        a, fa = ref.solve(*problem)
        b, fb = fast.solve(*problem)
        assert fa == fb
        np.testing.assert_allclose(b, a, atol=1e-6 * jmax.max() if fa else 1e-9)
        flagged += fa
    assert 50 < flagged < 450


def _same_run(sc, **kw):
    a = run_scenario(sc, robot=RobotModel(), backend="reference", **kw)
    b = run_scenario(sc, robot=RobotModel(), backend="compiled", **kw)
    np.testing.assert_array_equal(a.log.active, b.log.active)
    np.testing.assert_array_equal(a.log.braked, b.log.braked)
    np.testing.assert_allclose(b.log.u, a.log.u, atol=1e-6)
    np.testing.assert_allclose(b.log.d_person, a.log.d_person, atol=1e-9)
    return a, b


@pytest.mark.parametrize("name", ["approach_retreat", "handover", "pick_place"])
def test_both_backends_give_the_same_command_on_every_tick_of_a_shipped_scenario(name):
    a, b = _same_run(load_scenario(SCENARIOS / f"{name}.toml"))
    assert a.metrics["active_switches"] == b.metrics["active_switches"]


@pytest.mark.parametrize("algorithm, paper, constraints", [("jssa", True, "single"), ("jssa", True, "all"),
                                                       ("ssa", False, "single"), ("cbf", False, "single"),
                                                       ("ssm", False, "single")])
@pytest.mark.parametrize("name", ["pick_place", "handover"])
def test_every_filter_gives_the_same_command_on_both_backends_on_every_tick(name, algorithm, paper, constraints):
    a, b = _same_run(load_scenario(SCENARIOS / f"{name}.toml"), algorithm=algorithm, paper=paper,
                     constraints=constraints)
    assert a.metrics["active_switches"] == b.metrics["active_switches"]
    np.testing.assert_allclose(b.log.d, a.log.d, atol=1e-9)


def test_both_backends_give_the_same_command_on_every_tick_of_campaign_episodes():
    cfg = CampaignConfig()
    for i in (0, 2):
        _same_run(episode(i, cfg), params=cfg.index_params("jssa"))


# ---- the JPC's planner (jssa.compiled_plan) ---------------------------------------------------
def _planners(robot, tau):
    args = (robot.limits, tau, robot.plan_speed_scale, robot.min_segment_time)
    return JerkPlanner(*args), JerkPlanner(*args, backend="compiled")


def _same_jerks(a: np.ndarray, b: np.ndarray) -> None:
    assert a.shape == b.shape
    np.testing.assert_allclose(b, a, rtol=0, atol=1e-9)


def _moving_state(robot, rng, speed=0.6):
    lim = robot.limits
    return np.vstack([robot.home + rng.uniform(-1.0, 1.0, 6), rng.uniform(-speed, speed, 6) * lim.velocity,
                      rng.uniform(-speed, speed, 6) * lim.acceleration])


@pytest.mark.parametrize("tau", [0.008, 0.001])
def test_the_compiled_planner_gives_the_reference_s_plans_from_random_states(robot, rng, tau):
    ref, fast = _planners(robot, tau)
    for i in range(40):
        x0 = _moving_state(robot, rng, 0.9 if i % 4 == 0 else 0.5)
        if i % 5 == 0:
            x0[1:] = 0.0                                   # from rest
        waypoints = [robot.home + rng.uniform(-1.2, 1.2, 6) for _ in range(1 + i % 3)]
        segment_time = (None, 1.0, 2.0)[i % 3]
        a, b = ref.plan(x0, waypoints, segment_time), fast.plan(x0, waypoints, segment_time)
        _same_jerks(a.jerks, b.jerks)
        assert a.segment_ends == b.segment_ends
        _same_jerks(ref.stop(x0), fast.stop(x0))
        _same_jerks(ref.stop(x0, 1.0), fast.stop(x0, 1.0))


def test_the_compiled_planner_gives_the_reference_s_plans_on_the_shipped_scenarios(robot):
    """Every plan and stop the controller asked for on the shipped scenarios, planned again by
    both backends from the same state."""
    asked = []
    planned = 0
    for name in ("approach_retreat", "handover", "pick_place"):
        sc = load_scenario(SCENARIOS / f"{name}.toml")
        ctrl = controller_for(sc, robot, "jssa", GUARD_INDEX, 0.008)
        plan, stop = ctrl.planner.plan, ctrl.planner.stop
        ctrl.planner.plan = lambda x0, w, st=None, plan=plan: asked.append(("plan", x0.copy(), w, st)) or plan(x0, w, st)
        ctrl.planner.stop = lambda x0, scale=0.8, stop=stop: asked.append(("stop", x0.copy(), scale)) or stop(x0, scale)
        for i in range(int(round(sc.duration / 0.008))):
            ctrl.step(sc.human_pose(i * 0.008))
    for tau in (0.008, 0.001):
        ref, fast = _planners(robot, tau)
        for what, x0, *rest in asked:
            if what == "plan":
                a, b = ref.plan(x0, *rest), fast.plan(x0, *rest)
                _same_jerks(a.jerks, b.jerks)
                planned += 1
            else:
                _same_jerks(ref.stop(x0, *rest), fast.stop(x0, *rest))
    assert planned >= 2 * 60 and any(a[0] == "stop" for a in asked)


def test_the_compiled_planner_s_limit_ratio_in_closed_form_is_the_running_sums(robot, rng):
    """The largest jerk, acceleration and velocity of a try, from the ends and the roots (the
    compiled planner), against the reference's rollout of every tick."""
    from jssa import compiled_plan

    lim = robot.limits
    for tau in (0.008, 0.001):
        ref = JerkPlanner(lim, tau)
        for i in range(60):
            x0 = _moving_state(robot, rng, 0.8)
            N = int(rng.choice([3, 4, 7, 50, 400, 2500]))
            rows, r0 = ([0, 1, 2], 0) if i % 2 else ([1, 2], 1)
            goal = np.zeros((3, 6))
            goal[0] = x0[0] + rng.uniform(-1, 1, 6)
            lam = np.empty((3 - r0, 6))
            compiled_plan._least_norm(x0, goal, N, r0, tau, lam)
            for scale in (0.5, 1.0):
                a = ref._limit_ratio(x0, ref._solve(x0, goal, N, rows), scale)
                b = compiled_plan._limit_ratio(x0, N, r0, lam, scale, tau, lim.jerk, lim.acceleration, lim.velocity)
                assert b == pytest.approx(a, rel=1e-9)


def test_the_compiled_planner_raises_where_the_reference_does(robot):
    lim = robot.limits
    ref, fast = JerkPlanner(lim, 0.008), JerkPlanner(lim, 0.008, backend="compiled")
    x0 = np.vstack([robot.home, 1.2 * lim.velocity, lim.acceleration])   # beyond the true speed limit
    messages = []
    for pl in (ref, fast):
        with pytest.raises(PlanningError) as e:
            pl.stop(x0)
        messages.append(str(e.value))
    assert messages[0] == messages[1]
    bad = np.vstack([robot.home, np.full(6, np.nan), np.zeros(6)])      # not finite: the reference runs
    for pl in (ref, fast):
        with pytest.raises(PlanningError):
            pl.plan(bad, [robot.home])
    with pytest.raises(ValueError, match="backend"):
        JerkPlanner(lim, 0.008, backend="gpu")


# ---- a new plan's check against the people and the handover's IK (the planning tick) -----------
def test_the_plan_check_s_clearance_matches_the_reference(robot, shape, chain, rng):
    dm = DistanceModel(robot, shape.radii)
    planner = JerkPlanner(robot.limits, 0.001, robot.plan_speed_scale, robot.min_segment_time)
    ref = BrakingShield(robot, dm.movable, dm.human_radii, 0.05, 0.01, 0.001)
    fast = BrakingShield(robot, dm.movable, dm.human_radii, 0.05, 0.01, 0.001, chain=chain)
    refused = 0
    for i in range(40):
        x0 = _moving_state(robot, rng, 0.4)
        jerks = planner.plan(x0, [robot.home + rng.uniform(-1.0, 1.0, 6)]).jerks
        seg = human_capsules(_person(rng), shape)
        goal_row = 2 if i % 3 == 0 else None
        every = (8, 5, 1)[i % 3]
        a = ref.plan_clearance(x0, jerks, seg, every, goal_row)
        assert fast.plan_clearance(x0, jerks, seg, every, goal_row) == pytest.approx(a, abs=1e-9)
        for enough in (a - 0.02, a - 1e-6, a + 1e-6, a + 0.02, 0.1):   # the same answer, value >= enough
            b = fast.plan_clearance(x0, jerks, seg, every, goal_row, enough=enough)
            assert (b >= enough) == (a >= enough)
            assert b >= a - 1e-9            # never a distance smaller than the path's
            refused += b < enough
    assert refused >= 40


def test_the_handover_plan_s_compiled_ik_is_the_reference_s_where_the_tool_can_reach(robot, rng):
    """(Where it cannot, the damped iteration is chaotic: both backends' q is rounding noise.)"""
    ik = compiled.tool_ik(robot)
    for _ in range(100):
        q = robot.home + rng.uniform(-1.0, 1.0, 6)
        target = robot.tool_position(q)
        q0 = q + rng.uniform(-0.5, 0.5, 6)
        qa, ra = robot.inverse_kinematics_position(target, q0)
        qb, rb = ik(target, q0)
        np.testing.assert_allclose(qb, qa, atol=1e-12)
        assert rb == pytest.approx(ra, abs=1e-12)
    q0 = robot.home.copy()
    qa, ra = robot.inverse_kinematics_position(np.array([0.6, 0.2, 1.1]), q0, iters=3)   # the last step's residual
    qb, rb = ik(np.array([0.6, 0.2, 1.1]), q0, iters=3)
    np.testing.assert_allclose(qb, qa, atol=1e-12)
    assert rb == pytest.approx(ra, abs=1e-12)


def test_both_backends_plan_and_command_the_same_on_every_tick_at_1_ms():
    """The first 2 s of the handover at tau = 1 ms, the host planning again every 12 ms while the
    rows act (12 ticks, 71 host plans; the default 96 ms gives 12), both backends in lockstep:
    every host plan (IK, planner, plan check) and every command the same. (At 2.225 s the
    shields part: joints 4 and 6 are at rest to 1e-17, the brake's jerk there follows the sign of
    that noise, and the brake path's clearance, 0.05959 against 0.05998 m, decides whether u is
    kept; the planners have no part in it.)"""
    sc = load_scenario(SCENARIOS / "handover.toml")
    often = GuardParams(replan_time=0.012, quiet_time=0.006)
    ctrls = [controller_for(sc, RobotModel(), "jssa", GUARD_INDEX, 0.001, guard=often, backend=b)
             for b in ("reference", "compiled")]
    plans = 0
    for i in range(2000):
        pose = sc.human_pose(i * 0.001)
        a, b = (c.step(pose) for c in ctrls)
        np.testing.assert_allclose(b.u, a.u, atol=1e-6)
        assert (a.host_replan, a.internal_replan, a.active, a.braked) == (b.host_replan, b.internal_replan, b.active,
                                                                         b.braked)
        if a.host_replan:
            _same_jerks(ctrls[0].buffer.plan.jerks, ctrls[1].buffer.plan.jerks)
            plans += 1
    assert plans >= 60 and ctrls[0].plans_held == ctrls[1].plans_held


def test_no_qp_is_reported_solved_with_its_active_rows_drifted_off():
    """Several-row QPs of the paper's every-pair filter with 2 people at 1 ms whose active normals
    are nearly dependent (`tests/data/qp_drift.npz`, kept from `jssa bench`'s ticks): the kernel
    once called them solved with its rows violated by up to 0.25 in the scaled units, and gave a
    command far from the reference's. Kernel and reference now give the same command and flag,
    and where they call the rows met, the command meets them."""
    from pathlib import Path

    from jssa.compiled_qp import CompiledMultiRowQP
    from jssa.multi import MultiRowQP

    data = np.load(Path(__file__).parent / "data" / "qp_drift.npz")
    ref = MultiRowQP(6, data["scale"])
    fast = CompiledMultiRowQP(ref)
    count = sum(1 for k in data.files if k.startswith("u_nom_"))
    assert count >= 5
    for i in range(count):
        u_nom, L, S, dist, lo, hi = (data[f"{name}_{i}"] for name in ("u_nom", "L", "S", "distances", "lo", "hi"))
        a, fa = ref.solve(u_nom, L, S, dist, lo, hi)
        b, fb = fast.solve(u_nom, L, S, dist, lo, hi)
        assert fa == fb
        np.testing.assert_allclose(b, a, rtol=0, atol=1e-6 * hi.max())
        if not fb:
            assert np.all(L @ b >= S - 1e-6 * np.abs(S).max())


def test_a_row_the_jerk_cannot_move_neither_fails_the_relaxed_qp_nor_flips_its_command():
    """Tick 329 of approach_retreat (guard), as the reference and the compiled tick posed it (their
    inputs 6e-13 apart, `tests/data/qp_roundoff_row.npz`): one row's normal is round-off (|G| ~6e-12
    in the scaled units) and needs a slack of ~1e9. Taken into the relaxed QP, it left that QP's
    answer to round-off: one side's missed HOLDS and fell back to a corner of U (122 rad/s^3 on
    joint 4), the other's solved, and the two runs parted. Such a row is one the arm cannot change
    (`jssa.multi.MOVABLE`): both inputs and both solvers give the same command."""
    from pathlib import Path

    from jssa.compiled_qp import CompiledMultiRowQP
    from jssa.multi import MultiRowQP

    data = np.load(Path(__file__).parent / "data" / "qp_roundoff_row.npz")
    ref = MultiRowQP(6, data["scale"])
    fast = CompiledMultiRowQP(ref)
    answers = []
    for i in range(2):
        problem = [data[f"{name}_{i}"] for name in ("u_nom", "L", "S", "distances", "lo", "hi")]
        for solver in (ref, fast):
            u, flagged = solver.solve(*problem)
            assert flagged   # (the rows conflict: relaxed)
            answers.append(u)
    for u in answers[1:]:
        np.testing.assert_allclose(u, answers[0], rtol=0, atol=1e-6 * data["hi_0"].max())


def test_the_compiled_tool_position_is_pinocchio_s(robot, rng):
    ik = compiled.tool_ik(robot)
    for _ in range(30):
        q = robot.home + rng.uniform(-1.0, 1.0, 6)
        np.testing.assert_allclose(ik.position(q), robot.tool_position(q), rtol=0, atol=1e-12)
