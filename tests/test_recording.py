"""jssa.recording: the .rrd of a headless run holds the paper's Fig. 6 series, equal to the run's
log, on the `tick` and `sim_time` timelines, and the 3D scene under /world."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest
import rerun as rr
from rerun.chunk import RrdReader

from conftest import SHORT_SCENARIO
from jssa.controller import Controller, ControllerConfig
from jssa.geometry import OBSTACLE_ID_OFFSET
from jssa.human import HumanPose
from jssa.recording import SCALAR_ENTITIES, TickLogger, read_scalars, recorded_entities
from jssa.scenario import load_scenario
from jssa.simulation import run_scenario

WANTED_SCALARS = [
    "/plots/distance", "/plots/velocity", "/plots/acceleration", "/plots/critical_link/robot",
    "/plots/critical_link/human", "/plots/active", "/plots/phi",
] + [f"/plots/jerk/j{i}" for i in range(1, 7)]
WORLD = ["/world/robot/capsules", "/world/human/capsules", "/world/critical_pair"]


@pytest.fixture(scope="module")
def recorded_run(tmp_path_factory, robot):
    d = tmp_path_factory.mktemp("rec")
    scenario = d / "short.toml"
    scenario.write_text(SHORT_SCENARIO + '[[obstacles]]\ntype = "box"\ncenter = [0.6, 0.7, 0.4]\nsize = [0.3, 0.3, 0.8]\n')
    sc = load_scenario(scenario)
    result = run_scenario(sc, "jssa", record=d / "run.rrd", robot=robot)
    return result, d / "run.rrd"


def batches(path, entity):
    return [c.to_record_batch() for c in RrdReader(str(path)).stream().to_chunks() if str(c.entity_path) == entity]


def test_scalar_entities_list_is_the_issues(recorded_run):
    assert set(WANTED_SCALARS) <= set(SCALAR_ENTITIES)


def test_read_scalars_finds_every_plot_entity_with_ticks_0_to_n_minus_1(recorded_run):
    result, path = recorded_run
    scalars = read_scalars(path)
    n = len(result.log.t)
    assert n == int(round(result.scenario.duration / 0.008))
    for entity in WANTED_SCALARS:
        assert entity in scalars, entity
        ticks, values = scalars[entity]
        np.testing.assert_array_equal(ticks, np.arange(n))
        assert values.shape == (n,)


def test_recorded_values_equal_the_runs_log(recorded_run):
    result, path = recorded_run
    log = result.log
    s = read_scalars(path)
    np.testing.assert_array_equal(s["/plots/distance"][1], log.d)
    np.testing.assert_array_equal(s["/plots/velocity"][1], log.d_dot)
    np.testing.assert_array_equal(s["/plots/acceleration"][1], log.d_ddot)
    np.testing.assert_array_equal(s["/plots/critical_link/robot"][1], log.robot_link)
    np.testing.assert_array_equal(s["/plots/critical_link/human"][1], log.agent_id)
    np.testing.assert_array_equal(s["/plots/active"][1], log.active.astype(float))
    np.testing.assert_array_equal(s["/plots/phi"][1], log.phi)
    for i in range(6):
        np.testing.assert_allclose(s[f"/plots/jerk/j{i + 1}"][1], np.degrees(log.u[:, i]), rtol=1e-15)
    np.testing.assert_array_equal(s["/plots/d_min"][1], np.full(len(log.t), result.params.d_min))


def test_the_run_recorded_is_one_where_the_filter_acted(recorded_run):
    result, path = recorded_run
    active = read_scalars(path)["/plots/active"][1]
    assert set(np.unique(active)) <= {0.0, 1.0}
    assert active.sum() > 0
    ids = read_scalars(path)["/plots/critical_link/human"][1]
    assert set(np.unique(ids)) <= {1, 2, 3, 4, 5, 6, OBSTACLE_ID_OFFSET}  # human 1..6, the box


def test_plots_carry_the_sim_time_timeline_too(recorded_run):
    result, path = recorded_run
    got_t, got_k = [], []
    for b in batches(path, "/plots/distance"):
        if "sim_time" in b.schema.names:
            got_k.append(np.asarray(b.column("tick").to_numpy(zero_copy_only=False), dtype=np.int64))
            t = b.column("sim_time").to_numpy(zero_copy_only=False)
            got_t.append(np.asarray(t).astype("timedelta64[ns]").astype(np.int64) * 1e-9)
    k, t = np.concatenate(got_k), np.concatenate(got_t)
    order = np.argsort(k)
    np.testing.assert_allclose(t[order], result.log.t, atol=1e-9)


def test_recorded_entities_include_the_3d_scene(recorded_run):
    _, path = recorded_run
    entities = recorded_entities(path)
    for e in WORLD + WANTED_SCALARS:
        assert e in entities, e
    assert "/world/obstacles/boxes" in entities


def test_robot_capsules_in_the_scene_are_the_runs_capsules(recorded_run, robot):
    """Rerun capsules start at `translation` and run `length` along the rotated +z."""
    result, path = recorded_run
    first = None
    for b in batches(path, "/world/robot/capsules"):
        ticks = b.column("tick").to_pylist()
        if 0 in ticks:
            first = {n: b.column(n).to_pylist()[ticks.index(0)] for n in b.schema.names if n.startswith("Capsules3D:")}
    assert first is not None
    segs = result.log.robot_segments[0]
    lengths = np.array(first["Capsules3D:lengths"], dtype=float)
    trans = np.array(first["Capsules3D:translations"], dtype=float)
    quats = np.array(first["Capsules3D:quaternions"], dtype=float)
    radii = np.array(first["Capsules3D:radii"], dtype=float)
    np.testing.assert_allclose(trans, segs[:, 0], atol=1e-6)
    np.testing.assert_allclose(lengths, np.linalg.norm(segs[:, 1] - segs[:, 0], axis=1), atol=1e-6)
    np.testing.assert_allclose(radii, [c.radius for c in robot.capsules], atol=1e-7)
    for (x, y, z, w), a, b, L in zip(quats, segs[:, 0], segs[:, 1], lengths):
        R = pin.Quaternion(w, x, y, z).normalized().toRotationMatrix()
        np.testing.assert_allclose(a + R @ np.array([0.0, 0.0, L]), b, atol=1e-5)


def test_critical_pair_line_joins_the_surface_witness_points(recorded_run):
    result, path = recorded_run
    for b in batches(path, "/world/critical_pair"):
        ticks = b.column("tick").to_pylist()
        if 0 in ticks:
            strip = np.array(b.column("LineStrips3D:strips").to_pylist()[ticks.index(0)][0], dtype=float)
            np.testing.assert_allclose(strip, [result.log.robot_surface[0], result.log.agent_surface[0]], atol=1e-6)
            return
    pytest.fail("no critical pair at tick 0")


def test_tick_logger_writes_the_same_entities_row_by_row(tmp_path, robot):
    path = tmp_path / "live.rrd"
    rec = rr.RecordingStream("jssa-test", recording_id="live")
    rec.save(str(path))
    ctrl = Controller(robot, "home", ControllerConfig())
    logger = TickLogger(rec, robot, ctrl.human_shape.radii, 0.05, scene_every=2)
    ticks = []
    for k in range(6):
        tick = ctrl.step(HumanPose(0.9 - 0.01 * k, 0.0, np.pi))
        robot.forward(tick.q)
        logger.log(tick, robot.capsule_segments())
        ticks.append(tick)
    rec.flush()
    rec.disconnect()
    s = read_scalars(path)
    for e in WANTED_SCALARS:
        np.testing.assert_array_equal(s[e][0], np.arange(6))
    np.testing.assert_array_equal(s["/plots/distance"][1], [t.d for t in ticks])
    np.testing.assert_allclose(s["/plots/jerk/j3"][1], [np.degrees(t.u[2]) for t in ticks], rtol=1e-15)
    assert set(WORLD) <= recorded_entities(path)
