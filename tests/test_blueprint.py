"""The rerun layout (jssa.recording.blueprint) and what a real .rrd shows in it: no legend over the
traces (the views' titles name them), the six joint velocities and the six joint jerks each in a
plot of its own, the 3D view
started on the whole cell with the floor and the arm's meshes posed every scene tick, and the
Fig. 6 panels in the order of the paper's figure (as `profile_figure` draws them)."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest
import rerun.blueprint as rrb
from rerun.chunk import RrdReader

from conftest import SHORT_SCENARIO
from jssa.recording import CELL_EYE, FIG6_PANELS, SERIES_COLORS, VELOCITY_PANELS, blueprint, recorded_entities
from jssa.scenario import load_scenario
from jssa.simulation import run_scenario


def views(container):
    for item in container.contents:
        if hasattr(item, "contents") and hasattr(item, "kind"):  # a container
            yield from views(item)
        else:
            yield item


def test_no_legend_over_the_traces_and_every_series_in_a_titled_view():
    bp = blueprint()
    series = [v for v in views(bp.root_container) if isinstance(v, rrb.TimeSeriesView)]
    for v in series:
        legend = v.properties.get("PlotLegend")
        assert legend is not None, v.name
        visible = legend.as_component_batches()
        assert any("visible" in str(b.component_descriptor()).lower() and not b.as_arrow_array().to_pylist()[0]
                   for b in visible), f"{v.name}: legend shown over the traces"
    names = [str(v.name) for v in series]
    for i in range(1, 7):
        assert any(n.startswith(f"j{i} jerk") for n in names), f"joint {i} has no plot"
        assert any(n.startswith(f"j{i} velocity, deg/s") for n in names), f"joint {i} has no velocity plot"


def _static_colors(path) -> dict[str, list[int]]:
    """entity -> the RGBA of its series style, as a real recording holds it."""
    out = {}
    for c in RrdReader(str(path)).stream().to_chunks():
        b = c.to_record_batch()
        for name in b.schema.names:
            if name.endswith(":colors") and str(c.entity_path).startswith("/plots/"):
                packed = b.column(name).to_pylist()[0][0]
                out[str(c.entity_path)] = [(packed >> s) & 255 for s in (24, 16, 8)]
    return out


def test_a_plot_of_several_traces_names_the_colour_of_each_in_its_title(rrd):
    _, path = rrd
    colors = _static_colors(path)
    name_of = {tuple(rgb): name for name, rgb in SERIES_COLORS.items()}
    bp = blueprint()
    several = [v for v in views(bp.root_container) if isinstance(v, rrb.TimeSeriesView)
               and (len(v.contents) > 1 or any("**" in str(c) for c in v.contents))]
    assert len(several) >= 4
    for v in several:
        entities = [e for e in colors if any(e == str(c) or (str(c).endswith("/**") and e.startswith(str(c)[:-2]))
                                             for c in v.contents)]
        assert len(entities) >= 2, (v.name, entities)
        for e in entities:
            assert tuple(colors[e]) in name_of, f"{e}: a colour no title can name"
            assert f"({name_of[tuple(colors[e])]})" in str(v.name), f"{v.name}: does not name {e}'s colour"


def test_the_joint_velocities_have_a_tab_of_six_plots_each_of_its_joints_series(rrd):
    bp = blueprint()
    tabs = bp.root_container.contents[1]
    velocity = next(t for t in tabs.contents if str(t.name) == "joint velocity")
    got = [(str(v.name), [str(c) for c in v.contents]) for v in velocity.contents]
    assert got == [(n, c) for n, c in VELOCITY_PANELS]
    assert [c for _, (c,) in got] == [f"/plots/joint_velocity/j{i}" for i in range(1, 7)]
    _, path = rrd
    assert {c for _, (c,) in got} <= recorded_entities(path)  # each plot's series is in a real recording


def test_fig6_panels_in_the_papers_order():
    bp = blueprint()
    tabs = bp.root_container.contents[1]
    fig6 = tabs.contents[0]
    got = [(str(v.name), [str(c) for c in v.contents]) for v in fig6.contents]
    assert [n for n, _ in got] == [n for n, _ in FIG6_PANELS]
    order = ["distance", "velocity", "acceleration", "critical link", "active"]
    assert all(word in name for word, (name, _) in zip(order, got))


def test_3d_view_starts_on_the_whole_cell_with_the_floor_grid():
    bp = blueprint()
    cell = next(v for v in views(bp.root_container) if isinstance(v, rrb.Spatial3DView))
    assert "EyeControls3D" in cell.properties and "LineGrid3D" in cell.properties
    eye, target = np.array(CELL_EYE["position"]), np.array(CELL_EYE["look_target"])
    # the cell: the arm at the origin (reach ~0.9 m), the person 2 m in front, the floor 5 m wide
    assert eye[2] > 1.0 and np.linalg.norm(eye - target) > 4.0
    assert -0.2 < target[0] < 2.2 and target[2] > 0.2


@pytest.fixture(scope="module")
def rrd(tmp_path_factory, robot):
    d = tmp_path_factory.mktemp("bp")
    scenario = d / "short.toml"
    scenario.write_text(SHORT_SCENARIO)
    result = run_scenario(load_scenario(scenario), "jssa", record=d / "run.rrd", robot=robot)
    return result, d / "run.rrd"


def test_recording_holds_the_floor_and_the_arms_meshes_posed_each_scene_tick(rrd, robot):
    result, path = rrd
    entities = recorded_entities(path)
    assert "/world/floor" in entities
    meshes = sorted(e for e in entities if e.startswith("/world/robot/links/") and "/visual_" in e)
    assert len(meshes) >= 7, meshes  # base .. link_6 and the tool
    frames = sorted({e.rsplit("/", 1)[0] for e in meshes})
    chunks = [c for c in RrdReader(str(path)).stream().to_chunks() if str(c.entity_path) in frames]
    assert {str(c.entity_path) for c in chunks} == set(frames)
    # the recorded pose of the last link at some tick is the forward kinematics of that tick's q
    last = max(frames, key=lambda f: robot.model.frames[robot.model.getFrameId(f.rsplit("/", 1)[1])].parentJoint)
    rows = []
    for c in chunks:
        if str(c.entity_path) != last:
            continue
        b = c.to_record_batch()
        col = next(n for n in b.schema.names if n.endswith("Transform3D:translation"))
        rows += list(zip(b.column("tick").to_pylist(), b.column(col).to_pylist()))
    assert len(rows) >= len(result.log.t) // 4 - 1
    k, xyz = rows[len(rows) // 2]
    data = robot.model.createData()
    pin.framesForwardKinematics(robot.model, data, result.log.q[k])
    want = data.oMf[robot.model.getFrameId(last.rsplit("/", 1)[1])].translation
    np.testing.assert_allclose(np.array(xyz, float).ravel(), want, atol=1e-5)
